"""What is scored: the ground truth (``gt.jsonl``) and the published tracks (``rspu.tracks/1``
JSON lines) as per-frame arrays, fast to match; ``EvalError`` for input the user must fix."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np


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
    heading_deg: np.ndarray | None = None  # (N,) clockwise from north (NaN where not given)


@dataclass
class HypFrame:
    seq: int
    ids: np.ndarray  # (M,) int64
    xy: np.ndarray  # (M, 2)
    heading_deg: np.ndarray | None = None  # (M,) as published
    speed_mps: np.ndarray | None = None  # (M,)


class EvalError(Exception):
    """An input problem the user must fix (the CLI exits 2)."""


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
                         for k in ("body_luma", "shadow_m", "region_n", "heading_deg")}
                t_s = float(d.get("t_s", math.nan))
            except (KeyError, ValueError, TypeError) as e:
                raise EvalError(f"{path}:{ln}: bad ground-truth line ({e})") from e
            for what, a in (("position x_m/y_m", xy), ("speed_mps", spd), ("stopped_s", stp)):
                bad = ~np.isfinite(a).reshape(len(ids), -1).all(axis=1) if len(ids) else []
                if np.any(bad):
                    raise EvalError(f"{path}:{ln}: ground-truth vehicle {int(ids[np.argmax(bad)])}"
                                    f" has a non-finite {what}: a score over it cannot be right")
            if np.isnan(vis).any():
                raise EvalError(f"{path}:{ln}: ground-truth visible_px is NaN")
            frames[seq] = GtFrame(seq, ids, xy, vis, spd, stp, t_s, **extra)
    if not frames:
        raise EvalError(f"{path}: no ground-truth frames (empty file)")
    return frames


def load_tracks(path: str | Path) -> dict[int, HypFrame]:
    """Read ``rspu.tracks/1`` JSON lines; a repeated ``seq`` keeps the last batch."""
    from .. import messages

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
            bad = ~np.isfinite(xy).all(axis=1)
            if bad.any():
                raise EvalError(f"{path}:{ln}: track {int(ids[np.argmax(bad)])} has a non-finite "
                                "position x_m/y_m: a score over it cannot be right")
            head = np.array([o.heading_deg for o in b.objects], float)
            speed = np.array([o.speed_mps for o in b.objects], float)
            frames[b.seq] = HypFrame(b.seq, ids, xy, head, speed)
    if not frames:
        raise EvalError(f"{path}: no track batches (empty file): nothing to score")
    return frames


def scored_overlap(gt: dict[int, GtFrame], hyp: dict[int, HypFrame], gt_file: str | Path,
                   tracks_file: str | Path, first_seq: int = 0) -> str:
    """A note saying how many of the scored ground-truth frames have a track batch ("" when all
    do). EvalError if none does: the tracks are of another clip (or seq numbering) and every
    vehicle would count as missed."""
    g = sorted(s for s in gt if s >= first_seq)
    if not g:
        raise EvalError(f"{gt_file}: no ground-truth frame at or after --first-seq {first_seq}")
    h = sorted(hyp)
    both = [s for s in g if s in hyp]
    if not both:
        raise EvalError(f"{tracks_file} (frames {h[0]}-{h[-1]}) and {gt_file} (frames "
                        f"{g[0]}-{g[-1]}) share no frame: tracks of another clip?")
    if len(both) == len(g):
        return ""
    return (f"scored {len(g)} ground-truth frames ({g[0]}-{g[-1]}); {len(both)} of them have a "
            f"track batch in {tracks_file} (its frames {h[0]}-{h[-1]}): in the other "
            f"{len(g) - len(both)} every vehicle counts as missed")


def pole_foot_from_site(site_toml: str | Path) -> tuple[float, float]:
    from .. import config
    from ..geometry import camera

    cfg = config.load(site_toml)
    pf = camera.FisheyeCamera.from_config(cfg.camera).pole_foot
    return float(pf[0]), float(pf[1])
