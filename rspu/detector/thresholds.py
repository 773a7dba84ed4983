"""The score thresholds of the learned detector, decided in one place.

``start``: a detection at or above it may start (and keep) a track; ``report``: the detector
reports down to it. ``report < start`` only with a keep threshold: the weaker detections then
keep a vehicle near a confirmed track's prediction, never start one (rspu.pipeline.learned).
``rspu detect`` has no tracks: it reports from ``start``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Thresholds:
    start: float
    report: float

    @property
    def keeps_weak(self) -> bool:
        return self.report < self.start


def thresholds(model_threshold: float, score_threshold: float = 0.0,
               keep_threshold: float = 0.0, tracking: bool = True) -> Thresholds:
    """``score_threshold`` (0 = the model's own) starts tracks; a ``keep_threshold`` between 0
    and it lowers what is reported while ``tracking`` (a single image has no track to keep)."""
    start = float(score_threshold or model_threshold)
    report = start
    if tracking and 0.0 < keep_threshold < start:
        report = float(keep_threshold)
    return Thresholds(start, report)
