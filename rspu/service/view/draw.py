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

from ...geometry.camera import FisheyeCamera
from ...config import Config
from ...messages import TrackBatch
from ...geometry.roi import build_roi
from ..preview import draw_label

GRID_M = 10.0  # calibration grid spacing on the road
VEHICLE = (0, 255, 255)
STOPPED = (0, 0, 255)
TINT_VEHICLE = np.array((0, 200, 0), np.uint8)  # BGR
TINT_SHADOW = np.array((200, 60, 0), np.uint8)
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

    def pixels(self) -> dict:
        """The pixel side as plain lists (for the encoder process, msgpack)."""
        return {"roi": [p.tolist() for p in self.roi_px], "grid": [p.tolist() for p in self.grid_px],
                "labels": [[t, list(o)] for t, o in self.grid_labels],
                "lanes": [p.tolist() for p in self.lanes_px], "pole": list(self.pole_px)}

    @classmethod
    def from_pixels(cls, d: dict) -> "Overlay":
        def arr(p: list) -> np.ndarray:
            return np.asarray(p, np.int32)

        return cls(roi_px=[arr(p) for p in d["roi"]], grid_px=[arr(p) for p in d["grid"]],
                   grid_labels=[(t, (int(o[0]), int(o[1]))) for t, o in d["labels"]],
                   lanes_px=[arr(p) for p in d["lanes"]], pole_px=(int(d["pole"][0]),
                                                                  int(d["pole"][1])))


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
    for seg in lanes.arrows(step):
        out += _project(cam, seg)
    return out


def _tint(img: np.ndarray, labels: np.ndarray, value: int, colour: np.ndarray) -> None:
    """Blend ``colour`` into the pixels labelled ``value``, inside their bounding box only."""
    sel = cv2.compare(labels, value, cv2.CMP_EQ)
    x, y, w, h = cv2.boundingRect(sel)
    if w == 0 or h == 0:
        return
    roi, m = img[y:y + h, x:x + w], sel[y:y + h, x:x + w]
    solid = np.empty_like(roi)
    solid[:] = colour
    cv2.copyTo(cv2.addWeighted(roi, 0.45, solid, 0.55, 0.0), m, roi)


STATIC = ("grid", "roi", "lanes")


