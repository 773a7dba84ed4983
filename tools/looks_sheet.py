"""Contact sheet: rendered vehicles (box, model, real crop) next to real drone cars, all resampled
onto the road plane at the same scale.

    python tools/looks_sheet.py --drone ../shared/data/drone-nadir-cars --out sheet.png

Each rendered vehicle stands at a different distance from the pole (where its roof leans more)
and is cut out of a real fisheye frame of the renderer, then resampled to the road plane with
the vehicle's heading horizontal: what a road-plane detector sees. The last rows are real cars
of the drone photos' training groups at the same scale. Two scales: a detail scale and the
detector's (``--m-per-px``). The sheet holds drone pixels: keep it out of the repository.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np

from rspu.sim import drone, export, presets
from rspu.sim.scene import CLASSES
from rspu.sim.vehicles import real_colour

PATCH_M = (7.5, 4.5)  # road-plane patch around each vehicle (along, across its heading)


def scene_snap(cam_centre: np.ndarray, n: int, rng: np.random.Generator) -> dict:
    """n cars (and a van) at 1.5..14 m from the pole foot (a drone photo has no lean: compare
    where the roof leans little), any heading, real paint."""
    d = np.linspace(1.5, 14.0, n)
    ang = rng.uniform(0, 2 * np.pi) + np.arange(n) * 2.39996  # golden angle: spread out
    cls = np.array([CLASSES.index("van") if k == n - 1 else 0 for k in range(n)])
    L = np.where(cls == 0, rng.uniform(4.3, 4.8, n), 5.2)
    W = np.where(cls == 0, rng.uniform(1.75, 1.85, n), 2.0)
    H = np.where(cls == 0, rng.uniform(1.42, 1.6, n), 2.2)
    cols = np.array([real_colour(rng) for _ in range(n)], np.uint8)
    return {"id": np.arange(1, n + 1), "cls": cls, "x": cam_centre[0] + d * np.cos(ang),
            "y": cam_centre[1] + d * np.sin(ang), "hdg": rng.uniform(-np.pi, np.pi, n),
            "L": L, "Wd": W, "H": H, "v": np.zeros(n), "stopped": np.zeros(n), "colour": cols}


def road_patch(frame: np.ndarray, cam, x: float, y: float, hdg: float, res: float) -> np.ndarray:
    """Road-plane resampling around (x, y), the heading along +u."""
    nu, nv = int(round(PATCH_M[0] / res)), int(round(PATCH_M[1] / res))
    a = (np.arange(nu) + 0.5) * res - PATCH_M[0] / 2
    b = PATCH_M[1] / 2 - (np.arange(nv) + 0.5) * res
    A, B = np.meshgrid(a, b)
    c, s = math.cos(hdg), math.sin(hdg)
    wx, wy = x + c * A - s * B, y + s * A + c * B
    uv = cam.world_to_pixel(np.column_stack([wx.ravel(), wy.ravel(), np.zeros(wx.size)]))
    mx = uv[:, 0].reshape(nv, nu).astype(np.float32)
    my = uv[:, 1].reshape(nv, nu).astype(np.float32)
    return cv2.remap(frame, mx, my, cv2.INTER_LINEAR)


def road_patch_at(frame, cam, x, y, hdg, res) -> np.ndarray:
    """Sampled fine, then area-averaged down to ``res`` (remap alone would alias)."""
    fine = road_patch(frame, cam, x, y, hdg, min(res, 0.05))
    if res <= 0.05:
        return fine
    size = (int(round(PATCH_M[0] / res)), int(round(PATCH_M[1] / res)))
    return cv2.resize(fine, size, interpolation=cv2.INTER_AREA)


def drone_patches(root: Path, n: int, res: float, rng: np.random.Generator) -> list[np.ndarray]:
    out = []
    samples = list(drone.training_samples(root))
    while len(out) < n:
        name, img, fps = samples[int(rng.integers(len(samples)))]
        whole = [f for f in fps if not f.partial]
        if not whole:
            continue
        f = whole[int(rng.integers(len(whole)))]
        k = drone.M_PER_PX
        nu, nv = int(PATCH_M[0] / k), int(PATCH_M[1] / k)
        rot = img if f.yaw_deg == 0 else cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE)
        u, v = (f.u, f.v) if f.yaw_deg == 0 else (img.shape[0] - 1 - f.v, f.u)
        M = np.float32([[1, 0, nu / 2 - u], [0, 1, nv / 2 - v]])
        p = cv2.warpAffine(rot, M, (nu, nv), borderMode=cv2.BORDER_REFLECT)
        out.append(cv2.resize(p, (int(round(PATCH_M[0] / res)), int(round(PATCH_M[1] / res))),
                              interpolation=cv2.INTER_AREA))
    return out


def label(img: np.ndarray, text: str) -> np.ndarray:
    img = img.copy()
    cv2.putText(img, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 255, 255), 1, cv2.LINE_AA)
    return img


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drone", required=True, help="the drone set (training groups are used)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=8, help="vehicles per row")
    ap.add_argument("--m-per-px", type=float, default=0.3, help="detector scale")
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--preset", default="default")
    a = ap.parse_args()
    bank = drone.CarBank(a.drone)
    rows: dict[float, list[np.ndarray]] = {0.06: [], a.m_per_px: []}
    looks = [("box", {"model_frac": 0.0, "crop_frac": 0.0}),
             ("model", {"model_frac": 1.0, "crop_frac": 0.0}),
             ("crop", {"model_frac": 0.0, "crop_frac": 1.0})]
    base = dataclasses.replace(presets.resolve(a.preset, a.seed), trees=0, cloud_cover=0.0,
                               warmup_s=0.0)
    snap = None
    for name, kw in looks:
        sim = export.Simulation(dataclasses.replace(base, **kw), a.seed, 0.1, car_bank=bank)
        if snap is None:
            snap = scene_snap(sim.cam.centre, a.n, np.random.default_rng(a.seed))
        frame, *_ = sim.renderer.render(snap, 0.0)
        for res in rows:
            ps = [road_patch_at(frame, sim.cam, snap["x"][i], snap["y"][i], snap["hdg"][i], res)
                  for i in range(a.n)]
            rows[res].append((name, ps))
    for res in rows:
        for r in range(2):
            ps = drone_patches(Path(a.drone), a.n, res, np.random.default_rng(a.seed + 17 * r))
            rows[res].append(("real", ps))
    blocks = []
    for res, rr in rows.items():
        up = max(1, int(round(res / 0.06)))  # same tile size at both scales
        tiles = []
        for name, ps in rr:
            t = np.hstack([cv2.resize(p, None, fx=up, fy=up, interpolation=cv2.INTER_NEAREST)
                           for p in ps])
            tiles.append(label(t, f"{name} {res:.2f} m/px"))
        blocks.append(np.vstack(tiles))
    w = max(b.shape[1] for b in blocks)
    blocks = [cv2.copyMakeBorder(b, 0, 6, 0, w - b.shape[1], cv2.BORDER_CONSTANT) for b in blocks]
    cv2.imwrite(a.out, np.vstack(blocks))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
