"""The pure per-frame core: one BGR frame in, one ``rspu.tracks/1`` batch out.

replay, the daemon's worker, bench and the tests all call this unchanged. State (background
model, tracks) lives in the instance; nothing here does I/O except ``save_background``.

Order per frame (``[detection] method = "contour"``): background (with the previous frame's
confirmed vehicles held out of learning) -> blobs (split by the tracker's predictions) ->
footprints on the road (heading prior from the matching predicted track) -> scene interpreter (a
region one footprint does not explain -> the vehicles that do, seeded by the predicted tracks,
whose ids they carry) -> tracker update -> WGS84.

``method = "learned"``: the footprint network (rspu.detector) reads the frame itself, so no
background model runs (nothing can absorb a waiting vehicle) -> tracker update -> WGS84; the
output mask is the detections' 3-D boxes as the camera sees them, drawn only when asked for.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from .config import Config
from .detector.stage import LearnedDetector
from .geometry.camera import FisheyeCamera
from .geometry.geo import LocalFrame
from .geometry.roi import build_roi
from .interpret.interpreter import Interpreter
from .messages import TrackBatch, TrackObject
from .objects import Blob, Detection, Track
from .track.tracker import Tracker
from .track.travel import TravelLog
from .vision.background import make_background
from .vision.detect import BlobDetector
from .vision.localise import Localiser, height_for_length

# a predicted track lends its heading to the localiser once it has this many hits: a younger
# one's heading is still its first footprint's yaw, which would only echo the localiser
HEADING_PRIOR_MIN_HITS = 3
# a predicted track's image position belongs to a blob inside its box grown by this fraction of
# the box size on each side
PRIOR_BOX_MARGIN = 0.25
# the tracker's heading source as the wire schema names it
HEADING_FROM = {"velocity": "velocity", "yaw": "footprint"}


@dataclass
class FrameResult:
    batch: TrackBatch
    _mask: np.ndarray | Callable[[], np.ndarray]  # the mask, or how to make it when asked
    timings: dict[str, float] = field(default_factory=dict)
    n_detections: int = 0
    tracks: list[Track] = field(default_factory=list)  # reported tracks (in-process consumers)

    @property
    def mask(self) -> np.ndarray:
        """Final foreground, uint8 0/255, full resolution (built on first use: a live worker
        publishes without it)."""
        if callable(self._mask):
            self._mask = self._mask()
        return self._mask


class Pipeline:
    def __init__(self, cfg: Config, background: np.ndarray | None = None) -> None:
        self.cfg = cfg
        self.cam = FisheyeCamera.from_config(cfg.camera)
        self.frame = LocalFrame.from_site(cfg.site)
        self.roi = build_roi(cfg.roi, self.cam)
        shape = (cfg.camera.height, cfg.camera.width)
        self.learned: LearnedDetector | None = None
        if cfg.detection.method == "learned":
            dc = cfg.detection
            self.learned = LearnedDetector(self.cam, dc.model or None, dc.backend,
                                           dc.score_threshold or None,
                                           range_m=cfg.roi.max_range_m)
            self._start_thr = self.learned.threshold
            self._keep_thr: float | None = None
            if 0 < dc.keep_threshold < self._start_thr:  # the detector reports down to it
                self._keep_thr = dc.keep_threshold
                self.learned.threshold = dc.keep_threshold
            # the background model runs here only for the scene interpreter (its labels); it
            # must not absorb a vehicle the tracker holds: the hold mask is drawn from footprints
            self.bg = (make_background(cfg.background, shape, roi=self.roi, initial=background)
                       if cfg.interpret.enabled else None)
        else:
            self.bg = make_background(cfg.background, shape, roi=self.roi, initial=background)
        self.detector = BlobDetector(cfg.detection, self.cam.pixel_area_map, self.roi)
        self.localiser = Localiser(cfg.localisation, self.cam)
        self.tracker = Tracker(cfg.tracking)
        self.interp = Interpreter(cfg.interpret, cfg.detection, self.cam) if cfg.interpret.enabled else None
        self.travel = TravelLog(cfg.background.hold)
        self._hold: np.ndarray | None = None
        self._shape = shape
        self._pool: ThreadPoolExecutor | None = None
        # a frame whose background update was deferred: its reported tracks and detections
        self._pending: tuple[list[Track], list[Detection]] | None = None

    # ------------------------------------------------------------------ per frame
    def process(self, frame: np.ndarray, seq: int, capture_ns: int, t: float | None = None,
                defer_learning: bool = False) -> FrameResult:
        """``t`` (seconds) defaults to seq / source.fps: the source's frame index is the camera
        clock.

        ``defer_learning``: leave the frame's background update (about half of the background
        cost, not needed for this frame's tracks) for :meth:`learn`, which a live worker calls
        after it sent the result; the next ``process`` runs it first otherwise. Without it the
        update runs on a second thread alongside detection and tracking. Results are the same
        either way.
        """
        if frame.shape[:2] != self._shape:
            raise ValueError(f"frame is {frame.shape[1]}x{frame.shape[0]}, camera config says "
                             f"{self._shape[1]}x{self._shape[0]}")
        t = seq / self.cfg.source.fps if t is None else t
        if self.learned is not None:
            return self._process_learned(frame, seq, capture_ns, t)
        tm: dict[str, float] = {}
        self.learn()  # a deferred update of the previous frame, if any
        t0 = time.perf_counter()
        mask = self.bg.classify(frame, self._hold)
        t1 = time.perf_counter()
        tm["background"] = t1 - t0
        # the update needs only what classify saw: offline it runs on a second thread (OpenCV
        # releases the GIL) while this one detects and tracks; results are the same
        bg_job = None if defer_learning else self._executor().submit(self._timed_bg_learn)

        pred = [p for p in self.tracker.predict(t) if p.state == "confirmed"]
        priors = self._priors_px(pred)
        det_mask = self.bg.detect_mask
        blobs, clean = self.detector.detect(mask if det_mask is None else det_mask, priors)
        dets = []
        every = []  # all footprints, also those too big for one vehicle (the interpreter's input)
        dc = self.cfg.detection
        for b in blobs:
            for d in self.localiser.locate_all(b, self._heading_prior(b, pred, priors)):
                every.append(d)
                # a footprint no vehicle has (a ghost region, a whole merged queue) is not
                # reported as one vehicle somewhere in its middle
                if d.length <= dc.max_length_m and d.width <= dc.max_width_m:
                    dets.append(d)
        t2 = time.perf_counter()
        tm["detection"] = t2 - t1
        if self.interp is not None:  # merged regions -> the vehicles that explain them
            ir = self.interp.interpret(clean, self.bg.shadow_mask, every,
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
        if bg_job is None:
            self._pending = (out, dets)
        else:
            tm["learn"] = bg_job.result()
            self._hold = self._hold_mask(out, dets)  # for the next frame
        out_mask: np.ndarray | Callable[[], np.ndarray] = clean if dc.fill_holes else mask
        if det_mask is not None and dc.fill_holes:  # the output mask, cleaned the same way
            out_mask = partial(self.detector.filled, mask)
        return FrameResult(batch, out_mask, timings=tm, n_detections=len(dets), tracks=out)

    def _process_learned(self, frame: np.ndarray, seq: int, capture_ns: int, t: float
                         ) -> FrameResult:
        tm: dict[str, float] = {}
        t0 = time.perf_counter()
        if self.bg is not None:  # only with the interpreter: its labels
            mask = self.bg.classify(frame, self._hold)
            tm["background"] = time.perf_counter() - t0
            bg_job = self._executor().submit(self._timed_bg_learn)
        t1 = time.perf_counter()
        dets = self.learned.detect(frame)
        if self._keep_thr is not None:
            dets = self._keep_weak_near_tracks(dets, t)
        tm["detection"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        if self.interp is not None:
            pred = [p for p in self.tracker.predict(t) if p.state == "confirmed"]
            dm = self.bg.detect_mask
            _, clean = self.detector.detect(mask if dm is None else dm, np.zeros((0, 2)))
            ir = self.interp.interpret(clean, self.bg.shadow_mask, dets, pred, t)
            dets = ir.detections
            if ir.gone:
                self.tracker.forget(ir.gone)
            t1b = time.perf_counter()
            tm["interpret"] = t1b - t1
            t1 = t1b
        self.tracker.update(dets, t)
        out = self.tracker.reportable()
        if self.interp is not None:
            self.interp.after_tracking(out)
            tm["learn"] = bg_job.result()
            self._hold = self._hold_footprints(out, dets)
        t2 = time.perf_counter()
        tm["tracking"] = t2 - t1
        objs = self._objects(out)
        tm["geo"] = time.perf_counter() - t2
        batch = TrackBatch(site=self.cfg.site.id, seq=seq, capture_ns=capture_ns, publish_ns=0,
                           objects=objs)
        return FrameResult(batch, partial(self.learned.footprint_mask, dets), timings=tm,
                           n_detections=len(dets), tracks=out)

    def _executor(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="rspu-learn")
        return self._pool

    def _timed_bg_learn(self) -> float:
        t0 = time.perf_counter()
        self.bg.learn()
        return time.perf_counter() - t0

    def learn(self) -> None:
        """The last frame's deferred work: hold mask of its vehicles, background update."""
        if self._pending is None or self.bg is None:
            return
        out, dets = self._pending
        self._pending = None
        self.bg.learn()
        self._hold = self._hold_mask(out, dets)  # for the next frame

    # ------------------------------------------------------------------ helpers
    def _priors_px(self, pred: list[Track]) -> np.ndarray:
        if not pred:
            return np.zeros((0, 2))
        xs = np.array([p.x for p in pred])
        ys = np.array([p.y for p in pred])
        hs = np.array([height_for_length(p.length, self.cfg.localisation) for p in pred])
        return self.localiser.predicted_px(xs, ys, hs)

    @staticmethod
    def _heading_prior(blob: Blob, pred: list[Track], priors: np.ndarray) -> float | None:
        """Heading of the predicted track whose image position falls in (or nearest to) the blob."""
        if not pred:
            return None
        x, y, w, h = blob.bbox
        u, v = priors[:, 0], priors[:, 1]
        mw, mh = PRIOR_BOX_MARGIN * w, PRIOR_BOX_MARGIN * h
        near = (u >= x - mw) & (u <= x + w + mw) & (v >= y - mh) & (v <= y + h + mh)
        if not near.any():
            return None
        cx, cy = blob.centroid_px
        d = np.where(near, (u - cx) ** 2 + (v - cy) ** 2, np.inf)
        best = pred[int(np.argmin(d))]
        return best.heading_deg if best.hits >= HEADING_PRIOR_MIN_HITS else None

    def _hold_mask(self, out: list[Track], dets: list[Detection]) -> np.ndarray | None:
        """Pixels of the blobs of vehicles the background must not learn (rspu.track.travel)."""
        self.travel.update(out)
        idx = self.travel.held(out, dets)
        if not idx:
            return None
        m = np.zeros(self._shape, np.uint8)
        cv2.drawContours(m, [dets[i].blob.contour for i in idx if dets[i].blob is not None], -1,
                         255, cv2.FILLED)
        return m

    def _keep_weak_near_tracks(self, dets: list[Detection], t: float) -> list[Detection]:
        """Detections at or above the start threshold pass; weaker ones (down to the keep
        threshold, which the detector ran with) only within ``keep_radius_m`` of a confirmed
        track's prediction: a weak peak may keep a vehicle, never start a false one."""
        thr = self._start_thr
        weak = [d for d in dets if d.score < thr]
        if not weak:
            return dets
        pred = [p for p in self.tracker.predict(t) if p.state == "confirmed"]
        strong = [d for d in dets if d.score >= thr]
        if not pred:
            return strong
        P = np.array([[p.x, p.y] for p in pred])
        r2 = self.cfg.detection.keep_radius_m ** 2
        near = [d for d in weak if float(np.min((P[:, 0] - d.x) ** 2 + (P[:, 1] - d.y) ** 2)) <= r2]
        return strong + near

    def _hold_footprints(self, out: list[Track], dets: list[Detection]) -> np.ndarray | None:
        """The learned path's hold mask: the held vehicles' 3-D boxes as the camera sees them
        (a footprint has no blob contour)."""
        self.travel.update(out)
        idx = self.travel.held(out, dets)
        if not idx:
            return None
        return self.learned.footprint_mask([dets[i] for i in idx])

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

    # ------------------------------------------------------------------ background state
    @property
    def has_background(self) -> bool:
        """False in the learned path: there is no background model to save or restore."""
        return self.bg is not None

    def background_image(self) -> np.ndarray:
        if self.bg is None:
            return np.zeros(self._shape + (3,), np.uint8)
        return self.bg.background()

    def save_background(self, path: str | Path) -> None:
        if self.bg is not None:
            self.bg.save(str(path))

    # ------------------------------------------------------------------ learned state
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
