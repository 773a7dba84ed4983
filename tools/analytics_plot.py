"""docs/images/counts-by-bin.png: counts by bin from a scene's tracks, the truth marked.

    python tools/analytics_plot.py SCENE TRACKS OUT.png [--bin-s 60] [--title T]

The same engine as `rspu eval --analytics` (the truth = the true footprints through it)."""

from __future__ import annotations

import argparse
from pathlib import Path

from rspu.analytics.export import plot
from rspu.eval.analytics import site_with_layout, read_batches, read_gt_objects
from rspu.analytics.engine import Analytics
from rspu.analytics.vehicles import Vehicles, from_batch, from_gt

ap = argparse.ArgumentParser()
ap.add_argument("scene")
ap.add_argument("tracks")
ap.add_argument("out")
ap.add_argument("--bin-s", type=int, default=60)
ap.add_argument("--title", default="")
a = ap.parse_args()
scene = Path(a.scene)
cfg, _ = site_with_layout(scene / "site.toml", scene, a.bin_s)
gt, hyp = read_gt_objects(scene / "gt.jsonl"), read_batches(a.tracks)
fps = float(cfg.source.fps)
at, ah = Analytics.from_config(cfg), Analytics.from_config(cfg)
for s in sorted(gt):
    at.update(s / fps, Vehicles(from_gt(gt[s])))
    b = hyp.get(s)
    ah.update(s / fps, Vehicles(from_batch(b) if b is not None else []))
at.finish()
ah.finish()
plot(ah.counter.all_bins(), ah.layout, a.out, title=a.title, reference=at.counter.all_bins())
print(f"wrote {a.out}")
