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
    heading_err: list[float] = field(default_factory=list)  # deg, NaN: GT too slow or no heading
    speed_err: list[float] = field(default_factory=list)  # m/s, |track - GT| (NaN: not published)


# ------------------------------------------------------------------------------ CLEAR-MOT


def assign_pairs(cost: np.ndarray, valid: np.ndarray) -> list[tuple[int, int]]:
    """Hungarian with forbidden pairs: maximum cardinality first, then minimum total distance."""
    from scipy.optimize import linear_sum_assignment

    if not valid.any():
        return []
    big = 2.0 * (float(cost[valid].max()) + 1.0) * max(cost.shape)
    c = np.where(valid, cost, big)
    r, k = linear_sum_assignment(c)
    return [(int(i), int(j)) for i, j in zip(r, k) if valid[i, j]]


HEADING_MIN_SPEED_MPS = 1.0  # a slower ground-truth vehicle has no heading worth scoring


@dataclass
class ScoredFrame:
    """One frame prepared for matching: which ground truth is scored (``care``), the hypotheses
    that can reach it, and every GT-track distance."""

    seq: int
    g: GtFrame
    g_r: np.ndarray  # (N,) ground distance of each GT object from the pole foot
    care: np.ndarray  # (N,) bool: in range and visible enough to be scored
    h_ids: np.ndarray  # (M,) tracks within range_m + gate_m
    h_xy: np.ndarray
    h_r: np.ndarray
    h_heading: np.ndarray | None
    h_speed: np.ndarray | None
    d: np.ndarray  # (N, M) metres
    valid: np.ndarray  # (N, M) bool: inside the gate

    @classmethod
    def of(cls, g: GtFrame, h: HypFrame | None, p: EvalParams, pf: np.ndarray) -> ScoredFrame:
        h = h or HypFrame(g.seq, np.zeros(0, np.int64), np.zeros((0, 2)))
        g_r = np.hypot(*(g.xy - pf).T) if len(g.ids) else np.zeros(0)
        care = (g_r <= p.range_m) & (g.visible_px >= p.min_visible_px)
        h_r = np.hypot(*(h.xy - pf).T) if len(h.ids) else np.zeros(0)
        keep = h_r <= p.range_m + p.gate_m
        h_ids, h_xy, h_r = h.ids[keep], h.xy[keep], h_r[keep]
        ng, nh = len(g.ids), len(h_ids)
        d = np.sqrt(((g.xy[:, None, :] - h_xy[None, :, :]) ** 2).sum(-1)) if ng and nh \
            else np.zeros((ng, nh))
        valid = d * d <= p.gate_m * p.gate_m + 1e-12
        return cls(g.seq, g, g_r, care, h_ids, h_xy, h_r,
                   None if h.heading_deg is None else h.heading_deg[keep],
                   None if h.speed_mps is None else h.speed_mps[keep], d, valid)


class ClearMotMatcher:
    """The per-frame correspondence of Bernardin & Stiefelhagen as motmetrics implements it:
    established pairs still inside the gate are kept, the rest solved by the Hungarian method."""

    def __init__(self) -> None:
        self.last_any: dict[int, int] = {}  # gt id -> last matched track (any match): continuity

    def match(self, f: ScoredFrame) -> list[tuple[int, int]]:
        ng, nh = len(f.g.ids), len(f.h_ids)
        if not (ng and nh):
            return []
        g_used = np.zeros(ng, bool)
        h_used = np.zeros(nh, bool)
        pairs: list[tuple[int, int]] = []
        hpos = {int(t): j for j, t in enumerate(f.h_ids)}
        for i in range(ng):  # 1. keep established correspondences still inside the gate
            t = self.last_any.get(int(f.g.ids[i]))
            j = hpos.get(t) if t is not None else None
            if j is not None and not h_used[j] and f.valid[i, j]:
                g_used[i] = h_used[j] = True
                pairs.append((i, j))
        v2 = f.valid & ~g_used[:, None] & ~h_used[None, :]  # 2. Hungarian for the rest
        for i, j in assign_pairs(f.d, v2):
            g_used[i] = h_used[j] = True
            pairs.append((i, j))
        for i, j in pairs:
            self.last_any[int(f.g.ids[i])] = int(f.h_ids[j])
        return pairs


@dataclass
class Recall:
    """How many of a subset of the scored ground truth were matched."""

    gt: int = 0
    matched: int = 0

    def add(self, sel: np.ndarray, matched: np.ndarray) -> None:
        self.gt += int(sel.sum())
        self.matched += int((sel & matched).sum())

    def as_dict(self) -> dict:
        return {"gt": self.gt, "matched": self.matched,
                "recall": self.matched / self.gt if self.gt else None}


