"""Tracks of one clip over its approaches, coloured by what the counter made of them.

    python tools/count_tracks_plot.py SCENE TRACKS OUT.png [--bin-s 60] [--t0 S --t1 S]

Road plane (metres): entries cyan, exits violet; the true paths grey; each track green when it
was counted, orange when a later track took it over (joined), red when it was not counted; a
dot where it started, a cross where it ended, its id beside the cross. The count breakdown
(rspu.eval.count_breakdown) is the title, so the picture and the numbers come from one run."""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

from matplotlib.figure import Figure

from rspu.eval.analytics import evaluate, read_batches, read_gt_objects, site_with_layout
from rspu.analytics.layout import Layout

ap = argparse.ArgumentParser()
ap.add_argument("scene")
ap.add_argument("tracks")
ap.add_argument("out")
ap.add_argument("--bin-s", type=int, default=60)
ap.add_argument("--t0", type=float, default=0.0)
ap.add_argument("--t1", type=float, default=1e9)
ap.add_argument("--extent", type=float, default=45.0)
a = ap.parse_args()
scene = Path(a.scene)
cfg, _ = site_with_layout(scene / "site.toml", scene, a.bin_s)
fps = float(cfg.source.fps)
gt, hyp = read_gt_objects(scene / "gt.jsonl"), read_batches(a.tracks)
res = evaluate(cfg, gt, hyp, fps)
from rspu.analytics.engine import Analytics  # noqa: E402  (the same engine, for its log)
from rspu.analytics.vehicles import Vehicles, from_batch  # noqa: E402

an = Analytics.from_config(cfg)
an.counter.log = []
for s in sorted(gt):
    b = hyp.get(s)
    an.update(s / fps, Vehicles(from_batch(b) if b is not None else []))
an.finish()
fate = {f.id: ("joined" if f.continued else "counted" if f.movement else "lost")
        for f in an.counter.log}
paths_t, paths_h = defaultdict(list), defaultdict(list)
for s in sorted(gt):
    t = s / fps
    if not a.t0 <= t <= a.t1:
        continue
    for o in gt[s]:
        paths_t[o["id"]].append((o["x_m"], o["y_m"]))
    b = hyp.get(s)
    for o in (b.objects if b is not None else []):
        paths_h[o.track_id].append((o.x_m, o.y_m))
layout = Layout.from_config(cfg)
fig = Figure(figsize=(10, 10.6), dpi=100)
ax = fig.add_subplot(1, 1, 1)
for apr in layout.approaches:
    for poly, col in ((apr.entry, "#00c8ff"), (apr.exit, "#ff78c8")):
        p = list(poly.pts) + [poly.pts[0]]
        ax.fill([q[0] for q in p], [q[1] for q in p], color=col, alpha=0.18)
        ax.plot([q[0] for q in p], [q[1] for q in p], color=col, lw=1)
    c = apr.entry.centroid
    ax.text(c[0], c[1], apr.name, fontsize=14, weight="bold", clip_on=True)
for pts in paths_t.values():
    ax.plot([p[0] for p in pts], [p[1] for p in pts], color="0.75", lw=3, zorder=1)
colour = {"counted": "tab:green", "joined": "tab:orange", "lost": "tab:red"}
for tid, pts in paths_h.items():
    if len(pts) < 3:  # a flicker: never counted either way
        continue
    col = colour.get(fate.get(tid, "lost"), "tab:red")
    ax.plot([p[0] for p in pts], [p[1] for p in pts], color=col, lw=1.2, zorder=2)
    ax.plot(*pts[0], "o", color=col, ms=4, zorder=3)
    ax.plot(*pts[-1], "x", color=col, ms=6, zorder=3)
    ax.text(pts[-1][0] + 0.4, pts[-1][1] + 0.4, str(tid), fontsize=6, color=col, clip_on=True)
e = a.extent
ax.set_xlim(-e, e)
ax.set_ylim(-e, e)
ax.set_aspect("equal")
ax.set_xlabel("east (m)")
ax.set_ylabel("north (m)")
b = res["counts"]["breakdown"]
ax.set_title(f"{scene.name} {Path(a.tracks).parent.name}: {b['true_movements']} true movements: "
             f"right {b['right']}, wrong {b['wrong']}, fragmented {b['fragmented']},\n"
             f"one track no entry {b['one_track_no_entry']} / no exit {b['one_track_no_exit']}, "
             f"never tracked {b['never_tracked']}; extra {b['extra']}\n"
             "green counted, orange joined into a later track, red not counted; grey truth",
             fontsize=9)
fig.savefig(a.out)
print(f"wrote {a.out}")
