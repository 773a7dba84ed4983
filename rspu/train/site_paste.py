"""Training frames of one real site: rendered vehicles pasted onto the site's own empty road.

A unit knows its camera (the site config) and has hours of its own video, but no labels. The
empty road comes from that video (a temporal median, ``rspu.offline.site_background``); the
vehicles come from the simulator's renderer, drawn *through the site's own camera* (so their
lean, size and occlusion are the camera's) at places and headings where the site's traffic
actually drives (points of the contour path's long, moving tracks on the same video). Each
vehicle's pixels replace the median's; around them the road is darkened by the render's own
shadow and contact shade (the ratio of the render with and without the vehicles, both drawn
with the same sensor noise, so the ratio is exactly 1 wherever nothing was cast). The truth is
the renderer's: each pasted vehicle's footprint, class and visible pixels.

Only numpy/OpenCV and the simulator: no PyTorch here (a test runs it without).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..detector.grid import RoadGrid
from ..detector.layout import CLASSES
from ..geometry.camera import FisheyeCamera
from .samples import SimFrame

SHADOW_MIN = 0.25  # the darkest a cast shadow may make the real road
GAIN_SIGMA_PX = 25.0  # the scale of the site's light that a pasted vehicle takes on


@dataclass(frozen=True)
class Placement:
    """Where the site's traffic drives: ENU points (m) and compass headings (deg) of moving
    vehicles, and which of them belonged to stopped ones (queues)."""

    xy: np.ndarray  # (N, 2)
    heading_deg: np.ndarray  # (N,) clockwise from north
    stopped: np.ndarray  # (N,) bool

    def __len__(self) -> int:
        return len(self.xy)


@dataclass
class Painter:
    """One renderer drawing through the site's camera, with a pool of vehicles (classes,
    sizes, colours, looks) from a random site's traffic."""

    renderer: object
    pool: dict  # field -> array, one row per vehicle (unique ids)
    shadow_shift: np.ndarray


def make_painter(cam: FisheyeCamera, seed: int, car_bank=None, pool_s: float = 240.0,
                 crop_frac: float | None = None) -> Painter:
    """A renderer of the random preset ``seed`` (its sun, light, vehicle mix and looks; no
    trees: the site's own trees are in its median) drawing through ``cam``, and the vehicles
    its traffic produces over ``pool_s`` seconds. ``crop_frac``: the share of cars wearing a
    real drone photo (the rest of the vehicles lofted models, no plain boxes) instead of the
    preset's own mix of looks."""
    from ..sim import presets
    from ..sim.render import Renderer, camera_theta
    from ..sim.scene import Traffic

    p = presets.resolve("random", seed)
    # the site's lens disc is the image circle (the median is black beyond it anyway)
    theta = camera_theta(cam)
    p = replace(p, trees=0, fov_deg=float(min(2 * math.degrees(np.nanmax(theta)), 230.0)))
    if crop_frac is not None and car_bank is not None:
        p = replace(p, crop_frac=float(crop_frac), model_frac=1.0 - float(crop_frac))
    ss = np.random.SeedSequence([seed, 0xAD])
    r_traffic, r_render = (np.random.default_rng(s) for s in ss.spawn(2))
    traffic = Traffic(p, r_traffic)
    ren = Renderer(p, cam, traffic.geo, r_render, 60.0, look_seed=seed, car_bank=car_bank)
    pool: dict[str, list] = {}
    seen: set[int] = set()
    dt = 1.0 / p.fps
    traffic.run_until(0.0, dt)
    t = 0.0
    while t < pool_s:
        for _ in range(int(10.0 / dt)):
            traffic.step(dt)
        t += 10.0
        snap = traffic.snapshot()
        for i, vid in enumerate(snap["id"]):
            if int(vid) in seen:
                continue
            seen.add(int(vid))
            for k, v in snap.items():
                pool.setdefault(k, []).append(v[i])
    if not pool:
        raise ValueError(f"random site {seed}: its traffic made no vehicles")
    arr = {k: np.asarray(v) for k, v in pool.items()}
    return Painter(ren, arr, ren.shadow_shift)


