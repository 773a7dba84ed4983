"""Why turning-movement counts are lost: each true movement traced to the tracks that followed it.

Why a breakdown: the count accuracy alone says how many movements went missing, not whether a
detector, the tracker or the counting rule lost them, so not what to fix. Every frame the true
vehicles (inside the scored disc) and the tracks are paired one to one (Hungarian, within
``gate_m``); a track follows a true vehicle if they were paired in at least ``MIN_FRAMES``
frames. Each true movement (a vehicle the truth engine counted) is then:

- ``right``: a track that followed it was counted with its movement;
- ``wrong``: a track that followed it was counted, but with another movement (``id_switch`` of
  them: that track also followed another true vehicle);
- ``fragmented``: followed by two or more tracks, none counted (a broken track);
- ``one_track_no_entry`` / ``one_track_no_exit``: followed by one track, which was not counted
  because it never reached (was never placed in) an entry / exit;
- ``never_tracked``: no track followed it.

Counts no true movement explains are ``extra``: a track counted twice over one vehicle
(``double``), over a vehicle the truth did not count (``untrue``: in view at the clip's start or
end) or over no vehicle at all (``false``). For the fragmented movements the gaps between
consecutive fragments (time, and the distance from where the first one's velocity put it) say
whether joining them can work.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from .tracking import assign_pairs

MIN_FRAMES = 3


class Matcher:
    """Per-frame one-to-one pairing of true vehicles and tracks, accumulated over a clip."""

    def __init__(self, gate_m: float = 3.0) -> None:
        self.gate = gate_m
        self.pairs: dict[tuple[int, int], int] = defaultdict(int)  # (true id, track id) -> frames
        self.first: dict[int, tuple] = {}  # track id -> (t, x, y, vx, vy) when first seen
        self.last: dict[int, tuple] = {}  # ... when last seen

    def add(self, t: float, true_xy: np.ndarray, true_ids, hyp) -> None:
        """``hyp``: rspu.analytics.vehicles.Vehicles of the tracks at time t."""
        for i in range(len(hyp)):
            h = math.radians(float(hyp.heading[i]))
            s = float(hyp.speed[i])
            rec = (t, float(hyp.xy[i, 0]), float(hyp.xy[i, 1]), s * math.sin(h), s * math.cos(h))
            vid = int(hyp.ids[i])
            self.first.setdefault(vid, rec)
            self.last[vid] = rec
        if not len(true_ids) or not len(hyp):
            return
        d = np.hypot(*(true_xy[:, None, :] - hyp.xy[None, :, :]).transpose(2, 0, 1))
        for i, j in assign_pairs(d, d <= self.gate):
            self.pairs[(int(true_ids[i]), int(hyp.ids[j]))] += 1


def breakdown(m: Matcher, true_log: list, hyp_log: list) -> dict:
    """``true_log`` / ``hyp_log``: the counters' logs (rspu.analytics.counts.Finished)."""
    follows: dict[int, list[int]] = defaultdict(list)  # true id -> tracks that followed it
    followed: dict[int, list[int]] = defaultdict(list)  # track id -> true vehicles it followed
    for (g, h), n in m.pairs.items():
        if n >= MIN_FRAMES:
            follows[g].append(h)
            followed[h].append(g)
    hyp = {f.id: f for f in hyp_log}
    true_mv = {f.id: f.movement for f in true_log if f.movement}
    out = {k: 0 for k in ("right", "wrong", "id_switch", "fragmented", "one_track_no_entry",
                          "one_track_no_exit", "never_tracked")}
    credited: set[int] = set()  # counted tracks explained by a true movement
    gaps = []
    for g, mv in true_mv.items():
        hs = sorted(follows.get(g, []), key=lambda h: m.first[h][0])
        counted = [h for h in hs if h in hyp and hyp[h].movement]
        right = [h for h in counted if hyp[h].movement == mv]
        if right:
            out["right"] += 1
            credited.add(right[0])
        elif counted:
            out["wrong"] += 1
            credited.add(counted[0])
            if len(followed[counted[0]]) > 1:
                out["id_switch"] += 1
        elif len(hs) >= 2:
            out["fragmented"] += 1
            for a, b in zip(hs, hs[1:]):
                ta, xa, ya, vxa, vya = m.last[a]
                tb, xb, yb = m.first[b][:3]
                dt = tb - ta
                gaps.append({"dt_s": round(dt, 2),
                             "dist_m": round(math.hypot(xb - xa, yb - ya), 2),
                             "pred_err_m": round(math.hypot(xa + vxa * max(dt, 0) - xb,
                                                            ya + vya * max(dt, 0) - yb), 2),
                             "a_exit": bool(hyp.get(a) and hyp[a].exit),
                             "b_entry": bool(hyp.get(b) and hyp[b].entry)})
        elif hs:
            f = hyp.get(hs[0])
            out["one_track_no_entry" if f is None or not f.entry else "one_track_no_exit"] += 1
        else:
            out["never_tracked"] += 1
    extra = {"double": 0, "untrue": 0, "false": 0}
    for f in hyp_log:
        if not f.movement or f.id in credited:
            continue
        gs = followed.get(f.id, [])
        if not gs:
            extra["false"] += 1
        elif any(g in true_mv for g in gs):
            extra["double"] += 1
        else:
            extra["untrue"] += 1
    n = len(true_mv)
    return {"true_movements": n, **out, "extra": extra,
            "share": {k: round(v / n, 3) for k, v in out.items()} if n else {},
            "fragment_gaps": gaps}


def format_breakdown(b: dict) -> str:
    e = b["extra"]
    g = b["fragment_gaps"]
    gap = ""
    if g:
        dts = np.array([x["dt_s"] for x in g])
        pe = np.array([x["pred_err_m"] for x in g])
        gap = (f"; fragment gaps {len(g)}: dt median {np.median(dts):.1f} s (max {dts.max():.1f}),"
               f" predicted-position error median {np.median(pe):.1f} m")
    return (f"  count breakdown of {b['true_movements']} true movements: right {b['right']}, "
            f"wrong movement {b['wrong']} (id switch {b['id_switch']}), fragmented "
            f"{b['fragmented']}, one track without entry {b['one_track_no_entry']} / without exit "
            f"{b['one_track_no_exit']}, never tracked {b['never_tracked']}; extra counts: double "
            f"{e['double']}, of uncounted vehicles {e['untrue']}, false {e['false']}{gap}")
