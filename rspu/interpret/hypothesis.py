"""A vehicle hypothesis (centre, yaw, class) and the size priors of the classes.

Why discrete classes: the silhouette of a box depends on its height as much as on its footprint,
and the height is what a mask cannot tell apart from distance; four classes with their typical
sizes (a car is 4.5 x 1.8 x 1.5 m) keep the search small and the fitted footprints plausible.
A hypothesis seeded by a track keeps the track's own length and width and its id.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .raster import cast_shadow, rect_corners, silhouette

# class -> (length, width, height, prior cost as a fraction of the silhouette weight)
CLASSES: dict[str, tuple[float, float, float, float]] = {
    "car": (4.5, 1.8, 1.5, 0.0),
    "van": (5.2, 2.0, 2.2, 0.06),
    "truck": (9.0, 2.5, 3.2, 0.10),
    "bus": (12.0, 2.55, 3.1, 0.10),
}


def class_for(length: float, width: float) -> str:
    """The class whose footprint is nearest to a measured one (tracks carry only L x W)."""
    return min(CLASSES, key=lambda c: abs(math.log(max(length, 0.5) / CLASSES[c][0]))
               + 0.5 * abs(math.log(max(width, 0.5) / CLASSES[c][1])))


@dataclass
class Hyp:
    x: float
    y: float
    yaw: float  # degrees clockwise from north (mod 180 is what the mask sees)
    cls: str = "car"
    L: float = 4.5
    W: float = 1.8
    H: float = 1.5
    track_id: int = -1
    seeded: bool = False
    stopped: bool = False  # seeded from a stopped track: its prediction is nearly exact
    # derived geometry and scores of this exact hypothesis (footprint, silhouette, shadow here;
    # raster weight and mismatch in score.py); a moved copy starts empty
    memo: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def of_class(cls, x: float, y: float, yaw: float, name: str, track_id: int = -1) -> "Hyp":
        L, W, H, _ = CLASSES[name]
        return cls(x, y, yaw, name, L, W, H, track_id)

    def moved(self, **kw) -> "Hyp":
        return replace(self, memo={}, **kw)

    def with_class(self, name: str) -> "Hyp":
        L, W, H, _ = CLASSES[name]
        return self.moved(cls=name, L=L, W=W, H=H)

    @property
    def prior(self) -> float:
        return CLASSES.get(self.cls, CLASSES["car"])[3]

    def footprint(self) -> np.ndarray:
        f = self.memo.get("F")
        if f is None:
            f = self.memo["F"] = rect_corners(self.x, self.y, self.yaw, self.L, self.W)
        return f

    def silhouette(self, pole: np.ndarray, Hc: float) -> np.ndarray:
        g = self.memo.get("G")
        if g is None:
            g = self.memo["G"] = silhouette(self.footprint(), pole, Hc, self.H)
        return g

    def shadow(self, d: np.ndarray) -> np.ndarray:
        s = self.memo.get("S")
        if s is None:
            s = self.memo["S"] = cast_shadow(self.footprint(), self.H, d)
        return s

    @property
    def axis(self) -> np.ndarray:
        h = math.radians(self.yaw)
        return np.array([math.sin(h), math.cos(h)])