def place(painter: Painter, where: Placement, rng: np.random.Generator, n: int,
          along_m: float = 6.0) -> dict:
    """A snapshot of ``n`` vehicles of the pool at points of ``where`` (moved up to
    ``along_m`` along their heading, 0.4 m across), none overlapping another."""
    from ..sim.scene import box_corners

    pool = painter.pool
    m = len(pool["id"])
    order = rng.permutation(m)[:min(n * 2, m)]
    chosen: list[int] = []
    xs, ys, hs = [], [], []
    polys: list[np.ndarray] = []
    for j in order:
        if len(chosen) >= n:
            break
        k = int(rng.integers(len(where)))
        hd = math.radians(90.0 - float(where.heading_deg[k]) + rng.normal(0, 4.0))
        s = 0.0 if where.stopped[k] else rng.uniform(-along_m, along_m)
        c = rng.normal(0, 0.4)
        x = where.xy[k, 0] + s * math.cos(hd) - c * math.sin(hd)
        y = where.xy[k, 1] + s * math.sin(hd) + c * math.cos(hd)
        poly = box_corners(x, y, hd, pool["L"][j] + 0.6, pool["Wd"][j] + 0.4)[0]
        if any(_intersects(poly, q) for q in polys):
            continue
        polys.append(poly)
        chosen.append(int(j))
        xs.append(x)
        ys.append(y)
        hs.append(hd)
    idx = np.asarray(chosen, int)
    snap = {k: v[idx].copy() for k, v in pool.items()}
    snap["x"], snap["y"], snap["hdg"] = np.asarray(xs), np.asarray(ys), np.asarray(hs)
    return snap


def _intersects(a: np.ndarray, b: np.ndarray) -> bool:
    """Convex quadrilaterals overlap (separating axis)."""
    for poly in (a, b):
        for e in range(4):
            ax = poly[(e + 1) % 4] - poly[e]
            nrm = np.array([-ax[1], ax[0]])
            pa, pb = a @ nrm, b @ nrm
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def composite(painter: Painter, snap: dict, background: np.ndarray, t: float,
              noise_seed: int) -> tuple[np.ndarray, np.ndarray, dict[int, int], set]:
    """The site's median with the snapshot's vehicles pasted in: (image, vehicle id buffer,
    visible pixels per id, ids in the image)."""
    ren = painter.renderer
    full, ids, vis, inim = ren.render(snap, t, noise_rng=np.random.default_rng(noise_seed))
    empty = ren.render({k: v[:0] for k, v in snap.items()}, t,
                       noise_rng=np.random.default_rng(noise_seed))[0]
    f = full.astype(np.float32)
    # shadow and contact shade: how much darker the render's road got (grey, so no colour of a
    # body blurred across its edge comes along)
    ratio = (cv2.cvtColor(full, cv2.COLOR_BGR2GRAY).astype(np.float32) + 4.0) / \
        (cv2.cvtColor(empty, cv2.COLOR_BGR2GRAY).astype(np.float32) + 4.0)
    ratio = np.clip(ratio, SHADOW_MIN, 1.0)
    # the site's light on the vehicles: the real road's brightness over the render's, smooth
    gm = cv2.GaussianBlur(cv2.cvtColor(background, cv2.COLOR_BGR2GRAY).astype(np.float32),
                          (0, 0), GAIN_SIGMA_PX)
    ge = cv2.GaussianBlur(cv2.cvtColor(empty, cv2.COLOR_BGR2GRAY).astype(np.float32),
                          (0, 0), GAIN_SIGMA_PX)
    gain = np.clip((gm + 8.0) / (ge + 8.0), 0.5, 1.8)
    veh = (ids > 0).astype(np.float32)
    alpha = cv2.GaussianBlur(veh, (3, 3), 0.7)  # the renderer's own lens blur at the edge
    alpha = np.maximum(alpha, veh)[..., None]
    road = background.astype(np.float32) * ratio[..., None]
    out = alpha * (f * gain[..., None]) + (1.0 - alpha) * road
    return np.clip(out, 0, 255).astype(np.uint8), ids, vis, inim


