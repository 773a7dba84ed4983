"""Pictures to look at: detections (and ground truth, tracks) over photos, frames and grids.

Colours: detections red (class letter and score), ground truth green, tracks blue with ids.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..geometry.camera import FisheyeCamera
from .decode import footprint_corners

RED, GREEN, BLUE, YELLOW = (40, 40, 235), (60, 200, 60), (235, 120, 40), (0, 220, 255)


def _poly_img(cam: FisheyeCamera, F: np.ndarray, k: int = 6) -> np.ndarray:
    t = np.linspace(0, 1, k, endpoint=False)[:, None]
    pts = np.concatenate([F[i] * (1 - t) + F[(i + 1) % 4] * t for i in range(4)])
    uv = cam.world_to_pixel(np.c_[pts, np.zeros(len(pts))])
    return np.round(uv[np.isfinite(uv).all(1)]).astype(np.int32)


def draw_fisheye(img: np.ndarray, cam: FisheyeCamera, dets, gt: list[dict] | None = None,
                 tracks=None, scale: int = 1) -> np.ndarray:
    """Footprints on the road drawn into the fisheye frame (``gt``: gt.jsonl objects)."""
    vis = img.copy()
    if scale != 1:
        vis = cv2.resize(vis, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)

    def poly(F, col, th=1):
        p = _poly_img(cam, F) * scale
        if len(p) >= 3:
            cv2.polylines(vis, [p], True, col, th, cv2.LINE_AA)

    for o in gt or []:
        poly(footprint_corners(o["x_m"], o["y_m"], o["heading_deg"], o["length_m"],
                               o["width_m"]), GREEN)
    for d in dets:
        poly(footprint_corners(d.x, d.y, d.yaw_deg or 0.0, d.length, d.width), RED)
    for t in tracks or []:
        F = footprint_corners(t.x, t.y, t.heading_deg, t.length, t.width)
        poly(F, BLUE)
        u = cam.world_to_pixel(np.array([[t.x, t.y, 0.0]]))[0] * scale
        if np.isfinite(u).all():
            cv2.putText(vis, str(t.id), (int(u[0]) + 3, int(u[1]) - 3), cv2.FONT_HERSHEY_SIMPLEX,
                        0.35 * scale, BLUE, 1, cv2.LINE_AA)
    return vis


def draw_top_down(img: np.ndarray, vehicles, m_per_px: float, labels: np.ndarray | None = None
                  ) -> np.ndarray:
    """Photo detections (``PhotoVehicle``) as rotated boxes; YOLO label boxes in green."""
    vis = img.copy()
    if labels is not None:
        for cx, cy, bw, bh, cut in labels:
            cv2.rectangle(vis, (int(cx - bw / 2), int(cy - bh / 2)),
                          (int(cx + bw / 2), int(cy + bh / 2)), YELLOW if cut else GREEN, 1)
    for v in vehicles:
        h = math.radians(v.yaw_deg)
        u = np.array([math.sin(h), -math.cos(h)])  # image: x right, y down
        w = np.array([-u[1], u[0]])
        c = np.array([v.u, v.v])
        L, W = v.length_m / m_per_px / 2, v.width_m / m_per_px / 2
        pts = np.array([c + u * L + w * W, c + u * L - w * W, c - u * L - w * W, c - u * L + w * W])
        cv2.polylines(vis, [np.round(pts).astype(np.int32)], True, RED, 2, cv2.LINE_AA)
        cv2.circle(vis, (int(v.u), int(v.v)), 3, RED, -1)
        cv2.putText(vis, f"{v.cls[0]} {v.score:.2f}", (int(v.u) + 4, int(v.v) - 4),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, RED, 1, cv2.LINE_AA)
    return vis


def draw_grid(grid_img: np.ndarray, grid, dets=None, gt: list[dict] | None = None,
              tracks=None, scale: int = 3) -> np.ndarray:
    """The network's view (the road-plane grid), upscaled, with footprints in metres."""
    vis = cv2.resize(grid_img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

    def poly(F, col, th=1):
        cr = grid.to_cell(F) * scale
        cv2.polylines(vis, [np.round(cr).astype(np.int32)], True, col, th, cv2.LINE_AA)

    for o in gt or []:
        poly(footprint_corners(o["x_m"], o["y_m"], o["heading_deg"], o["length_m"],
                               o["width_m"]), GREEN)
    for d in dets or []:
        poly(footprint_corners(d.x, d.y, d.yaw_deg or 0.0, d.length, d.width), RED)
    for t in tracks or []:
        poly(footprint_corners(t.x, t.y, t.heading_deg, t.length, t.width), BLUE)
        c = grid.to_cell(np.array([[t.x, t.y]]))[0] * scale
        cv2.putText(vis, str(t.id), (int(c[0]) + 3, int(c[1]) - 3), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4, BLUE, 1, cv2.LINE_AA)
    return vis
