"""Dense vote targets: every output cell on a vehicle's visible body points at its footprint.

The renderer knows each vehicle's own pixels (after occlusion); resampled onto the grid they
say which input cells show which vehicle. An output cell (``stride`` x ``stride`` input cells)
belongs to the vehicle covering most of it if that covers at least ``MIN_COVER``; it then
regresses the displacement from its centre to that vehicle's footprint centre, split along
the bearing from the pole foot (radial) and across it (tangential). A body point at height z
seen from a pole of height Hc sits r z / (Hc - z) beyond its foot, so the radial part grows
with the range; it is divided by ``1 + r / Hc`` (the same scale at every distance, finite at
the pole foot). The vehicle's height is a target on the same cells. A top-down photo has no
pole: radial = east, tangential = north, scale 1 (see :func:`axes`).
"""

from __future__ import annotations

import numpy as np

from ..detector.votes import axes, vote_points  # noqa: F401  (the inverse, for tests)

MIN_COVER = 0.25


def owner(ids: np.ndarray, stride: int, min_cover: float = MIN_COVER
          ) -> tuple[np.ndarray, np.ndarray]:
    """Per output cell: the vehicle (index + 1, 0 = none) covering most of it if that covers
    at least ``min_cover``, and its cover (0..1)."""
    h, w = ids.shape
    n, m = h // stride, w // stride
    ids = ids[:n * stride, :m * stride]
    best = np.zeros(n * m, np.int64)
    cover = np.zeros(n * m, np.float32)
    nz = np.nonzero(ids)
    if len(nz[0]):
        cell = (nz[0] // stride) * m + nz[1] // stride
        key = cell.astype(np.int64) * 65536 + ids[nz]
        uk, cnt = np.unique(key, return_counts=True)
        order = np.argsort(cnt, kind="stable")  # ascending: the largest count is written last
        uk, cnt = uk[order], cnt[order]
        best[uk // 65536] = uk % 65536
        cover[uk // 65536] = cnt / float(stride * stride)
    best[cover < min_cover] = 0
    return best.reshape(n, m), cover.reshape(n, m)


def vote_targets(ids: np.ndarray, centres: np.ndarray, heights: np.ndarray, care: np.ndarray,
                 stride: int, cell_m: float, hc: float, origin: tuple[float, float] | None
                 ) -> dict[str, np.ndarray]:
    """``ids`` (H, W) crop of vehicle index + 1; ``centres`` (K, 2) footprint centres in input
    cells (col, row) of every vehicle index; ``heights`` (K,) m (<= 0 unknown); ``care`` (K,)
    bool (votes only for vehicles that count). Returns body (n, n) 0/1, votes (2, n, n)
    (radial / scale, tangential, metres), vote_w (n, n), height (n, n), height_w (n, n)."""
    n = ids.shape[0] // stride
    own, _ = owner(ids, stride)
    body = (own > 0).astype(np.float32)
    votes = np.zeros((2, n, n), np.float32)
    vote_w = np.zeros((n, n), np.float32)
    height = np.zeros((n, n), np.float32)
    height_w = np.zeros((n, n), np.float32)
    if not body.any():
        return {"body": body, "votes": votes, "vote_w": vote_w, "height": height,
                "height_w": height_w}
    u, scale, _ = axes(n, stride, cell_m, hc, origin)
    k = np.clip(own - 1, 0, max(len(centres) - 1, 0))
    ok = (own > 0) & care[k] if len(centres) else np.zeros_like(body, bool)
    cc = (np.arange(n) + 0.5) * stride
    dcol = centres[k, 0] - cc[None, :]
    drow = centres[k, 1] - cc[:, None]
    de, dn = dcol * cell_m, -drow * cell_m  # metres east, north
    rad = de * u[0] + dn * u[1]
    tan = -de * u[1] + dn * u[0]
    votes[0] = np.where(ok, rad / scale, 0.0)
    votes[1] = np.where(ok, tan, 0.0)
    vote_w[ok] = 1.0
    hk = heights[k]
    hok = ok & (hk > 0)
    height[hok] = hk[hok]
    height_w[hok] = 1.0
    return {"body": body, "votes": votes, "vote_w": vote_w, "height": height,
            "height_w": height_w}
