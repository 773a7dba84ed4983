"""Presence calls: each zone occupied or free from the footprints, like a loop detector card.

Per zone a small state machine on the raw occupancy (some footprint overlaps the zone by at
least ``min_overlap_m2``): the call goes on after ``on_delay_s`` of occupancy (delay) and off
after ``off_delay_s`` of vacancy (extension). A call longer than ``max_presence_s`` is a fault
(a stuck detection, a parked car): the zone goes to ``failsafe`` and keeps calling (the
controller serves the phase rather than strand a vehicle) until it frees. An operator's test
call holds the zone on for a while. No data at all (camera or pipeline down) puts every zone
in ``failsafe``. States: ``free``, ``occupied``, ``failsafe``, ``test``; every state but
``free`` is a call.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import AnalyticsConfig
from .layout import Zone
from .vehicles import Vehicles

STATES = ("free", "occupied", "failsafe", "test")


@dataclass
class Change:
    zone: str
    state: str
    since: float  # s (the clock of the updates: UTC seconds live, video seconds offline)
    vehicle_ids: list[int]
    reason: str = ""  # failsafe: "max_presence" or "no_data"; test: "operator"


@dataclass
class ZoneCall:
    """One loop-card channel."""

    zone: Zone
    on_delay: float
    off_delay: float
    max_presence: float
    raw: bool = False
    raw_since: float = float("-inf")
    detect: bool = False  # the delayed/extended call from the footprints
    detect_since: float = float("-inf")
    state: str = "free"
    since: float = float("-inf")
    reason: str = ""
    ids: list[int] = field(default_factory=list)
    test_until: float = float("-inf")
    calls: int = 0  # times the call went on (free -> anything else)

    def step(self, t: float, raw: bool, ids: list[int], no_data: bool = False) -> Change | None:
        if raw != self.raw:
            self.raw, self.raw_since = raw, t
        self.ids = ids
        if self.raw and not self.detect and t - self.raw_since >= self.on_delay - 1e-9:
            self.detect, self.detect_since = True, t
        elif not self.raw and self.detect and t - self.raw_since >= self.off_delay - 1e-9:
            self.detect, self.detect_since = False, t
        if t < self.test_until:
            state, reason = "test", "operator"
        elif no_data:
            state, reason = "failsafe", "no_data"
        elif self.detect and self.max_presence > 0 and \
                t - self.detect_since > self.max_presence + 1e-9:
            state, reason = "failsafe", "max_presence"
        elif self.detect:
            state, reason = "occupied", ""
        else:
            state, reason = "free", ""
        if state == self.state and reason == self.reason:
            return None
        if self.state == "free":
            self.calls += 1
        self.state, self.since, self.reason = state, t, reason
        return Change(self.zone.name, state, t, list(ids), reason)

    @property
    def call(self) -> bool:
        return self.state != "free"


def occupants(zone: Zone, vehicles: Vehicles, min_overlap_m2: float) -> list[int]:
    """Ids of the vehicles whose footprint overlaps the zone by at least ``min_overlap_m2``."""
    a = zone.poly.overlap_many(vehicles.fp, vehicles.fp_lo, vehicles.fp_hi)
    return [int(i) for i in vehicles.ids[a >= max(min_overlap_m2, 1e-9)]]


class Presence:
    """All zones' calls (every zone kind calls: a stop bar is a presence zone too)."""

    def __init__(self, zones: list[Zone], acfg: AnalyticsConfig) -> None:
        self.acfg = acfg
        self.calls = {z.name: ZoneCall(z, acfg.on_delay_s, acfg.off_delay_s,
                                       acfg.max_presence_s) for z in zones}
        self._lo = np.array([z.poly.lo for z in zones]).reshape(-1, 2)
        self._hi = np.array([z.poly.hi for z in zones]).reshape(-1, 2)

    def update(self, t: float, vehicles: Vehicles) -> list[Change]:
        out = []
        need = max(self.acfg.min_overlap_m2, 1e-9)
        calls = list(self.calls.values())
        if calls and len(vehicles):  # every zone's box against every footprint's box at once
            near = ((vehicles.fp_hi[None] >= self._lo[:, None]) &
                    (vehicles.fp_lo[None] <= self._hi[:, None])).all(axis=2)  # (zones, N)
        for k, zc in enumerate(calls):
            ids: list[int] = []
            if len(vehicles) and near[k].any():
                a = zc.zone.poly.overlap_at(vehicles.fp, np.nonzero(near[k])[0],
                                            np.zeros(len(vehicles)))
                ids = [int(i) for i in vehicles.ids[a >= need]]
            ch = zc.step(t, bool(ids), ids)
            if ch is not None:
                out.append(ch)
        return out

    def no_data(self, t: float) -> list[Change]:
        """No batch for too long: every zone to failsafe (the footprints are unknown)."""
        out = []
        for zc in self.calls.values():
            ch = zc.step(t, zc.raw, zc.ids, no_data=True)
            if ch is not None:
                out.append(ch)
        return out

    def test_call(self, zone: str, t: float) -> Change | None:
        """Hold ``zone`` on for ``test_call_s`` from t (KeyError: no such zone)."""
        zc = self.calls[zone]
        zc.test_until = t + self.acfg.test_call_s
        return zc.step(t, zc.raw, zc.ids)

    def states(self) -> dict[str, ZoneCall]:
        return self.calls
