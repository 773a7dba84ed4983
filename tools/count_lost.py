"""Every true movement not counted right, with the tracks that followed it (start/end time and
position, last velocity, entry/exit, joined), the joins the counter made (OK: head and tail
followed the same true vehicle) and the counted tracks no true movement explains.

    python tools/count_lost.py SCENE TRACKS   (AOVR='{"stitch_s": 6}' overrides [analytics] keys)
"""
import sys
from pathlib import Path
from rspu.eval.analytics import site_with_layout, read_batches, read_gt_objects
from rspu.eval.count_breakdown import Matcher, MIN_FRAMES
from rspu.analytics.engine import Analytics
from rspu.analytics.vehicles import Vehicles, from_batch, from_gt
import math
from collections import defaultdict
scene, tracks = Path(sys.argv[1]), sys.argv[2]
cfg, _ = site_with_layout(scene / "site.toml", scene, 60)
import os, json, msgspec
from rspu import config as C
if os.environ.get("AOVR"):
    raw = msgspec.to_builtins(cfg); raw["analytics"].update(json.loads(os.environ["AOVR"])); cfg = C.from_dict(raw)
fps = float(cfg.source.fps)
gt, hyp = read_gt_objects(scene / "gt.jsonl"), read_batches(tracks)
from rspu.geometry.camera import FisheyeCamera
foot = FisheyeCamera.from_config(cfg.camera).pole_foot[:2]
at, ah = Analytics.from_config(cfg), Analytics.from_config(cfg)
at.counter.log, ah.counter.log = [], []
m = Matcher()
gpath = defaultdict(list)
for s in sorted(gt):
    t = s / fps
    objs = [o for o in gt[s] if math.hypot(o["x_m"] - foot[0], o["y_m"] - foot[1]) <= cfg.roi.max_range_m]
    vt = Vehicles(from_gt(objs)); b = hyp.get(s)
    vh = Vehicles(from_batch(b) if b is not None else [])
    for o in objs: gpath[o["id"]].append((t, o["x_m"], o["y_m"]))
    m.add(t, vt.xy, vt.ids, vh); at.update(t, vt); ah.update(t, vh)
at.finish(); ah.finish()
hl = {f.id: f for f in ah.counter.log}
fol = defaultdict(list); fed = defaultdict(list)
for (g, h), n in m.pairs.items():
    if n >= MIN_FRAMES: fol[g].append((h, n)); fed[h].append((g, n))
for f in at.counter.log:
    if not f.movement: continue
    hs = sorted(fol.get(f.id, []), key=lambda x: m.first[x[0]][0])
    if any(hl[h].movement == f.movement for h, _ in hs if h in hl): continue
    p = gpath[f.id]
    print(f"GT {f.id} {f.movement} t {p[0][0]:.1f}-{p[-1][0]:.1f} ({p[0][1]:.0f},{p[0][2]:.0f})->({p[-1][1]:.0f},{p[-1][2]:.0f})")
    for h, n in hs:
        a, b = m.first[h], m.last[h]; fh = hl.get(h)
        print(f"   trk {h:4d} n={n:3d} t {a[0]:.1f}-{b[0]:.1f} ({a[1]:.0f},{a[2]:.0f})->({b[1]:.0f},{b[2]:.0f}) v_end=({b[3]:.1f},{b[4]:.1f}) "
              f"entry={fh.entry if fh else '?'} exit={fh.exit if fh else '?'} mv={fh.movement if fh else '?'} cont={fh.continued if fh else '?'} "
              f"other_gt={[g for g, k in fed[h] if g != f.id]}")
print("JOINS")
dom = {h: max(v, key=lambda x: x[1])[0] for h, v in fed.items()}
for h, tl, c in ah.counter.joins:
    a, b = m.last[h], m.first[tl]
    ok = dom.get(h) == dom.get(tl) and dom.get(h) is not None
    print(f"  {'OK ' if ok else 'BAD'} head {h} (gt {dom.get(h)}) end t {a[0]:.1f} ({a[1]:.0f},{a[2]:.0f}) v=({a[3]:.1f},{a[4]:.1f}) -> tail {tl} (gt {dom.get(tl)}) t {b[0]:.1f} ({b[1]:.0f},{b[2]:.0f}) v=({b[3]:.1f},{b[4]:.1f}) cost {c} mv {hl[tl].movement}")
print("DOUBLE/EXTRA counted tracks")
true_mv = {f.id: f.movement for f in at.counter.log if f.movement}
cred = set()
for g, mv in true_mv.items():
    for h, _ in sorted(fol.get(g, []), key=lambda x: m.first[x[0]][0]):
        if h in hl and hl[h].movement == mv: cred.add(h); break
for f in ah.counter.log:
    if f.movement and f.id not in cred:
        a, b = m.first[f.id], m.last[f.id]
        print(f"  trk {f.id} {f.movement} t {a[0]:.1f}-{b[0]:.1f} ({a[1]:.0f},{a[2]:.0f})->({b[1]:.0f},{b[2]:.0f}) gts {fed.get(f.id)} truemv {[true_mv.get(g) for g, _ in fed.get(f.id, [])]}")
