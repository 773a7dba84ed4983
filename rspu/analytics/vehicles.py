"""What analytics needs of a vehicle, from a published track or from the simulator's truth.

Why one record: the live unit, ``rspu counts`` and ``rspu eval --analytics`` (tracks and ground
truth alike) must feed presence, queues and counts the same fields in the same units. A frame's
vehicles travel as arrays (``Vehicles``): zones and approaches test them all at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..messages import TrackBatch
from .geometry import footprint, footprints

HEAVY_LENGTH_M = 6.5  # vehicle class by length: light (cars, vans) below, heavy (trucks, buses)
CLASSES = ("light", "heavy")
GT_CLASS = {"car": "light", "van": "light", "truck": "heavy", "bus": "heavy"}


@dataclass
class Vehicle:
    id: int
    x: float  # east (m, site ENU)
    y: float  # north
    heading_deg: float  # clockwise from north
    length_m: float
    width_m: float
    speed_mps: float
    cls: str = ""  # a known class (ground truth); "" = by length

    def footprint(self) -> np.ndarray:
        return footprint(self.x, self.y, self.heading_deg, self.length_m, self.width_m)


class Vehicles:
    """One frame's vehicles as arrays (ids, centres, footprints, speeds, lengths, classes)."""

    def __init__(self, vs: list[Vehicle]) -> None:
        self.list = vs
        n = len(vs)
        self.ids = np.array([v.id for v in vs], np.int64)
        self.xy = np.array([[v.x, v.y] for v in vs], float).reshape(n, 2)
        self.speed = np.array([v.speed_mps for v in vs], float)
        self.length = np.array([v.length_m for v in vs], float)
        self.heading = np.array([v.heading_deg for v in vs], float)
        self.cls = [v.cls for v in vs]
        self.fp = footprints(self.xy[:, 0], self.xy[:, 1], [v.heading_deg for v in vs],
                             self.length, [v.width_m for v in vs]) if n else np.zeros((0, 4, 2))
        self.fp_lo, self.fp_hi = self.fp.min(axis=1), self.fp.max(axis=1)  # (N, 2) boxes

    def __len__(self) -> int:
        return len(self.list)


def length_class(length_m: float) -> str:
    return "heavy" if length_m >= HEAVY_LENGTH_M else "light"


def from_batch(batch: TrackBatch) -> list[Vehicle]:
    return [Vehicle(o.track_id, o.x_m, o.y_m, o.heading_deg, o.length_m, o.width_m, o.speed_mps)
            for o in batch.objects]


def from_gt(objects: list[dict]) -> list[Vehicle]:
    """The simulator's ground truth (gt.jsonl objects) with their true class."""
    return [Vehicle(int(o["id"]), float(o["x_m"]), float(o["y_m"]),
                    float(o.get("heading_deg", 0.0)), float(o.get("length_m", 4.5)),
                    float(o.get("width_m", 1.8)), float(o.get("speed_mps", 0.0)),
                    GT_CLASS.get(o.get("cls", ""), "")) for o in objects]
