"""The comparison view: the same network on the fisheye image at half size (no road-plane grid).

Targets live in image pixels: the footprint centre projected through the camera, the long
axis as the image direction of the projected footprint axis; size stays in metres. Position
channels are the normalised image coordinates (u - cx) / f, (v - cy) / f (the lean is radial in
the image). Augmentation turns and mirrors the image about the principal point, which a
downward fisheye is nearly symmetric under. Decoding maps a peak back to the road through the
camera. Only ``rspu train --view fisheye`` uses this, to measure the grid against it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..geometry.camera import FisheyeCamera
from .samples import MIN_VISIBLE_PX, NoAug, assemble, match_centres

SCALE = 0.5


@dataclass
class FisheyeFrame:
    img: np.ndarray  # (S, S, 3) half-size frame
    valid: np.ndarray  # (S, S) uint8
    cam: FisheyeCamera
    objs: np.ndarray  # (N, 8): u, v (half-size px, continuous), L, W, image axis angle (deg,
    #                    clockwise from image up), cls, metres per half-size px there, visible px
    enu: np.ndarray  # (N, 2) true footprint centres (validation)


def _image_geometry(cam: FisheyeCamera, o: np.ndarray) -> np.ndarray:
    """Per object (ENU x, y, L, W, heading, cls, H, vis) -> u, v, image angle, m per px."""
    x, y, hd = o[:, 0], o[:, 1], np.radians(o[:, 4])
    ax = np.stack([np.sin(hd), np.cos(hd)], 1)
    c = cam.world_to_pixel(np.c_[x, y, np.zeros(len(x))])
    f = cam.world_to_pixel(np.c_[x + 0.5 * ax[:, 0], y + 0.5 * ax[:, 1], np.zeros(len(x))])
    d = f - c
    ang = np.degrees(np.arctan2(d[:, 0], -d[:, 1]))  # clockwise from image up
    mpp = 0.5 / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-6)  # metres per full-size pixel
    return np.c_[(c + 0.5) * SCALE, ang, mpp / SCALE]


def load_fisheye_frames(site_dirs: list[Path]) -> list[FisheyeFrame]:
    from .data import load_site, site_camera

    out = []
    for d in site_dirs:
        meta = load_site(d)
        cam = site_camera(meta)
        s = int(round(cam.width * SCALE))
        circle = np.isfinite(cam.ground_map[..., 0]).astype(np.uint8)
        valid = cv2.resize(circle, (s, s), interpolation=cv2.INTER_NEAREST)
        for fr in meta["frames"]:
            frame = cv2.imread(str(d / fr["file"]), cv2.IMREAD_COLOR)
            img = cv2.resize(frame, (s, s), interpolation=cv2.INTER_AREA)
            o = np.asarray(fr["objects"], np.float64).reshape(-1, 8)
            g = _image_geometry(cam, o) if len(o) else np.zeros((0, 4))
            objs = np.c_[g[:, 0], g[:, 1], o[:, 2], o[:, 3], g[:, 2], o[:, 5], g[:, 3], o[:, 7]]
            out.append(FisheyeFrame(img, valid, cam, objs.reshape(-1, 8), o[:, :2].copy()))
    return out


def _pos(cam: FisheyeCamera, s: int) -> tuple[np.ndarray, np.ndarray]:
    cx, cy, f = cam.K[0, 2], cam.K[1, 2], cam.K[0, 0]
    g = (np.arange(s) + 0.5) / SCALE - 0.5
    return ((g[None, :] - cx) / f).repeat(s, 0), ((g[:, None] - cy) / f).repeat(s, 1)


def fisheye_sample(fr: FisheyeFrame, rng: np.random.Generator, crop: int) -> tuple[np.ndarray, dict]:
    s = fr.img.shape[0]
    ang, flip = float(rng.uniform(0, 360)), bool(rng.random() < 0.5)
    c0 = np.array([(fr.cam.K[0, 2] + 0.5) * SCALE, (fr.cam.K[1, 2] + 0.5) * SCALE])
    o = fr.objs.copy()
    if flip:
        o[:, 0] = 2 * c0[0] - o[:, 0]
        o[:, 4] = -o[:, 4]
    a = math.radians(ang)  # CCW on screen
    ca, sa = math.cos(a), math.sin(a)
    du, dv = o[:, 0] - c0[0], o[:, 1] - c0[1]
    o[:, 0] = c0[0] + du * ca + dv * sa
    o[:, 1] = c0[1] - du * sa + dv * ca
    o[:, 4] = (o[:, 4] - ang) % 360.0
    if len(o) and rng.random() < 0.8:
        k = int(rng.integers(len(o)))
        cx, cy = o[k, 0] + rng.uniform(-0.35, 0.35) * crop, o[k, 1] + rng.uniform(-0.35, 0.35) * crop
    else:
        cx, cy = rng.uniform(0, s, 2)
    x0 = int(np.clip(round(cx - crop / 2), 0, s - crop))
    y0 = int(np.clip(round(cy - crop / 2), 0, s - crop))
    pc = c0 - 0.5
    M = cv2.getRotationMatrix2D((float(pc[0]), float(pc[1])), ang, 1.0)
    if flip:
        M = M @ np.array([[-1.0, 0.0, 2 * pc[0]], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    M[:, 2] -= (x0, y0)
    img = cv2.warpAffine(fr.img, M, (crop, crop), flags=cv2.INTER_LINEAR)
    val = cv2.warpAffine(fr.valid, M, (crop, crop), flags=cv2.INTER_NEAREST)
    pu, pv = _pos(fr.cam, s)  # rotation about the principal point: same channels
    pu, pv = pu[y0:y0 + crop, x0:x0 + crop], pv[y0:y0 + crop, x0:x0 + crop]
    cc, rr = o[:, 0] - x0, o[:, 1] - y0
    inside = (cc >= 0) & (cc < crop) & (rr >= 0) & (rr < crop)
    seen = o[:, 7] >= MIN_VISIBLE_PX
    objs = np.c_[cc, rr, o[:, 2], o[:, 3], o[:, 4], o[:, 5], o[:, 6]][inside & seen]
    ign = np.c_[cc, rr, o[:, 2], o[:, 3]][inside & ~seen]
    return assemble(img, val, pu, pv, rng), {"objs": objs, "ignore": ign}


def validate_fisheye(model, frames: list[FisheyeFrame], threshold: float = 0.3,
                     range_m: float = 60.0) -> dict:
    """The grid validation's numbers (centre within 1.0 / 0.5 m on the road) for the fisheye
    view."""
    import torch

    from ..detector.decode import decode

    model.eval()
    tp = fp = fn = tp05 = 0
    errs: list[float] = []
    with torch.no_grad():
        for fr in frames:
            s = fr.img.shape[0]
            x = assemble(fr.img, fr.valid, *_pos(fr.cam, s), NoAug())
            out = model(torch.from_numpy(x)[None])[0].numpy()
            b = decode(out, threshold)
            uv = np.c_[b.col, b.row] / SCALE - 0.5
            g = fr.cam.pixel_to_ground(uv)[:, :2] if len(uv) else np.zeros((0, 2))
            det = g[np.isfinite(g).all(1)]
            P = fr.cam.pole_foot
            det = det[np.hypot(det[:, 0] - P[0], det[:, 1] - P[1]) <= range_m + 1.0]
            r = np.hypot(fr.enu[:, 0] - P[0], fr.enu[:, 1] - P[1])
            care = (r <= range_m) & (fr.objs[:, 7] >= MIN_VISIBLE_PX)
            dont = ~care & (r <= range_m + 3.0)
            gi, di, dd = match_centres(fr.enu[care], det, 1.0)
            left = np.setdiff1d(np.arange(len(det)), di)
            _, dj, _ = match_centres(fr.enu[dont], det[left], 1.0)
            far = np.hypot(det[left, 0] - P[0], det[left, 1] - P[1]) > range_m
            fp += len(left) - len(dj) - int(far.sum())
            tp += len(gi)
            fn += int(care.sum()) - len(gi)
            tp05 += int(np.sum(dd <= 0.5))
            errs.extend(dd.tolist())
    return {"recall": tp / max(tp + fn, 1), "precision": tp / max(tp + fp, 1),
            "recall_0.5m": tp05 / max(tp + fn, 1),
            "err_mean_m": float(np.mean(errs)) if errs else float("nan"),
            "err_p95_m": float(np.percentile(errs, 95)) if errs else float("nan"),
            "gt": tp + fn, "per_class_recall": {}}
