"""Annotated preview frame: what an operator looks at to see that the unit sees vehicles.

Draws each published track's box footprint on the road (through the fisheye model, so it bends
like the lane markings), its id, speed and a stopped marker, and a header with the site, frame
number and track count.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..geometry.camera import FisheyeCamera
from ..io.images import write_image_atomic
from ..messages import TrackBatch


def _footprint(o, n: int = 6) -> np.ndarray:
    h = math.radians(o.heading_deg)
    u = np.array([math.sin(h), math.cos(h)])
    v = np.array([u[1], -u[0]])
    c = np.array([o.x_m, o.y_m])
    L, W = max(o.length_m, 0.5), max(o.width_m, 0.5)
    corners = [c + a * L / 2 * u + b * W / 2 * v for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    pts = []
    for i in range(4):
        p, q = corners[i], corners[(i + 1) % 4]
        pts += [p + (q - p) * k / n for k in range(n)]
    return np.column_stack([np.asarray(pts), np.zeros(len(pts))])


def annotate(frame: np.ndarray, batch: TrackBatch, cam: FisheyeCamera,
             mask: np.ndarray | None = None) -> np.ndarray:
    img = frame.copy()
    if mask is not None:
        tint = img.copy()
        tint[mask > 0] = (0.5 * tint[mask > 0] + (0, 90, 0)).astype(np.uint8)
        img = tint
    for o in batch.objects:
        uv = cam.world_to_pixel(_footprint(o))
        if not np.isfinite(uv).all():
            continue
        col = (0, 0, 255) if o.stopped else (0, 255, 255)
        cv2.polylines(img, [np.round(uv).astype(np.int32)], True, col, 2, cv2.LINE_AA)
        x, y, w, h = o.bbox_px
        text = f"{o.track_id} {o.speed_mps * 3.6:.0f}km/h" + (" STOP" if o.stopped else "")
        draw_label(img, text, (int(x), max(int(y) - 4, 12)), col)
    pf = cam.world_to_pixel(np.array([[*cam.pole_foot, 0.0]]))[0]
    cv2.drawMarker(img, (int(pf[0]), int(pf[1])), (255, 0, 255), cv2.MARKER_CROSS, 14, 2)
    head = f"{batch.site}  frame {batch.seq}  {len(batch.objects)} vehicles"
    draw_label(img, head, (10, 24), (255, 255, 255), scale=0.6)
    _legend(img, mask is not None)
    return img


def draw_label(img: np.ndarray, text: str, org: tuple[int, int], col: tuple[int, int, int],
           scale: float = 0.4) -> None:
    """Text drawn once on a dark box (an outline drawn as a second, thicker text looked doubled
    and misaligned at small sizes)."""
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    x, y = org
    cv2.rectangle(img, (x - 2, y - h - 3), (x + w + 2, y + base), (0, 0, 0), -1)
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, col, 1, cv2.LINE_AA)


def _legend(img: np.ndarray, with_mask: bool) -> None:
    """What the colours mean, bottom left."""
    rows = [((0, 255, 255), "moving vehicle: id speed"), ((0, 0, 255), "stopped vehicle"),
            ((255, 0, 255), "+ pole foot (ENU origin)")]
    if with_mask:
        rows.append(((0, 160, 0), "green tint: foreground"))
    y = img.shape[0] - 10 - 16 * (len(rows) - 1)
    for col, text in rows:
        cv2.rectangle(img, (10, y - 9), (20, y + 1), col, -1)
        draw_label(img, text, (26, y), (255, 255, 255))
        y += 16


def write_preview(path: str, frame: np.ndarray, batch: TrackBatch, cam: FisheyeCamera,
                  mask: np.ndarray | None = None) -> None:
    """Write atomically (tmp + rename) so a viewer never sees half a JPEG."""
    write_image_atomic(path, annotate(frame, batch, cam, mask), [cv2.IMWRITE_JPEG_QUALITY, 85])
