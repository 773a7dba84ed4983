"""The network's input: a frame resampled onto a north-up grid on a horizontal plane.

Why a horizontal plane: there a car is the same size everywhere and the net only has to learn
one appearance per class. Seen from a pole, a car's body leans outward by r h / (Hc - h) on the
road plane (5 m at 20 m from a 7 m pole); the position channels give the net what it needs to
undo that. ``plane_m`` lifts the plane (to roof height a car's roof lies right above its
footprint); measured with the same training budget the road plane (0) did better, and the
shipped model uses it.
The map cell centre -> fisheye pixel is computed once per camera (``FisheyeCamera``) and turned
into OpenCV's fixed-point form, so one ``cv2.remap`` resamples a frame.

Anti-aliasing: near the pole a 0.375 m cell spans ~12 fisheye pixels, at the rim a pixel spans
several cells. Sampling the full-resolution frame everywhere would alias the near field, so each
cell reads the level of an image pyramid (full, 1/2, 1/4, 1/8 size by 2x2 averaging, packed side by side into one
atlas image) that has at least one pixel per cell; the remap then reads the atlas.
Per frame only the part of each reduced level that some cell reads (or that the next level is
averaged from) is computed, written in place into the atlas: the same pixels where they are
read (2x2 averaging is local), less work (``pyramid_regions``).

Grid: column = (x - x0) / cell, row = (y0 - y) / cell, the pole foot at the grid centre; cell
centres at +0.5.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..geometry.camera import FisheyeCamera
from .layout import IN_CH

N_LEVELS = 4


def _atlas_layout(w: int, h: int, levels: int = N_LEVELS) -> tuple[tuple[int, int], list]:
    """Atlas size (width, height) and each level's (x, y, w, h): level 0 on the left, the
    smaller ones stacked in a column to its right."""
    rects = [(0, 0, w, h)]
    x, y = w, 0
    lw, lh = w, h
    for _ in range(1, levels):
        lw, lh = (lw + 1) // 2, (lh + 1) // 2
        rects.append((x, y, lw, lh))
        y += lh
    return (w + (w + 1) // 2, max(h, y)), rects


class RoadGrid:
    """A square grid of ``size`` cells of ``cell_m`` metres centred on the pole foot."""

    def __init__(self, size: int, cell_m: float, camera: FisheyeCamera | None = None,
                 height_m: float | None = None, plane_m: float = 0.0) -> None:
        self.size = int(size)
        self.cell = float(cell_m)
        self.plane = float(plane_m)  # height of the resampled plane above the road
        self.half_m = 0.5 * self.size * self.cell
        self.cam = camera
        P = np.zeros(2) if camera is None else camera.pole_foot.astype(np.float64)
        self.P = P
        self.Hc = float(height_m if height_m is not None else
                        (camera.height_m if camera is not None else 10.0))
        self.x0 = P[0] - self.half_m
        self.y0 = P[1] + self.half_m
        c = (np.arange(self.size) + 0.5) * self.cell - self.half_m
        self.east = np.broadcast_to(c[None, :], (self.size, self.size))   # x - P per cell
        self.north = np.broadcast_to(-c[:, None], (self.size, self.size))  # y - P per cell
        self.valid = np.ones((self.size, self.size), bool)
        self._maps: tuple[np.ndarray, np.ndarray] | None = None
        self._atlas: np.ndarray | None = None
        self._rects: list = []
        self._regions: list | None = None
        if camera is not None:
            self._build_maps(camera)

    # ------------------------------------------------------------------ coordinates
    def to_cell(self, xy: np.ndarray) -> np.ndarray:
        """ENU (N,2) -> continuous (col, row) in cells (cell centres at +0.5)."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        return np.stack([(xy[:, 0] - self.x0) / self.cell, (self.y0 - xy[:, 1]) / self.cell], 1)

    def to_enu(self, cr: np.ndarray) -> np.ndarray:
        cr = np.asarray(cr, np.float64).reshape(-1, 2)
        return np.stack([self.x0 + cr[:, 0] * self.cell, self.y0 - cr[:, 1] * self.cell], 1)

    def position_channels(self, lean: bool = True) -> np.ndarray:
        """(2, S, S) float32: east and north offset from the pole foot over the camera height
        (zeros for a top-down photo: no lean)."""
        if not lean:
            return np.zeros((2, self.size, self.size), np.float32)
        return np.stack([self.east / self.Hc, self.north / self.Hc]).astype(np.float32)

    # ------------------------------------------------------------------ fisheye -> grid
    def _build_maps(self, cam: FisheyeCamera) -> None:
        n = self.size
        ex = self.P[0] + self.east
        ny = self.P[1] + self.north
        pw = np.stack([ex.ravel(), ny.ravel(), np.full(n * n, self.plane)], axis=1)
        uv = cam.world_to_pixel(pw).reshape(n, n, 2)
        w, h = cam.width, cam.height
        r = np.hypot(self.east, self.north)
        ok = (np.isfinite(uv).all(axis=2) & (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1)
              & (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1) & (r <= self.half_m))
        # the lens circle: a ray beyond the lens limit has no pixel (camera.ground_map NaN)
        ui = np.clip(np.rint(np.nan_to_num(uv[..., 0])).astype(int), 0, w - 1)
        vi = np.clip(np.rint(np.nan_to_num(uv[..., 1])).astype(int), 0, h - 1)
        gm = cam.ground_map[vi, ui]
        ok &= np.isfinite(gm).all(axis=2)
        area = cam.pixel_area_map[vi, ui].astype(np.float64)
        px_per_cell = np.sqrt(self.cell ** 2 / np.where(np.isfinite(area) & (area > 0), area, 1e9))
        level = np.clip(np.floor(np.log2(np.maximum(px_per_cell, 1.0))), 0, N_LEVELS - 1)
        level = level.astype(int)
        (aw, ah), rects = _atlas_layout(w, h)
        scale = 2.0 ** level
        ox = np.array([rc[0] for rc in rects], float)[level]
        oy = np.array([rc[1] for rc in rects], float)[level]
        mu = (uv[..., 0] + 0.5) / scale - 0.5 + ox
        mv = (uv[..., 1] + 0.5) / scale - 0.5 + oy
        mu = np.where(ok, mu, -10.0).astype(np.float32)
        mv = np.where(ok, mv, -10.0).astype(np.float32)
        self._maps = cv2.convertMaps(mu, mv, cv2.CV_16SC2)
        # level-0 pixel of each cell, for nearest lookups of label images (vehicle ids)
        self._uv0 = (np.where(ok, uv[..., 0], -10.0).astype(np.float32),
                     np.where(ok, uv[..., 1], -10.0).astype(np.float32))
        self._atlas = np.zeros((ah, aw, 3), np.uint8)
        self._rects = rects
        self.valid = ok
        self.level = level
        self._regions = pyramid_regions(rects, mu, mv, level, ok)

    def resample(self, frame: np.ndarray) -> np.ndarray:
        """A BGR fisheye frame -> (S, S, 3) uint8 on the grid (0 where the grid sees nothing)."""
        return self.remap_atlas(self.build_atlas(frame))

    def build_atlas(self, frame: np.ndarray) -> np.ndarray:
        """The frame and the parts of its reductions the grid reads, in the atlas (reused: the
        returned array is overwritten by the next call)."""
        if self._maps is None:
            raise ValueError("this grid has no camera: use resample_top_down")
        a = self._atlas
        x, y, w, h = self._rects[0]
        if frame.shape[0] != h or frame.shape[1] != w:
            raise ValueError(f"frame is {frame.shape[1]}x{frame.shape[0]}, the grid's camera "
                             f"is {w}x{h}")
        a[y:y + h, x:x + w] = frame
        if self._regions is None:  # every level whole
            prev = frame
            for x, y, w, h in self._rects[1:]:  # 2x2 area averaging: OpenCV's fast path
                prev = cv2.resize(prev, (w, h), dst=a[y:y + h, x:x + w],
                                  interpolation=cv2.INTER_AREA)
            return a
        prev = frame
        for (x, y, w, h), (c0, r0, c1, r1) in zip(self._rects[1:], self._regions):
            if c1 > c0 and r1 > r0:
                cv2.resize(prev[2 * r0:2 * r1, 2 * c0:2 * c1], (c1 - c0, r1 - r0),
                           dst=a[y + r0:y + r1, x + c0:x + c1], interpolation=cv2.INTER_AREA)
            prev = a[y:y + h, x:x + w]  # this level, for the next one
        return a

    def remap_atlas(self, atlas: np.ndarray) -> np.ndarray:
        """The atlas -> (S, S, 3) uint8 on the grid: one remap through the fixed-point map."""
        m1, m2 = self._maps
        return cv2.remap(atlas, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)

    def resample_nearest(self, img: np.ndarray) -> np.ndarray:
        """A label image (e.g. 16-bit vehicle ids) of the camera -> the grid, nearest pixel
        at full resolution (0 where the grid sees nothing)."""
        if self._maps is None:
            raise ValueError("this grid has no camera")
        return cv2.remap(img, self._uv0[0], self._uv0[1], cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    # ------------------------------------------------------------------ blob
    def blob(self, img: np.ndarray, valid: np.ndarray | None = None, lean: bool = True,
             out: np.ndarray | None = None) -> np.ndarray:
        """(1, IN_CH, S, S) float32 network input from a grid image (see ``layout``)."""
        s = self.size
        if out is None:
            out = np.empty((1, IN_CH, s, s), np.float32)
        v = self.valid if valid is None else valid
        out[0, :3] = img.transpose(2, 0, 1)
        out[0, :3] *= 1.0 / 255.0
        out[0, :3] -= 0.5
        out[0, :3] *= v[None]
        out[0, 3:5] = self.position_channels(lean)
        out[0, 5] = v
        return out


def pyramid_regions(rects: list, mu: np.ndarray, mv: np.ndarray, level: np.ndarray,
                    ok: np.ndarray, margin: int = 2) -> list[tuple[int, int, int, int]] | None:
    """Per reduced level (1, 2, ...) the part (col0, row0, col1, row1; level pixels) to compute:
    what its cells read (atlas maps ``mu``, ``mv``, bilinear: the pixel and the next one, plus
    ``margin`` for the fixed-point map's rounding) and what the next level is averaged from.
    None (compute every level whole) when a level's size is odd (its reduction is then not a
    plain 2x2 average, so a part of it would differ from the whole) or a read comes near a
    level's edge (where bilinear reads may reach the neighbouring level)."""
    n = len(rects)
    if any(rects[k][2] % 2 or rects[k][3] % 2 for k in range(n - 1)):
        return None
    need: list[list[int] | None] = [None] * n
    for k in range(n - 1, 0, -1):
        x, y, w, h = rects[k]
        m = ok & (level == k)
        box = None
        if m.any():
            u, v = mu[m] - x, mv[m] - y
            box = [int(np.floor(u.min())) - margin, int(np.floor(v.min())) - margin,
                   int(np.floor(u.max())) + 2 + margin, int(np.floor(v.max())) + 2 + margin]
            if box[0] < 0 or box[1] < 0 or box[2] > w or box[3] > h:
                return None
        if k + 1 < n and need[k + 1] is not None:  # what the next level averages
            c0, r0, c1, r1 = need[k + 1]
            up = [2 * c0, 2 * r0, 2 * c1, 2 * r1]
            box = up if box is None else [min(box[0], up[0]), min(box[1], up[1]),
                                          max(box[2], up[2]), max(box[3], up[3])]
        if box is None:
            box = [0, 0, 0, 0]
        # even corners: a level's part is then averaged from whole 2x2 blocks of the one above
        box = [box[0] - box[0] % 2, box[1] - box[1] % 2, min(w, box[2] + box[2] % 2),
               min(h, box[3] + box[3] % 2)]
        need[k] = box
    return [tuple(b) for b in need[1:]]  # type: ignore[misc]


def top_down_to_grid(img: np.ndarray, m_per_px: float, cell_m: float) -> np.ndarray:
    """Rescale a straight-down photo to the grid's cell size (area averaging when shrinking)."""
    f = m_per_px / cell_m
    h, w = img.shape[:2]
    nw, nh = max(1, int(round(w * f))), max(1, int(round(h * f)))
    interp = cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR
    return cv2.resize(img, (nw, nh), interpolation=interp)


def tiles(n: int, size: int, overlap: int) -> list[int]:
    """Start offsets of windows of ``size`` covering ``n`` cells with at least ``overlap``."""
    if n <= size:
        return [0]
    step = size - overlap
    k = math.ceil((n - size) / step)
    return [min(i * step, n - size) for i in range(k + 1)]
