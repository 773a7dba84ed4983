"""The frame's labels on a road-plane grid, and vehicle boxes rendered onto it.

Why the road plane: ray-cast to the road from the camera centre, a box of footprint F and height
h covers G0 = hull(F u T(F)), T the scaling about the pole foot by Hc / (Hc - h); lit by a sun
of direction u its shadow covers S = hull(F u (F + h d)), d = -(u_x, u_y) / u_z. Both are convex
polygons, so a hypothesis renders with two ``cv2.fillConvexPoly`` calls and no fisheye maths.
The label image is remapped once per frame through a precomputed inverse map (cell centre ->
pixel); each cell carries a weight ``min(1, cell area / pixel area)`` so that far cells, many of
which share one stretched image pixel, do not outvote the near ones.

Grid: column = (x - x0) / cell, row = (y0 - y) / cell (north up), cell centres at +0.5.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..geometry.camera import FisheyeCamera

BG, SHADOW, VEHICLE = 0, 1, 2
_SHIFT = 2  # fillConvexPoly sub-cell precision (1/4 cell)


class RoadRaster:
    """Inverse map road cell -> image pixel, cell weights, and polygon rendering helpers."""

    def __init__(self, camera: FisheyeCamera, cell_m: float, range_m: float,
                 image_shape: tuple[int, int]) -> None:
        self.cell = float(cell_m)
        self.P = camera.pole_foot.astype(np.float64)
        self.Hc = camera.height_m
        n = int(math.ceil(2 * range_m / self.cell))
        self.n = n
        self.x0 = self.P[0] - range_m
        self.y0 = self.P[1] + range_m
        cx = self.x0 + (np.arange(n) + 0.5) * self.cell
        cy = self.y0 - (np.arange(n) + 0.5) * self.cell
        xx, yy = np.meshgrid(cx, cy)
        pw = np.stack([xx.ravel(), yy.ravel(), np.zeros(n * n)], axis=1)
        uv = camera.world_to_pixel(pw).reshape(n, n, 2)
        h, w = image_shape
        r = np.hypot(xx - self.P[0], yy - self.P[1])
        ok = (np.isfinite(uv).all(axis=2) & (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1)
              & (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1) & (r <= range_m))
        uv[~ok] = -10.0
        self.map_u = uv[..., 0].astype(np.float32)
        self.map_v = uv[..., 1].astype(np.float32)
        self.valid = ok
        area = camera.pixel_area_map
        ui = np.clip(np.rint(uv[..., 0]).astype(int), 0, w - 1)
        vi = np.clip(np.rint(uv[..., 1]).astype(int), 0, h - 1)
        pa = area[vi, ui].astype(np.float64)
        wgt = np.where(ok & np.isfinite(pa) & (pa > 0), np.minimum(1.0, self.cell ** 2 / pa), 0.0)
        self.weight = wgt.astype(np.float32)
        self.image_shape = image_shape
        self._o = np.array([self.x0, self.y0])
        self._k = np.array([1.0 / self.cell, -1.0 / self.cell])
        self._kinv = 1.0 / self._k
        self._maps: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {
            image_shape: self._fixed(self.map_u, self.map_v)}

    # ------------------------------------------------------------------ frame -> grid
    def remap(self, img: np.ndarray) -> np.ndarray:
        """Nearest-neighbour remap of an image onto the grid; an image at another resolution
        than the camera's (a model-scale mask) gets the map rescaled (cached per size)."""
        key = (img.shape[0], img.shape[1])
        if key not in self._maps:
            sx = img.shape[1] / self.image_shape[1]
            sy = img.shape[0] / self.image_shape[0]
            self._maps[key] = self._fixed((self.map_u + 0.5) * sx - 0.5,
                                          (self.map_v + 0.5) * sy - 0.5)
        mu, mv = self._maps[key]
        return cv2.remap(img, mu, mv, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)

    @staticmethod
    def _fixed(mu: np.ndarray, mv: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Float maps -> integer (CV_16SC2) ones: for nearest-neighbour both round the same
        way (cvRound), but remap reads integer maps several times faster."""
        return cv2.convertMaps(mu, mv, cv2.CV_16SC2, nninterpolation=True)

    # ------------------------------------------------------------------ coordinates
    def to_cell(self, xy: np.ndarray) -> np.ndarray:
        """ENU (N,2) -> continuous (col, row)."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        return (xy - self._o) * self._k

    def to_enu(self, cr: np.ndarray) -> np.ndarray:
        cr = np.asarray(cr, np.float64).reshape(-1, 2)
        return np.stack([self.x0 + cr[:, 0] * self.cell, self.y0 - cr[:, 1] * self.cell], axis=1)

    def fill(self, img: np.ndarray, poly_enu: np.ndarray, value: int, off: tuple[int, int] = (0, 0)
             ) -> None:
        """Fill a convex ENU polygon into ``img`` whose (0, 0) is grid cell ``off`` (col, row)."""
        o = self._o + self._kinv * (np.array(off, np.float64) + 0.5)
        pts = np.rint((poly_enu - o) * (self._k * (1 << _SHIFT))).astype(np.int32)
        cv2.fillConvexPoly(img, pts, value, lineType=cv2.LINE_8, shift=_SHIFT)


def rect_corners(x: float, y: float, yaw_deg: float, L: float, W: float) -> np.ndarray:
    """Footprint corners (4,2) of a box centred at (x, y), long axis at yaw (clockwise from N)."""
    h = math.radians(yaw_deg)
    u = np.array([math.sin(h), math.cos(h)])
    v = np.array([u[1], -u[0]])
    c = np.array([x, y])
    a, b = 0.5 * L * u, 0.5 * W * v
    return np.array([c + a + b, c + a - b, c - a - b, c - a + b])


def silhouette(F: np.ndarray, pole: np.ndarray, Hc: float, h: float) -> np.ndarray:
    """G0 = hull(F u T(F)): the box as the camera sees it, ray-cast to the road."""
    s = Hc / max(Hc - h, 0.5)
    pts = np.concatenate([F, pole + (F - pole) * s]).astype(np.float32)
    return cv2.convexHull(pts).reshape(-1, 2).astype(np.float64)


def cast_shadow(F: np.ndarray, h: float, d: np.ndarray) -> np.ndarray:
    """S = hull(F u (F + h d)): the box's shadow on the road, d = -(u_x, u_y) / u_z."""
    pts = np.concatenate([F, F + h * np.asarray(d, np.float64)[None, :]]).astype(np.float32)
    return cv2.convexHull(pts).reshape(-1, 2).astype(np.float64)
