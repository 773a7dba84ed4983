"""The two-point geo anchor measured on random sites with known truth (``rspu calib-bench
--mode anchor``).

For each seed the random preset's camera (the renderer's exact one, no render needed) is put in a
local frame turned by a known bearing, as ``calibrate auto`` leaves it; pairs of road points a
given distance apart (midpoint 5-30 m from the pole, any direction, both visible) are projected
to pixels through the true camera, the pixels get ``px`` noise and the map points ``map_m``
noise (per axis, Gaussian), and ``rspu.calib.anchor.fit_anchor`` fits them with the same error
model. Reported: the bearing and pole-foot errors (median, p90), the predicted 1 sigma, and the
RMS of error / predicted sigma (1 = the uncertainty is honest).

``--calibrated DIR``: the same with the camera ``calibrate auto`` estimated for the seed
(``DIR/auto-SEED.toml``): the errors then include the calibration's own (its yaw aligned to the
truth by the ring fit of ``calib-bench --mode auto``); refusals of the height check are counted.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..calib import anchor
from ..geometry.camera import FisheyeCamera
from ..geometry.geo import LocalFrame

LAT0, LON0 = 42.2294, -83.7390  # where the simulated poles stand (any place would do)


def true_camera(seed: int) -> FisheyeCamera:
    from ..sim import presets
    from ..sim.export import site_config

    return FisheyeCamera.from_config(site_config(presets.random_preset(seed), "bench").camera)


def local_camera(cam: FisheyeCamera, bearing_deg: float) -> FisheyeCamera:
    """``cam`` in a frame at its pole foot whose north is turned ``bearing_deg`` anticlockwise
    (so the anchor must find ``bearing_deg``)."""
    Q = np.eye(3)
    Q[:2, :2] = anchor.rb(math.radians(bearing_deg))
    R = cam.R @ Q
    C = np.array([0.0, 0.0, cam.height_m])
    return FisheyeCamera(cam.K, cam.D, R, -R @ C, cam.width, cam.height)


def _pair(rng, cam: FisheyeCamera, spacing: float, n_try: int = 200):
    foot = cam.pole_foot
    for _ in range(n_try):
        r, a, b = rng.uniform(5, 30), rng.uniform(0, 2 * math.pi), rng.uniform(0, 2 * math.pi)
        mid = foot + r * np.array([math.cos(a), math.sin(a)])
        P = np.array([mid + spacing / 2 * np.array([math.cos(b), math.sin(b)]),
                      mid - spacing / 2 * np.array([math.cos(b), math.sin(b)])])
        uv = cam.world_to_pixel(np.c_[P, np.zeros(2)])
        if not np.all((uv > 5) & (uv < [cam.width - 5, cam.height - 5])):
            continue
        if np.max(np.hypot(*(P - foot).T)) > 45:
            continue
        return P, uv
    raise RuntimeError("no visible pair")


def run(seeds: list[int], trials: int = 200, pxs=(1.0, 2.0, 4.0), maps=(0.5, 1.0),
        spacings=(20.0, 40.0), calibrated: str | None = None, rescale: bool = False,
        quiet: bool = False) -> list[dict]:
    rows = []
    cams = {}
    for seed in seeds:
        t = true_camera(seed)
        if calibrated:
            from .. import config
            from .calib_bench import ring_errors

            est = FisheyeCamera.from_config(
                config.load(Path(calibrated) / f"auto-{seed}.toml", site=False).camera)
            _, yaw = ring_errors(t, est)  # the estimate's frame turned by yaw fits the truth
            cams[seed] = (t, est, -yaw, anchor.height_sigma_from_comments(
                (Path(calibrated) / f"auto-{seed}.toml").read_text()) or anchor.DEFAULT_HEIGHT_SIGMA)
        else:
            b = float(np.random.default_rng(seed).uniform(0, 360))
            cams[seed] = (t, local_camera(t, b), b, anchor.DEFAULT_HEIGHT_SIGMA)
    for spacing in spacings:
        for px in pxs:
            for mm in maps:
                eb, ea, zb, za, sb, sa, refused = [], [], [], [], [], [], 0
                for seed, (t, loc, b_true, hs) in cams.items():
                    rng = np.random.default_rng([seed, int(px * 10), int(mm * 10), int(spacing)])
                    foot = t.pole_foot
                    fr = LocalFrame(LAT0, LON0, 0.0)
                    for _ in range(trials):
                        P, uv = _pair(rng, t, spacing)
                        uvn = uv + rng.normal(0, px, uv.shape)
                        Pm = P + rng.normal(0, mm, P.shape)
                        lat, lon, _h = fr.to_wgs84(Pm[:, 0], Pm[:, 1], np.zeros(2))
                        pts = [anchor.MapPoint(float(u), float(v), float(la), float(lo))
                               for (u, v), la, lo in zip(uvn, lat, lon)]
                        try:
                            an = anchor.fit_anchor(pts, loc, sigma_px=px, sigma_map_m=mm,
                                                   height_sigma=hs, rescale=rescale)
                        except anchor.AnchorError:
                            refused += 1
                            continue
                        db = (an.bearing_deg - b_true + 180.0) % 360.0 - 180.0
                        e, n, _u = fr.to_enu(an.lat, an.lon)
                        da = math.hypot(e - foot[0], n - foot[1])
                        eb.append(abs(db))
                        ea.append(da)
                        sb.append(an.sigma_bearing_deg)
                        sa.append(an.sigma_anchor_m)
                        zb.append(db / an.sigma_bearing_deg)
                        za.append(da / (math.sqrt(2) * an.sigma_anchor_m))
                eb, ea = np.asarray(eb), np.asarray(ea)
                row = {"spacing_m": spacing, "px": px, "map_m": mm, "fits": len(eb),
                       "refused": refused,
                       "bearing_err_med_deg": float(np.median(eb)), "bearing_err_p90_deg": float(np.percentile(eb, 90)),
                       "bearing_sigma_med_deg": float(np.median(sb)),
                       "bearing_z_rms": float(np.sqrt(np.mean(np.square(zb)))),
                       "anchor_err_med_m": float(np.median(ea)), "anchor_err_p90_m": float(np.percentile(ea, 90)),
                       "anchor_sigma_med_m": float(np.median(sa)),
                       "anchor_z_rms": float(np.sqrt(np.mean(np.square(za))))}
                rows.append(row)
                if not quiet:
                    print(_line(row), flush=True)
    print_table(rows, seeds, trials, calibrated, rescale)
    return rows


def _line(r: dict) -> str:
    return (f"spacing {r['spacing_m']:.0f} m, {r['px']:g} px, map {r['map_m']:g} m: bearing "
            f"{r['bearing_err_med_deg']:.2f}/{r['bearing_err_p90_deg']:.2f} deg (sigma "
            f"{r['bearing_sigma_med_deg']:.2f}, z rms {r['bearing_z_rms']:.2f}), anchor "
            f"{r['anchor_err_med_m']:.2f}/{r['anchor_err_p90_m']:.2f} m (sigma "
            f"{r['anchor_sigma_med_m']:.2f}, z rms {r['anchor_z_rms']:.2f}); refused {r['refused']}")


def print_table(rows: list[dict], seeds, trials, calibrated, rescale) -> None:
    print()
    print("| spacing m | pixel sigma | map sigma m | bearing err median / p90 deg | predicted "
          "deg | z rms | anchor err median / p90 m | predicted m | z rms | refused |")
    print("|" + "---|" * 10)
    for r in rows:
        print(f"| {r['spacing_m']:.0f} | {r['px']:g} | {r['map_m']:g} | "
              f"{r['bearing_err_med_deg']:.2f} / {r['bearing_err_p90_deg']:.2f} | "
              f"{r['bearing_sigma_med_deg']:.2f} | {r['bearing_z_rms']:.2f} | "
              f"{r['anchor_err_med_m']:.2f} / {r['anchor_err_p90_m']:.2f} | "
              f"{r['anchor_sigma_med_m']:.2f} | {r['anchor_z_rms']:.2f} | "
              f"{r['refused']}/{r['refused'] + r['fits']} |")
    cam = (f"the camera calibrate auto estimated ({calibrated}/auto-SEED.toml)" if calibrated
           else "the true camera")
    print(f"\nseeds {', '.join(map(str, seeds))}, {trials} point pairs each; {cam}"
          + (", --rescale" if rescale else "") + "; z rms = RMS of error / predicted sigma "
          "(1: honest; anchor per axis)")
