"""A background model that must not learn the vehicles the tracker holds, and when it learns.

Classify, then learn: the frame's mask is tested against the background before the frame's own
update. The update runs on a second thread while the frame is detected and tracked (OpenCV
releases the GIL), or, deferred, when the caller says so (a live worker, after it sent the
result); results are the same either way. After tracking, the vehicles that have travelled
(rspu.track.travel) are drawn into the next frame's hold mask by the detector's own ``draw``
(blob contours, or projected 3-D boxes).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from ..config import HoldConfig
from ..objects import Detection, Track
from ..track.travel import TravelLog
from ..vision.background import BackgroundModel


class HeldBackground:
    def __init__(self, model: BackgroundModel, hold: HoldConfig,
                 draw: Callable[[list[Detection]], np.ndarray | None]) -> None:
        self.model = model
        self.travel = TravelLog(hold)
        self._draw = draw
        self._hold: np.ndarray | None = None
        self._job: Future | None = None
        self._pool: ThreadPoolExecutor | None = None
        # a frame whose update was deferred: its reported tracks and detections
        self._pending: tuple[list[Track], list[Detection]] | None = None

    def classify(self, frame: np.ndarray, defer_learning: bool) -> np.ndarray:
        if self._job is not None:  # a frame that failed before settle: its update first
            self._job.result()
            self._job = None
        mask = self.model.classify(frame, self._hold)
        if not defer_learning:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="rspu-learn")
            self._job = self._pool.submit(self._timed_learn)
        return mask

    def settle(self, tracks: list[Track], dets: list[Detection], timings: dict[str, float]
               ) -> None:
        if self._job is None:
            self._pending = (tracks, dets)
            return
        timings["learn"] = self._job.result()
        self._job = None
        self._hold = self._hold_mask(tracks, dets)  # for the next frame

    def learn(self) -> None:
        if self._pending is None:
            return
        tracks, dets = self._pending
        self._pending = None
        self.model.learn()
        self._hold = self._hold_mask(tracks, dets)

    def _timed_learn(self) -> float:
        t0 = time.perf_counter()
        self.model.learn()
        return time.perf_counter() - t0

    def _hold_mask(self, tracks: list[Track], dets: list[Detection]) -> np.ndarray | None:
        self.travel.update(tracks)
        idx = self.travel.held(tracks, dets)
        if not idx:
            return None
        return self._draw([dets[i] for i in idx])
