"""Lane field: the directions vehicles drive at each place, learned from moving tracks.

Why: a queue is filled along its lane axis, and a hypothesis rotated off the lane is unlikely.
Per ground cell (2 m) a histogram of axis directions (mod 180, 12 bins of 15 deg) of confirmed
tracks moving faster than 2 m/s, decaying slowly; optional lane polylines from the config are
written in at start with a large weight. Inside an intersection several modes coexist: the
lookup returns the mode nearest to the hypothesis' own yaw.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

NB = 12  # bins over 180 deg


class LaneField:
    def __init__(self, centre: np.ndarray, range_m: float, cell_m: float = 2.0,
                 decay_per_update: float = 0.9995) -> None:
        self.c = np.asarray(centre, np.float64)
        self.r = float(range_m)
        self.cell = float(cell_m)
        self.n = int(math.ceil(2 * range_m / cell_m))
        self.hist = np.zeros((self.n, self.n, NB), np.float32)
        self.decay = decay_per_update
        self._smooth: np.ndarray | None = None

    # ------------------------------------------------------------------ learning
    def _idx(self, x: float, y: float) -> tuple[int, int] | None:
        i = int((x - self.c[0] + self.r) / self.cell)
        j = int((self.c[1] + self.r - y) / self.cell)
        if 0 <= i < self.n and 0 <= j < self.n:
            return j, i
        return None

    def add(self, x: float, y: float, heading_deg: float, w: float = 1.0) -> None:
        ij = self._idx(x, y)
        if ij is None:
            return
        a = (heading_deg % 180.0) / (180.0 / NB)
        b0 = int(a) % NB
        f = a - int(a)
        self.hist[ij[0], ij[1], b0] += w * (1 - f)
        self.hist[ij[0], ij[1], (b0 + 1) % NB] += w * f
        self._smooth = None

    def update(self, tracks) -> None:
        """Accumulate the confirmed, moving tracks of one frame."""
        self.hist *= self.decay
        for t in tracks:
            if t.state == "confirmed" and t.speed_mps > 3.0 and t.hits >= 10:
                self.add(t.x, t.y, t.heading_deg)
        self._smooth = None

    def add_polyline(self, pts: list[list[float]], w: float = 50.0) -> None:
        p = np.asarray(pts, np.float64)
        for a, b in zip(p[:-1], p[1:]):
            seg = b - a
            L = float(np.hypot(*seg))
            if L < 1e-6:
                continue
            hd = math.degrees(math.atan2(seg[0], seg[1]))
            for s in np.arange(0.0, L, 0.5 * self.cell):
                q = a + seg * (s / L)
                self.add(q[0], q[1], hd, w)

    # ------------------------------------------------------------------ lookup
    def _field(self) -> np.ndarray:
        if self._smooth is None:  # a 3x3 blur so a neighbour's votes count where we have none
            self._smooth = cv2.blur(self.hist, (3, 3)) * 9.0 * 0.5 + 0.5 * self.hist
        return self._smooth

    def axis(self, x: float, y: float, near: float | None = None, min_w: float = 1.5
             ) -> float | None:
        """Lane axis (deg clockwise from north, mod 180) at (x, y): the histogram mode nearest
        to ``near`` among modes with >= 30 % of the largest, or the largest; None: unknown."""
        ij = self._idx(x, y)
        if ij is None:
            return None
        h = self._field()[ij[0], ij[1]]
        tot = float(h.sum())
        if tot < min_w:
            return None
        k = int(np.argmax(h))
        if near is not None:
            strong = np.nonzero(h >= 0.3 * h[k])[0]
            bw = 180.0 / NB
            k = int(min(strong, key=lambda b: abs(math.remainder(b * bw - near, 180.0))))
        # sub-bin: circular mean of the mode and its neighbours
        bw = 180.0 / NB
        idx = [(k - 1) % NB, k, (k + 1) % NB]
        ang = np.radians([i * bw * 2.0 for i in idx])  # bin b is centred on b * bw
        ww = h[idx]
        a = 0.5 * math.degrees(math.atan2(float((ww * np.sin(ang)).sum()), float((ww * np.cos(ang)).sum())))
        return a % 180.0

    def arrows(self, step: int = 2) -> list[np.ndarray]:
        """The dominant axis of every ``step``-th cell with enough votes: 2 m segments
        ``[[x0, y0], [x1, y1]]`` in ENU metres (what a view draws)."""
        out = []
        f = self._field()
        for j in range(0, self.n, step):
            for i in range(0, self.n, step):
                if f[j, i].sum() < 3.0:
                    continue
                x = self.c[0] - self.r + (i + 0.5) * self.cell
                y = self.c[1] + self.r - (j + 0.5) * self.cell
                a = self.axis(x, y)
                if a is None:
                    continue
                u = np.array([math.sin(math.radians(a)), math.cos(math.radians(a))])
                out.append(np.array([[x - u[0], y - u[1]], [x + u[0], y + u[1]]]))
        return out

    def draw(self, img: np.ndarray, camera, step: int = 2, color=(0, 255, 255)) -> np.ndarray:
        """The :meth:`arrows` drawn over a frame (``rspu`` debug views)."""
        out = img.copy()
        for seg in self.arrows(step):
            p = camera.world_to_pixel(np.c_[seg, np.zeros(2)])
            if np.isfinite(p).all():
                cv2.line(out, tuple(int(v) for v in p[0]), tuple(int(v) for v in p[1]), color, 1)
        return out

    # ------------------------------------------------------------------ state
    def state(self) -> dict:
        return {"centre": self.c.tolist(), "range_m": self.r, "cell_m": self.cell,
                "hist": self.hist.astype(np.float32).tobytes().hex(), "shape": list(self.hist.shape)}

    def load_state(self, st: dict) -> bool:
        if (list(st.get("shape", [])) != list(self.hist.shape) or abs(st.get("cell_m", 0) - self.cell) > 1e-9
                or np.hypot(*(np.asarray(st.get("centre", [1e9, 1e9])) - self.c)) > 0.5):
            return False
        self.hist = np.frombuffer(bytes.fromhex(st["hist"]), np.float32).astype(np.float32).reshape(self.hist.shape).copy()
        self._smooth = None
        return True
