"""Tracking scores: CLEAR-MOT, IDF1, ground error and recall by class of difficulty.

Tracking is matched in metres on the road plane, not in pixels: what the service publishes is a
position, so that is what is scored. Per frame the *objects to find* are the ground-truth
vehicles within ``range_m`` of the pole foot that show at least ``min_visible_px`` pixels; the
other ground-truth vehicles are a *don't-care* region (matched like the others, but the match
counts neither as TP nor FP, and missing them is no FN). Hypotheses farther than
``range_m + gate_m`` from the pole cannot reach any scored vehicle and are dropped; an unmatched
hypothesis beyond ``range_m`` is don't-care too (it is outside the scored area), an unmatched one
inside is a false positive.

Matching follows Bernardin & Stiefelhagen 2008 exactly as ``motmetrics`` 1.4 implements it: keep
the last correspondence of each ground-truth object if the pair is still within the gate, solve
the rest with the Hungarian method (maximum cardinality, then minimum total distance), an ID
switch is a scored match whose track differs from the object's last *scored* track. IDF1 is the
global identity matching of Ristani et al. 2016 with the same gate.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from .inputs import EvalError, GtFrame, HypFrame


@dataclass
class EvalParams:
    range_m: float = 60.0
    gate_m: float = 3.0
    min_visible_px: float = 30.0
    stopped_s: float = 10.0
    moving_mps: float = 1.0
    band_m: float = 10.0
    pole_foot: tuple[float, float] = (0.0, 0.0)
    first_seq: int = 0
    # difficulty classes (see DIFFICULTY_CLASSES)
    dark_luma: float = 50.0
    long_shadow_m: float = 5.0
    far_m: float = 40.0


@dataclass
class MatchRecord:
    """Every scored (ground truth, track) pair of the CLEAR-MOT matching."""

    seq: list[int] = field(default_factory=list)
    gt_id: list[int] = field(default_factory=list)
    hyp_id: list[int] = field(default_factory=list)
    dist: list[float] = field(default_factory=list)
    gt_range: list[float] = field(default_factory=list)


# ------------------------------------------------------------------------------ CLEAR-MOT


def _lsa(cost: np.ndarray, valid: np.ndarray) -> list[tuple[int, int]]:
    """Hungarian with forbidden pairs: maximum cardinality first, then minimum total distance."""
    from scipy.optimize import linear_sum_assignment

    if not valid.any():
        return []
    big = 2.0 * (float(cost[valid].max()) + 1.0) * max(cost.shape)
    c = np.where(valid, cost, big)
    r, k = linear_sum_assignment(c)
    return [(int(i), int(j)) for i, j in zip(r, k) if valid[i, j]]


def evaluate_tracking(gt: dict[int, GtFrame], hyp: dict[int, HypFrame], p: EvalParams) -> dict:
    """CLEAR-MOT, IDF1, MT/PT/ML, ground error and stopped/moving recall over the GT frames.

    Frames are those of ``gt`` with ``seq >= p.first_seq``; a frame with no track batch has no
    hypotheses. Track batches for frames not in ``gt`` are ignored (counted in the result).
    """
    pf = np.asarray(p.pole_foot, float)
    seqs = sorted(s for s in gt if s >= p.first_seq)
    last_any: dict[int, int] = {}  # gt id -> last matched track (any match): continuity
    last_care: dict[int, int] = {}  # gt id -> last track of a *scored* match: ID switches
    n_gt = n_fp = n_fn = n_sw = n_dc_match = n_hyp_counted = 0
    rec = MatchRecord()
    traj_frames: dict[int, int] = defaultdict(int)
    traj_matched: dict[int, int] = defaultdict(int)
    idtp_pairs: dict[tuple[int, int], int] = defaultdict(int)
    n_stopped = n_stopped_hit = n_moving = n_moving_hit = 0
    gt_paths: dict[int, list[tuple[float, float]]] = defaultdict(list)
    hyp_paths: dict[int, list[tuple[float, float]]] = defaultdict(list)
    g2 = p.gate_m * p.gate_m
    cls_n = {c: 0 for c in DIFFICULTY_CLASSES}
    cls_hit = {c: 0 for c in DIFFICULTY_CLASSES}

    for s in seqs:
        g = gt[s]
        h = hyp.get(s) or HypFrame(s, np.zeros(0, np.int64), np.zeros((0, 2)))
        g_r = np.hypot(*(g.xy - pf).T) if len(g.ids) else np.zeros(0)
        care = (g_r <= p.range_m) & (g.visible_px >= p.min_visible_px)
        h_r = np.hypot(*(h.xy - pf).T) if len(h.ids) else np.zeros(0)
        keep = h_r <= p.range_m + p.gate_m
        h_ids, h_xy, h_r = h.ids[keep], h.xy[keep], h_r[keep]
        for i in np.flatnonzero(care):
            gt_paths[int(g.ids[i])].append((float(g.xy[i, 0]), float(g.xy[i, 1])))
        for j in range(len(h_ids)):
            hyp_paths[int(h_ids[j])].append((float(h_xy[j, 0]), float(h_xy[j, 1])))

        ng, nh = len(g.ids), len(h_ids)
        d = np.sqrt(((g.xy[:, None, :] - h_xy[None, :, :]) ** 2).sum(-1)) if ng and nh else np.zeros((ng, nh))
        valid = d * d <= g2 + 1e-12
        g_used = np.zeros(ng, bool)
        h_used = np.zeros(nh, bool)
        pairs: list[tuple[int, int]] = []
        # 1. keep established correspondences still inside the gate
        if ng and nh:
            hpos = {int(t): j for j, t in enumerate(h_ids)}
            for i in range(ng):
                t = last_any.get(int(g.ids[i]))
                j = hpos.get(t) if t is not None else None
                if j is not None and not h_used[j] and valid[i, j]:
                    g_used[i] = h_used[j] = True
                    pairs.append((i, j))
            # 2. Hungarian for the rest
            v2 = valid & ~g_used[:, None] & ~h_used[None, :]
            for i, j in _lsa(d, v2):
                g_used[i] = h_used[j] = True
                pairs.append((i, j))

        h_scored = np.zeros(nh, bool)  # matched to a scored GT object
        h_dc = np.zeros(nh, bool)  # matched to a don't-care GT object
        for i, j in pairs:
            gid, tid = int(g.ids[i]), int(h_ids[j])
            last_any[gid] = tid
            if not care[i]:
                h_dc[j] = True
                n_dc_match += 1
                continue
            h_scored[j] = True
            if gid in last_care and last_care[gid] != tid:
                n_sw += 1
            last_care[gid] = tid
            rec.seq.append(s)
            rec.gt_id.append(gid)
            rec.hyp_id.append(tid)
            rec.dist.append(float(d[i, j]))
            rec.gt_range.append(float(g_r[i]))
            traj_matched[gid] += 1
        matched_g = np.zeros(ng, bool)
        for i, _ in pairs:
            matched_g[i] = True

        n_gt += int(care.sum())
        n_fn += int((care & ~matched_g).sum())
        fp_mask = ~h_scored & ~h_dc & (h_r <= p.range_m)
        n_fp += int(fp_mask.sum())
        counted_h = h_scored | fp_mask  # hypotheses that count in IDF1
        n_hyp_counted += int(counted_h.sum())
        for i in np.flatnonzero(care):
            traj_frames[int(g.ids[i])] += 1
        # identity: every (scored GT, counted hypothesis) pair inside the gate could be an IDTP
        if ng and nh:
            ci, cj = np.nonzero(valid & care[:, None] & counted_h[None, :])
            for i, j in zip(ci, cj):
                idtp_pairs[(int(g.ids[i]), int(h_ids[j]))] += 1
        # stopped / moving recall
        stopped = care & (g.stopped_s >= p.stopped_s)
        moving = care & (g.speed_mps >= p.moving_mps)
        n_stopped += int(stopped.sum())
        n_stopped_hit += int((stopped & matched_g).sum())
        n_moving += int(moving.sum())
        n_moving_hit += int((moving & matched_g).sum())
        for c, sel in difficulty_masks(g, g_r, p).items():
            sel = sel & care
            cls_n[c] += int(sel.sum())
            cls_hit[c] += int((sel & matched_g).sum())

    idtp = _idtp(idtp_pairs)
    idfn, idfp = n_gt - idtp, n_hyp_counted - idtp
    dist = np.asarray(rec.dist, float)
    ranges = np.asarray(rec.gt_range, float)
    n_tp = len(dist)

    ratios = [traj_matched[k] / n for k, n in traj_frames.items() if n > 0]
    mt = sum(r >= 0.8 for r in ratios)
    ml = sum(r < 0.2 for r in ratios)

    bands = []
    edges = list(np.arange(0.0, p.range_m, p.band_m)) + [p.range_m]
    for k in range(len(edges) - 1):
        lo, hi = edges[k], edges[k + 1]
        sel = (ranges >= lo) & ((ranges < hi) if k < len(edges) - 2 else (ranges <= hi))
        bands.append({"lo_m": float(lo), "hi_m": float(hi), **_err_stats(dist[sel])})

    return {
        "frames": len(seqs),
        "gt": n_gt,
        "tp": n_tp,
        "fp": n_fp,
        "fn": n_fn,
        "idsw": n_sw,
        "mota": (1.0 - (n_fn + n_fp + n_sw) / n_gt) if n_gt else None,
        "motp_m": float(dist.mean()) if n_tp else None,
        "precision": n_tp / (n_tp + n_fp) if n_tp + n_fp else None,
        "recall": n_tp / n_gt if n_gt else None,
        "idf1": (2 * idtp / (n_gt + n_hyp_counted)) if n_gt + n_hyp_counted else None,
        "idp": idtp / n_hyp_counted if n_hyp_counted else None,
        "idr": idtp / n_gt if n_gt else None,
        "idtp": idtp,
        "idfp": idfp,
        "idfn": idfn,
        "trajectories": len(ratios),
        "mostly_tracked": mt,
        "partially_tracked": len(ratios) - mt - ml,
        "mostly_lost": ml,
        "dontcare_matches": n_dc_match,
        "track_batches_ignored": sum(1 for s in hyp if s not in gt or s < p.first_seq),
        "error_m": _err_stats(dist),
        "error_by_range": bands,
        "stopped": {"gt": n_stopped, "matched": n_stopped_hit,
                    "recall": n_stopped_hit / n_stopped if n_stopped else None},
        "moving": {"gt": n_moving, "matched": n_moving_hit,
                   "recall": n_moving_hit / n_moving if n_moving else None},
        "classes": {c: {"gt": cls_n[c], "matched": cls_hit[c],
                        "recall": cls_hit[c] / cls_n[c] if cls_n[c] else None}
                    for c in DIFFICULTY_CLASSES},
        "params": {"range_m": p.range_m, "gate_m": p.gate_m, "min_visible_px": p.min_visible_px,
                   "stopped_s": p.stopped_s, "moving_mps": p.moving_mps,
                   "pole_foot": list(p.pole_foot), "first_seq": p.first_seq,
                   "dark_luma": p.dark_luma, "long_shadow_m": p.long_shadow_m,
                   "far_m": p.far_m},
        # for the plot; dropped from the JSON by main()
        "_gt_paths": gt_paths,
        "_hyp_paths": hyp_paths,
    }


# Recall by class of difficulty. Each class is a subset of the scored ground truth
# (in range, visible); a vehicle can be in several. Classes whose field a gt.jsonl lacks are empty.
DIFFICULTY_CLASSES = {
    "queued": "its ground-truth silhouette region (vehicle pixels, gaps <= 2 px closed) holds "
              "other vehicles too (gt region_n >= 2): one foreground region, several vehicles",
    "isolated": "alone in its silhouette region (region_n == 1)",
    "dark": "paint luma below dark_luma (default 50 of 255; asphalt is ~95, asphalt in shadow "
            "~50): darker than the shadowed road",
    "long_shadow": "its cast shadow reaches more than long_shadow_m (default 5 m) beyond its "
                   "footprint (low sun)",
    "far": "more than far_m (default 40 m) from the pole foot",
}


def difficulty_masks(g: GtFrame, g_r: np.ndarray, p: EvalParams) -> dict[str, np.ndarray]:
    """Boolean (N,) membership of each ground-truth object of a frame in every class."""
    n = len(g.ids)
    nan = np.full(n, math.nan)

    def f(a):
        return nan if a is None or len(a) != n else a

    reg, lum, sh = f(g.region_n), f(g.body_luma), f(g.shadow_m)
    with np.errstate(invalid="ignore"):
        return {"queued": reg >= 2, "isolated": reg == 1, "dark": lum < p.dark_luma,
                "long_shadow": sh > p.long_shadow_m,
                "far": g_r > p.far_m if len(g_r) == n else np.zeros(n, bool)}


def steady_first_seq(gt: dict[int, GtFrame], from_s: float, fps: float | None = None) -> int | None:
    """First frame at or after ``from_s`` seconds (by gt ``t_s``, else seq / fps); None if the
    clip is not that long."""
    seqs = sorted(gt)
    for s in seqs:
        t = gt[s].t_s
        if not math.isfinite(t):
            if not fps:
                raise EvalError("gt.jsonl has no t_s: the steady state needs the frame rate")
            t = s / fps
        if t >= from_s - 1e-9:
            return s
    return None


def evaluate_whole_and_steady(gt: dict[int, GtFrame], hyp: dict[int, HypFrame], p: EvalParams,
                              steady_from_s: float = 60.0, fps: float | None = None) -> dict:
    """Tracking scored over the whole clip (from ``p.first_seq``) and over the steady state (from
    ``steady_from_s`` seconds on, when the background model has long settled). ``steady`` is None
    when the clip is shorter than that: the four standard scenes must be 120 s for it."""
    from dataclasses import replace

    whole = evaluate_tracking(gt, hyp, p)
    first = steady_first_seq(gt, steady_from_s, fps) if steady_from_s > 0 else None
    steady = None
    if first is not None:
        steady = evaluate_tracking(gt, hyp, replace(p, first_seq=max(first, p.first_seq)))
    return {"whole": whole, "steady": steady, "steady_from_s": steady_from_s,
            "steady_first_seq": first}


def _idtp(pairs: dict[tuple[int, int], int]) -> int:
    """Global GT-id <-> track-id assignment maximising identity true positives (Ristani 2016).

    Minimising IDFN + IDFP over a bipartite graph with dummy nodes is the same as maximising the
    summed co-occurrence counts of the assigned pairs, which is what is solved here.
    """
    from scipy.optimize import linear_sum_assignment

    if not pairs:
        return 0
    gids = sorted({g for g, _ in pairs})
    hids = sorted({h for _, h in pairs})
    gi = {g: k for k, g in enumerate(gids)}
    hi = {h: k for k, h in enumerate(hids)}
    m = np.zeros((len(gids), len(hids)))
    for (g, h), n in pairs.items():
        m[gi[g], hi[h]] = n
    r, c = linear_sum_assignment(m, maximize=True)
    return int(m[r, c].sum())


def _err_stats(d: np.ndarray) -> dict:
    if d.size == 0:
        return {"n": 0, "mean": None, "median": None, "p95": None, "max": None}
    return {"n": int(d.size), "mean": float(d.mean()), "median": float(np.median(d)),
            "p95": float(np.percentile(d, 95)), "max": float(d.max())}