def objects(snap: dict, vis: dict[int, int], inim: set, pole: np.ndarray) -> np.ndarray:
    """The pasted vehicles in the image as the training frames' rows (``data.OBJ_FIELDS``:
    east, north from the pole foot, length, width, compass heading, class, height, visible)."""
    rows = []
    for i, vid in enumerate(snap["id"]):
        if int(vid) not in inim:
            continue
        hd = (90.0 - math.degrees(float(snap["hdg"][i]))) % 360.0
        rows.append([snap["x"][i] - pole[0], snap["y"][i] - pole[1], snap["L"][i],
                     snap["Wd"][i], hd, int(snap["cls"][i]), snap["H"][i],
                     vis.get(int(vid), 0)])
    return np.asarray(rows, np.float64).reshape(-1, 8)


def site_frames(cam: FisheyeCamera, background: np.ndarray, where: Placement, n_frames: int,
                seed: int, grid_size: int, cell_m: float, plane_m: float = 0.0,
                painters: int = 4, per_frame: tuple[int, int] = (6, 26), car_bank=None,
                progress=None, keep_fisheye: bool = False, crop_frac: float | None = None
                ) -> list:
    """``n_frames`` pasted frames on the network's grid (SimFrame), drawn by ``painters``
    renderers of random presets ``seed * 100 + 5000 + k`` (their suns and vehicle mixes).
    With ``keep_fisheye`` each item is (SimFrame, fisheye image, id buffer)."""
    if not len(where):
        raise ValueError("no place to put vehicles (no moving vehicle was tracked)")
    grid = RoadGrid(grid_size, cell_m, cam, plane_m=plane_m)
    valid = grid.valid.astype(np.uint8)
    pole = cam.pole_foot.astype(np.float64)
    ps = [make_painter(cam, 5000 + seed * 100 + k, car_bank, crop_frac=crop_frac)
          for k in range(painters)]
    rng = np.random.default_rng([seed, 0x5A7E])
    out = []
    for k in range(n_frames):
        pt = ps[k % len(ps)]
        n = int(rng.integers(per_frame[0], per_frame[1] + 1))
        snap = place(pt, where, rng, n)
        t = float(rng.uniform(0, 60.0))
        img, ids, vis, inim = composite(pt, snap, background, t, int(rng.integers(1 << 31)))
        fr = SimFrame(grid.resample(img), valid, grid.Hc, objects(snap, vis, inim, pole), site=0)
        out.append((fr, img, ids) if keep_fisheye else fr)
        if progress is not None:
            progress.update(1, f"{len(fr.objs)} vehicles")
    return out


def placement_from_tracks(tracks: list[dict], min_hits: int = 8, min_speed: float = 1.0
                          ) -> Placement:
    """Points of long tracks (``min_hits`` detections): moving ones (their heading is their
    motion) and, if a track was stopped, where it stood with the heading it had arrived with.
    ``tracks``: per reported track per frame, {"id", "x", "y", "heading_deg", "speed_mps",
    "hits", "stopped"}."""
    by: dict[int, list[dict]] = {}
    for t in tracks:
        by.setdefault(int(t["id"]), []).append(t)
    xy, hd, st = [], [], []
    for rows in by.values():
        if max(r["hits"] for r in rows) < min_hits:
            continue
        if not any(r["speed_mps"] >= min_speed for r in rows):
            continue  # never moved: a parked car or a false blob, no heading to trust
        last = None
        for r in rows:
            if r["speed_mps"] >= min_speed:
                last = r["heading_deg"]
                xy.append((r["x"], r["y"]))
                hd.append(r["heading_deg"])
                st.append(False)
            elif r["stopped"] and last is not None:
                xy.append((r["x"], r["y"]))
                hd.append(last)
                st.append(True)
    return Placement(np.asarray(xy, np.float64).reshape(-1, 2), np.asarray(hd, np.float64),
                     np.asarray(st, bool))


def class_counts(frames: list) -> dict[str, int]:
    c = {k: 0 for k in CLASSES}
    for fr in frames:
        fr = fr[0] if isinstance(fr, tuple) else fr
        for k in fr.objs[:, 5].astype(int):
            c[CLASSES[k]] += 1
    return c
