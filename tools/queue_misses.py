"""Queue misses by reason: the true queued vehicles missing from the measured queue (per lane, once
a second, where either side has a queue), by why: no track within 3 m, a track too fast, a
track outside the lane, the chain broken before it; "(first miss)" counts only the first missing
vehicle of each queue (the one that cuts the chain).

    python tools/queue_misses.py SCENE TRACKS
"""
import sys, math
import numpy as np
from pathlib import Path
from collections import Counter
from rspu.eval.analytics import site_with_layout, read_batches, read_gt_objects
from rspu.analytics.engine import Analytics
from rspu.analytics.vehicles import Vehicles, from_batch, from_gt
from rspu.analytics.queues import OVERRUN_M
from rspu.geometry.camera import FisheyeCamera
scene, tracks = Path(sys.argv[1]), sys.argv[2]
cfg, _ = site_with_layout(scene / "site.toml", scene, 60)
fps = float(cfg.source.fps); ac = cfg.analytics
gt, hyp = read_gt_objects(scene / "gt.jsonl"), read_batches(tracks)
foot = FisheyeCamera.from_config(cfg.camera).pole_foot[:2]
at, ah = Analytics.from_config(cfg), Analytics.from_config(cfg)
at.held.hold_s = 0.0  # the truth loses no vehicle
why = Counter(); over = Counter(); nsamp = 0
for s in sorted(gt):
    t = s / fps
    objs = [o for o in gt[s] if math.hypot(o["x_m"] - foot[0], o["y_m"] - foot[1]) <= cfg.roi.max_range_m]
    vt = Vehicles(from_gt(objs)); b = hyp.get(s); vh = Vehicles(from_batch(b) if b is not None else [])
    et, eh = at.update(t, vt), ah.update(t, vh)
    if et.queues is None or eh.queues is None: continue
    for ln, qt, qh in zip(at.layout.lanes, et.queues, eh.queues):
        if not (qt.vehicles or qh.vehicles): continue
        nsamp += 1
        if qh.vehicles > qt.vehicles: over["longer"] += qh.vehicles - qt.vehicles
        if not qt.ids: continue
        dh = vh.xy - ln.origin if len(vh) else np.zeros((0, 2))
        lon_h, lat_h = dh @ ln.u, dh @ ln.n
        idx = {int(v): i for i, v in enumerate(vt.ids)}
        first_break = None
        for k, gid in enumerate(qt.ids):
            p = vt.xy[idx[gid]]
            if len(vh):
                d = np.hypot(*(vh.xy - p).T); j = int(np.argmin(d))
            if not len(vh) or d[j] > 3.0:
                r = "no track within 3 m"
            elif int(vh.ids[j]) in qh.ids:
                continue
            elif vh.speed[j] > ac.queue_speed_mps:
                r = "track too fast"
            elif not (ln.lat[0] <= lat_h[j] <= ln.lat[1]):
                r = "track outside lane"
            else:
                r = "chain broken before it"
            why[r] += 1
            if first_break is None: first_break = r; why["(first miss) " + r] += 1
print(f"{scene.name} {Path(tracks).parent.name}: samples {nsamp}; misses by reason {dict(why)}; over {dict(over)}")
