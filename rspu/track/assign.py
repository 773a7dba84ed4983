"""Gated assignment cost and Hungarian matching (scipy.optimize.linear_sum_assignment)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

INF_COST = 1e6


def cost_matrix(
    pos: np.ndarray,
    pcov: np.ndarray,
    z: np.ndarray,
    r: np.ndarray,
    eucl_gate: np.ndarray,
    chi2_gate: float,
    size_t: np.ndarray | None = None,
    size_d: np.ndarray | None = None,
    size_w: float = 0.0,
) -> np.ndarray:
    """Cost (N tracks x D detections): Mahalanobis d^2 + ln det S (+ size term); gated -> INF.

    pos (N,2) predicted positions, pcov (N,2,2) their covariance, z (D,2), r (D,2,2) detection
    covariances, eucl_gate (N,) metres. ln det S is the Gaussian log-likelihood's normaliser: it
    makes a sharp, recently updated track win a detection over a vague coasting one that also
    gates it. size_t (N,2) / size_d (D,2) are (length, width); the cost adds
    size_w * sum(log ratio^2), a soft cue that helps between adjacent similar-distance candidates.
    """
    n, d = len(pos), len(z)
    if n == 0 or d == 0:
        return np.full((n, d), INF_COST)
    ex = z[None, :, 0] - pos[:, None, 0]
    ey = z[None, :, 1] - pos[:, None, 1]
    a = pcov[:, None, 0, 0] + r[None, :, 0, 0]
    b = pcov[:, None, 0, 1] + r[None, :, 0, 1]
    c = pcov[:, None, 1, 1] + r[None, :, 1, 1]
    det = np.maximum(a * c - b * b, 1e-12)
    d2 = (c * ex * ex - 2.0 * b * ex * ey + a * ey * ey) / det
    cost = d2 + np.log(det)
    if size_t is not None and size_d is not None and size_w > 0.0:
        ld = np.log(np.maximum(size_d, 0.1))
        lt = np.log(np.maximum(size_t, 0.1))
        dl = ld[None, :, 0] - lt[:, None, 0]
        dw = ld[None, :, 1] - lt[:, None, 1]
        cost = cost + size_w * np.minimum(dl * dl + dw * dw, 4.0)
    bad = (d2 > chi2_gate) | (ex * ex + ey * ey > (eucl_gate[:, None]) ** 2)
    cost[bad] = INF_COST
    return cost


def match(cost: np.ndarray) -> tuple[list[tuple[int, int]], list[int], list[int]]:
    """Hungarian on a gated cost; returns (pairs, unmatched rows, unmatched cols)."""
    n, d = cost.shape
    if n == 0 or d == 0:
        return [], list(range(n)), list(range(d))
    rows, cols = linear_sum_assignment(cost)
    pairs = [(int(i), int(j)) for i, j in zip(rows, cols) if cost[i, j] < INF_COST]
    mr = {i for i, _ in pairs}
    mc = {j for _, j in pairs}
    return pairs, [i for i in range(n) if i not in mr], [j for j in range(d) if j not in mc]
