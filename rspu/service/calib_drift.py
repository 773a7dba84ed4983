"""The running unit's calibration check: has the camera moved since the start?

Every ``[calibration] window_s`` stream seconds (frames / fps, so a file played fast is judged
like a live camera) the published tracks of the window and a few of its frames (grey copies of
the ring slot the batch came from) are handed to a thread of this output. The thread finds the
straight tracks and the road's markings (rspu.calib.refine.prepare: OpenCV, mostly outside the
GIL) and has a process of its own fit the tilt (rspu.calib.refine.fit: pure-Python least
squares, a second or two every few minutes, which would otherwise compete with the event loop
for the GIL); only tracks and segments cross to it, never a frame. The first estimate is the
baseline; each later one is compared with it (rspu_calibration_drift with its sigma), and the
first time the change goes beyond its limit one warning is logged ("camera moved"). The
published tracks are never touched.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor

import cv2

from ..calib import refine
from ..calib.disc import CalibError
from ..config import Config
from ..geometry.camera import FisheyeCamera
from ..messages import TrackBatch
from .aio import bounded
from .metrics import Metrics
from .worker_process import CONTEXT

log = logging.getLogger("rspu.calibration")


class CalibrationDrift:
    """A side output (rspu.service.side_outputs): fed every published batch, never blocks."""

    name = "calibration"
    needs_session = False

    def __init__(self, cfg: Config, metrics: Metrics, frames) -> None:
        self.cc = cfg.calibration
        self.fps = cfg.source.fps
        self.cam = FisheyeCamera.from_config(cfg.camera)
        self.omega0 = refine.tilt_omega(self.cam)
        self.m, self.frames = metrics, frames
        self._win: refine.Window | None = None
        self._next_frame_t = 0.0
        self._thread: ThreadPoolExecutor | None = None
        self._pool = None  # multiprocessing Pool(1), started by the first estimate
        self._pool_lock = threading.Lock()
        self._busy: list[Future] = []
        self._closed = False
        self.base: refine.LiveEstimate | None = None  # the thread's own state from here on
        self.base_height: tuple[float, float] | None = None
        self.moved = False
        self.last: refine.Drift | None = None

    async def start(self, session) -> bool:
        self._thread = ThreadPoolExecutor(1, thread_name_prefix="rspu-calibration")
        return True

    # ------------------------------------------------------------------ on the loop
    def on_batch(self, batch: TrackBatch, slot: int) -> None:
        t = batch.seq / self.fps
        w = self._win
        if w is not None and t - w.t0 >= self.cc.window_s:  # the window is full: estimate it
            w.t1 = t
            self._busy = [f for f in self._busy if not f.done()]
            if len(self._busy) >= 2:  # one under way and one waiting already: a slow box
                self.m.calib_estimates.labels(outcome="skipped").inc()
            elif self._thread is not None and not self._closed:
                self._busy.append(self._thread.submit(self._estimate, w))
            w = None
        if w is None or t < w.t0:  # the first batch, a full window, or the stream started over
            w = self._win = refine.Window(t)
            self._next_frame_t = t
        for o in batch.objects:
            w.add(o.track_id, o.x_m, o.y_m, o.length_m, o.width_m, o.speed_mps)
        if t >= self._next_frame_t:
            ring = getattr(self.frames, "ring", None)
            if ring is not None and 0 <= slot < ring.slots:
                img = ring.view(slot)  # the batch's frame: untouched while its result is newest
                w.frames.append(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3
                                else img.copy())
            self._next_frame_t = t + self.cc.window_s / self.cc.frames

    # ------------------------------------------------------------------ on the thread
    def _fit_pool(self):
        with self._pool_lock:
            if self._pool is None and not self._closed:
                # from the unit's forkserver (the vision stack already imported; no copy of the
                # daemon's threads or Zenoh session), at nice +10 like the view's encoder
                self._pool = CONTEXT.Pool(1, initializer=os.nice, initargs=(10,))
            return self._pool

    def _fit(self, pool, *args) -> refine.LiveEstimate | None:
        """refine.fit in the process; None when the check is stopping."""
        r = pool.apply_async(refine.fit, args)
        while True:
            try:
                return r.get(timeout=0.5)
            except multiprocessing.TimeoutError:
                if self._closed:  # the pool is being terminated: give up the wait
                    return None

    def _estimate(self, w: refine.Window) -> None:
        try:
            pool = self._fit_pool()
            if pool is None:
                return
            est = refine.estimate(self.cam, w, lambda *a: self._fit(pool, *a))
            if est is None:
                return
        except CalibError as e:
            self.m.calib_estimates.labels(outcome="failed").inc()
            log.debug("calibration check: window %.0f-%.0f s: %s", w.t0, w.t1, e)
            return
        except Exception as e:  # noqa: BLE001 - an aid: the tracks go on
            if not self._closed:
                self.m.calib_estimates.labels(outcome="failed").inc()
                log.warning("calibration check: window %.0f-%.0f s failed: %s", w.t0, w.t1, e)
            return
        self.m.calib_estimates.labels(outcome="ok").inc()
        self._judge(est, w)

    def _judge(self, est: refine.LiveEstimate, w: refine.Window) -> None:
        if self.base is None:
            self.base = est
            log.info("calibration check: baseline from %.0f-%.0f s: axis %.2f deg from the "
                     "configured camera's (%d straight tracks, %d straight markings)", w.t0, w.t1,
                     refine.axis_angle_deg(self.omega0, est.omega), est.tracks, est.segments)
        first_scale = self.base_height is None and est.height_m is not None
        if first_scale:  # the height's baseline: the first window with cars enough
            self.base_height = (est.height_m, est.height_sd)
        base = refine.LiveEstimate(self.base.omega, self.base.cov,
                                   self.base_height[0] if self.base_height else None,
                                   self.base_height[1] if self.base_height else float("nan"),
                                   self.base.tracks, self.base.segments, self.base.car_tracks)
        now = est if not first_scale else refine.LiveEstimate(
            est.omega, est.cov, None, float("nan"), est.tracks, est.segments, est.car_tracks)
        d = refine.compare(base, now, self.cc.drift_sigma)
        self.last = d
        log.debug("calibration check: %.0f-%.0f s: axis %.2f deg from the baseline's (sigma %.2f, "
                  "limit %.2f), %.2f from the configured camera's; %d straight tracks, %d "
                  "straight markings, %d cars", w.t0, w.t1, d.tilt_deg, d.tilt_sigma_deg,
                  d.tilt_limit_deg, refine.axis_angle_deg(self.omega0, est.omega), est.tracks,
                  est.segments, est.car_tracks)
        m = self.m
        m.calib_drift.labels(quantity="tilt_deg").set(d.tilt_deg)
        m.calib_drift_sigma.labels(quantity="tilt_deg").set(d.tilt_sigma_deg)
        m.calib_drift.labels(quantity="height_m").set(d.height_m)
        m.calib_drift_sigma.labels(quantity="height_m").set(d.height_sigma_m)
        m.calib_moved.set(1 if d.moved else 0)
        if d.moved and not self.moved:
            hgt = (f"its height changed {d.height_m:+.2f} m (limit {d.height_limit_m:.2f})"
                   if math.isfinite(d.height_m) else "its height not compared yet")
            log.warning("camera moved: from the tracks of %.0f-%.0f s its axis turned %.2f deg "
                        "(limit %.2f, 1 sigma %.2f) and %s since the start; the published "
                        "positions are off until it is re-calibrated (rspu calibrate auto / "
                        "pose)", w.t0, w.t1, d.tilt_deg, d.tilt_limit_deg, d.tilt_sigma_deg, hgt)
        self.moved = d.moved

    async def stop(self) -> None:
        self._closed = True
        if self._thread is not None:
            self._thread.shutdown(wait=False, cancel_futures=True)
        with self._pool_lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            await bounded(pool.terminate, 1.0)  # a fit under way is abandoned: it only watches


def live_check(cfg: Config, metrics: Metrics, frames) -> CalibrationDrift | None:
    """The check, or None when ``[calibration] drift_check`` is off."""
    return CalibrationDrift(cfg, metrics, frames) if cfg.calibration.drift_check else None

