"""Road-plane geometry of zones and footprints: polygons in metres (east, north), never pixels.

Why here and small: presence, queues and counts must give the same answer for a track and for
the ground truth, so both go through these few functions (a footprint is a rotated rectangle
from the track's centre, heading, length and width; a zone is any simple polygon).
"""

from __future__ import annotations

import math

import numpy as np


def footprint(x: float, y: float, heading_deg: float, length_m: float, width_m: float
              ) -> np.ndarray:
    """(4, 2) corners of a vehicle's footprint; heading clockwise from north."""
    h = math.radians(heading_deg)
    f = np.array([math.sin(h), math.cos(h)])  # forward unit vector (east, north)
    lt = np.array([-f[1], f[0]])  # left of forward
    c = np.array([x, y], float)
    a, b = f * (length_m / 2), lt * (width_m / 2)
    return np.stack([c + a + b, c + a - b, c - a - b, c - a + b])


def footprints(x, y, heading_deg, length_m, width_m) -> np.ndarray:
    """(N, 4, 2) corners of N footprints at once (same corner order as :func:`footprint`)."""
    h = np.radians(np.asarray(heading_deg, float))
    f = np.stack([np.sin(h), np.cos(h)], -1)
    lt = np.stack([-f[:, 1], f[:, 0]], -1)
    c = np.stack([np.asarray(x, float), np.asarray(y, float)], -1)
    a = f * (np.asarray(length_m, float)[:, None] / 2)
    b = lt * (np.asarray(width_m, float)[:, None] / 2)
    return np.stack([c + a + b, c + a - b, c - a - b, c - a + b], axis=1)


