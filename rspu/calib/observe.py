"""What a clip shows the self-calibration: frames (sampled) and the moving vehicles' silhouettes.

The vehicles come from the contour path itself (rspu.offline.selfcal runs the product's
``Pipeline`` with the first-guess camera of :func:`guess_config`: tracking needs metres only
loosely, and the silhouettes it keeps are pixels, which every later camera hypothesis
re-projects); this module holds what they are and where the frames come from.

A source is a video file, a folder of frames (with ``timestamps.csv`` beside them, as the msight
clips have, the capture times are used) or an RTSP URL (read for ``seconds``).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np

from .disc import CalibError


@dataclass
class Sighting:
    """One vehicle silhouette in one frame, with the track it belongs to."""

    track: int
    t: float
    frame: int  # index of the sampled frame
    contour: np.ndarray  # (N, 2) int32 pixels
    centroid: tuple[float, float]


@dataclass
class Observations:
    width: int
    height: int
    sightings: list[Sighting] = field(default_factory=list)
    frames_read: int = 0
    frames_used: int = 0
    seconds: float = 0.0
    sample_frames: list[np.ndarray] = field(default_factory=list)  # a few, for the disc/overlay
    times: list[float] = field(default_factory=list)  # capture time of each used frame

    def tracks(self) -> dict[int, list[Sighting]]:
        out: dict[int, list[Sighting]] = {}
        for s in self.sightings:
            out.setdefault(s.track, []).append(s)
        return out


def _is_url(s: str) -> bool:
    return "://" in s and not s.startswith("file://")


def _folder_times(folder: Path, names: list[str]) -> list[float] | None:
    """Capture times (s from the first) from a ``timestamps.csv`` (frame,timestamp) if present."""
    f = folder / "timestamps.csv"
    if not f.exists():
        return None
    by: dict[str, float] = {}
    try:
        with f.open() as fh:
            for row in csv.DictReader(fh):
                ts = row.get("timestamp", "")
                try:
                    dt = datetime.strptime(ts, "%Y-%m-%d %H-%M-%S-%f")
                except ValueError:
                    dt = datetime.fromisoformat(ts)
                by[row.get("frame", "")] = dt.timestamp()
    except (OSError, ValueError, KeyError):
        return None
    if not all(n in by for n in names):
        return None
    t = [by[n] for n in names]
    return [x - t[0] for x in t]


def folder_epoch(source: str) -> float | None:
    """Capture time (Unix seconds) of a frame folder's first frame, from its timestamps.csv."""
    from ..io.images import list_images

    p = Path(source)
    if not p.is_dir() or not (p / "timestamps.csv").exists():
        return None
    paths = list_images(p)
    if not paths:
        return None
    try:
        with (p / "timestamps.csv").open() as fh:
            for row in csv.DictReader(fh):
                if row.get("frame") == paths[0].name:
                    return datetime.strptime(row["timestamp"], "%Y-%m-%d %H-%M-%S-%f").timestamp()
    except (OSError, ValueError, KeyError):
        return None
    return None


def frame_source(source: str, max_frames: int = 0, seconds: float = 0.0,
                 fps_default: float = 10.0) -> tuple[Iterator[tuple[float, np.ndarray]], int, float]:
    """(iterator of (t seconds, BGR frame), frame count or 0 if unknown, nominal fps).

    ``max_frames`` > 0 subsamples a file or folder evenly to at most that many frames (frames
    skipped in a video are grabbed, not decoded)."""
    from ..io.images import list_images

    if _is_url(source):
        cap = cv2.VideoCapture(source, cv2.CAP_FFMPEG)
        if not cap.isOpened():
            raise CalibError(f"{source}: cannot open the stream")
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0) or fps_default
        limit = seconds if seconds > 0 else 600.0

        def gen_url() -> Iterator[tuple[float, np.ndarray]]:
            t0 = time.monotonic()
            try:
                while time.monotonic() - t0 < limit:
                    ok, img = cap.read()
                    if not ok:
                        break
                    yield time.monotonic() - t0, img
            finally:
                cap.release()
        return gen_url(), 0, fps
    p = Path(source.removeprefix("file://"))
    if not p.exists():
        raise FileNotFoundError(f"no such video or folder: {p}")
    if p.is_dir():
        paths = list_images(p)
        if not paths:
            raise CalibError(f"{p}: no frames (.png/.jpg/.bmp/.tif) in the folder")
        times = _folder_times(p, [q.name for q in paths])
        fps = fps_default
        if times is not None and len(times) > 1 and times[-1] > 0:
            fps = (len(times) - 1) / times[-1]
        n = len(paths)
        if seconds > 0:
            n = min(n, int(seconds * fps) + 1)
        idx = _even(n, max_frames)

        def gen_dir() -> Iterator[tuple[float, np.ndarray]]:
            for i in idx:
                img = cv2.imread(str(paths[i]), cv2.IMREAD_COLOR)
                if img is None:
                    continue
                yield (times[i] if times is not None else i / fps), img
        return gen_dir(), len(idx), fps
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        raise CalibError(f"{p}: cannot open the video (not a video, or truncated)")
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0) or fps_default
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    if seconds > 0 and n:
        n = min(n, int(seconds * fps) + 1)
    idx = _even(n, max_frames) if n else []
    want = set(idx)

    def gen_video() -> Iterator[tuple[float, np.ndarray]]:
        i = 0
        try:
            while not n or i < n:
                if n and i not in want:
                    if not cap.grab():
                        break
                    i += 1
                    continue
                ok, img = cap.read()
                if not ok:
                    break
                yield i / fps, img
                i += 1
        finally:
            cap.release()
    return gen_video(), len(idx), fps


CHUNK_FRAMES = 300  # a longer clip is read as runs of this many consecutive frames


def _even(n: int, k: int, chunk: int = CHUNK_FRAMES) -> list[int]:
    """At most k frame indices of n: all of them, or runs of ``chunk`` consecutive frames spread
    evenly over the clip (tracking needs consecutive frames; the runs cover its whole time)."""
    if k <= 0 or n <= k:
        return list(range(n))
    runs = max(1, k // chunk)
    length = k // runs
    starts = np.linspace(0, n - length, runs).astype(int)
    return sorted({int(s + j) for s in starts for j in range(length)})


def guess_config(width: int, height: int, K: np.ndarray, D: np.ndarray, fps: float,
                 height_m: float = 10.0):
    """A site config for the first pass: the lens guess looking straight down (image up = north)."""
    from .. import config

    cam = config.CameraConfig(width=width, height=height,
                              K=[[float(v) for v in r] for r in K], D=[float(v) for v in D],
                              rvec=[math.pi, 0.0, 0.0], tvec=[0.0, 0.0, float(height_m)])
    return config.Config(site=config.SiteConfig(id="calib"), camera=cam,
                         roi=config.RoiConfig(max_range_m=60.0),
                         source=config.SourceConfig(fps=fps))
