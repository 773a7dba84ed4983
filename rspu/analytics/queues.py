"""Queues per approach and lane: contiguous stopped or slow vehicles back from the stop bar.

For each lane (a stop-bar zone on an approach) the vehicles whose centre lies across the lane
within the stop-bar zone's width, upstream of the stop line (up to ``queue_max_m``), and no
faster than ``queue_speed_mps`` are taken front to back; the queue is the chain that starts
within ``queue_gap_m`` of the stop line and continues while the bumper gap to the next one is at
most ``queue_gap_m``. Its length is from the stop line to the rear of its last vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import math

from ..config import AnalyticsConfig
from .layout import Lane
from .vehicles import Vehicle, Vehicles

OVERRUN_M = 3.0  # a vehicle a little past the stop line still heads its lane's queue


@dataclass
class LaneQueue:
    approach: str
    lane: int
    zone: str
    vehicles: int
    length_m: float
    ids: list[int]


def lane_queue(lane: Lane, vehicles: Vehicles, acfg: AnalyticsConfig) -> LaneQueue:
    d = vehicles.xy - lane.origin
    lon, lat = d @ lane.u, d @ lane.n
    ok = ((vehicles.speed <= acfg.queue_speed_mps) & (lat >= lane.lat[0]) & (lat <= lane.lat[1])
          & (lon <= OVERRUN_M) & (lon >= -acfg.queue_max_m))
    cand = sorted(((float(lon[i] + vehicles.length[i] / 2), float(lon[i] - vehicles.length[i] / 2),
                    int(vehicles.ids[i])) for i in np.nonzero(ok)[0]), reverse=True)
    rear, ids = 0.0, []
    for front, back, vid in cand:
        if min(rear, 0.0) - front > acfg.queue_gap_m:
            break
        ids.append(vid)
        rear = min(rear, back)
    return LaneQueue(lane.approach, lane.lane, lane.zone, len(ids), max(0.0, -rear) if ids else 0.0,
                     ids)


def queues(lanes: list[Lane], vehicles: Vehicles, acfg: AnalyticsConfig) -> list[LaneQueue]:
    return [lane_queue(ln, vehicles, acfg) for ln in lanes]


def by_approach(qs: list[LaneQueue]) -> dict[str, dict]:
    """Per approach: the longest lane queue (m) and the vehicles queued in all its lanes."""
    out: dict[str, dict] = {}
    for q in qs:
        a = out.setdefault(q.approach, {"vehicles": 0, "length_m": 0.0})
        a["vehicles"] += q.vehicles
        a["length_m"] = max(a["length_m"], q.length_m)
    return out


class Held:
    """Stopped vehicles whose track was lost keep their place in the queue for a while.

    Why: a vehicle waiting at a red light is the one a detector loses most (it merges into its
    neighbours, the background model starts to absorb it) and a queue is a chain, so one lost
    vehicle cuts off every one behind it. A vehicle last seen stopped (at most
    ``queue_speed_mps``) is held at its last position for ``queue_hold_s``, until a track is
    seen within ``SAME_SPOT_M`` of it (picked up again, or the spot is driven through: the queue
    moved)."""

    SAME_SPOT_M = 3.0

    def __init__(self, acfg: AnalyticsConfig) -> None:
        self.hold_s = float(acfg.queue_hold_s)
        self.speed = float(acfg.queue_speed_mps)
        self.last: dict[int, tuple[float, Vehicle]] = {}  # id -> (last seen, as seen)
        self.held: dict[int, tuple[float, Vehicle]] = {}

    def update(self, t: float, vehicles: Vehicles) -> Vehicles:
        """This batch's vehicles plus the held ones (for the queue only)."""
        if self.hold_s <= 0:
            return vehicles
        seen = {int(v.id): v for v in vehicles.list}
        for vid, (ts, v) in self.last.items():  # lost since the previous batch
            if vid not in seen and v.speed_mps <= self.speed:
                self.held[vid] = (ts, v)
        self.last = {vid: (t, v) for vid, v in seen.items()}
        xy = vehicles.xy
        for vid in list(self.held):
            ts, v = self.held[vid]
            near = len(xy) and float(np.min(np.hypot(xy[:, 0] - v.x, xy[:, 1] - v.y))) <= \
                self.SAME_SPOT_M
            if vid in seen or t - ts > self.hold_s or near or not math.isfinite(v.x):
                del self.held[vid]
        if not self.held:
            return vehicles
        return Vehicles(vehicles.list + [v for _, v in self.held.values()])
