"""The learned detection stage: fisheye frame -> vehicle footprints (``Detection``s) in ENU.

frame -> road-plane grid (one remap) -> network (a backend) -> peaks -> footprints in metres,
each with a position covariance, its class height and an image box from projecting its 3-D box
through the camera (what the tracker carries as ``bbox_px``). The model comes loaded and checked
(:func:`rspu.detector.load.load_model`): a bad file stops the start, not a frame.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np

from ..geometry.camera import FisheyeCamera
from ..objects import Detection
from . import channels
from .background import GridBackground, box_cells_mask
from .decode import Boxes, decode, decode_votes, footprint_corners, sigmoid
from .grid import RoadGrid
from .layout import CLASS_HEIGHT_M, CLASSES
from .load import Model

# a detection's position sigma: a floor plus a share of the footprint size (a long vehicle's
# centre is less certain along its axis), grown for weak peaks
SIGMA_FLOOR_M = 0.25
SIGMA_PER_M = 0.04

# the parts of one frame's detection, in order (``LearnedDetector.clock``; rspu bench's breakdown;
# background: the v2 models' estimate update)
PARTS = ("atlas", "remap", "blob", "network", "decode", "background", "to_detections")


class PartClock:
    """Wall and CPU seconds of each part of the last frame (``parts[name] = (wall, cpu)``).
    CPU time is the process's, all threads: on a shared machine it says what a part costs,
    the wall time also what it waited for a core. About 1 us a lap."""

    def __init__(self) -> None:
        self.parts: dict[str, tuple[float, float]] = {}
        self._t = (0.0, 0.0)

    def start(self) -> None:
        self.parts = {}
        self._t = (time.perf_counter(), time.process_time())

    def lap(self, name: str) -> None:
        t = (time.perf_counter(), time.process_time())
        w, c = self.parts.get(name, (0.0, 0.0))
        self.parts[name] = (w + t[0] - self._t[0], c + t[1] - self._t[1])
        self._t = t


class LearnedDetector:
    """``threshold``: the smallest score reported (rspu.detector.thresholds decides it)."""

    def __init__(self, camera: FisheyeCamera, model: Model, threshold: float,
                 range_m: float = 65.0) -> None:
        self.spec = model.spec
        self.backend = model.backend
        self.cam = camera
        self.grid = RoadGrid(self.spec.size, self.spec.cell_m, camera, plane_m=self.spec.plane_m)
        self.threshold = float(threshold)
        self.range_m = range_m
        self.last_grid: np.ndarray | None = None  # the last frame's grid image (drawing)
        self.last_output: np.ndarray | None = None  # the last frame's network output (drawing)
        s = self.spec.size
        self._geom = channels.geometry(s, self.spec.cell_m, self.grid.Hc)
        self._valid = self.grid.valid.astype(np.float32)
        # the network input; its fixed channels (position, validity, ...) written once here
        self._blob = np.zeros((1, self.spec.in_ch, s, s), np.float32)
        channels.fill_fixed(self._blob[0], self._valid, self._geom)
        self.clock = PartClock()
        # v2 models read the site's background estimate beside the frame
        self.background: GridBackground | None = (
            GridBackground(self.grid.valid) if self.spec.in_ch == channels.V2_CH else None)
        self._origin = (s / 2.0, s / 2.0)  # the pole foot, in grid cells

    def seed_background(self, empty_road: np.ndarray) -> None:
        """Start the background estimate from the site's empty road (a fisheye image: the
        temporal median of its own video), known everywhere at once. No-op for v1 models."""
        if self.background is not None:
            self.background.seed(self.grid.resample(empty_road))

    def boxes(self, frame: np.ndarray) -> Boxes:
        clk = self.clock
        clk.start()
        atlas = self.grid.build_atlas(frame)
        clk.lap("atlas")
        img = self.grid.remap_atlas(atlas)
        self.last_grid = img
        clk.lap("remap")
        bgm = self.background
        bg = None if bgm is None else bgm.image
        channels.fill_frame(self._blob[0], img, self._valid, bg,
                            None if bgm is None else bgm.known)
        clk.lap("blob")
        out = self.backend.infer(self._blob)
        self.last_output = out
        clk.lap("network")
        if self.spec.n_out > 11:
            b = decode_votes(out, self.threshold, self.spec.cell_m, self.grid.Hc, self._origin)
        else:
            b = decode(out, self.threshold)
        clk.lap("decode")
        if bgm is not None:  # what it sees now is held out of the estimate, then it learns
            self.hold_boxes(b)
            bgm.update(img)
            clk.lap("background")
        return b

    def hold_boxes(self, b: Boxes) -> None:
        """Keep the cells of these (grid-cell) boxes out of the background estimate."""
        if not len(b):
            return
        xy = self.grid.to_enu(np.stack([b.col, b.row], 1))
        self.hold_footprints([(float(xy[i, 0]), float(xy[i, 1]), float(b.length[i]),
                               float(b.width[i]), float(b.yaw_deg[i]),
                               CLASS_HEIGHT_M[CLASSES[int(b.cls[i])]] * 1.15)
                              for i in range(len(b))])

    def hold_footprints(self, boxes: list[tuple[float, ...]]) -> None:
        """Keep footprints (x, y, length, width, yaw deg, height; ENU metres) out of the
        background estimate: the detector's own detections, and the tracks the pipeline
        holds (a waiting vehicle the network missed for a moment is not absorbed)."""
        if self.background is None or not boxes:
            return
        m = box_cells_mask(self.grid.valid.shape, boxes, self.grid.to_cell, self.grid.P,
                           self.grid.Hc, self.grid.cell)
        self.background.hold_mask(m)

    @staticmethod
    def heatmap(output: np.ndarray) -> np.ndarray:
        """The centre heatmap (0-1, output cells) of one network output."""
        return sigmoid(output[0])

    def detect(self, frame: np.ndarray) -> list[Detection]:
        """One frame's detections; ``clock.parts`` then holds what each part took."""
        dets = self.to_detections(self.boxes(frame))
        self.clock.lap("to_detections")
        return dets

    def to_detections(self, b: Boxes) -> list[Detection]:
        """Boxes (grid cells) -> Detections (ENU metres), every step on all boxes at once; only
        building the Detection objects is per box (a loop over numbers, ~3 us each)."""
        if not len(b):
            return []
        xy = self.grid.to_enu(np.stack([b.col, b.row], 1))
        r = np.hypot(xy[:, 0] - self.grid.P[0], xy[:, 1] - self.grid.P[1])
        keep = r <= self.range_m
        b, xy = b.select(keep), xy[keep]
        n = len(b)
        if not n:
            return []
        yaw = [float(y) for y in b.yaw_deg]
        L = np.array([float(v) for v in b.length])  # float64, as the scalar path read them
        Wd = np.array([float(v) for v in b.width])
        score = np.array([float(v) for v in b.score])
        cls = [int(c) for c in b.cls]
        hs = np.array([CLASS_HEIGHT_M[CLASSES[c]] for c in cls])
        rad = [math.radians(y) for y in yaw]  # math.sin/cos: bit for bit as footprint_corners
        sin = np.array([math.sin(a) for a in rad])
        cos = np.array([math.cos(a) for a in rad])
        # footprint_corners of all n at once, (n, 4, 2): the same operations in the same order
        u, v = np.stack([sin, cos], 1), np.stack([cos, -sin], 1)
        ha, hb = (0.5 * L)[:, None] * u, (0.5 * Wd)[:, None] * v
        corners = np.stack([xy + ha + hb, xy + ha - hb, xy - ha - hb, xy - ha + hb], 1)
        pts = np.concatenate([np.concatenate([corners, np.zeros((n, 4, 1))], 2),
                              np.concatenate([corners, hs[:, None, None].repeat(4, 1)], 2)], 1)
        uv = self.cam.world_to_pixel(pts.reshape(-1, 3)).reshape(n, 8, 2)
        # the image box of the finite projections, clipped to the frame (none finite: 0, 0, 0, 0)
        fin = np.isfinite(uv).all(2, keepdims=True)
        lo = np.where(fin, uv, np.inf).min(1)
        hi = np.where(fin, uv, -np.inf).max(1)
        top = np.array([self.cam.width - 1, self.cam.height - 1])
        anyf = fin[:, :, 0].any(1)[:, None]
        lo = np.where(anyf, np.clip(lo, 0, top), 0.0)
        hi = np.where(anyf, np.clip(hi, 0, top), 0.0)
        # position covariance: sigma along (ax) and across (pe) the long axis, grown for weak peaks
        s_w = SIGMA_FLOOR_M + SIGMA_PER_M * Wd
        s_l = SIGMA_FLOOR_M + SIGMA_PER_M * L
        grow = 1.0 + np.maximum(0.0, 0.6 - score)
        ax, pe = u, v  # the long axis and across it
        g2, l2, w2 = (np.array([v ** 2 for v in x.tolist()])[:, None, None]  # Python's pow, as
                      for x in (grow, s_l, s_w))                           # the scalar path
        cov = g2 * (l2 * (ax[:, :, None] * ax[:, None, :]) + w2 * (pe[:, :, None] * pe[:, None, :]))
        out = []
        for x, y, c, le, wi, ya, box, h, sc, k in zip(
                xy[:, 0].tolist(), xy[:, 1].tolist(), list(cov), L.tolist(), Wd.tolist(), yaw,
                np.concatenate([lo, hi], 1).tolist(), hs.tolist(), score.tolist(), cls):
            x0, y0, x1, y1 = box
            out.append(Detection(x=x, y=y, cov=c, length=le, width=wi, yaw_deg=ya,
                                 bbox=(int(x0), int(y0), max(1, math.ceil(x1 - x0)),
                                       max(1, math.ceil(y1 - y0))),
                                 area_px=(x1 - x0) * (y1 - y0), height=h, score=sc,
                                 cls=CLASSES[k]))
        return out

    def footprint_mask(self, dets: list[Detection]) -> np.ndarray:
        """uint8 0/255 image mask of the detections' 3-D boxes as the camera sees them (the
        learned path's foreground mask, for mask outputs and pixel scoring)."""
        m = np.zeros((self.cam.height, self.cam.width), np.uint8)
        for d in dets:
            F = footprint_corners(d.x, d.y, d.yaw_deg or 0.0, d.length, d.width)
            F = _subdivide(F, 4)
            pts = np.concatenate([np.c_[F, np.zeros(len(F))], np.c_[F, np.full(len(F), d.height)]])
            uv = self.cam.world_to_pixel(pts)
            uv = uv[np.isfinite(uv).all(1)]
            if len(uv) >= 3:
                hull = cv2.convexHull(np.round(uv * 16).astype(np.int32))
                cv2.fillConvexPoly(m, hull, 255, cv2.LINE_8, shift=4)
        return m


def _subdivide(F: np.ndarray, k: int) -> np.ndarray:
    t = np.linspace(0, 1, k, endpoint=False)[:, None]
    return np.concatenate([F[i] * (1 - t) + F[(i + 1) % len(F)] * t for i in range(len(F))])
