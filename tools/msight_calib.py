"""Calibrate the three real msight-state-ellsworth cameras into one site; write their configs.

  python tools/msight_calib.py /work/shared/data/msight-state-ellsworth configs/msight-state-ellsworth

How (every step is measured from the frames; the only outside facts are the roundabout's
lat/lon and that its streets run north-south and east-west):
1. each camera alone: ``calibrate auto`` (lens disc, equidistant fallback when the curved
   roundabout traffic does not fix the distortion, height from car widths);
2. the three together (rspu.calib.multicam): 1-point RANSAC on simultaneous moving vehicles
   places se and sw in nw's frame; a joint adjustment of every camera's position, yaw, tilt and
   height on the vehicles two cameras see (fitted on the first half of the clip; the agreement
   is measured on the second half);
3. the roundabout's centre: the median centre of the circles that circulating vehicles drive;
4. north: the cameras' bearings from the centre match their names (nw 315, se 135, sw 225
   deg), then the straight approach legs (State St north-south, Ellsworth Rd east-west) snap
   the rotation to the compass axes;
5. geo anchor: the roundabout's centre at 42.229388, -83.739014 (the mean centre of the two
   basemap crops of the roundabout in the MSight repository's examples/fullstack
   basemap_configs, roundabout.json and roundabout_large.json; they agree to ~8 m).

The configs' comments say all of this and the measured agreement. Frames are read from the
data folder; nothing of it is copied.
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rspu import config  # noqa: E402
from rspu.calib import auto, multicam, selfcal  # noqa: E402
from rspu.calib.disc import fit_disc  # noqa: E402
from rspu.calib.observe import folder_epoch, frame_source, guess_config  # noqa: E402
from rspu.offline.selfcal import collect  # noqa: E402
from rspu.geometry.geo import LocalFrame  # noqa: E402
from rspu.io.images import write_text_atomic  # noqa: E402

CENTRE_LATLON = (42.229388, -83.739014)
COMPASS = {"nw": 315.0, "ne": 45.0, "se": 135.0, "sw": 225.0}
# the centre of the roundabout's central island (grass inside the red truck apron) in each
# camera's frame 000.jpg, read by eye (pixels, 1280x960): the one hand-made input
ISLAND_PX = {"nw": (252.0, 655.0), "se": (796.0, 101.0), "sw": (680.0, 80.0)}


def observe(folder: Path, cache: Path | None):
    if cache and cache.exists():
        return pickle.load(cache.open("rb"))
    it, n, fps = frame_source(str(folder))
    frames = list(it)
    d = fit_disc([f for _, f in frames[:10]])
    K, D = selfcal.lens(d, auto.DEFAULT_FOV_DEG)
    h, w = frames[0][1].shape[:2]
    obs = collect(iter(frames), guess_config(w, h, K, D, fps), total=len(frames))
    if cache:
        pickle.dump((d, obs), cache.open("wb"))
    return d, obs


def single_cameras(a, names):
    """Each camera's own self-calibration and its sightings on the common clock."""
    cams, ests = [], {}
    epochs = {n: folder_epoch(str(Path(a.data) / n)) for n in names}
    e0 = min(v for v in epochs.values() if v is not None)
    for n in names:
        cache = Path(a.cache) / f"real_{n}.pkl" if a.cache else None
        d, obs = observe(Path(a.data) / n, cache)
        print(f"{n}: {len(obs.tracks())} tracks, {len(obs.sightings)} sightings")
        est = selfcal.calibrate(obs, d, parallel=False, fit_k1=not a.equidistant, passes=1)
        for line in auto.summary_lines(est):
            print("  " + line)
        ests[n] = est
        cams.append(multicam.cam_data(n, obs, est, t0=epochs[n] - e0))
    return cams, ests


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("out_dir")
    ap.add_argument("--cams", default="nw,se,sw")
    ap.add_argument("--cache", default="", help="folder for the vehicle passes (pickles)")
    ap.add_argument("--json", default="")
    ap.add_argument("--reuse-fit", action="store_true", help="reuse the cached joint fit")
    ap.add_argument("--init", choices=["centre", "ransac"], default="centre",
                    help="initial poses: from each camera's own view of the roundabout centre "
                         "and its name, or pairwise RANSAC on shared vehicles")
    ap.add_argument("--island", action="store_true",
                    help="start from the central island's pixel in each frame (ISLAND_PX, by "
                         "eye) instead of each camera's own circle fit")
    ap.add_argument("--reuse-cams", action="store_true",
                    help="reuse the cached single-camera estimates, redo the joint fit")
    ap.add_argument("--equidistant", action="store_true",
                    help="do not fit k1 per camera (the roundabout's curved traffic cannot)")
    a = ap.parse_args()
    names = a.cams.split(",")
    fit_cache = Path(a.cache) / "msight_fit.pkl" if a.cache else None
    if a.reuse_fit and fit_cache and fit_cache.exists():
        cams, P_held, P, ag_held, ag_all = pickle.load(fit_cache.open("rb"))
        ests = {c.name: c.est for c in cams}
    else:
        if a.reuse_cams and fit_cache and fit_cache.exists():
            cams = pickle.load(fit_cache.open("rb"))[0]
            for c in cams:
                if "R0" not in c.__dict__:  # pickled before CamData had R0
                    c.R0 = c.est.R.copy()
            ests = {c.name: c.est for c in cams}
        else:
            cams, ests = single_cameras(a, names)
        if a.init == "centre":
            P0 = multicam.poses_from_centre(cams, COMPASS, ISLAND_PX if a.island else None)
        else:
            P0 = multicam.initial_poses(cams)
        tmid = float(np.median(np.concatenate([c.t for c in cams])))
        fit = multicam.adjust(cams, P0, t_split=tmid)
        fit_all = multicam.adjust(cams, fit.params, t_split=None)
        P_held, P, ag_held, ag_all = fit.params, fit_all.params, fit.agreement, fit_all.agreement
        if fit_cache:
            pickle.dump((cams, P_held, P, ag_held, ag_all), fit_cache.open("wb"))
    for k, v in ag_held.items():
        print(f"agreement {k} (held-out second half): {v}")
    for k, v in ag_all.items():
        print(f"agreement {k} (in-sample, all frames): {v}")

    class _F:  # what the rest reads
        agreement = ag_held
    fit = _F()
    centre, radius, n_arc = multicam.circle_centre(cams, P)
    if centre is None:
        raise SystemExit("no roundabout centre found")
    print(f"roundabout centre from {n_arc} circulating tracks, radius {radius:.1f} m")
    rot, info = multicam.north_rotation(cams, P, centre, COMPASS)
    print(f"north: {info}")
    Ps = multicam.rotate_site(P, centre, rot)
    frame = LocalFrame.from_site(config.SiteConfig(id="x", latitude=CENTRE_LATLON[0],
                                                  longitude=CENTRE_LATLON[1], altitude_m=0.0))
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = {"agreement_held_out": ag_held, "agreement_in_sample": ag_all,
              "centre_radius_m": radius, "north": info, "cameras": {}}
    for c in cams:
        if a.equidistant:  # the lens is assumed, not fitted: its prior is the k1 uncertainty
            est = c.est
            est.sigma["k1"] = selfcal.K1_PRIOR_SD
            th = math.radians(est.fov_deg / 2)
            est.sigma["f_px"] = abs(est.disc.radius / th * (1 / (1 + selfcal.K1_PRIOR_SD * th * th) - 1))
            full = np.zeros((3, 3))
            full[:2, :2] = np.eye(2) * math.radians(2.0) ** 2
            full[2, 2] = selfcal.K1_PRIOR_SD ** 2
            est.position_sigma = selfcal.position_sigma(est, np.zeros(3), full)
        p = Ps[c.name]
        cam = c.camera(p)
        lat, lon, _ = frame.to_wgs84(float(p[3]), float(p[4]), 0.0)
        # the camera's own frame: origin at its pole foot, same axes (east, north)
        Rw = cam.R
        h = math.exp(p[2])
        tvec = -Rw @ np.array([0.0, 0.0, h])
        est = ests[c.name]
        bearing_up = (-math.degrees(p[5])) % 360.0
        ag = "; ".join(f"{k}: median {v['median_m']:.2f} m, p90 {v['p90_m']:.2f} m ({v['pairs_m']} "
                       "paired positions)" for k, v in fit.agreement.items() if c.name in k)
        extra = [
            "site: msight State St / Ellsworth Rd roundabout (Ann Arbor, MI); made by "
            "tools/msight_calib.py (rspu.calib.multicam over nw, se, sw)",
            f"pole foot {p[3]:+.1f} m E, {p[4]:+.1f} m N of the roundabout centre "
            f"({CENTRE_LATLON[0]}, {CENTRE_LATLON[1]}: the MSight basemap crops' centre, +-10 m); "
            f"height {h:.2f} m, tilt {cam.tilt_deg:.1f} deg, image top faces {bearing_up:.0f} deg",
            f"north: cameras' bearings from the centre = their names, legs snapped to the compass "
            f"axes ({info})",
            f"cross-camera agreement (held-out half): {ag}",
        ]
        cfgd = {"site": {"id": f"msight-state-ellsworth-{c.name}", "latitude": float(lat),
                         "longitude": float(lon), "altitude_m": 0.0},
                "camera": {"model": "fisheye", "width": est.width, "height": est.height,
                           "K": [[float(v) for v in r] for r in est.K],
                           "D": [float(v) for v in est.D],
                           "rvec": [float(v) for v in cam.rvec], "tvec": [float(v) for v in tvec]},
                "roi": {"max_range_m": 50.0},
                "source": {"url": str(Path(a.data) / c.name), "fps": 5.0}}
        config.from_dict(cfgd)
        from rspu.config.write import dumps_toml
        head = [f"real camera {c.name} of the msight-state-ellsworth clip (300 frames, 5 FPS)"]
        head += extra
        head += ["single-camera self-calibration (before the joint adjustment), 1 sigma:"]
        head += ["  " + x for x in auto.summary_lines(est)]
        head += [f"warning: {w}" for w in est.warnings]
        text = "".join(f"# {x}\n" for x in head) + "\n" + dumps_toml(cfgd)
        write_text_atomic(out / f"{c.name}.toml", text)
        config.load(out / f"{c.name}.toml", site=False)
        report["cameras"][c.name] = {"pole_e_m": float(p[3]), "pole_n_m": float(p[4]),
                                     "lat": float(lat), "lon": float(lon), "height_m": h,
                                     "tilt_deg": cam.tilt_deg, "image_top_bearing_deg": bearing_up}
        print(f"wrote {out / (c.name + '.toml')}: {report['cameras'][c.name]}")
    if a.json:
        write_text_atomic(a.json, json.dumps(report, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