def contains_many(poly: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Point in polygon (even-odd) for (N, 2) points at once."""
    p = np.asarray(poly, float)
    x, y = xy[:, 0:1], xy[:, 1:2]
    xi, yi = p[None, :, 0], p[None, :, 1]
    q = np.concatenate([p[-1:], p[:-1]])
    xj, yj = q[None, :, 0], q[None, :, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = ((yi > y) != (yj > y)) & (x < (xj - xi) * (y - yi) / (yj - yi) + xi)
    return (cross.sum(axis=1) % 2) == 1


def area(poly: np.ndarray) -> float:
    """Unsigned area of a simple polygon (shoelace)."""
    p = np.asarray(poly, float)
    if len(p) < 3:
        return 0.0
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def centroid(poly: np.ndarray) -> np.ndarray:
    """Area centroid of a simple polygon (the vertex mean for a degenerate one)."""
    p = np.asarray(poly, float)
    x, y = p[:, 0], p[:, 1]
    cr = x * np.roll(y, -1) - np.roll(x, -1) * y
    a = cr.sum() / 2
    if abs(a) < 1e-12:
        return p.mean(axis=0)
    return np.array([((x + np.roll(x, -1)) * cr).sum(), ((y + np.roll(y, -1)) * cr).sum()]) / (6 * a)


def contains(poly: np.ndarray, x: float, y: float) -> bool:
    """Point in polygon (even-odd rule); a point on an edge may fall either way."""
    p = np.asarray(poly, float)
    inside = False
    n = len(p)
    j = n - 1
    for i in range(n):
        xi, yi = p[i]
        xj, yj = p[j]
        if (yi > y) != (yj > y) and x < (xj - xi) * (y - yi) / (yj - yi) + xi:
            inside = not inside
        j = i
    return inside


def _ccw(poly: np.ndarray) -> np.ndarray:
    p = np.asarray(poly, float)
    x, y = p[:, 0], p[:, 1]
    s = float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    return p if s >= 0 else p[::-1]


def _area_xy(pts: list[tuple[float, float]]) -> float:
    n = len(pts)
    if n < 3:
        return 0.0
    acc = 0.0
    for i in range(n):
        x0, y0 = pts[i - 1]
        x1, y1 = pts[i]
        acc += x0 * y1 - x1 * y0
    return abs(acc) / 2


def _clip(subject: list[tuple[float, float]], clipper: list[tuple[float, float]]
          ) -> list[tuple[float, float]]:
    """Sutherland-Hodgman on plain tuples; ``clipper`` convex and counter-clockwise."""
    out = subject
    m = len(clipper)
    for k in range(m):
        if not out:
            break
        ax, ay = clipper[k]
        bx, by = clipper[(k + 1) % m]
        ex, ey = bx - ax, by - ay
        inp, out = out, []
        px, py = inp[-1]
        sp = ex * (py - ay) - ey * (px - ax)
        for qx, qy in inp:
            sq = ex * (qy - ay) - ey * (qx - ax)
            if sq >= 0:
                if sp < 0:
                    t = sp / (sp - sq)
                    out.append((px + t * (qx - px), py + t * (qy - py)))
                out.append((qx, qy))
            elif sp >= 0:
                t = sp / (sp - sq)
                out.append((px + t * (qx - px), py + t * (qy - py)))
            px, py, sp = qx, qy, sq
    return out


def _ccw_tuples(poly) -> list[tuple[float, float]]:
    pts = [(float(x), float(y)) for x, y in np.asarray(poly, float)]
    acc = sum(pts[i - 1][0] * pts[i][1] - pts[i][0] * pts[i - 1][1] for i in range(len(pts)))
    return pts if acc >= 0 else pts[::-1]


def clip_convex(subject: np.ndarray, clipper: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the part of ``subject`` (any simple polygon) inside the convex
    ``clipper``. Exact in area for a convex clipper, which a footprint always is."""
    out = _clip([(float(x), float(y)) for x, y in np.asarray(subject, float)], _ccw_tuples(clipper))
    return np.asarray(out, float).reshape(-1, 2)


def overlap_area(zone: np.ndarray, fp: np.ndarray) -> float:
    """Area (m2) shared by a zone and a (convex) footprint."""
    return _area_xy(_clip([(float(x), float(y)) for x, y in np.asarray(zone, float)],
                          _ccw_tuples(fp)))


class Polygon:
    """A zone polygon with its bounding box, so the many footprints far from it cost nothing."""

    def __init__(self, pts) -> None:
        self.pts = np.asarray(pts, float).reshape(-1, 2)
        self.lo = self.pts.min(axis=0)
        self.hi = self.pts.max(axis=0)
        self.area = area(self.pts)
        self.centroid = centroid(self.pts)
        self._tuples = [(float(x), float(y)) for x, y in self.pts]

    def contains(self, x: float, y: float) -> bool:
        if x < self.lo[0] or y < self.lo[1] or x > self.hi[0] or y > self.hi[1]:
            return False
        return contains(self.pts, x, y)

    def contains_many(self, xy: np.ndarray) -> np.ndarray:
        if len(xy) == 0:
            return np.zeros(0, bool)
        box = ((xy >= self.lo) & (xy <= self.hi)).all(axis=1)
        out = np.zeros(len(xy), bool)
        if box.any():
            out[box] = contains_many(self.pts, xy[box])
        return out

    def overlap_many(self, fps: np.ndarray, lo: np.ndarray | None = None,
                     hi: np.ndarray | None = None) -> np.ndarray:
        """Overlap area with each of (N, 4, 2) footprints (``lo``/``hi``: their boxes, when
        the caller has them); far ones cost a box test."""
        out = np.zeros(len(fps))
        if len(fps) == 0:
            return out
        lo = fps.min(axis=1) if lo is None else lo
        hi = fps.max(axis=1) if hi is None else hi
        near = ((hi >= self.lo) & (lo <= self.hi)).all(axis=1)
        return self.overlap_at(fps, np.nonzero(near)[0], out)

    def overlap_at(self, fps: np.ndarray, idx, out: np.ndarray) -> np.ndarray:
        """Exact overlap with the footprints ``idx`` (the rest of ``out`` untouched)."""
        for i in idx:
            out[i] = _area_xy(_clip(self._tuples, _ccw_tuples(fps[i])))
        return out

    def overlap(self, fp: np.ndarray) -> float:
        flo, fhi = fp.min(axis=0), fp.max(axis=0)
        if (fhi < self.lo).any() or (flo > self.hi).any():
            return 0.0
        return overlap_area(self.pts, fp)


def bearing_deg(frm: np.ndarray, to: np.ndarray) -> float:
    """Compass bearing (clockwise from north, [0, 360)) from one point to another."""
    d = np.asarray(to, float) - np.asarray(frm, float)
    return math.degrees(math.atan2(d[0], d[1])) % 360.0


def turn(entry_bearing: float, exit_bearing: float) -> str:
    """left / through / right / uturn from the direction of travel in (the entry approach's
    bearing) and out (the exit approach's bearing reversed: travel away from the centre)."""
    d = (exit_bearing - entry_bearing + 540.0) % 360.0 - 180.0  # (-180, 180], + = clockwise
    if abs(d) <= 45.0:
        return "through"
    if 45.0 < d <= 135.0:
        return "right"
    if -135.0 <= d < -45.0:
        return "left"
    return "uturn"
