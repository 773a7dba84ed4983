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

from ..config import AnalyticsConfig
from .layout import Lane
from .vehicles import Vehicles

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
