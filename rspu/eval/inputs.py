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


def _blank(notes: list[str] | None, path, blanks: list[int]) -> None:
    if blanks and notes is not None:
        where = ", ".join(map(str, blanks[:5])) + (", ..." if len(blanks) > 5 else "")
        notes.append(f"{path}: {len(blanks)} blank line(s) skipped (line {where}): an edited or "
                     "concatenated file?")


def _again(path, ln: int, seq: int, first: int, what: str) -> EvalError:
    return EvalError(f"{path}:{ln}: seq {seq} again (first at line {first}): two {what} in one "
                     "file (runs appended to each other, or a restart that began at 0 again)? A "
                     "score over either copy would be wrong: keep one")


def load_gt(path: str | Path, notes: list[str] | None = None) -> dict[int, GtFrame]:
    """Read ``gt.jsonl`` (one JSON object per frame, ``seq`` 0-based). A ``seq`` twice is an
    EvalError; blank lines are skipped and said in ``notes``."""
    frames: dict[int, GtFrame] = {}
    lines: dict[int, int] = {}
    blanks: list[int] = []
    with open(path, "rb") as f:
        for ln, line in enumerate(f, 1):
            if not line.strip():
                blanks.append(ln)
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
            if seq in lines:
                raise _again(path, ln, seq, lines[seq], "ground truths")
            lines[seq] = ln
            frames[seq] = GtFrame(seq, ids, xy, vis, spd, stp, t_s, **extra)
    if not frames:
        raise EvalError(f"{path}: no ground-truth frames (empty file)")
    _blank(notes, path, blanks)
    return frames


def load_tracks(path: str | Path, notes: list[str] | None = None,
                site: str = "") -> dict[int, HypFrame]:
    """Read ``rspu.tracks/1`` JSON lines. EvalError for a ``seq`` twice and for batches of two
    sites (``rspu echo '*'`` records every site: one clip's score needs one site's tracks);
    blank lines are skipped, and a site other than ``site`` (the scene's ``[site] id``) said,
    in ``notes``."""
    from .. import messages

    frames: dict[int, HypFrame] = {}
    lines: dict[int, int] = {}
    blanks: list[int] = []
    first_site: tuple[str, int] | None = None
    with open(path, "rb") as f:
        for ln, line in enumerate(f, 1):
            if not line.strip():
                blanks.append(ln)
                continue
            try:
                b = messages.from_json(line)
            except Exception as e:  # msgspec.ValidationError / DecodeError
                raise EvalError(f"{path}:{ln}: not an rspu.tracks/1 batch ({e})") from e
            if first_site is None:
                first_site = (b.site, ln)
            elif b.site != first_site[0]:
                raise EvalError(f"{path}:{ln}: a batch of site {b.site!r}, but line "
                                f"{first_site[1]} is of site {first_site[0]!r}: a score is of "
                                "one site's tracks (filter the file by \"site\")")
            if b.seq in lines:
                raise _again(path, ln, b.seq, lines[b.seq], "runs' tracks")
            lines[b.seq] = ln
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
    _blank(notes, path, blanks)
    if site and first_site is not None and first_site[0] != site and notes is not None:
        notes.append(f"{path}: the tracks are of site {first_site[0]!r}, the scene's [site] id "
                     f"is {site!r}: tracks of another site?")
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