@dataclass
class TrackingTally:
    """Everything :func:`evaluate_tracking` counts, frame by frame; ``result`` turns it into the
    scores."""

    gt: int = 0
    fp: int = 0
    fn: int = 0
    idsw: int = 0
    dontcare_matches: int = 0
    hyp_counted: int = 0  # hypotheses that count in IDF1
    matches: MatchRecord = field(default_factory=MatchRecord)
    traj_frames: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    traj_matched: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    idtp_pairs: dict[tuple[int, int], int] = field(default_factory=lambda: defaultdict(int))
    last_care: dict[int, int] = field(default_factory=dict)  # gt id -> track of its last scored match
    stopped: Recall = field(default_factory=Recall)
    moving: Recall = field(default_factory=Recall)
    classes: dict[str, Recall] = field(
        default_factory=lambda: {c: Recall() for c in DIFFICULTY_CLASSES})

    def add_frame(self, f: ScoredFrame, pairs: list[tuple[int, int]], p: EvalParams) -> None:
        g, care = f.g, f.care
        nh = len(f.h_ids)
        h_scored = np.zeros(nh, bool)  # matched to a scored GT object
        h_dc = np.zeros(nh, bool)  # matched to a don't-care GT object
        matched_g = np.zeros(len(g.ids), bool)
        for i, j in pairs:
            matched_g[i] = True
            if not care[i]:
                h_dc[j] = True
                self.dontcare_matches += 1
                continue
            h_scored[j] = True
            self._scored_match(f, i, j)
        self.gt += int(care.sum())
        self.fn += int((care & ~matched_g).sum())
        fp_mask = ~h_scored & ~h_dc & (f.h_r <= p.range_m)
        self.fp += int(fp_mask.sum())
        counted_h = h_scored | fp_mask
        self.hyp_counted += int(counted_h.sum())
        for i in np.flatnonzero(care):
            self.traj_frames[int(g.ids[i])] += 1
        # identity: every (scored GT, counted hypothesis) pair inside the gate could be an IDTP
        if len(g.ids) and nh:
            ci, cj = np.nonzero(f.valid & care[:, None] & counted_h[None, :])
            for i, j in zip(ci, cj):
                self.idtp_pairs[(int(g.ids[i]), int(f.h_ids[j]))] += 1
        self.stopped.add(care & (g.stopped_s >= p.stopped_s), matched_g)
        self.moving.add(care & (g.speed_mps >= p.moving_mps), matched_g)
        for c, sel in difficulty_masks(g, f.g_r, p).items():
            self.classes[c].add(sel & care, matched_g)

    def _scored_match(self, f: ScoredFrame, i: int, j: int) -> None:
        gid, tid = int(f.g.ids[i]), int(f.h_ids[j])
        if gid in self.last_care and self.last_care[gid] != tid:
            self.idsw += 1
        self.last_care[gid] = tid
        m = self.matches
        m.seq.append(f.seq)
        m.gt_id.append(gid)
        m.hyp_id.append(tid)
        m.dist.append(float(f.d[i, j]))
        m.gt_range.append(float(f.g_r[i]))
        gs = float(f.g.speed_mps[i])
        gh = math.nan if f.g.heading_deg is None else float(f.g.heading_deg[i])
        hh = math.nan if f.h_heading is None else float(f.h_heading[j])
        hs = math.nan if f.h_speed is None else float(f.h_speed[j])
        m.heading_err.append(abs((hh - gh + 180.0) % 360.0 - 180.0)
                             if gs > HEADING_MIN_SPEED_MPS else math.nan)
        m.speed_err.append(abs(hs - gs))
        self.traj_matched[gid] += 1

    def result(self, p: EvalParams, frames: int, batches_ignored: int) -> dict:
        idtp = _idtp(self.idtp_pairs)
        n_gt, n_hyp = self.gt, self.hyp_counted
        dist = np.asarray(self.matches.dist, float)
        n_tp = len(dist)
        ratios = [self.traj_matched[k] / n for k, n in self.traj_frames.items() if n > 0]
        mt = sum(r >= 0.8 for r in ratios)
        ml = sum(r < 0.2 for r in ratios)
        head = np.asarray(self.matches.heading_err, float)
        speed = np.asarray(self.matches.speed_err, float)
        return {
            "frames": frames,
            "gt": n_gt,
            "tp": n_tp,
            "fp": self.fp,
            "fn": self.fn,
            "idsw": self.idsw,
            "mota": (1.0 - (self.fn + self.fp + self.idsw) / n_gt) if n_gt else None,
            "motp_m": float(dist.mean()) if n_tp else None,
            "precision": n_tp / (n_tp + self.fp) if n_tp + self.fp else None,
            "recall": n_tp / n_gt if n_gt else None,
            "idf1": (2 * idtp / (n_gt + n_hyp)) if n_gt + n_hyp else None,
            "idp": idtp / n_hyp if n_hyp else None,
            "idr": idtp / n_gt if n_gt else None,
            "idtp": idtp,
            "idfp": n_hyp - idtp,
            "idfn": n_gt - idtp,
            "trajectories": len(ratios),
            "mostly_tracked": mt,
            "partially_tracked": len(ratios) - mt - ml,
            "mostly_lost": ml,
            "dontcare_matches": self.dontcare_matches,
            "track_batches_ignored": batches_ignored,
            "error_m": _err_stats(dist),
            "error_by_range": _error_by_range(dist, np.asarray(self.matches.gt_range, float), p),
            "stopped": self.stopped.as_dict(),
            "moving": self.moving.as_dict(),
            "classes": {c: r.as_dict() for c, r in self.classes.items()},
            "params": {"range_m": p.range_m, "gate_m": p.gate_m, "min_visible_px": p.min_visible_px,
                       "stopped_s": p.stopped_s, "moving_mps": p.moving_mps,
                       "pole_foot": list(p.pole_foot), "first_seq": p.first_seq,
                       "dark_luma": p.dark_luma, "long_shadow_m": p.long_shadow_m,
                       "far_m": p.far_m},
            # matched pairs whose GT vehicle moves faster than min_speed_mps; wrapped to 0-180
            "heading_error_deg": {**_err_stats(head[np.isfinite(head)]),
                                  "min_speed_mps": HEADING_MIN_SPEED_MPS},
            "speed_error_mps": _err_stats(speed[np.isfinite(speed)]),  # |track - GT|, matched
        }


