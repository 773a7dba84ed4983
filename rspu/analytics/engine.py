"""One site's analytics: presence calls, queues and turning-movement counts from each batch.

Why one engine: the live unit (rspu.service.analytics), ``rspu counts`` (a recorded tracks file)
and ``rspu eval --analytics`` (tracks and ground truth) run exactly this code on the same
inputs, so a recorded file gives the live unit's numbers. Time is a float in seconds on the
caller's clock (UTC seconds from ``capture_ns`` live, video seconds offline); queues are
reported once per whole second of that clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..config import AnalyticsConfig, Config
from .counts import Bin, MovementCounter
from .layout import Layout
from .presence import Change, Presence
from .queues import Held, LaneQueue, queues
from .vehicles import Vehicle, Vehicles


@dataclass
class Events:
    changes: list[Change] = field(default_factory=list)  # zone state changes (publish at once)
    queues: list[LaneQueue] | None = None  # set once per second
    queue_t: float = math.nan
    bins: list[Bin] = field(default_factory=list)  # count bins that closed


class Analytics:
    def __init__(self, layout: Layout, acfg: AnalyticsConfig) -> None:
        self.layout, self.acfg = layout, acfg
        self.presence = Presence(layout.zones, acfg)
        self.counter = MovementCounter(layout, acfg)
        self.held = Held(acfg)
        self._next_queue = -math.inf
        self.last_queues: list[LaneQueue] = []
        self.last_batch_t = -math.inf

    @classmethod
    def from_config(cls, cfg: Config) -> "Analytics":
        return cls(Layout.from_config(cfg), cfg.analytics)

    @property
    def active(self) -> bool:
        return bool(self.layout.zones or self.layout.approaches)

    def update(self, t: float, vehicles: list[Vehicle] | Vehicles) -> Events:
        if not isinstance(vehicles, Vehicles):
            vehicles = Vehicles(vehicles)
        ev = Events()
        self.last_batch_t = t
        ev.changes = self.presence.update(t, vehicles)
        queued = self.held.update(t, vehicles)
        if t >= self._next_queue:
            self.last_queues = ev.queues = queues(self.layout.lanes, queued, self.acfg)
            ev.queue_t = t
            self._next_queue = math.floor(t) + 1.0
        ev.bins = self.counter.update(t, vehicles)
        return ev

    def tick(self, t: float) -> Events:
        """The clock moved (live unit, about once a second): failsafe when no batch came for
        ``failsafe_after_s``, bins that close without traffic, test calls that end."""
        ev = Events()
        fs = self.acfg.failsafe_after_s
        if fs > 0 and t - self.last_batch_t > fs:
            ev.changes = self.presence.no_data(t)
        else:
            for zc in self.presence.calls.values():
                ch = zc.step(t, zc.raw, zc.ids)
                if ch is not None:
                    ev.changes.append(ch)
        ev.bins = self.counter.tick(t)
        return ev

    def test_call(self, zone: str, t: float) -> Change | None:
        return self.presence.test_call(zone, t)

    def finish(self) -> list[Bin]:
        return self.counter.finish()
