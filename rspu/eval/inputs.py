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


@dataclass
class HypFrame:
    seq: int
    ids: np.ndarray  # (M,) int64
    xy: np.ndarray  # (M, 2)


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
                         for k in ("body_luma", "shadow_m", "region_n")}
                t_s = float(d.get("t_s", math.nan))
            except (KeyError, ValueError, TypeError) as e:
                raise EvalError(f"{path}:{ln}: bad ground-truth line ({e})") from e
            frames[seq] = GtFrame(seq, ids, xy, vis, spd, stp, t_s, **extra)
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
            ok = np.isfinite(xy).all(axis=1)
            frames[b.seq] = HypFrame(b.seq, ids[ok], xy[ok])
    return frames


def pole_foot_from_site(site_toml: str | Path) -> tuple[float, float]:
    from .. import config
    from ..geometry import camera

    cfg = config.load(site_toml)
    pf = camera.FisheyeCamera.from_config(cfg.camera).pole_foot
    return float(pf[0]), float(pf[1])