def _error_by_range(dist: np.ndarray, ranges: np.ndarray, p: EvalParams) -> list[dict]:
    """Ground error of the matched pairs in bands of ``band_m`` from the pole foot."""
    bands = []
    edges = list(np.arange(0.0, p.range_m, p.band_m)) + [p.range_m]
    for k in range(len(edges) - 1):
        lo, hi = edges[k], edges[k + 1]
        sel = (ranges >= lo) & ((ranges < hi) if k < len(edges) - 2 else (ranges <= hi))
        bands.append({"lo_m": float(lo), "hi_m": float(hi), **_err_stats(dist[sel])})
    return bands


def scored_frames(gt: dict[int, GtFrame], hyp: dict[int, HypFrame], p: EvalParams):
    """The frames scored (``seq >= p.first_seq``, in order), prepared for matching."""
    pf = np.asarray(p.pole_foot, float)
    for s in sorted(s for s in gt if s >= p.first_seq):
        yield ScoredFrame.of(gt[s], hyp.get(s), p, pf)


def evaluate_tracking(gt: dict[int, GtFrame], hyp: dict[int, HypFrame], p: EvalParams) -> dict:
    """CLEAR-MOT, IDF1, MT/PT/ML, ground error, stopped/moving recall, heading and speed error
    over the GT frames.

    Frames are those of ``gt`` with ``seq >= p.first_seq``; a frame with no track batch has no
    hypotheses. Track batches for frames not in ``gt`` are ignored (counted in the result).
    """
    matcher = ClearMotMatcher()
    tally = TrackingTally()
    frames = 0
    for f in scored_frames(gt, hyp, p):
        tally.add_frame(f, matcher.match(f), p)
        frames += 1
    ignored = sum(1 for s in hyp if s not in gt or s < p.first_seq)
    return tally.result(p, frames, ignored)


@dataclass
class TrackPaths:
    """Where the scored ground truth and the tracks went (the ``rspu eval --plot`` figure)."""

    gt: dict[int, list[tuple[float, float]]]
    tracks: dict[int, list[tuple[float, float]]]


def scored_paths(gt: dict[int, GtFrame], hyp: dict[int, HypFrame], p: EvalParams) -> TrackPaths:
    """The positions, per id, of the ground truth that is scored and of the tracks that can
    reach it, over the frames :func:`evaluate_tracking` scores."""
    gp: dict[int, list[tuple[float, float]]] = defaultdict(list)
    hp: dict[int, list[tuple[float, float]]] = defaultdict(list)
    for f in scored_frames(gt, hyp, p):
        for i in np.flatnonzero(f.care):
            gp[int(f.g.ids[i])].append((float(f.g.xy[i, 0]), float(f.g.xy[i, 1])))
        for j in range(len(f.h_ids)):
            hp[int(f.h_ids[j])].append((float(f.h_xy[j, 0]), float(f.h_xy[j, 1])))
    return TrackPaths(dict(gp), dict(hp))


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