class Painter:
    """Draws frames for one camera. The static overlays of each combination are rendered once
    into an image and a mask (composited with one ``cv2.copyTo``, ~1 ms); the tracks are
    projected through the lens in one call for all of them."""

    def __init__(self, cam: FisheyeCamera, ov: Overlay) -> None:
        self.cam, self.ov = cam, ov
        self._static: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self.learned_lanes: list[np.ndarray] = []

    def set_learned_lanes(self, lanes: list[np.ndarray]) -> None:
        self.learned_lanes = lanes
        self._static.clear()

    def _static_layer(self, layers: frozenset[str]) -> tuple[np.ndarray, np.ndarray] | None:
        key = tuple(k for k in STATIC if k in layers)
        if not key:
            return None
        if key not in self._static:
            ov = self.ov
            img = np.zeros((self.cam.height, self.cam.width, 3), np.uint8)
            if "grid" in key:
                cv2.polylines(img, ov.grid_px, False, GRID_COLOUR, 1, cv2.LINE_AA)
                for text, org in ov.grid_labels:
                    draw_label(img, text, org, GRID_COLOUR, 0.35)
            if "roi" in key:
                cv2.polylines(img, ov.roi_px, True, ROI_COLOUR, 2, cv2.LINE_AA)
            if "lanes" in key and (ov.lanes_px or self.learned_lanes):
                cv2.polylines(img, ov.lanes_px + self.learned_lanes, False, LANE_COLOUR, 1,
                              cv2.LINE_AA)
            mask = np.where((img > 0).any(axis=2), 255, 0).astype(np.uint8)
            self._static[key] = (img, mask)
        return self._static[key]

    def annotate(self, frame: np.ndarray, labels: np.ndarray | None, batch: TrackBatch,
                 layers: frozenset[str]) -> np.ndarray:
        """A new image: ``frame`` (never written: it is the shared-memory slot) with ``layers``."""
        img = frame.copy()
        if "mask" in layers and labels is not None:
            lab = labels.reshape(labels.shape[0], labels.shape[1])
            _tint(img, lab, 255, TINT_VEHICLE)
            _tint(img, lab, 128, TINT_SHADOW)
        st = self._static_layer(layers)
        if st is not None:
            cv2.copyTo(st[0], st[1], img)
        if "tracks" in layers and batch.objects:
            self._tracks(img, batch.objects)
        cv2.drawMarker(img, self.ov.pole_px, (255, 0, 255), cv2.MARKER_CROSS, 14, 2)
        draw_label(img, f"{batch.site}  frame {batch.seq}  {len(batch.objects)} vehicles", (10, 24),
               (255, 255, 255), 0.6)
        return img

    def _tracks(self, img: np.ndarray, objs: list) -> None:
        """Footprints (bent by the lens like the road), heading arrows, ids and speeds."""
        n, k = len(objs), 6  # k points per footprint side
        a = np.array([(o.x_m, o.y_m, math.radians(o.heading_deg), max(o.length_m, 0.5),
                       max(o.width_m, 0.5), max(o.length_m, 0.5) / 2 + 2.0) for o in objs])
        u = np.stack([np.sin(a[:, 2]), np.cos(a[:, 2])], axis=1)  # along the heading
        v = np.stack([u[:, 1], -u[:, 0]], axis=1)
        c = a[:, :2]
        sgn = np.array([(1, 1), (1, -1), (-1, -1), (-1, 1)], np.float64)
        corners = (c[:, None, :] + sgn[None, :, 0:1] * (a[:, None, 3:4] / 2) * u[:, None, :]
                   + sgn[None, :, 1:2] * (a[:, None, 4:5] / 2) * v[:, None, :])  # (n, 4, 2)
        t = np.arange(k)[:, None] / k
        nxt = np.roll(corners, -1, axis=1)
        ring = (corners[:, :, None, :] + (nxt - corners)[:, :, None, :] * t).reshape(n, 4 * k, 2)
        tips = c + a[:, 5:6] * u
        pts = np.concatenate([ring.reshape(-1, 2), c, tips])
        uv = self.cam.world_to_pixel(np.column_stack([pts, np.zeros(len(pts))]))
        rings = uv[:n * 4 * k].reshape(n, 4 * k, 2)
        cen, tip = uv[n * 4 * k:n * 4 * k + n], uv[n * 4 * k + n:]
        scale = 0.5 if img.shape[1] >= 640 else 0.4
        for i, o in enumerate(objs):
            if not np.isfinite(rings[i]).all():
                continue
            col = STOPPED if o.stopped else VEHICLE
            cv2.polylines(img, [np.round(rings[i]).astype(np.int32)], True, col, 2, cv2.LINE_AA)
            if not o.stopped and np.isfinite(cen[i]).all() and np.isfinite(tip[i]).all():
                cv2.arrowedLine(img, (int(cen[i][0]), int(cen[i][1])),
                                (int(tip[i][0]), int(tip[i][1])), col, 2, cv2.LINE_AA,
                                tipLength=0.35)
            x, y, _, _ = o.bbox_px
            text = f"#{o.track_id} {o.speed_mps * 3.6:.0f} km/h {o.heading_deg:.0f}deg"
            draw_label(img, text + (" STOP" if o.stopped else ""), (int(x), max(int(y) - 4, 12)),
                   col, scale)


def lanes_from_learned(data: bytes, cfg: Config, cam: FisheyeCamera) -> list[np.ndarray]:
    """The lane field in the worker's learned state (``Pipeline.state()``: ``{"interpret":
    {"lanes": ...}}`` while the scene interpreter runs), as pixel segments; [] without one."""
    from ...interpret.lanes import LaneField
    from ...io.state import decode_value

    st = decode_value(data)
    sub = st.get("interpret") if isinstance(st, dict) else None
    lanes = sub.get("lanes") if isinstance(sub, dict) else None
    if not isinstance(lanes, dict):
        return []
    lf = LaneField(cam.pole_foot, cfg.interpret.range_m)
    return lane_arrows(lf, cam) if lf.load_state(lanes) else []


def encode(img: np.ndarray, fmt: str, quality: int = 80) -> bytes:
    if fmt == "png":
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    else:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError(f"cannot encode {fmt}")
    return buf.tobytes()
