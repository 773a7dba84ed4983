"""Region of interest: where on the image a vehicle can be.

Combines (AND) the pixels that see the road within ``max_range_m`` of the pole, optional road
polygons (pixel or ENU) and an optional 0/255 PNG.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..config import ConfigError, RoiConfig
from .camera import FisheyeCamera


def _poly_enu_to_px(cam: FisheyeCamera, poly: list[list[float]], step_m: float = 0.5) -> np.ndarray:
    """Densify ENU polygon edges before projecting: straight road edges bend in a fisheye."""
    pts = np.asarray(poly, dtype=np.float64)
    dense = []
    for a, b in zip(pts, np.roll(pts, -1, axis=0)):
        n = max(int(np.hypot(*(b - a)) / step_m), 1)
        for k in range(n):
            dense.append(a + (b - a) * k / n)
    d = np.asarray(dense)
    uv = cam.world_to_pixel(np.column_stack([d, np.zeros(len(d))]))
    return np.round(uv).astype(np.int32)


def build_roi(cfg: RoiConfig, cam: FisheyeCamera) -> np.ndarray:
    """uint8 0/255 mask of camera size."""
    m = cam.valid_mask(cfg.max_range_m)
    if cfg.polygons_px or cfg.polygons_enu:
        poly = np.zeros_like(m)
        for p in cfg.polygons_px:
            cv2.fillPoly(poly, [np.round(np.asarray(p)).astype(np.int32)], 255)
        for p in cfg.polygons_enu:
            cv2.fillPoly(poly, [_poly_enu_to_px(cam, p)], 255)
        m = cv2.bitwise_and(m, poly)
    if cfg.png:
        img = cv2.imread(cfg.png, cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ConfigError("roi.png", f"cannot read image {cfg.png!r}")
        if img.shape != m.shape:
            raise ConfigError("roi.png", f"image is {img.shape[1]}x{img.shape[0]}, camera is "
                                         f"{m.shape[1]}x{m.shape[0]}")
        m = cv2.bitwise_and(m, np.where(img > 127, 255, 0).astype(np.uint8))
    return m
