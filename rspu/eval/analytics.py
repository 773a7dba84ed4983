"""``rspu eval --analytics``: presence calls, queues and turning-movement counts against the truth.

The truth is the same engine (rspu.analytics.engine) fed the simulator's true footprints (every
vehicle inside the scored disc, with its true class: beyond it no camera sees a queue's tail); the tracks go through a second engine on the same
video clock (seq / fps), so any difference is the detector's and tracker's, never a different
rule. Measured:

- presence per zone per frame (0.1 s at 10 fps): agreement, missed calls (a true call no track
  call overlaps), false calls (a track call no true call overlaps), on and off delay (first
  track call onset in a true call minus its onset; last track call end minus the true end);
- queues once a second per lane where either side has a queue: |error| in vehicles and metres
  (mean, p90);
- counts per movement and bin: |counted - true| / true, per movement over the clip and overall
  (1 - sum |counted - true| / sum true over movement x bin cells), with the vehicles they rest on.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgspec
import numpy as np

from .. import config as config_mod
from ..analytics.engine import Analytics
from ..analytics.vehicles import Vehicles, from_batch, from_gt
from ..config import Config
from ..messages import from_json
from .count_breakdown import Matcher, breakdown, format_breakdown
from .inputs import EvalError


def site_with_layout(site: Path, scene_dir: Path, bin_s: int | None = None) -> tuple[Config, str]:
    """The site config with approaches: its own, or (a scene rendered before site.toml carried
    them) the simulator's from scene.json. Returns (config, where the layout came from)."""
    from ..geometry.camera import FisheyeCamera

    cfg = config_mod.load(site)
    where = str(site)
    raw = msgspec.to_builtins(cfg)
    if not cfg.approaches:
        sj = scene_dir / "scene.json"
        if not sj.exists():
            raise EvalError(f"--analytics: {site} has no [[approaches]] and there is no "
                            f"{sj} to derive them from")
        from ..sim.approaches import from_scene_json

        foot = FisheyeCamera.from_config(cfg.camera).pole_foot
        raw |= from_scene_json(json.loads(sj.read_text()), foot, cfg.roi.max_range_m)
        where = f"{sj} (the simulator's roads: rspu.sim.approaches)"
    if bin_s:
        raw["analytics"] = dict(raw.get("analytics", {}), bin_s=int(bin_s))
    try:
        return config_mod.from_dict(raw), where
    except config_mod.ConfigError as e:
        raise EvalError(f"--analytics: {e}") from None


