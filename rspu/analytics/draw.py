"""Zones and approaches drawn over a camera frame (the live view, ``calibrate check``, debugging).

Road-plane polygons are densified before projection, so their edges follow the fisheye's curves.
Zones are tinted by their call state; a lane's queue is a bar back from its stop line.
"""

from __future__ import annotations

import cv2
import numpy as np

from .layout import Layout
from .queues import LaneQueue

STATE_BGR = {"free": (90, 200, 90), "occupied": (0, 140, 255), "failsafe": (40, 40, 230),
             "test": (230, 80, 200)}
ENTRY_BGR, EXIT_BGR = (255, 200, 0), (200, 120, 255)


def _dense(pts: np.ndarray, step_m: float = 0.5) -> np.ndarray:
    out = []
    for a, b in zip(pts, np.roll(pts, -1, axis=0)):
        n = max(1, int(np.hypot(*(b - a)) / step_m))
        out.append(a + (b - a) * (np.arange(n)[:, None] / n))
    return np.concatenate(out)


def _px(camera, pts: np.ndarray) -> np.ndarray | None:
    p = camera.world_to_pixel(np.column_stack([pts, np.zeros(len(pts))]))
    if not np.isfinite(p).all():
        return None
    return np.round(p).astype(np.int32)


def draw_layout(img: np.ndarray, camera, layout: Layout, states: dict[str, str] | None = None,
                queues: list[LaneQueue] | None = None, approaches: bool = True,
                labels: bool = True) -> np.ndarray:
    """A copy of ``img`` with the entries (cyan) and exits (violet) outlined, the zones filled in
    their state's colour (``states``: zone -> state; green free, orange occupied, red failsafe,
    magenta test) and each lane's queue as a bar."""
    out = img.copy()
    over = img.copy()
    if approaches:
        for a in layout.approaches:
            for poly, col in ((a.entry, ENTRY_BGR), (a.exit, EXIT_BGR)):
                p = _px(camera, _dense(poly.pts))
                if p is not None:
                    cv2.polylines(out, [p], True, col, 1, cv2.LINE_AA)
            if labels:
                c = _px(camera, a.entry.centroid[None, :])
                if c is not None:
                    cv2.putText(out, a.name, tuple(int(v) for v in c[0]), cv2.FONT_HERSHEY_SIMPLEX,
                                0.6, ENTRY_BGR, 2, cv2.LINE_AA)
    for z in layout.zones:
        p = _px(camera, _dense(z.poly.pts))
        if p is None:
            continue
        col = STATE_BGR.get((states or {}).get(z.name, "free"), STATE_BGR["free"])
        cv2.fillPoly(over, [p], col)
        cv2.polylines(out, [p], True, col, 1, cv2.LINE_AA)
    out = cv2.addWeighted(over, 0.35, out, 0.65, 0) if layout.zones else out
    for q in queues or []:
        ln = next((ln for ln in layout.lanes if ln.zone == q.zone), None)
        if ln is None or q.length_m <= 0:
            continue
        pts = np.array([ln.origin, ln.origin - ln.u * q.length_m])
        p = _px(camera, pts)
        if p is not None:
            cv2.line(out, tuple(p[0]), tuple(p[1]), (0, 0, 255), 3, cv2.LINE_AA)
            if labels:
                cv2.putText(out, str(q.vehicles), tuple(p[1]), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                            (0, 0, 255), 1, cv2.LINE_AA)
    return out
