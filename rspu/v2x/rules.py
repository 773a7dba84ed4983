"""CPM generation rules (TS 103 324 V2.1.1, object inclusion and message generation), pure.

A frame's tracks come in with their capture time; :meth:`CpmGenerator.select` says what (if
anything) one generation event carries. All times are explicit seconds, so the rules are tested
without clocks.

- An object is included when it is new (first time seen, or seen again after it disappeared), when
  it has moved more than ``distance_m`` (4 m), changed speed by more than ``speed_mps`` (0.5 m/s)
  or heading by more than ``heading_deg`` (4 degrees) since it was last included, or when
  ``max_interval_s`` (1 s) would pass before the next generation opportunity. That last rule
  looks one frame ahead (next opportunity = now + ``lookahead`` x the observed frame period, at
  least ``min_interval_s``): the gap between two inclusions of a stopped vehicle never exceeds
  1 s even with frame jitter (at a steady 10 fps it is included every 0.9 s).
- Generation events are at least ``min_interval_s`` (100 ms) apart; an object that became due
  during the wait is included at the next event (its state is only updated when included).
- The sensor information container is added when ``sensor_info_interval_s`` (1 s) has passed
  since it was last sent, or to a message with objects when that time would pass before the next
  opportunity (rather than a message of its own 100 ms later). When no object is due (or nothing
  is perceived) a message with only the station and sensor information goes out every 1 s, the
  lowest rate the standard allows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

from ..messages import TrackObject


@dataclass(frozen=True)
class GenerationRules:
    min_interval_s: float = 0.1  # T_GenCpmMin
    max_interval_s: float = 1.0  # T_GenCpmMax: the longest an object goes without inclusion
    sensor_info_interval_s: float = 1.0  # T_AddSensorInformation
    distance_m: float = 4.0
    speed_mps: float = 0.5
    heading_deg: float = 4.0
    lookahead: float = 1.5  # next opportunity = now + lookahead x frame period


@dataclass
class Selection:
    objects: list[TrackObject]  # the objects this event includes
    sensor_info: bool  # include the sensor information container
    total: int  # objects perceived now (numberOfPerceivedObjects)
    reasons: dict[int, str] = field(default_factory=dict)  # track_id -> why it was included


@dataclass(slots=True)
class _Last:
    t: float
    x: float
    y: float
    speed: float
    heading: float


def _f(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError, OverflowError):
        return math.nan


def _angle_diff(a: float, b: float) -> float:
    d = (a - b) % 360.0
    return min(d, 360.0 - d)


class CpmGenerator:
    """Per-object last-included state and the event timing of one CPM stream."""

    def __init__(self, rules: GenerationRules = GenerationRules()) -> None:
        self.rules = rules
        self._last: dict[int, _Last] = {}
        self._last_event: float | None = None
        self._last_sic: float | None = None
        self._prev_t: float | None = None
        self._period: float | None = None

    def _due(self, o: TrackObject, t: float, horizon: float) -> str | None:
        r = self.rules
        last = self._last.get(o.track_id)
        if last is None:
            return "new"
        if t - last.t + horizon > r.max_interval_s + 1e-6:
            return "time"
        if math.hypot(_f(o.x_m) - last.x, _f(o.y_m) - last.y) > r.distance_m:
            return "distance"
        if abs(_f(o.speed_mps) - last.speed) > r.speed_mps:
            return "speed"
        h = _f(o.heading_deg)
        if math.isfinite(h) and math.isfinite(last.heading):
            if _angle_diff(h, last.heading) > r.heading_deg:
                return "heading"
        elif math.isfinite(h) != math.isfinite(last.heading):
            return "heading"
        return None

    def select(self, t_s: float, objects: Sequence[TrackObject]) -> Selection | None:
        """The content of the generation event at ``t_s`` (capture time), or None for no CPM."""
        r = self.rules
        t = _f(t_s)
        if not math.isfinite(t):
            return None
        if self._prev_t is not None and t < self._prev_t - 1.0:  # clock went back: start over
            self.__init__(r)
        if self._prev_t is not None and t > self._prev_t:
            dt = min(t - self._prev_t, r.max_interval_s)
            self._period = dt if self._period is None else 0.8 * self._period + 0.2 * dt
        self._prev_t = t if self._prev_t is None else max(t, self._prev_t)
        present = set()
        for o in objects:
            try:
                present.add(o.track_id)
            except AttributeError:
                pass
        for k in [k for k in self._last if k not in present]:
            del self._last[k]
        if self._last_event is not None and t - self._last_event < r.min_interval_s - 1e-3:
            return None
        horizon = r.lookahead * max(self._period or r.min_interval_s, r.min_interval_s)
        chosen, reasons = [], {}
        for o in objects:
            why = self._due(o, t, horizon)
            if why is not None:
                chosen.append(o)
                reasons[o.track_id] = why
        since = math.inf if self._last_sic is None else t - self._last_sic
        sic = since >= r.sensor_info_interval_s - 1e-3
        if chosen and since + horizon > r.sensor_info_interval_s + 1e-6:
            sic = True  # rides along now rather than in a message of its own 0.1 s later
        if not chosen and not sic:
            return None
        self._last_event = t
        if sic:
            self._last_sic = t
        for o in chosen:
            self._last[o.track_id] = _Last(t, _f(o.x_m), _f(o.y_m), _f(o.speed_mps),
                                           _f(o.heading_deg))
        return Selection(chosen, sic, len(objects), reasons)