def _runs(x: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index runs of True."""
    d = np.diff(np.concatenate([[0], x.astype(np.int8), [0]]))
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist()))


def presence_scores(truth: np.ndarray, hyp: np.ndarray, dt: float) -> dict:
    """One zone: (T,) bool calls of the truth and of the tracks."""
    tr, hr = _runs(truth), _runs(hyp)
    missed = sum(1 for a, b in tr if not hyp[a:b].any())
    false = sum(1 for a, b in hr if not truth[a:b].any())
    on, off = [], []
    for a, b in tr:
        ov = [(c, d) for c, d in hr if c < b and d > a]
        if ov:
            on.append((ov[0][0] - a) * dt)
            off.append((ov[-1][1] - b) * dt)
    return {"frames": int(len(truth)), "agree": int((truth == hyp).sum()),
            "agreement": float((truth == hyp).mean()) if len(truth) else math.nan,
            "true_calls": len(tr), "track_calls": len(hr), "missed_calls": missed,
            "false_calls": false, "on_delay_s": on, "off_delay_s": off}


def _stats(v: list[float]) -> dict:
    if not v:
        return {"n": 0, "mean": None, "p90": None}
    a = np.abs(np.asarray(v, float))
    return {"n": len(v), "mean": round(float(a.mean()), 3),
            "p90": round(float(np.percentile(a, 90)), 3)}


def read_gt_objects(path: Path) -> dict[int, list[dict]]:
    out: dict[int, list[dict]] = {}
    with open(path, "rb") as f:
        for line in f:
            if line.strip():
                d = json.loads(line)
                out[int(d["seq"])] = d.get("objects", [])
    return out


def read_batches(path: Path) -> dict[int, object]:
    out = {}
    with open(path, "rb") as f:
        for line in f:
            if line.strip():
                b = from_json(line)
                out[b.seq] = b
    return out


def evaluate(cfg: Config, gt: dict[int, list[dict]], hyp: dict[int, object], fps: float,
             first_seq: int = 0) -> dict:
    """Every analytics score of one clip (see the module docstring)."""
    seqs = sorted(s for s in gt if s >= first_seq)
    if not seqs:
        raise EvalError("--analytics: no ground-truth frame to score")
    from ..geometry.camera import FisheyeCamera

    # the truth the camera could see: vehicles inside the scored disc (a queue's tail beyond it
    # is out of every detector's reach; zones, entries and exits lie inside it anyway)
    foot = FisheyeCamera.from_config(cfg.camera).pole_foot[:2]
    r_max = cfg.roi.max_range_m

    def seen(objs: list[dict]) -> list[dict]:
        return [o for o in objs if math.hypot(o["x_m"] - foot[0], o["y_m"] - foot[1]) <= r_max]

    a_true, a_hyp = Analytics.from_config(cfg), Analytics.from_config(cfg)
    a_true.counter.log, a_hyp.counter.log = [], []
    a_true.held.hold_s = 0.0  # the truth loses no vehicle: nothing to hold in its queues
    zones = [z.name for z in a_true.layout.zones]
    calls_t = np.zeros((len(seqs), len(zones)), bool)
    calls_h = np.zeros_like(calls_t)
    q_err_n, q_err_m, q_true_n = [], [], []
    matcher = Matcher()
    for k, s in enumerate(seqs):
        t = s / fps
        vt = Vehicles(from_gt(seen(gt[s])))
        b = hyp.get(s)
        vh = Vehicles(from_batch(b) if b is not None else [])
        matcher.add(t, vt.xy, vt.ids, vh)
        et, eh = a_true.update(t, vt), a_hyp.update(t, vh)
        for j, z in enumerate(zones):
            calls_t[k, j] = a_true.presence.calls[z].call
            calls_h[k, j] = a_hyp.presence.calls[z].call
        if et.queues is not None and eh.queues is not None:
            for qt, qh in zip(et.queues, eh.queues):
                if qt.vehicles or qh.vehicles:
                    q_err_n.append(qh.vehicles - qt.vehicles)
                    q_err_m.append(qh.length_m - qt.length_m)
                    q_true_n.append(qt.vehicles)
    a_true.finish()
    a_hyp.finish()
    dt = 1.0 / fps
    per_zone = {}
    on_all, off_all = [], []
    agree = frames = missed = false = true_calls = 0
    for j, z in enumerate(zones):
        ps = presence_scores(calls_t[:, j], calls_h[:, j], dt)
        on_all += ps["on_delay_s"]
        off_all += ps["off_delay_s"]
        agree, frames = agree + ps["agree"], frames + ps["frames"]
        missed, false = missed + ps["missed_calls"], false + ps["false_calls"]
        true_calls += ps["true_calls"]
        ps["on_delay_s"], ps["off_delay_s"] = _stats(ps["on_delay_s"]), _stats(ps["off_delay_s"])
        ps["agreement"] = round(ps["agreement"], 5)
        per_zone[z] = ps
    presence = {"zones": len(zones), "zone_frames": frames,
                "agreement": round(agree / frames, 5) if frames else None,
                "true_calls": true_calls, "missed_calls": missed, "false_calls": false,
                "on_delay_s": _stats(on_all), "off_delay_s": _stats(off_all),
                "signed_on_delay_mean_s": round(float(np.mean(on_all)), 3) if on_all else None,
                "signed_off_delay_mean_s": round(float(np.mean(off_all)), 3) if off_all else None,
                "per_zone": per_zone}
    queues = {"samples": len(q_err_n), "lanes": len(a_true.layout.lanes),
              "vehicles": _stats(q_err_n), "metres": _stats(q_err_m),
              "true_mean_vehicles": round(float(np.mean(q_true_n)), 2) if q_true_n else None,
              "true_max_vehicles": int(max(q_true_n)) if q_true_n else 0}
    counts = count_scores(a_true, a_hyp)
    counts["breakdown"] = breakdown(matcher, a_true.counter.log, a_hyp.counter.log)
    return {"layout_zones": zones, "frames": len(seqs), "presence": presence, "queues": queues,
            "counts": counts}


def count_scores(a_true: Analytics, a_hyp: Analytics) -> dict:
    bt = {b.start_s: b for b in a_true.counter.all_bins()}
    bh = {b.start_s: b for b in a_hyp.counter.all_bins()}
    starts = sorted(set(bt) | set(bh))
    cells, per_mv = [], {}
    for s in starts:
        mt = bt[s].movements if s in bt else {}
        mh = bh[s].movements if s in bh else {}
        for mv in sorted(set(mt) | set(mh)):
            t = sum(mt.get(mv, {}).values())
            c = sum(mh.get(mv, {}).values())
            cells.append({"start_s": s, "movement": mv, "true": t, "counted": c,
                          "error": round(abs(c - t) / t, 4) if t else None})
            m = per_mv.setdefault(mv, {"true": 0, "counted": 0,
                                       "turn": a_true.layout.movement(*mv.split("->"))})
            m["true"] += t
            m["counted"] += c
    for m in per_mv.values():
        m["accuracy"] = round(1 - abs(m["counted"] - m["true"]) / m["true"], 4) if m["true"] \
            else None
    tt = sum(c["true"] for c in cells)
    err = sum(abs(c["counted"] - c["true"]) for c in cells)
    # by class: the same cells split by class
    cls_err = cls_tot = 0
    for s in starts:
        mt = bt[s].movements if s in bt else {}
        mh = bh[s].movements if s in bh else {}
        for mv in set(mt) | set(mh):
            for cl in set(mt.get(mv, {})) | set(mh.get(mv, {})):
                t, c = mt.get(mv, {}).get(cl, 0), mh.get(mv, {}).get(cl, 0)
                cls_err += abs(c - t)
                cls_tot += t
    return {"bins": len(starts), "true_vehicles": tt,
            "counted_vehicles": sum(c["counted"] for c in cells),
            "overall_accuracy": round(1 - err / tt, 4) if tt else None,
            "overall_accuracy_by_class": round(1 - cls_err / cls_tot, 4) if cls_tot else None,
            "per_movement": per_mv, "cells": cells,
            "incomplete_true": sum(b.incomplete for b in a_true.counter.all_bins()),
            "incomplete_tracks": sum(b.incomplete for b in a_hyp.counter.all_bins())}


def format_analytics(r: dict) -> str:
    p, q, c = r["presence"], r["queues"], r["counts"]
    lines = ["analytics:",
             f"  presence: agreement {p['agreement']:.2%} over {p['zones']} zones x {r['frames']} "
             f"frames; true calls {p['true_calls']}, missed {p['missed_calls']}, false "
             f"{p['false_calls']}; on delay |mean| {p['on_delay_s']['mean']} s p90 "
             f"{p['on_delay_s']['p90']} s, off delay |mean| {p['off_delay_s']['mean']} s p90 "
             f"{p['off_delay_s']['p90']} s" if p["agreement"] is not None else
             "  presence: no zones"]
    lines.append(f"  queues: {q['samples']} lane-seconds with a queue ({q['lanes']} lanes, true "
                 f"mean {q['true_mean_vehicles']} max {q['true_max_vehicles']} vehicles); error "
                 f"vehicles mean {q['vehicles']['mean']} p90 {q['vehicles']['p90']}, metres mean "
                 f"{q['metres']['mean']} p90 {q['metres']['p90']}")
    acc = c["overall_accuracy"]
    lines.append(f"  counts: {c['counted_vehicles']} counted / {c['true_vehicles']} true in "
                 f"{c['bins']} bins; overall accuracy "
                 f"{'-' if acc is None else f'{acc:.1%}'} (by class "
                 f"{'-' if c['overall_accuracy_by_class'] is None else format(c['overall_accuracy_by_class'], '.1%')}"
                 f"); incomplete true {c['incomplete_true']}, tracks {c['incomplete_tracks']}")
    if "breakdown" in c:
        lines.append(format_breakdown(c["breakdown"]))
    for mv, m in sorted(c["per_movement"].items()):
        a = "-" if m["accuracy"] is None else f"{m['accuracy']:.0%}"
        lines.append(f"    {mv:<8} {m['turn']:<8} true {m['true']:>4} counted {m['counted']:>4} "
                     f"accuracy {a}")
    return "\n".join(lines)
