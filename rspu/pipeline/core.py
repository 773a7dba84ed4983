"""The pure per-frame core: one BGR frame in, one ``rspu.tracks/1`` batch out.

replay, the daemon's worker, bench and the tests all call this unchanged. It is built from its
stages (``Pipeline(cfg, detector=..., interpreter=..., tracker=...)``; missing ones are built
from the config, the detector by rspu.pipeline.registry) and runs them the same way whatever the
detector: footprints (the detector, given the tracker's predictions) -> scene interpreter (a
region one footprint does not explain -> the vehicles that do, seeded by the predicted tracks,
whose ids they carry) -> tracker update -> the detector settles (what it must not learn) -> WGS84.
State (a background model, tracks) lives in the stages; nothing here does I/O.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from ..config import Config
from ..geometry.camera import FisheyeCamera
from ..geometry.geo import LocalFrame
from ..geometry.roi import build_roi
from ..interpret.interpreter import Interpreter
from ..io.images import write_image_atomic
from ..messages import TrackBatch, TrackObject
from ..objects import Detection, Track
from ..track.tracker import Tracker
from .registry import build_detector, site_geometry
from .stage import FootprintDetector

# the tracker's heading source as the wire schema names it
HEADING_FROM = {"velocity": "velocity", "yaw": "footprint"}


@dataclass
class FrameResult:
    """One frame's batch, and what each stage produced (for drawing and tools: nothing has to
    be patched or run again to see it)."""

    batch: TrackBatch
    _mask: np.ndarray | Callable[[], np.ndarray]  # the mask, or how to make it when asked
    timings: dict[str, float] = field(default_factory=dict)
    n_detections: int = 0
    tracks: list[Track] = field(default_factory=list)  # reported tracks (in-process consumers)
    raw_detections: list[Detection] = field(default_factory=list)  # the detector's, as found
    detections: list[Detection] = field(default_factory=list)  # what the tracker was given
    shadow: np.ndarray | None = None  # shadow-like pixels at the model's scale, or None
    interpretation: object | None = None  # the interpreter's result (InterpretResult) or None
    _views: dict[str, Callable[[], np.ndarray]] = field(default_factory=dict)

    @property
    def mask(self) -> np.ndarray:
        """Final foreground, uint8 0/255, full resolution (built on first use: a live worker
        publishes without it)."""
        if callable(self._mask):
            self._mask = self._mask()
        return self._mask

    def view(self, name: str) -> np.ndarray | None:
        """A picture of the detector's stage (``"heatmap"``, ``"grid"``), None if it has none."""
        f = self._views.get(name)
        return None if f is None else f()


