"""Sun direction learned online from the shadows of isolated moving vehicles.

Why: every cast shadow in a frame is its vehicle swept along one ground vector d = -(u_x, u_y)
/ u_z per metre of height (u: unit vector to the sun). Knowing d, the interpreter renders each
hypothesis' shadow: shadow-labelled cells a vehicle casts explain nothing else (they never
stretch its footprint), and shadow cells none casts are evidence of a dark vehicle.

Estimate: for an isolated vehicle (its box known from the fast path), every candidate d on a
polar grid renders the shadow hull(F u F + h d) minus the vehicle's own silhouette and scores
+1 per shadow cell, -1 per background cell (vehicle cells: neutral) in it, per unit silhouette
weight. Scores accumulate over vehicles and frames with a slow decay; the estimate is the
score-weighted mean around the best candidate, or none while no candidate scores clearly
(cloudy: shadows too faint to label).
"""

from __future__ import annotations

import math

import numpy as np

from .raster import BG, SHADOW, RoadRaster, cast_shadow, silhouette

_AZ = np.radians(np.arange(0.0, 360.0, 10.0))
_LEN = np.array([0.4, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0])


class SunEstimator:
    def __init__(self, fixed: list[float] | None = None, decay: float = 0.995,
                 min_score: float = 0.03, min_vehicles: int = 5) -> None:
        self.cand = np.array([[l * math.sin(a), l * math.cos(a)] for l in _LEN for a in _AZ])
        self.acc = np.zeros(len(self.cand))
        self.n = 0.0
        self.decay, self.min_score, self.min_vehicles = decay, min_score, min_vehicles
        self.fixed = None
        self.peak = 0.0  # mean score of the best candidate (diagnostics)
        if fixed:
            u = np.asarray(fixed, np.float64)
            self.fixed = -u[:2] / max(u[2], 1e-3)

    def observe(self, rs: RoadRaster, labels: np.ndarray, F: np.ndarray, h: float) -> None:
        """One isolated vehicle: footprint corners F (4,2) ENU, height h."""
        if self.fixed is not None:
            return
        reach = h * _LEN[-1] + 1.0
        lo = F.min(0) - reach
        hi = F.max(0) + reach
        a = rs.to_cell(np.array([[lo[0], hi[1]], [hi[0], lo[1]]]))
        c0, r0 = max(int(a[0, 0]), 0), max(int(a[0, 1]), 0)
        c1, r1 = min(int(a[1, 0]) + 1, rs.n), min(int(a[1, 1]) + 1, rs.n)
        if c1 - c0 < 4 or r1 - r0 < 4:
            return
        obs = labels[r0:r1, c0:c1]
        w = rs.weight[r0:r1, c0:c1]
        val = np.where(obs == SHADOW, 1.0, np.where(obs == BG, -1.0, 0.0)).astype(np.float32) * w
        own = np.zeros(obs.shape, np.uint8)
        g0 = silhouette(F, rs.P, rs.Hc, h)
        rs.fill(own, g0, 1, (c0, r0))
        ow = float(w[own > 0].sum())
        if ow < 20.0:
            return
        val[own > 0] = 0.0
        sc = np.empty(len(self.cand))
        for k, d in enumerate(self.cand):
            sc[k] = _masked_sum(rs, val, cast_shadow(F, h, d), (c0, r0)) / ow
        self.acc = self.acc * self.decay + sc
        self.n = self.n * self.decay + 1.0

    def direction(self) -> np.ndarray | None:
        """Ground shadow vector per metre of height (2,), or None (unknown / no sun)."""
        if self.fixed is not None:
            return self.fixed
        if self.n < self.min_vehicles:
            return None
        s = self.acc / self.n
        k = int(np.argmax(s))
        self.peak = float(s[k])
        if s[k] < self.min_score:
            return None
        near = np.hypot(*(self.cand - self.cand[k]).T) <= 0.35 * max(np.hypot(*self.cand[k]), 0.5)
        ww = np.maximum(s[near], 0.0)
        return (self.cand[near] * ww[:, None]).sum(0) / max(ww.sum(), 1e-9)

    def sun_vector(self) -> list[float] | None:
        """The unit vector to the sun (ENU) this estimate stands for."""
        d = self.direction()
        if d is None:
            return None
        u = np.array([-d[0], -d[1], 1.0])
        return (u / np.linalg.norm(u)).tolist()

    def state(self) -> dict:
        return {"acc": self.acc.tolist(), "n": self.n}

    def load_state(self, st: dict) -> bool:
        acc = st.get("acc")
        if acc is None or len(acc) != len(self.acc):
            return False
        self.acc = np.asarray(acc, np.float64)
        self.n = float(st.get("n", 0.0))
        return True


def _masked_sum(rs: RoadRaster, val: np.ndarray, poly: np.ndarray, off: tuple[int, int]) -> float:
    """Sum of ``val`` (a crop whose (0, 0) is grid cell ``off``) over the cells ``poly``
    fills, rendered in the polygon's own window: a shadow covers a small part of the crop, and
    the selected cells (so the sum) are those of a fill of the whole crop."""
    k = 1.0 / rs.cell
    lo, hi = poly.min(0), poly.max(0)
    h, w = val.shape
    a0 = max(int((lo[0] - rs.x0) * k) - 1 - off[0], 0)
    a1 = min(int((hi[0] - rs.x0) * k) + 2 - off[0], w)
    b0 = max(int((rs.y0 - hi[1]) * k) - 1 - off[1], 0)
    b1 = min(int((rs.y0 - lo[1]) * k) + 2 - off[1], h)
    if a1 <= a0 or b1 <= b0:
        return 0.0
    m = np.zeros((b1 - b0, a1 - a0), np.uint8)
    rs.fill(m, poly, 1, (off[0] + a0, off[1] + b0))
    return float(val[b0:b1, a0:a1][m > 0].sum())
