"""How far each track has travelled, and which vehicles the background must not learn.

A vehicle is held out of the background update only once it has travelled
``background.hold.after_m`` from where it was first seen: a blob that never went anywhere (a ghost
left in the bootstrap background, a parked car) must stay free to fade into the background.
Footprints larger than one vehicle (``max_length_m`` x ``max_width_m``) are never held.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..config import HoldConfig
from ..objects import Detection, Track

FORGET_EVERY = 256  # frames between clean-ups of the table...
FORGET_AFTER = 600  # ...which drop tracks not reported for this many frames


@dataclass
class _Travel:
    x0: float  # where the track was first reported
    y0: float
    farthest: float  # largest distance from there so far (m)
    last_frame: int  # frame it was last reported in


class TravelLog:
    def __init__(self, cfg: HoldConfig) -> None:
        self.cfg = cfg
        self._table: dict[int, _Travel] = {}
        self._n = 0

    def update(self, reported: list[Track]) -> None:
        """Record this frame's reported tracks."""
        self._n += 1
        for t in reported:
            e = self._table.get(t.id)
            if e is None:
                e = self._table[t.id] = _Travel(t.x, t.y, 0.0, 0)
            e.farthest = max(e.farthest, math.hypot(t.x - e.x0, t.y - e.y0))
            e.last_frame = self._n
        if self._n % FORGET_EVERY == 0:
            self._table = {k: v for k, v in self._table.items()
                           if self._n - v.last_frame < FORGET_AFTER}

    def held(self, reported: list[Track], dets: list[Detection]) -> list[int]:
        """Indices into ``dets`` of the detections of confirmed vehicles to hold."""
        c = self.cfg
        return [t.det_index for t in reported if t.det_index >= 0 and t.state == "confirmed"
                and self._table[t.id].farthest >= c.after_m
                and dets[t.det_index].length <= c.max_length_m
                and dets[t.det_index].width <= c.max_width_m]
