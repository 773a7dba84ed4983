"""Training samples: rendered frames on the road-plane grid and real top-down photos, augmented.

Everything here is numpy/OpenCV and drawn from a generator seeded by (run seed, epoch, index),
so a sample is the same whatever process makes it and a resumed run sees the same data.

- A rendered sample is its frame's grid, rotated by any angle about the pole foot and maybe
  mirrored (the lean stays radial: the position channels are those of the rotated grid), then a
  crop, mostly centred near a vehicle.
- A photo sample is a 2x2 mosaic of photos scaled to the cell size (position channels 0: a
  straight-down view has no lean), each turned by a multiple of 90 degrees and maybe mirrored.
  Cars cut by a photo's border are don't-care.
- Then colour (gain, per-channel gain, gamma, contrast, desaturation), blur, noise and JPEG.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..detector.grid import RoadGrid, top_down_to_grid
from ..detector.layout import CLASSES, IN_CH
from ..detector.topdown import complete_label, read_yolo
from .targets import make_targets

MIN_VISIBLE_PX = 30.0  # the evaluator's rule: fewer visible pixels is don't-care
CAR = CLASSES.index("car")


@dataclass
class SimFrame:
    img: np.ndarray  # (S, S, 3) uint8 grid image
    valid: np.ndarray  # (S, S) uint8 0/1
    hc: float  # camera height (m)
    objs: np.ndarray  # (N, 8): east, north (m from the pole foot), L, W, heading, cls, H, vis
    label: np.ndarray | None = None  # (S, S) uint8 true vehicle pixels (the labels ceiling)


@dataclass
class Photo:
    img: np.ndarray  # photo scaled to the cell size, uint8
    boxes: np.ndarray  # (N, 6): whole-car centre x, y (cells), L, W (m), yaw, don't-care flag
    m_per_cell: float


def load_sim_frames(site_dirs: list[Path], size: int, cell_m: float, labels: bool = False,
                    plane_m: float = 0.0) -> list[SimFrame]:
    from .data import load_site, site_camera

    out = []
    for d in site_dirs:
        meta = load_site(d)
        cam = site_camera(meta)
        grid = RoadGrid(size, cell_m, cam, plane_m=plane_m)
        valid = grid.valid.astype(np.uint8)
        P = cam.pole_foot
        for k, fr in enumerate(meta["frames"]):
            frame = cv2.imread(str(d / fr["file"]), cv2.IMREAD_COLOR)
            o = np.asarray(fr["objects"], np.float64).reshape(-1, 8)
            o[:, 0] -= P[0]
            o[:, 1] -= P[1]
            lab = None
            if labels:
                m = cv2.imread(str(d / f"m{k:03d}.png"), cv2.IMREAD_GRAYSCALE)
                lab = grid.resample(cv2.merge([m, m, m]))[..., 0]
            out.append(SimFrame(grid.resample(frame), valid, grid.Hc, o, lab))
    return out


def load_photos(paths: list[Path], labels: Path, m_per_px: float, cell_m: float) -> list[Photo]:
    """Photos scaled to the cell size, with every label completed to a whole car (a car cut by
    the border has its centre beyond the visible part, maybe outside the photo; one cut at a
    corner stays don't-care)."""
    out = []
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            continue
        h, w = img.shape[:2]
        f = m_per_px / cell_m
        small = top_down_to_grid(img, m_per_px, cell_m)
        rows = []
        for box in read_yolo(labels / f"{p.stem}.txt", w, h):  # cx, cy, bw, bh, cut
            c = complete_label(box, w, h, m_per_px)
            if c is None:  # known only as "a car is here": don't-care
                rows.append([box[0] * f, box[1] * f, box[2] * m_per_px, box[3] * m_per_px,
                             0.0, 1.0])
            else:
                u, v, L, W, yaw = c
                rows.append([u * f, v * f, L, W, yaw, 0.0])
        out.append(Photo(small, np.asarray(rows, np.float64).reshape(-1, 6), cell_m))
    return out


# ------------------------------------------------------------------------------ geometry
def _rotate_objs(o: np.ndarray, ang_deg: float, flip: bool) -> np.ndarray:
    """Objects (east, north, heading) mirrored east-west if ``flip``, then turned CCW by ang."""
    o = o.copy()
    if flip:
        o[:, 0] = -o[:, 0]
        o[:, 4] = -o[:, 4]
    a = math.radians(ang_deg)
    ca, sa = math.cos(a), math.sin(a)
    e, n = o[:, 0].copy(), o[:, 1].copy()
    o[:, 0] = e * ca - n * sa
    o[:, 1] = e * sa + n * ca
    o[:, 4] = (o[:, 4] - ang_deg) % 360.0
    return o


def _warp(img: np.ndarray, ang_deg: float, flip: bool, size: int, x0: int, y0: int, crop: int,
          interp: int) -> np.ndarray:
    """The crop at (x0, y0) of the grid mirrored and turned like :func:`_rotate_objs`, in one
    warp (only the crop's pixels are computed)."""
    c = size / 2.0 - 0.5  # the pole foot, in pixel-index coordinates
    M = cv2.getRotationMatrix2D((c, c), ang_deg, 1.0)
    if flip:  # x -> 2c - x before the rotation
        M = M @ np.array([[-1.0, 0.0, 2 * c], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    M[:, 2] -= (x0, y0)
    return cv2.warpAffine(img, M, (crop, crop), flags=interp, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=0)


def sim_sample(fr: SimFrame, rng: np.random.Generator, size: int, crop: int, cell_m: float,
               near_vehicle: float = 0.8) -> tuple[np.ndarray, dict]:
    ang, flip = float(rng.uniform(0, 360)), bool(rng.random() < 0.5)
    o = _rotate_objs(fr.objs, ang, flip)
    half = 0.5 * size * cell_m
    col = (o[:, 0] + half) / cell_m
    row = (half - o[:, 1]) / cell_m
    if crop < size:
        if len(o) and rng.random() < near_vehicle:
            k = int(rng.integers(len(o)))
            cx = col[k] + rng.uniform(-0.35, 0.35) * crop
            cy = row[k] + rng.uniform(-0.35, 0.35) * crop
        else:
            cx, cy = rng.uniform(0, size, 2)
        x0 = int(np.clip(round(cx - crop / 2), 0, size - crop))
        y0 = int(np.clip(round(cy - crop / 2), 0, size - crop))
    else:
        x0 = y0 = 0
    img = _warp(fr.img, ang, flip, size, x0, y0, crop, cv2.INTER_LINEAR)
    val = _warp(fr.valid, ang, flip, size, x0, y0, crop, cv2.INTER_NEAREST)
    extra = None
    if fr.label is not None:
        extra = [_warp(fr.label, ang, flip, size, x0, y0, crop, cv2.INTER_LINEAR)
                 .astype(np.float32) / 255.0]
    cc, rr = col - x0, row - y0
    inside = (cc >= 0) & (cc < crop) & (rr >= 0) & (rr < crop)
    seen = o[:, 7] >= MIN_VISIBLE_PX
    pos = inside & seen
    objs = np.stack([cc, rr, o[:, 2], o[:, 3], o[:, 4], o[:, 5]], 1)[pos]
    ign = np.stack([cc, rr, o[:, 2], o[:, 3]], 1)[inside & ~seen]
    # position channels of the crop's cells
    g = (np.arange(crop) + 0.5) * cell_m - half
    east = (g + x0 * cell_m)[None, :].repeat(crop, 0) / fr.hc
    north = -(g + y0 * cell_m)[:, None].repeat(crop, 1) / fr.hc
    return assemble(img, val, east, north, rng, extra), {"objs": objs, "ignore": ign}


PHOTO_GAP = 10  # cells between mosaic tiles: a cut car's centre beyond its photo's edge
# lies in the gap (validity 0) and is still a target there, never in a neighbouring photo


def photo_sample(photos: list[Photo], rng: np.random.Generator, crop: int,
                 scale_jitter: float = 0.1) -> tuple[np.ndarray, dict]:
    """Up to 2x2 photos, ``PHOTO_GAP`` apart, in a ``crop`` x ``crop`` canvas (validity 0
    around and between them).

    The scale jitter stands for the photos' uncertain metres per pixel: a car drawn ``s`` times
    larger is labelled ``s`` times longer (what the grid says it is)."""
    canvas = np.zeros((crop, crop, 3), np.uint8)
    val = np.zeros((crop, crop), np.uint8)
    objs, ign = [], []
    s = float(rng.uniform(1 - scale_jitter, 1 + scale_jitter))
    ims = []
    for _ in range(4):
        ph = photos[int(rng.integers(len(photos)))]
        im = cv2.resize(ph.img, None, fx=s, fy=s, interpolation=cv2.INTER_LINEAR)
        b = ph.boxes.copy()  # cx, cy (cells), L, W (m), yaw, don't-care
        b[:, 0:4] *= s
        h, w = im.shape[:2]
        for _ in range(int(rng.integers(4))):  # 90 deg clockwise: (x, y) -> (h - y, x)
            im = cv2.rotate(im, cv2.ROTATE_90_CLOCKWISE)
            b[:, 0], b[:, 1] = h - b[:, 1], b[:, 0].copy()
            b[:, 4] = (b[:, 4] + 90.0) % 180.0
            h, w = w, h
        if rng.random() < 0.5:
            im = im[:, ::-1]
            b[:, 0] = w - b[:, 0]
            b[:, 4] = (-b[:, 4]) % 180.0
        ims.append((np.ascontiguousarray(im), b))
    g = PHOTO_GAP
    tw = max(ims[0][0].shape[1], ims[2][0].shape[1])
    th = max(ims[0][0].shape[0], ims[1][0].shape[0])
    full_w = tw + g + max(ims[1][0].shape[1], ims[3][0].shape[1])
    full_h = th + g + max(ims[2][0].shape[0], ims[3][0].shape[0])
    ox = int(rng.integers(-g // 2, max(1 - g // 2, crop - full_w + g // 2 + 1)))
    oy = int(rng.integers(-g // 2, max(1 - g // 2, crop - full_h + g // 2 + 1)))
    for i, (im, b) in enumerate(ims):
        px = ox + (tw + g if i % 2 else 0)
        py = oy + (th + g if i >= 2 else 0)
        h, w = im.shape[:2]
        # the part of the tile inside the canvas
        sx0, sy0 = max(0, -px), max(0, -py)
        sx1, sy1 = min(w, crop - px), min(h, crop - py)
        if sx1 <= sx0 or sy1 <= sy0:
            continue
        canvas[py + sy0:py + sy1, px + sx0:px + sx1] = im[sy0:sy1, sx0:sx1]
        val[py + sy0:py + sy1, px + sx0:px + sx1] = 1
        for cx, cy, L, W, yaw, dc in b:
            c2, r2 = cx + px, cy + py
            # a car whose centre is outside its tile's visible part beyond the photo's own
            # border is fine (gap); cut by the canvas instead: its label is lost
            inside_canvas = 0 <= c2 < crop and 0 <= r2 < crop
            shown = (sx0 - g / 2 <= cx < sx1 + g / 2) and (sy0 - g / 2 <= cy < sy1 + g / 2)
            cut_by_canvas = (cx < sx0 and sx0 > 0) or (cx >= sx1 and sx1 < w) or \
                (cy < sy0 and sy0 > 0) or (cy >= sy1 and sy1 < h)
            if dc or cut_by_canvas or not inside_canvas or not shown:
                ign.append([c2, r2, L, W])
            else:
                objs.append([c2, r2, L, W, yaw, CAR])
    zeros = np.zeros((crop, crop), np.float32)
    return (assemble(canvas, val, zeros, zeros, rng),
            {"objs": np.asarray(objs, np.float64).reshape(-1, 6),
             "ignore": np.asarray(ign, np.float64).reshape(-1, 4)})


# ------------------------------------------------------------------------------ appearance
def assemble(img: np.ndarray, val: np.ndarray, east: np.ndarray, north: np.ndarray,
              rng: np.random.Generator, extra: list[np.ndarray] | None = None) -> np.ndarray:
    img = appearance(img, val, rng)
    x = np.empty((IN_CH + len(extra or ()),) + img.shape[:2], np.float32)
    v = val.astype(np.float32)
    x[:3] = img.transpose(2, 0, 1).astype(np.float32) * (1.0 / 255.0) - 0.5
    x[:3] *= v[None]
    x[3], x[4], x[5] = east, north, v
    for i, e in enumerate(extra or ()):
        x[IN_CH + i] = e * v
    return x


def appearance(img: np.ndarray, val: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    f = img.astype(np.float32)
    gain = rng.uniform(0.55, 1.4)
    ch = rng.uniform(0.85, 1.15, 3)
    f = f * (gain * ch)[None, None, :]
    if rng.random() < 0.5:  # contrast about the mean
        m = f.mean(axis=(0, 1), keepdims=True)
        f = m + (f - m) * rng.uniform(0.6, 1.3)
    if rng.random() < 0.2:  # desaturate
        g = f.mean(axis=2, keepdims=True)
        f = g + (f - g) * rng.uniform(0.0, 0.6)
    f = np.clip(f, 0, 255)
    if rng.random() < 0.4:
        f = 255.0 * (f / 255.0) ** rng.uniform(0.7, 1.4)
    if rng.random() < 0.3:
        s = rng.uniform(0.3, 1.0)
        f = cv2.GaussianBlur(f, (0, 0), s)
    if rng.random() < 0.5:
        f = f + rng.normal(0, rng.uniform(1, 7), f.shape).astype(np.float32)
    out = np.clip(f, 0, 255).astype(np.uint8)
    if rng.random() < 0.4:
        q = int(rng.integers(35, 95))
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, q])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out


def targets_for(meta: dict, crop: int, cell_m: float) -> dict[str, np.ndarray]:
    return make_targets(meta["objs"], meta["ignore"], crop, cell_m)


class NoAug:
    """Stands in for the generator in ``samples.appearance``: no change (random() = 1)."""

    def random(self) -> float:
        return 1.0

    def uniform(self, a, b, size=None):
        return np.ones(size) if size is not None else 1.0


def match_centres(gt_xy: np.ndarray, det_xy: np.ndarray, gate: float):
    """Matched (gt index, detection index, distance) of centres within ``gate`` metres (one
    to one, nearest total)."""
    from scipy.optimize import linear_sum_assignment

    if not len(gt_xy) or not len(det_xy):
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    d = np.hypot(gt_xy[:, None, 0] - det_xy[None, :, 0], gt_xy[:, None, 1] - det_xy[None, :, 1])
    r, c = linear_sum_assignment(np.where(d <= gate, d, 1e6))
    ok = d[r, c] <= gate
    return r[ok], c[ok], d[r[ok], c[ok]]
