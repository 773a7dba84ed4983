"""The simulator's traffic (no rendering) as track batches with known routes, for analytics tests.

``sim_batches(preset, seed, seconds)`` -> (site config dict with the simulated roads' approaches
and zones, list of TrackBatch with the true footprints as tracks, {vehicle id: (approach, move)}).
"""

from __future__ import annotations

import msgspec
import numpy as np

from rspu.messages import TrackBatch, TrackObject
from rspu.sim import presets
from rspu.sim.approaches import analytics_sections
from rspu.sim.export import site_config
from rspu.sim.render import make_camera
from rspu.sim.scene import Traffic, compass_deg

T0_NS = 1_767_225_600 * 10**9  # 2026-01-01T00:00:00Z: bins line up with the clock


def sim_batches(preset: str = "default", seed: int = 1, seconds: float = 60.0, fps: float = 10.0,
                site_id: str = "sim"):
    p = presets.resolve(preset, seed)
    tr = Traffic(p, np.random.default_rng(seed))
    cam = make_camera(p)
    cfg = site_config(p, site_id)
    raw = msgspec.to_builtins(cfg)
    raw = {k: raw[k] for k in ("site", "camera", "roi")} | {"source": {"fps": fps}}
    raw |= analytics_sections(tr.geo, cam.pole_foot, cfg.roi.max_range_m)
    dt = 1.0 / fps
    tr.run_until(0.0, dt)
    routes: dict[int, tuple[str, str]] = {}
    out = []
    for k in range(int(round(seconds * fps))):
        s = tr.snapshot()
        objs = []
        hd = compass_deg(s["hdg"])
        for i in range(len(s["id"])):
            vid = int(s["id"][i])
            pa = tr.paths[int(s["path"][i])]
            routes[vid] = (pa.approach, pa.move)
            objs.append(TrackObject(
                track_id=vid, lat=0.0, lon=0.0, x_m=float(s["x"][i]), y_m=float(s["y"][i]),
                speed_mps=float(s["v"][i]), heading_deg=float(hd[i]), length_m=float(s["L"][i]),
                width_m=float(s["Wd"][i]), stopped=bool(s["v"][i] < 0.1), age_s=0.0,
                pos_sigma_m=0.0, bbox_px=[0, 0, 1, 1]))
        out.append(TrackBatch(site=site_id, seq=k, capture_ns=T0_NS + int(round(k * dt * 1e9)),
                              publish_ns=0, objects=objs))
        tr.step(dt)
    return raw, out, routes
