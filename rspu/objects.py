"""In-process value types passed between the pipeline stages (not the wire schema).

blob (pixels, from vision.detect) -> Detection (road metres, from localise) -> Track (tracker).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Blob:
    """One vehicle candidate in the image, after morphology and splitting."""

    contour: np.ndarray  # (N,1,2) int32, OpenCV contour
    bbox: tuple[int, int, int, int]  # x, y, w, h
    area_px: float
    centroid_px: tuple[float, float]


@dataclass
class Detection:
    """A vehicle footprint on the road plane (ENU metres)."""

    x: float
    y: float
    cov: np.ndarray  # 2x2 position covariance (m^2)
    length: float
    width: float
    yaw_deg: float | None  # footprint long-axis heading clockwise from north, 180-ambiguous
    bbox: tuple[int, int, int, int]
    area_px: float = 0.0
    blob: Blob | None = None
    height: float = 1.5  # vehicle height the localiser assumed (m)
    track_id: int = -1  # the track a seeded scene-interpreter hypothesis came from
    score: float = 1.0  # detector confidence in [0, 1] (the learned detector's peak score)
    cls: str = ""  # vehicle class if the detector names one (car, van, truck, bus)


@dataclass
class Track:
    """A tracked vehicle as the tracker reports it after an update."""

    id: int
    state: str  # "tentative" | "confirmed" | "lost"
    x: float
    y: float
    vx: float
    vy: float
    cov: np.ndarray  # 2x2 position covariance (m^2)
    length: float
    width: float
    heading_deg: float  # clockwise from north [0, 360)
    speed_mps: float
    stopped: bool
    first_t: float
    last_t: float  # time of the last associated detection
    hits: int
    bbox: tuple[int, int, int, int]
    det_index: int = -1  # index of the detection associated in this update, -1 if none
    frames: int = 0  # tracker updates since the first hit (hits + misses)
    vel_cov: np.ndarray | None = None  # 2x2 velocity covariance (m^2/s^2)
    heading_src: str = "none"  # none | yaw (footprint axis, never moved) | velocity

    @property
    def age_s(self) -> float:
        return self.last_t - self.first_t
