"""What the live view draws on a frame, and the site geometry its map shows.

The overlays that do not change (ROI outline, the 10 m calibration grid on the road, the lane
field) are projected through the fisheye model once, as polylines; per frame only the mask tint
and the tracks are new. Everything here runs on the view's encoder thread, never on the loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ...camera import FisheyeCamera
from ...config import Config
from ...messages import TrackBatch
from ...roi import build_roi
from ..preview import _footprint, _label

GRID_M = 10.0  # calibration grid spacing on the road
VEHICLE = (0, 255, 255)
STOPPED = (0, 0, 255)
TINT_VEHICLE = np.array((0, 200, 0), np.float32)  # BGR
TINT_SHADOW = np.array((200, 60, 0), np.float32)
ROI_COLOUR = (255, 160, 0)
GRID_COLOUR = (200, 200, 200)
LANE_COLOUR = (255, 0, 255)


@dataclass
class Overlay:
    """Static geometry, in pixels (for the video) and in ENU metres (for the map)."""

    roi_px: list[np.ndarray] = field(default_factory=list)
    roi_enu: list[list[list[float]]] = field(default_factory=list)
    grid_px: list[np.ndarray] = field(default_factory=list)
    grid_labels: list[tuple[str, tuple[int, int]]] = field(default_factory=list)
    lanes_px: list[np.ndarray] = field(default_factory=list)
    lanes_enu: list[list[list[float]]] = field(default_factory=list)
    pole_px: tuple[int, int] = (0, 0)
    range_m: float = 60.0

    @property
    def has_lanes(self) -> bool:
        return bool(self.lanes_px)


def _project(cam: FisheyeCamera, xy: np.ndarray, valid: np.ndarray | None = None
             ) -> list[np.ndarray]:
    """ENU points along a line -> pixel polylines, split where a point does not project."""
    uv = cam.world_to_pixel(np.column_stack([xy, np.zeros(len(xy))]))
    ok = np.isfinite(uv).all(axis=1)
    ok &= (uv[:, 0] >= -1) & (uv[:, 0] <= cam.width) & (uv[:, 1] >= -1) & (uv[:, 1] <= cam.height)
    if valid is not None:
        ok &= valid
    out, run = [], []
    for p, good in zip(uv, ok):
        if good:
            run.append(p)
        elif run:
            out.append(run)
            run = []
    if run:
        out.append(run)
    return [np.round(np.asarray(r)).astype(np.int32) for r in out if len(r) >= 2]


def build_overlay(cfg: Config, cam: FisheyeCamera) -> Overlay:
    """Project the ROI, the grid and the configured lanes once (~50 ms; at start, off the loop)."""
    ov = Overlay(range_m=float(cfg.roi.max_range_m))
    pf = cam.pole_foot
    roi = build_roi(cfg.roi, cam)
    contours, _ = cv2.findContours(roi, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    for c in contours:
        if cv2.contourArea(c) < 50:
            continue
        ov.roi_px.append(c.reshape(-1, 2).astype(np.int32))
        poly = cv2.approxPolyDP(c, 2.0, True).reshape(-1, 2).astype(np.float64)
        g = cam.pixel_to_ground(poly)[:, :2]
        g = g[np.isfinite(g).all(axis=1)]
        if len(g) >= 3:
            ov.roi_enu.append(np.round(g, 2).tolist())
    r = ov.range_m
    ks = np.arange(math.floor((-r) / GRID_M), math.ceil(r / GRID_M) + 1) * GRID_M
    s = np.arange(-r, r + 0.25, 0.5)
    for k in ks:
        for xy in (np.column_stack([np.full_like(s, pf[0] + k), pf[1] + s]),
                   np.column_stack([pf[0] + s, np.full_like(s, pf[1] + k)])):
            inside = np.hypot(xy[:, 0] - pf[0], xy[:, 1] - pf[1]) <= r
            ov.grid_px += _project(cam, xy, inside)
    for sign in (1, -1):  # metres east of the pole foot, along the east-west axis, while legible
        last = None
        for k in sorted((k for k in ks if k * sign > 0 and abs(k) <= r), key=abs):
            uv = cam.world_to_pixel(np.array([[pf[0] + k, pf[1], 0.0]]))[0]
            if not (np.isfinite(uv).all() and 0 <= uv[0] < cam.width and 0 <= uv[1] < cam.height):
                continue
            if last is not None and np.hypot(*(uv - last)) < 48:
                break  # the lens squeezes the far rings together
            last = uv
            ov.grid_labels.append((f"{k:+.0f} m", (int(uv[0]) + 2, int(uv[1]) - 3)))
    for pl in cfg.interpret.lanes:
        p = np.asarray(pl, np.float64)
        if len(p) < 2:
            continue
        dense = [a + (b - a) * t for a, b in zip(p[:-1], p[1:])
                 for t in np.linspace(0.0, 1.0, max(int(np.hypot(*(b - a)) / 0.5), 1),
                                      endpoint=False)] + [p[-1]]
        ov.lanes_px += _project(cam, np.asarray(dense))
        ov.lanes_enu.append(np.round(p, 2).tolist())
    uv = cam.world_to_pixel(np.array([[pf[0], pf[1], 0.0]]))[0]
    ov.pole_px = (int(uv[0]), int(uv[1]))
    return ov


def lane_arrows(lanes, cam: FisheyeCamera, step: int = 2) -> list[np.ndarray]:
    """Segments along the learned lane field's dominant axis (a LaneField), in pixels."""
    out = []
    f = lanes._field()
    for j in range(0, lanes.n, step):
        for i in range(0, lanes.n, step):
            if f[j, i].sum() < 3.0:
                continue
            x = lanes.c[0] - lanes.r + (i + 0.5) * lanes.cell
            y = lanes.c[1] + lanes.r - (j + 0.5) * lanes.cell
            a = lanes.axis(x, y)
            if a is None:
                continue
            u = (math.sin(math.radians(a)), math.cos(math.radians(a)))
            out += _project(cam, np.array([[x - u[0], y - u[1]], [x + u[0], y + u[1]]]))
    return out


