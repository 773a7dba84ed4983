"""``[camera]``: the fisheye model and its pose (part of the operator's contract)."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from msgspec import Meta, field

from .base import Section, Vec3, doc


class CameraConfig(Section):
    """The fisheye model (OpenCV cv2.fisheye, Kannala-Brandt) and its pose."""

    model: Annotated[Literal["fisheye"], doc("camera model (only fisheye)")] = "fisheye"
    width: Annotated[int, Meta(ge=16, le=8192), doc("image width (px)")] = 960
    height: Annotated[int, Meta(ge=16, le=8192), doc("image height (px)")] = 960
    K: Annotated[list[Vec3], Meta(min_length=3, max_length=3),
                 doc("intrinsics [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]")] = field(
        default_factory=lambda: [[310.0, 0.0, 479.5], [0.0, 310.0, 479.5], [0.0, 0.0, 1.0]]
    )
    D: Annotated[list[float], Meta(min_length=4, max_length=4),
                 doc("fisheye distortion k1..k4 (the thesis' r(theta) polynomial)")] = field(
        default_factory=lambda: [0.0, 0.0, 0.0, 0.0]
    )
    rvec: Annotated[Vec3, doc("world -> camera rotation (Rodrigues); world = local ENU")] = field(
        default_factory=lambda: [3.14159265, 0.0, 0.0])
    tvec: Annotated[Vec3, doc("world -> camera translation: x_cam = R x_world + t (m)")] = field(
        default_factory=lambda: [0.0, 0.0, 9.5])

    def __post_init__(self) -> None:
        k = self.K
        if k[0][0] <= 0 or k[1][1] <= 0:
            raise ValueError("K: focal lengths K[0][0], K[1][1] must be > 0")
        if k[2] != [0.0, 0.0, 1.0] or k[1][0] != 0.0:
            raise ValueError("K: must be [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]")
        if not (0.0 <= k[0][2] <= self.width and 0.0 <= k[1][2] <= self.height):
            raise ValueError(f"K: principal point ({k[0][2]:g}, {k[1][2]:g}) is outside the "
                             f"{self.width}x{self.height} image")
        h = camera_height_m(self.rvec, self.tvec)
        if not h > MIN_CAMERA_HEIGHT_M:
            raise ValueError(f"tvec: the camera centre (-R^T tvec) is {h:.2f} m above the road; "
                             f"a pole-mounted camera is above it (> {MIN_CAMERA_HEIGHT_M} m): check "
                             "rvec/tvec (world -> camera, `rspu calibrate pose` writes both)")


MIN_CAMERA_HEIGHT_M = 0.5


def camera_height_m(rvec: list[float], tvec: list[float]) -> float:
    """Height of the camera centre C = -R^T t above the road plane (z = 0), R = Rodrigues(rvec)."""
    theta = math.sqrt(sum(x * x for x in rvec))
    if theta < 1e-12:
        col2 = (0.0, 0.0, 1.0)  # third column of R = I
    else:
        kx, ky, kz = (x / theta for x in rvec)
        c, s_, v = math.cos(theta), math.sin(theta), 1.0 - math.cos(theta)
        col2 = (kx * kz * v + ky * s_, ky * kz * v - kx * s_, c + kz * kz * v)  # R[:, 2]
    return -sum(col2[i] * tvec[i] for i in range(3))