class Pipeline:
    def __init__(self, cfg: Config, detector: FootprintDetector | None = None,
                 interpreter: Interpreter | None = None, tracker: Tracker | None = None,
                 cam: FisheyeCamera | None = None) -> None:
        """Stages not given are built from ``cfg`` (the interpreter only if enabled)."""
        self.cfg = cfg
        if cam is None or detector is None:
            cam, roi = site_geometry(cfg) if cam is None else (cam, build_roi(cfg.roi, cam))
            if detector is None:
                detector = build_detector(cfg, cam, roi)
        self.cam = cam
        self.frame = LocalFrame.from_site(cfg.site)
        self.detector: FootprintDetector = detector
        self.tracker = Tracker(cfg.tracking) if tracker is None else tracker
        if interpreter is None and cfg.interpret.enabled:
            interpreter = Interpreter(cfg.interpret, cfg.detection, cam)
        self.interp = interpreter
        self._shape = (cfg.camera.height, cfg.camera.width)

    # ------------------------------------------------------------------ per frame
    def process(self, frame: np.ndarray, seq: int, capture_ns: int, t: float | None = None,
                defer_learning: bool = False) -> FrameResult:
        """``t`` (seconds) defaults to seq / source.fps: the source's frame index is the camera
        clock.

        ``defer_learning``: leave what the detector can do later (a background update, about
        half of the background cost, not needed for this frame's tracks) for :meth:`learn`,
        which a live worker calls after it sent the result; the next ``process`` runs it first
        otherwise. Without it the update runs on a second thread alongside detection and
        tracking. Results are the same either way.
        """
        if frame.shape[:2] != self._shape:
            raise ValueError(f"frame is {frame.shape[1]}x{frame.shape[0]}, camera config says "
                             f"{self._shape[1]}x{self._shape[0]}")
        t = seq / self.cfg.source.fps if t is None else t
        tm: dict[str, float] = {}
        self.detector.learn()  # a deferred update of the previous frame, if any
        pred = [p for p in self.tracker.predict(t) if p.state == "confirmed"]
        fp = self.detector.detect(frame, pred, t, tm, defer_learning)
        dets = fp.detections
        t2 = time.perf_counter()
        ir = None
        if self.interp is not None and fp.labels is not None:  # merged regions -> vehicles
            ir = self.interp.interpret(fp.labels.silhouettes, fp.labels.shadow, fp.candidates,
                                       pred, t)
            dets = ir.detections
            if ir.gone:
                self.tracker.forget(ir.gone)
            t2b = time.perf_counter()
            tm["interpret"] = t2b - t2
            t2 = t2b

        self.tracker.update(dets, t)
        out = self.tracker.reportable()
        if self.interp is not None:
            self.interp.after_tracking(out)
        t3 = time.perf_counter()
        tm["tracking"] = t3 - t2

        objs = self._objects(out)
        tm["geo"] = time.perf_counter() - t3
        batch = TrackBatch(site=self.cfg.site.id, seq=seq, capture_ns=capture_ns, publish_ns=0,
                           objects=objs)
        self.detector.settle(out, dets, tm)
        return FrameResult(batch, partial(fp.mask, dets), timings=tm, n_detections=len(dets),
                           tracks=out, raw_detections=fp.raw, detections=dets,
                           shadow=fp.shadow, interpretation=ir, _views=fp.views)

    def learn(self) -> None:
        """The last frame's deferred work (a background update and its hold mask), if any."""
        self.detector.learn()

    # ------------------------------------------------------------------ helpers
    def _objects(self, out: list[Track]) -> list[TrackObject]:
        if not out:
            return []
        xs = np.array([t.x for t in out])
        ys = np.array([t.y for t in out])
        lat, lon, _ = self.frame.to_wgs84(xs, ys, np.zeros_like(xs))
        lat, lon = np.atleast_1d(lat), np.atleast_1d(lon)
        objs = []
        for i, t in enumerate(out):
            sig = float(np.sqrt(max(np.trace(t.cov), 0.0) / 2.0))
            vsig = (None if t.vel_cov is None
                    else round(float(np.sqrt(max(np.trace(t.vel_cov), 0.0) / 2.0)), 3))
            objs.append(TrackObject(
                track_id=int(t.id), lat=float(lat[i]), lon=float(lon[i]), x_m=round(float(t.x), 3),
                y_m=round(float(t.y), 3), speed_mps=round(float(t.speed_mps), 3),
                heading_deg=round(float(t.heading_deg) % 360.0, 2), length_m=round(float(t.length), 2),
                width_m=round(float(t.width), 2), stopped=bool(t.stopped), age_s=round(float(t.age_s), 2),
                pos_sigma_m=round(sig, 3), bbox_px=[int(v) for v in t.bbox],
                confidence=round(t.hits / (max(t.frames, t.hits) + 1), 3), vel_sigma_mps=vsig,
                heading_from=HEADING_FROM.get(t.heading_src, "none")))
        return objs

    # ------------------------------------------------------------------ state
    @property
    def keeps_background(self) -> bool:
        """Whether the detector learns a background image worth saving and restoring."""
        return self.detector.keeps_background

    def background_image(self) -> np.ndarray | None:
        """The detector's learned background, or None (nothing to save)."""
        return self.detector.background_image() if self.detector.keeps_background else None

    def save_background(self, path) -> bool:
        """Write the learned background image; False (nothing written) without one."""
        img = self.background_image()
        if img is None:
            return False
        write_image_atomic(str(path), img)
        return True

    def state(self) -> dict:
        """What the pipeline learned beyond the background, kept by ``rspu run --state DIR``
        across restarts: the scene interpreter's lane field and sun direction (``{}`` while the
        interpreter is off)."""
        return {"interpret": self.interp.state()} if self.interp is not None else {}

    def load_state(self, st: dict) -> bool:
        """Restore what ``state()`` returned in an earlier run. False, and nothing changed, when
        it does not fit: the interpreter is off, or its raster or version differs."""
        sub = st.get("interpret")
        if self.interp is None or not isinstance(sub, dict):
            return False
        return self.interp.load_state(sub)


def build_pipeline(cfg: Config, background: np.ndarray | None = None) -> Pipeline:
    """Every stage from the config; ``background``: a saved background image the detector
    starts from (if it keeps one)."""
    cam, roi = site_geometry(cfg)
    return Pipeline(cfg, detector=build_detector(cfg, cam, roi, initial=background), cam=cam)