def _tint(img: np.ndarray, sel: np.ndarray, colour: np.ndarray) -> None:
    if sel.any():
        img[sel] = (0.45 * img[sel] + 0.55 * colour).astype(np.uint8)


def annotate(frame: np.ndarray, labels: np.ndarray | None, batch: TrackBatch,
             cam: FisheyeCamera, ov: Overlay, layers: frozenset[str],
             learned_lanes: list[np.ndarray] | None = None) -> np.ndarray:
    """A new image: ``frame`` (never written: it is the shared-memory slot) with ``layers``."""
    img = frame.copy()
    if "mask" in layers and labels is not None:
        lab = labels.reshape(labels.shape[0], labels.shape[1])
        _tint(img, lab == 255, TINT_VEHICLE)
        _tint(img, lab == 128, TINT_SHADOW)
    if "grid" in layers:
        cv2.polylines(img, ov.grid_px, False, GRID_COLOUR, 1, cv2.LINE_AA)
        for text, org in ov.grid_labels:
            _label(img, text, org, GRID_COLOUR, 0.35)
    if "roi" in layers:
        cv2.polylines(img, ov.roi_px, True, ROI_COLOUR, 2, cv2.LINE_AA)
    if "lanes" in layers:
        lanes = ov.lanes_px + (learned_lanes or [])
        if lanes:
            cv2.polylines(img, lanes, False, LANE_COLOUR, 1, cv2.LINE_AA)
    if "tracks" in layers:
        for o in batch.objects:
            _track(img, o, cam)
    cv2.drawMarker(img, ov.pole_px, (255, 0, 255), cv2.MARKER_CROSS, 14, 2)
    _label(img, f"{batch.site}  frame {batch.seq}  {len(batch.objects)} vehicles", (10, 24),
           (255, 255, 255), 0.6)
    return img


def _track(img: np.ndarray, o, cam: FisheyeCamera) -> None:
    """Footprint (bent by the lens like the road), heading arrow, id and speed."""
    uv = cam.world_to_pixel(_footprint(o))
    if not np.isfinite(uv).all():
        return
    col = STOPPED if o.stopped else VEHICLE
    cv2.polylines(img, [np.round(uv).astype(np.int32)], True, col, 2, cv2.LINE_AA)
    if not o.stopped:
        h = math.radians(o.heading_deg)
        reach = max(o.length_m, 0.5) / 2 + 2.0
        ends = cam.world_to_pixel(np.array([[o.x_m, o.y_m, 0.0],
                                            [o.x_m + reach * math.sin(h),
                                             o.y_m + reach * math.cos(h), 0.0]]))
        if np.isfinite(ends).all():
            a, b = (tuple(int(v) for v in p) for p in np.round(ends))
            cv2.arrowedLine(img, a, b, col, 2, cv2.LINE_AA, tipLength=0.35)
    x, y, _, _ = o.bbox_px
    text = f"#{o.track_id} {o.speed_mps * 3.6:.0f} km/h {o.heading_deg:.0f}deg"
    _label(img, text + (" STOP" if o.stopped else ""), (int(x), max(int(y) - 4, 12)), col)


def encode(img: np.ndarray, fmt: str, quality: int = 80) -> bytes:
    if fmt == "png":
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    else:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError(f"cannot encode {fmt}")
    return buf.tobytes()
