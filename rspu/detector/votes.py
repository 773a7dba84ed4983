"""Dense votes at decode time: each output cell on a vehicle's body points at its footprint.

The network regresses, on every cell it sees as vehicle body, the displacement to that
vehicle's footprint centre, split along the bearing from the pole foot (radial, divided by
``1 + r / Hc``) and across it (tangential), in metres (``rspu.train.votes`` makes the
targets). A peak of the centre heatmap is then refined to the body-score-weighted mean of the
votes that land near it: many cells, each seeing a part of the body, agree on where the
footprint is, which one peak cell and its sub-cell offset could not say.
"""

from __future__ import annotations

import numpy as np


def axes(n: int, stride: int, cell_m: float, hc: float, origin: tuple[float, float] | None
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per output cell (n, n): the radial unit vector (east, north) components (2, n, n), and
    the radial scale 1 + r / Hc. ``origin`` = the pole foot in input cells (col, row); None or
    ``hc`` <= 0: a top-down view (east, scale 1)."""
    if origin is None or hc <= 0:
        u = np.zeros((2, n, n), np.float32)
        u[0] = 1.0
        return u, np.ones((n, n), np.float32), np.zeros((n, n), np.float32)
    c = (np.arange(n) + 0.5) * stride
    east = ((c - origin[0]) * cell_m)[None, :].repeat(n, 0)
    north = (-(c - origin[1]) * cell_m)[:, None].repeat(n, 1)
    r = np.hypot(east, north)
    rs = np.maximum(r, 1e-6)
    u = np.stack([east / rs, north / rs]).astype(np.float32)
    u[0][r < 1e-6] = 1.0
    return u, (1.0 + r / hc).astype(np.float32), r.astype(np.float32)


def vote_points(votes: np.ndarray, stride: int, cell_m: float, hc: float,
                origin: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray]:
    """Network (or target) votes (2, n, n) -> the footprint centre each cell points at, in
    input cells (col (n, n), row (n, n)): the inverse of :func:`vote_targets`."""
    n = votes.shape[1]
    u, scale, _ = axes(n, stride, cell_m, hc, origin)
    rad = votes[0] * scale
    tan = votes[1]
    de = rad * u[0] - tan * u[1]
    dn = rad * u[1] + tan * u[0]
    cc = (np.arange(n) + 0.5) * stride
    return cc[None, :] + de / cell_m, cc[:, None] - dn / cell_m


def refine(col: np.ndarray, row: np.ndarray, body_logit: np.ndarray, votes: np.ndarray,
           stride: int, cell_m: float, hc: float, origin: tuple[float, float] | None,
           radius: int = 3, sigma_m: float = 1.0, iters: int = 1, min_body: float = 0.3
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Peaks at input cells (col, row) -> refined (col, row) and the summed vote weight.

    The cells within ``radius`` output cells of a peak whose body probability is at least
    ``min_body`` vote; each vote's weight is its body probability times a Gaussian
    (``sigma_m``) of its distance to the current estimate (votes for a neighbour fade out),
    ``iters`` times from the peak. A peak without votes keeps its place."""
    n = len(col)
    if not n:
        return col, row, np.zeros(0)
    vc, vr = vote_points(votes, stride, cell_m, hc, origin)
    pb = 1.0 / (1.0 + np.exp(-body_logit))
    h, w = pb.shape
    d = np.arange(-radius, radius + 1)
    dy, dx = np.meshgrid(d, d, indexing="ij")
    dy, dx = dy.ravel(), dx.ravel()
    ic = np.clip(np.floor(col / stride).astype(int), 0, w - 1)
    ir = np.clip(np.floor(row / stride).astype(int), 0, h - 1)
    yy = ir[:, None] + dy[None, :]
    xx = ic[:, None] + dx[None, :]
    inside = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
    yy, xx = np.clip(yy, 0, h - 1), np.clip(xx, 0, w - 1)
    p = np.where(inside, pb[yy, xx], 0.0)
    p = np.where(p >= min_body, p, 0.0)
    tc, tr = vc[yy, xx], vr[yy, xx]
    s2 = 2.0 * (sigma_m / cell_m) ** 2
    c, r = col.astype(np.float64), row.astype(np.float64)
    wsum = np.zeros(n)
    for _ in range(iters):
        g = p * np.exp(-((tc - c[:, None]) ** 2 + (tr - r[:, None]) ** 2) / s2)
        wsum = g.sum(1)
        has = wsum > 1e-3
        c = np.where(has, (g * tc).sum(1) / np.maximum(wsum, 1e-9), c)
        r = np.where(has, (g * tr).sum(1) / np.maximum(wsum, 1e-9), r)
    return c, r, wsum
