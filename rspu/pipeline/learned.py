"""The learned detector: the footprint network (rspu.detector) reads the frame itself, so no
background model has to run (nothing can absorb a waiting vehicle).

Weak detections (between the keep and the start threshold, rspu.detector.thresholds) are kept
only near a confirmed track's prediction. With the scene interpreter on, a background model runs
for the interpreter's labels only; it must not absorb a vehicle the tracker holds, so its hold
mask is drawn from the held footprints' 3-D boxes (a footprint has no blob contour). Its mask is
the detections' 3-D boxes as the camera sees them, drawn only when asked for.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..config import Config
from ..detector.stage import LearnedDetector
from ..detector.thresholds import Thresholds
from ..objects import Detection, Track
from ..vision.detect import BlobDetector
from .held import HeldBackground
from .stage import Footprints, SceneLabels


@dataclass
class InterpreterLabels:
    """The scene interpreter's labels beside the network: a background model that holds out the
    tracked vehicles, its mask cleaned by the contour path's blob stage (no priors)."""

    held: HeldBackground
    blobs: BlobDetector

    def labels(self, mask: np.ndarray) -> SceneLabels:
        model = self.held.model
        dm = model.detect_mask
        _, clean = self.blobs.detect(mask if dm is None else dm, np.zeros((0, 2)))
        return SceneLabels(clean, model.shadow_mask)


class LearnedFootprints:
    name = "learned"

    def __init__(self, cfg: Config, net: LearnedDetector, thresholds: Thresholds,
                 scene: InterpreterLabels | None = None) -> None:
        self.net = net
        self.thresholds = thresholds
        self.keep_radius_m = cfg.detection.learned.keep_radius_m
        self.scene = scene
        self.keeps_background = scene is not None  # only the interpreter's background model
        self.labels = ("vehicle", "shadow") if scene is not None else ("vehicle",)

    @property
    def grid(self):
        """The road-plane grid the network sees (drawing)."""
        return self.net.grid

    def detect(self, frame: np.ndarray, pred: list[Track], t: float, timings: dict[str, float],
               defer_learning: bool = False) -> Footprints:
        mask = None
        if self.scene is not None:
            t0 = time.perf_counter()
            mask = self.scene.held.classify(frame, defer_learning)
            timings["background"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        raw = self.net.detect(frame)
        dets = self._keep_weak_near_tracks(raw, pred) if self.thresholds.keeps_weak else raw
        timings["detection"] = time.perf_counter() - t1
        labels = None if mask is None or self.scene is None else self.scene.labels(mask)
        shadow = None if labels is None else labels.shadow
        out, grid = self.net.last_output, self.net.last_grid
        views = {"heatmap": lambda: self.net.heatmap(out), "grid": lambda: grid}
        return Footprints(dets, dets, raw, self.net.footprint_mask, labels, shadow, views)

    def settle(self, tracks: list[Track], dets: list[Detection], timings: dict[str, float]
               ) -> None:
        if self.scene is not None:
            self.scene.held.settle(tracks, dets, timings)

    def learn(self) -> None:
        if self.scene is not None:
            self.scene.held.learn()

    def background_image(self) -> np.ndarray | None:
        return None if self.scene is None else self.scene.held.model.background()

    def _keep_weak_near_tracks(self, dets: list[Detection], pred: list[Track]
                               ) -> list[Detection]:
        """Detections at or above the start threshold pass; weaker ones (down to the keep
        threshold, which the detector reports) only within ``keep_radius_m`` of a confirmed
        track's prediction: a weak peak may keep a vehicle, never start a false one."""
        thr = self.thresholds.start
        weak = [d for d in dets if d.score < thr]
        if not weak:
            return dets
        strong = [d for d in dets if d.score >= thr]
        if not pred:
            return strong
        P = np.array([[p.x, p.y] for p in pred])
        r2 = self.keep_radius_m ** 2
        near = [d for d in weak if float(np.min((P[:, 0] - d.x) ** 2 + (P[:, 1] - d.y) ** 2)) <= r2]
        return strong + near
