"""``rspu eval``: score tracks (CLEAR-MOT, IDF1, ground error) and masks (CDnet) against truth.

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

Pixel metrics follow the CDnet 2014 comparator: frames inside ``temporalROI.txt``, pixels inside
``ROI.bmp``, ground-truth 85 (outside ROI) and 170 (unknown) are skipped, 50 (shadow) is
background, 255 is foreground; counts are summed over the sequence before the ratios.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# --------------------------------------------------------------------------------- data model


@dataclass
class GtFrame:
    """One frame of ground truth as arrays (fast to match)."""

    seq: int
    ids: np.ndarray  # (N,) int64
    xy: np.ndarray  # (N, 2) ENU metres
    visible_px: np.ndarray  # (N,) float
    speed_mps: np.ndarray  # (N,)
    stopped_s: np.ndarray  # (N,)
    # difficulty fields of ``rspu simulate`` (NaN where a gt.jsonl does not have them)
    t_s: float = math.nan
    body_luma: np.ndarray | None = None  # (N,) paint luma 0-255
    shadow_m: np.ndarray | None = None  # (N,) cast shadow length on the road
    region_n: np.ndarray | None = None  # (N,) vehicles in its ground-truth silhouette region


@dataclass
class HypFrame:
    seq: int
    ids: np.ndarray  # (M,) int64
    xy: np.ndarray  # (M, 2)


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


class EvalError(Exception):
    """An input problem the user must fix (the CLI exits 2)."""


def _empty_gt(seq: int) -> GtFrame:
    z = np.zeros(0)
    return GtFrame(seq, np.zeros(0, np.int64), np.zeros((0, 2)), z, z, z)


def load_gt(path: str | Path) -> dict[int, GtFrame]:
    """Read ``gt.jsonl`` (one JSON object per frame, ``seq`` 0-based)."""
    frames: dict[int, GtFrame] = {}
    with open(path, "rb") as f:
        for ln, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                d = json.loads(line)
                seq = int(d["seq"])
                objs = d.get("objects", [])
                ids = np.array([int(o["id"]) for o in objs], np.int64)
                xy = np.array([[float(o["x_m"]), float(o["y_m"])] for o in objs], float).reshape(-1, 2)
                vis = np.array([float(o.get("visible_px", math.inf)) for o in objs], float)
                spd = np.array([float(o.get("speed_mps", 0.0)) for o in objs], float)
                stp = np.array([float(o.get("stopped_s", 0.0)) for o in objs], float)
                extra = {k: np.array([float(o.get(k, math.nan)) for o in objs], float)
                         for k in ("body_luma", "shadow_m", "region_n")}
                t_s = float(d.get("t_s", math.nan))
            except (KeyError, ValueError, TypeError) as e:
                raise EvalError(f"{path}:{ln}: bad ground-truth line ({e})") from e
            frames[seq] = GtFrame(seq, ids, xy, vis, spd, stp, t_s, **extra)
    return frames


def load_tracks(path: str | Path) -> dict[int, HypFrame]:
    """Read ``rspu.tracks/1`` JSON lines; a repeated ``seq`` keeps the last batch."""
    from . import messages

    frames: dict[int, HypFrame] = {}
    with open(path, "rb") as f:
        for ln, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                b = messages.from_json(line)
            except Exception as e:  # msgspec.ValidationError / DecodeError
                raise EvalError(f"{path}:{ln}: not an rspu.tracks/1 batch ({e})") from e
            ids = np.array([o.track_id for o in b.objects], np.int64)
            xy = np.array([[o.x_m, o.y_m] for o in b.objects], float).reshape(-1, 2)
            ok = np.isfinite(xy).all(axis=1)
            frames[b.seq] = HypFrame(b.seq, ids[ok], xy[ok])
    return frames


def pole_foot_from_site(site_toml: str | Path) -> tuple[float, float]:
    from . import config
    from .geometry import camera

    cfg = config.load(site_toml)
    pf = camera.FisheyeCamera.from_config(cfg.camera).pole_foot
    return float(pf[0]), float(pf[1])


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


# Recall by class of difficulty (issue 9). Each class is a subset of the scored ground truth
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


SUMMARY_COLUMNS = (  # key, header, format
    ("mota", "MOTA", "6.3f"), ("idf1", "IDF1", "5.3f"), ("err_mean", "err", "5.2f"),
    ("err_p95", "p95", "5.2f"), ("stopped_r", "stopR", "5.3f"), ("moving_r", "movR", "5.3f"),
    ("pixel_f", "pixF", "5.3f"), ("queued_r", "queuR", "5.3f"), ("isolated_r", "isoR", "5.3f"),
    ("dark_r", "darkR", "5.3f"), ("long_shadow_r", "shdR", "5.3f"), ("far_r", "farR", "5.3f"),
)


def summary_row(tracking: dict | None, pixels: dict | None = None) -> dict:
    """The headline numbers of one scored run, flat (None where not measured)."""
    t, px = tracking or {}, pixels or {}
    cl = t.get("classes", {})

    def rec(c):
        return (cl.get(c) or {}).get("recall")

    return {"mota": t.get("mota"), "idf1": t.get("idf1"),
            "err_mean": (t.get("error_m") or {}).get("mean"),
            "err_p95": (t.get("error_m") or {}).get("p95"),
            "stopped_r": (t.get("stopped") or {}).get("recall"),
            "moving_r": (t.get("moving") or {}).get("recall"),
            "pixel_f": px.get("f_measure"),
            **{f"{c}_r": rec(c) for c in DIFFICULTY_CLASSES}}


def format_summary(rows: list[tuple[str, dict]], label: str = "") -> str:
    """Rows of :func:`summary_row` as one fixed-width table."""
    w = max([len(label)] + [len(n) for n, _ in rows]) + 1
    widths = [int(fmt.split(".")[0]) for _, _, fmt in SUMMARY_COLUMNS]
    hdr = f"{label:<{w}}" + " ".join(f"{h:>{wd}}" for (_, h, _), wd in zip(SUMMARY_COLUMNS, widths))
    out = [hdr]
    for name, r in rows:
        cells = []
        for (k, _, fmt), wd in zip(SUMMARY_COLUMNS, widths):
            v = r.get(k)
            cells.append(f"{'-':>{wd}}" if v is None or (isinstance(v, float) and math.isnan(v))
                         else format(v, fmt))
        out.append(f"{name:<{w}}" + " ".join(cells))
    return "\n".join(out)


def mean_rows(rows: list[dict]) -> dict:
    """Column means over rows (ignoring None)."""
    out = {}
    for k, _, _ in SUMMARY_COLUMNS:
        v = [r[k] for r in rows if r.get(k) is not None]
        out[k] = float(np.mean(v)) if v else None
    return out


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


# ------------------------------------------------------------------------------- pixels

# CDnet ground-truth value -> 0 background, 2 foreground, 4 not scored; adding the predicted bit
# (0/1) gives one code per (truth, prediction) pair, counted with a single histogram per frame
_CDNET_LUT = np.zeros(256, np.uint8)
_CDNET_LUT[255] = 2
_CDNET_LUT[85] = 4
_CDNET_LUT[170] = 4


class MissingMask(EvalError):
    def __init__(self, frame: int, path: Path) -> None:
        self.frame = frame
        super().__init__(f"predicted mask for scored frame {frame} is missing: {path}")


def temporal_roi(gt_dir: Path) -> tuple[int, int] | None:
    f = gt_dir / "temporalROI.txt"
    if not f.exists():
        return None
    a = f.read_text().split()
    return int(a[0]), int(a[1])


def pixel_metrics(gt_dir: str | Path, mask_dir: str | Path, frames: tuple[int, int] | None = None,
                  workers: int = 2) -> dict:
    """CDnet 2014 counts summed over the scored frames (1-based file numbers).

    ``frames`` defaults to ``temporalROI.txt`` or, without it, every ``groundtruth/gt*.png``.
    Raises MissingMask for the first scored frame without ``bin%06d.png``.
    """
    import cv2

    gt_dir, mask_dir = Path(gt_dir), Path(mask_dir)
    gdir = gt_dir / "groundtruth"
    if frames is None:
        frames = temporal_roi(gt_dir)
    if frames is None:
        nums = sorted(int(f.stem[2:]) for f in gdir.glob("gt[0-9]*.png"))
        if not nums:
            raise EvalError(f"no ground-truth masks in {gdir}")
        frames = (nums[0], nums[-1])
    first, last = frames
    todo = list(range(first, last + 1))
    for n in todo:  # fail before any work, with the first missing frame
        if not (mask_dir / f"bin{n:06d}.png").exists():
            raise MissingMask(n, mask_dir / f"bin{n:06d}.png")
        if not (gdir / f"gt{n:06d}.png").exists():
            raise EvalError(f"ground-truth mask for scored frame {n} is missing: {gdir}/gt{n:06d}.png")

    roi_img = None
    roi_path = gt_dir / "ROI.bmp"
    if roi_path.exists():
        roi_img = cv2.imread(str(roi_path), cv2.IMREAD_GRAYSCALE)
    state: dict = {"roi_out": None, "shape": None, "resized": 0}

    def count(n: int) -> np.ndarray:
        g = cv2.imread(str(gdir / f"gt{n:06d}.png"), cv2.IMREAD_GRAYSCALE)
        b = cv2.imread(str(mask_dir / f"bin{n:06d}.png"), cv2.IMREAD_GRAYSCALE)
        if g is None:
            raise EvalError(f"cannot read {gdir}/gt{n:06d}.png")
        if b is None:
            raise EvalError(f"cannot read {mask_dir}/bin{n:06d}.png")
        if b.shape != g.shape:
            b = cv2.resize(b, (g.shape[1], g.shape[0]), interpolation=cv2.INTER_NEAREST)
            state["resized"] += 1
        code = cv2.LUT(g, _CDNET_LUT)
        ro = _roi_out(g.shape)
        if ro is not None:
            code = cv2.max(code, ro)
        _, pos = cv2.threshold(b, 127, 1, cv2.THRESH_BINARY)
        code = cv2.add(code, pos)
        if code.size < 1 << 24:  # calcHist counts in float32: exact below 2^24 pixels
            h = cv2.calcHist([code], [0], None, [6], [0, 6]).ravel()
        else:
            h = np.bincount(code.ravel(), minlength=6)
        # codes: 0 bg/neg (TN), 1 bg/pos (FP), 2 fg/neg (FN), 3 fg/pos (TP), 4-5 not scored
        return np.array([h[3], h[1], h[0], h[2]], np.int64)

    def _roi_out(shape: tuple[int, int]) -> np.ndarray | None:
        if roi_img is None:
            return None
        if state["shape"] != shape:  # computed once (per GT size)
            r = roi_img
            if r.shape != shape:
                r = cv2.resize(r, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
            state["roi_out"] = np.where(r > 127, 0, 4).astype(np.uint8)
            state["shape"] = shape
        return state["roi_out"]

    if todo:
        _roi_out(cv2.imread(str(gdir / f"gt{todo[0]:06d}.png"), cv2.IMREAD_GRAYSCALE).shape)
    with ThreadPoolExecutor(max_workers=max(1, workers)) as ex:
        tot = sum(ex.map(count, todo), np.zeros(4, np.int64))
    if state["resized"]:
        print(f"rspu eval: warning: {state['resized']} predicted masks differ in size from the "
              "ground truth; resized with nearest neighbour", file=sys.stderr)
    tp, fp, tn, fn = (int(x) for x in tot)
    return {"frames": len(todo), "first": first, "last": last, **cdnet_ratios(tp, fp, tn, fn)}


def cdnet_ratios(tp: int, fp: int, tn: int, fn: int) -> dict:
    """The CDnet 2014 ratios from summed counts.

    FNR is FN / (TP + FN) (= 1 - recall), as in the CDnet code. The thesis prints FN / (FP + TN),
    which is a typo (that denominator is the number of negatives).
    """
    def div(a: float, b: float) -> float | None:
        return a / b if b else None

    prec, rec = div(tp, tp + fp), div(tp, tp + fn)
    total = tp + fp + tn + fn
    f = (2 * prec * rec / (prec + rec)) if prec is not None and rec is not None and prec + rec else None
    return {"tp": tp, "fp": fp, "tn": tn, "fn": fn, "precision": prec, "recall": rec,
            "specificity": div(tn, tn + fp), "fpr": div(fp, fp + tn), "fnr": div(fn, tp + fn),
            "pwc": div(100.0 * (fp + fn), total), "f_measure": f}


# ------------------------------------------------------------------------------- report


def _f(v: float | None, nd: int = 3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def _format_classes(t: dict) -> list[str]:
    cl = t.get("classes")
    if not cl or not any(v["gt"] for v in cl.values()):
        return []
    pr = t["params"]
    names = {"queued": "queued (region with others)", "isolated": "isolated",
             "dark": f"dark (luma < {pr.get('dark_luma', 50):g})",
             "long_shadow": f"long shadow (> {pr.get('long_shadow_m', 5):g} m)",
             "far": f"far (> {pr.get('far_m', 40):g} m)"}
    cells = [f"{names[c]} {_f(v['recall'])} ({v['matched']}/{v['gt']})" for c, v in cl.items()]
    return ["  recall by difficulty: " + ", ".join(cells[:2]) + ",", "    " + ", ".join(cells[2:])]


def format_whole_steady(res: dict) -> str:
    """Whole clip next to the steady state (``res['steady']`` from :func:`run_eval`)."""
    st = res.get("steady")
    if not st:
        return ""
    rows = [("whole clip", summary_row(res.get("tracking"), res.get("pixels")))]
    if st.get("first_seq") is None:
        return (f"Steady state (from {st['from_s']:g} s): the clip is shorter; score a longer "
                "clip (the standard scenes: --seconds 120)")
    rows.append((f"from {st['from_s']:g} s", summary_row(st.get("tracking"), st.get("pixels"))))
    return (f"Whole clip vs steady state (from {st['from_s']:g} s = frame {st['first_seq']})\n"
            + format_summary(rows))


def format_report(res: dict) -> str:
    out: list[str] = []
    t = res.get("tracking")
    if t:
        pr = t["params"]
        out += [f"Tracking (CLEAR-MOT on the road plane, gate {pr['gate_m']:g} m, range "
                f"{pr['range_m']:g} m, visible >= {pr['min_visible_px']:g} px)",
                f"  frames {t['frames']}   GT {t['gt']}   TP {t['tp']}   FP {t['fp']}   "
                f"FN {t['fn']}   IDSW {t['idsw']}   (don't-care matches {t['dontcare_matches']})",
                f"  MOTA {_f(t['mota'])}   MOTP {_f(t['motp_m'])} m   IDF1 {_f(t['idf1'])}   "
                f"IDP {_f(t['idp'])}   IDR {_f(t['idr'])}   precision {_f(t['precision'])}   "
                f"recall {_f(t['recall'])}",
                f"  trajectories {t['trajectories']}: mostly tracked {t['mostly_tracked']}, "
                f"partially {t['partially_tracked']}, mostly lost {t['mostly_lost']}",
                f"  recall of stopped vehicles (>= {pr['stopped_s']:g} s) "
                f"{_f(t['stopped']['recall'])} ({t['stopped']['matched']}/{t['stopped']['gt']}),"
                f" of moving (>= {pr['moving_mps']:g} m/s) {_f(t['moving']['recall'])} "
                f"({t['moving']['matched']}/{t['moving']['gt']})",
                *_format_classes(t),
                "",
                "Positioning error (m) of matched pairs, by ground distance from the pole",
                f"  {'range':>10} {'n':>7} {'mean':>7} {'median':>7} {'p95':>7} {'max':>7}"]
        rows = [(f"{b['lo_m']:g}-{b['hi_m']:g} m", b) for b in t["error_by_range"]]
        rows.append(("all", t["error_m"]))
        for name, b in rows:
            out.append(f"  {name:>10} {b['n']:>7} {_f(b['mean']):>7} {_f(b['median']):>7} "
                       f"{_f(b['p95']):>7} {_f(b['max']):>7}")
        if t["track_batches_ignored"]:
            out.append(f"  ({t['track_batches_ignored']} track batches had no GT frame; ignored)")
    px = res.get("pixels")
    if px:
        if out:
            out.append("")
        out += [f"Pixels (CDnet 2014 rules, frames {px['first']}-{px['last']}, {px['frames']} scored)",
                f"  TP {px['tp']}   FP {px['fp']}   TN {px['tn']}   FN {px['fn']}",
                f"  precision {_f(px['precision'], 4)}   recall {_f(px['recall'], 4)}   "
                f"FPR {_f(px['fpr'], 4)}   FNR {_f(px['fnr'], 4)}   PWC {_f(px['pwc'], 4)}   "
                f"F-measure {_f(px['f_measure'], 4)}"]
    return "\n".join(out)


# ---------------------------------------------------------------------------------- CLI


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gt", required=True, metavar="DIR",
                   help="scene directory: gt.jsonl + site.toml (tracking) and/or groundtruth/"
                        "gt%%06d.png, ROI.bmp, temporalROI.txt (pixels; a CDnet folder works)")
    p.add_argument("--tracks", metavar="FILE", help="rspu.tracks/1 JSON lines (rspu replay)")
    p.add_argument("--masks", metavar="DIR", help="predicted masks bin%%06d.png (1-based, 0/255)")
    p.add_argument("--plot", metavar="PNG", help="write a figure (trajectories, error by range)")
    p.add_argument("--json", metavar="FILE", help="write every number as JSON")
    p.add_argument("--site", metavar="TOML", help="camera config for the pole foot "
                   "(default DIR/site.toml; without one the ENU origin is used)")
    p.add_argument("--range", type=float, default=60.0, dest="range_m", metavar="M",
                   help="score GT vehicles within this ground distance of the pole foot "
                        "(default 60, as the thesis); farther ones are don't-care")
    p.add_argument("--gate", type=float, default=3.0, dest="gate_m", metavar="M",
                   help="largest GT-track distance that can be a match (default 3)")
    p.add_argument("--min-visible-px", type=float, default=30.0, metavar="N",
                   help="score only GT vehicles with at least N visible pixels after occlusion "
                        "(default 30): a car hidden behind a bus, or a sliver at the image edge, "
                        "cannot be detected from the image; it is don't-care (finding it is no "
                        "TP, missing it is no FN, a track on it is no FP)")
    p.add_argument("--stopped-s", type=float, default=10.0, metavar="S",
                   help="a GT vehicle stopped for at least S seconds counts as stopped (default 10)")
    p.add_argument("--moving-mps", type=float, default=1.0, metavar="V",
                   help="a GT vehicle at least this fast counts as moving (default 1.0)")
    p.add_argument("--first-seq", type=int, default=0, metavar="N",
                   help="score tracking from 0-based frame N on (e.g. skip background warm-up)")
    p.add_argument("--steady-from", type=float, default=60.0, metavar="S",
                   help="also score the steady state, from S seconds of the clip on (default "
                        "60; 0 = off), and print it next to the whole clip")
    p.add_argument("--dark-luma", type=float, default=50.0, metavar="L",
                   help="difficulty class 'dark': paint luma below L (default 50)")
    p.add_argument("--long-shadow-m", type=float, default=5.0, metavar="M",
                   help="difficulty class 'long shadow': cast shadow longer than M (default 5)")
    p.add_argument("--far-m", type=float, default=40.0, metavar="M",
                   help="difficulty class 'far': farther than M from the pole foot (default 40)")


def main(args: argparse.Namespace) -> int:
    if args.plot:  # check before the (long) scoring, not after it
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("rspu eval: --plot needs matplotlib, which is an optional extra: "
                  "pip install 'rspu[eval]' (or pip install matplotlib)", file=sys.stderr)
            return 2
    try:
        res = run_eval(args)
    except EvalError as e:
        print(f"rspu eval: {e}", file=sys.stderr)
        return 2
    print(format_report(res))
    ws = format_whole_steady(res)
    if ws:
        print("\n" + ws)
    if args.json:
        Path(args.json).write_text(json.dumps(_public(res), indent=2) + "\n")
    if args.plot:
        from .eval_plot import plot

        plot(res, Path(args.gt), args.plot)
    return 0


def run_eval(args: argparse.Namespace) -> dict:
    gt_dir = Path(args.gt)
    if not gt_dir.is_dir():
        raise EvalError(f"--gt {gt_dir}: not a directory")
    if not args.tracks and not args.masks:
        raise EvalError("nothing to score: give --tracks and/or --masks")
    res: dict = {"gt_dir": str(gt_dir)}
    if args.tracks:
        gt_file = gt_dir / "gt.jsonl"
        if not gt_file.exists():
            raise EvalError(f"--tracks needs {gt_file}, which does not exist")
        if not Path(args.tracks).exists():
            raise EvalError(f"--tracks {args.tracks}: no such file")
        site = Path(args.site) if args.site else gt_dir / "site.toml"
        if site.exists():
            pf = pole_foot_from_site(site)
        elif args.site:
            raise EvalError(f"--site {site}: no such file")
        else:
            print(f"rspu eval: warning: no {site}; using the ENU origin as the pole foot",
                  file=sys.stderr)
            pf = (0.0, 0.0)
        params = EvalParams(range_m=args.range_m, gate_m=args.gate_m,
                            min_visible_px=args.min_visible_px, stopped_s=args.stopped_s,
                            moving_mps=args.moving_mps, pole_foot=pf, first_seq=args.first_seq,
                            dark_luma=getattr(args, "dark_luma", 50.0),
                            long_shadow_m=getattr(args, "long_shadow_m", 5.0),
                            far_m=getattr(args, "far_m", 40.0))
        fps = None
        if site.exists():
            from . import config

            fps = float(config.load(site).source.fps)
        ws = evaluate_whole_and_steady(load_gt(gt_file), load_tracks(args.tracks), params,
                                       getattr(args, "steady_from", 0.0), fps)
        res["tracking"] = ws["whole"]
        if ws["steady_from_s"] > 0:
            res["steady"] = {"from_s": ws["steady_from_s"], "first_seq": ws["steady_first_seq"],
                             "tracking": ws["steady"]}
    if args.masks:
        if not Path(args.masks).is_dir():
            raise EvalError(f"--masks {args.masks}: not a directory")
        if not (gt_dir / "groundtruth").is_dir():
            raise EvalError(f"--masks needs {gt_dir / 'groundtruth'}, which does not exist")
        res["pixels"] = pixel_metrics(gt_dir, args.masks)
        st = res.get("steady")
        if st and st.get("first_seq") is not None:
            res["steady"]["pixels"] = pixel_metrics(
                gt_dir, args.masks, (st["first_seq"] + 1, res["pixels"]["last"]))
    return res


def _public(res: dict) -> dict:
    """The result without the private plot data."""
    out = dict(res)
    if "tracking" in out:
        out["tracking"] = {k: v for k, v in out["tracking"].items() if not k.startswith("_")}
    if out.get("steady"):
        st = dict(out["steady"])
        if st.get("tracking"):
            st["tracking"] = {k: v for k, v in st["tracking"].items() if not k.startswith("_")}
        out["steady"] = st
        out["summary"] = {"whole": summary_row(out.get("tracking"), out.get("pixels")),
                          "steady": summary_row(st.get("tracking"), st.get("pixels"))
                          if st.get("first_seq") is not None else None}
    return out
