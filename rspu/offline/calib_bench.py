"""Self-calibration measured on rendered random sites with known truth (``rspu calib-bench
--mode auto``).

For each seed: render (or reuse) ``rspu simulate --preset random --seed N``, run ``calibrate
auto`` on its video exactly as the command does, and compare with the renderer's camera:
height, tilt and f errors, and the position error of road points at 10/30/50 m from the pole
(pushed through the true camera to pixels and back through the estimate; the estimate's yaw is
aligned to the truth first, as ``--bearing`` would). The GCP calibration on the same site (10
GCPs with 1 px noise on the intersection layout, the true intrinsics as a checkerboard would
give them) is measured the same way for comparison.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from ..calib import pose, synth
from ..geometry.camera import FisheyeCamera

RANGES = (10.0, 30.0, 50.0)


def ring_errors(true_cam: FisheyeCamera, est_cam: FisheyeCamera, align_yaw: bool = True,
                n_dir: int = 72) -> tuple[dict[float, float], float]:
    """Mean horizontal error at each range (m) and the yaw (deg) that aligned the estimate.

    Both cameras' road frames are taken relative to their pole foot; the estimate's frame is
    turned about it by the yaw that best fits all rings (least squares), when ``align_yaw``."""
    a = np.linspace(0, 2 * math.pi, n_dir, endpoint=False)
    foot_t, foot_e = true_cam.pole_foot, est_cam.pole_foot
    P, G = [], []
    for r in RANGES:
        Pr = np.c_[foot_t[0] + r * np.cos(a), foot_t[1] + r * np.sin(a), np.zeros(n_dir)]
        uv = true_cam.world_to_pixel(Pr)
        ok = np.all((uv >= 0) & (uv < [true_cam.width, true_cam.height]), axis=1)
        g = np.full((n_dir, 2), np.nan)
        g[ok] = est_cam.pixel_to_ground(uv[ok], 0.0)[:, :2]
        P.append(Pr[:, :2] - foot_t)
        G.append(g - foot_e)
    Pa, Ga = np.concatenate(P), np.concatenate(G)
    ok = np.isfinite(Ga).all(axis=1)
    yaw = 0.0
    if align_yaw and ok.sum() >= 3:
        # rotation taking G onto P (2-D Procrustes, no scale)
        H = Ga[ok].T @ Pa[ok]
        yaw = math.atan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
    c, s = math.cos(yaw), math.sin(yaw)
    Rm = np.array([[c, -s], [s, c]])
    out = {}
    for r, Pr, g in zip(RANGES, P, G):
        gg = g @ Rm.T
        e = np.hypot(*(gg - Pr).T)
        e = e[np.isfinite(e)]
        out[r] = float(np.mean(e)) if len(e) else float("nan")
    return out, math.degrees(yaw)


def gcp_errors(true_cam: FisheyeCamera, seed: int, n: int = 10) -> dict[float, float]:
    """The GCP path on the same camera: 10 GCPs (1 px noise), true intrinsics, solve_pose."""
    rng = np.random.default_rng(10_000 + seed)
    cam, P, uv = synth.make_gcp_case(rng, n, cam=true_cam)
    r = pose.solve_pose(cam.K, cam.D, P, uv, cam.width, cam.height)
    e, _ = ring_errors(true_cam, r.camera, align_yaw=False)
    return e


def run(seeds: list[int], seconds: float, root: Path, quiet: bool = False,
        json_path: str | None = None, max_frames: int = 0) -> list[dict]:
    from .. import config
    from ..sim import cache
    from ..calib.auto import DEFAULT_MAX_FRAMES
    from .selfcal import run as auto_run

    rows = []
    for seed in seeds:
        d = cache.scene("random", seconds, seed, root=root, announce="calib-bench")
        cfg = config.load(d / "site.toml", site=False)
        true_cam = FisheyeCamera.from_config(cfg.camera)
        t0 = time.perf_counter()
        res = auto_run(str(d / "video.mp4"), max_frames=max_frames or DEFAULT_MAX_FRAMES,
                       progress=False, log=(lambda *_: None) if quiet else print)
        dt = time.perf_counter() - t0
        est = res.estimate
        cam = est.camera()
        pe, yaw = ring_errors(true_cam, cam)
        ge = gcp_errors(true_cam, seed)
        row = {"seed": seed, "h_true": true_cam.height_m, "h_est": est.height_m,
               "h_err_pct": 100 * (est.height_m - true_cam.height_m) / true_cam.height_m,
               "h_sigma_pct": 100 * est.sigma["height_m"] / est.height_m,
               "h_cars": est.stats.get("height_from_cars_m"), "h_lanes": est.stats.get("height_from_lanes_m"),
               "tilt_true": true_cam.tilt_deg, "tilt_est": est.tilt_deg,
               "tilt_err_deg": _axis_angle_deg(true_cam, cam, yaw),
               "f_true": float(true_cam.K[0, 0]), "f_est": est.f_px,
               "f_err_pct": 100 * (est.f_px - true_cam.K[0, 0]) / true_cam.K[0, 0],
               "pos_err_m": {str(int(k)): v for k, v in pe.items()},
               "pos_sigma_m": {str(int(k)): v for k, v in est.position_sigma.items()},
               "gcp_pos_err_m": {str(int(k)): v for k, v in ge.items()},
               "seconds": dt, "frames": res.observations.frames_used,
               "tracks": est.stats.get("tracks"), "car_sightings": est.stats.get("car_sightings")}
        rows.append(row)
        if not quiet:
            print(_row_line(row), flush=True)
    print_table(rows)
    if json_path:
        from ..io.images import write_text_atomic
        write_text_atomic(json_path, json.dumps(rows, indent=1))
    return rows


def _axis_angle_deg(true_cam: FisheyeCamera, est_cam: FisheyeCamera, yaw_deg: float) -> float:
    """Angle between the optical axes (in the world, after the yaw alignment)."""
    a_t = true_cam.R.T @ np.array([0.0, 0.0, 1.0])
    a_e = est_cam.R.T @ np.array([0.0, 0.0, 1.0])
    y = math.radians(yaw_deg)
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    a_e = Rz @ a_e
    return float(math.degrees(math.acos(np.clip(a_t @ a_e, -1, 1))))


def _row_line(r: dict) -> str:
    pe, ge = r["pos_err_m"], r["gcp_pos_err_m"]
    return (f"seed {r['seed']}: height {r['h_est']:.2f} m (true {r['h_true']:.2f}, "
            f"{r['h_err_pct']:+.1f} %, sigma {r['h_sigma_pct']:.1f} %), tilt {r['tilt_est']:.2f} deg "
            f"(true {r['tilt_true']:.2f}, axis error {r['tilt_err_deg']:.2f}), f {r['f_est']:.1f} px "
            f"({r['f_err_pct']:+.1f} %); position error 10/30/50 m: "
            f"{pe['10']:.2f}/{pe['30']:.2f}/{pe['50']:.2f} m (GCP {ge['10']:.2f}/{ge['30']:.2f}/"
            f"{ge['50']:.2f}); {r['seconds']:.0f} s")


def print_table(rows: list[dict]) -> None:
    if not rows:
        return
    hdr = ("| seed | height err % | tilt err deg | f err % | pos 10 m | pos 30 m | pos 50 m | "
           "GCP 10 m | GCP 30 m | GCP 50 m | predicted 30 m (1 sigma) |")
    print()
    print(hdr)
    print("|" + "---|" * 11)
    for r in rows:
        pe, ge, ps = r["pos_err_m"], r["gcp_pos_err_m"], r["pos_sigma_m"]
        print(f"| {r['seed']} | {r['h_err_pct']:+.2f} | {r['tilt_err_deg']:.2f} | {r['f_err_pct']:+.2f} "
              f"| {pe['10']:.2f} | {pe['30']:.2f} | {pe['50']:.2f} | {ge['10']:.2f} | {ge['30']:.2f} "
              f"| {ge['50']:.2f} | {ps.get('30', float('nan')):.2f} |")

    def med(key, sub=None):
        v = [(r[key][sub] if sub else r[key]) for r in rows]
        return float(np.median(np.abs(v)))
    print(f"| median abs | {med('h_err_pct'):.2f} | {med('tilt_err_deg'):.2f} | {med('f_err_pct'):.2f} "
          f"| {med('pos_err_m', '10'):.2f} | {med('pos_err_m', '30'):.2f} | {med('pos_err_m', '50'):.2f} "
          f"| {med('gcp_pos_err_m', '10'):.2f} | {med('gcp_pos_err_m', '30'):.2f} "
          f"| {med('gcp_pos_err_m', '50'):.2f} | {med('pos_sigma_m', '30'):.2f} |")
    print(f"\n{len(rows)} random sites (seeds {', '.join(str(r['seed']) for r in rows)}); position "
          "error = mean over road points on a ring at that range, the estimate's yaw aligned "
          "(as --bearing gives it); GCP = 10 GCPs at 1 px with the true intrinsics")
