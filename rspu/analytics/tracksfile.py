"""A recorded ``rspu.tracks/1`` file through the live unit's engine (``rspu counts --tracks``).

Clocks: ``capture`` (the live unit's: each batch's ``capture_ns`` in UTC seconds; what a
recording of ``rspu/<site>/tracks`` carries) or ``video`` (``seq / source.fps``: a replay of a
file, whose ``capture_ns`` is when the frame was processed, not when it was filmed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import msgspec

from ..config import Config
from ..messages import TrackBatch, from_json
from .counts import Bin
from .engine import Analytics
from .vehicles import from_batch


class TracksFileError(Exception):
    """A line that is not an rspu.tracks/1 batch (the command exits 2 naming the line)."""


def batches(path: str | Path) -> Iterator[TrackBatch]:
    with open(path, "rb") as f:
        for ln, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                yield from_json(line)
            except (msgspec.DecodeError, msgspec.ValidationError) as e:
                raise TracksFileError(f"{path}:{ln}: not an rspu.tracks/1 batch ({e})") from None


def clock(kind: str, fps: float):
    if kind == "video":
        return lambda b: b.seq / fps
    return lambda b: b.capture_ns / 1e9


def run_file(cfg: Config, path: str | Path, clock_kind: str = "capture",
             engine: Analytics | None = None, progress=None) -> tuple[Analytics, list[Bin]]:
    """Every batch of ``path`` through one engine, then the end of input (every track
    counted, every bin closed). Returns the engine and all bins in time order."""
    an = engine or Analytics.from_config(cfg)
    tfun = clock(clock_kind, float(cfg.source.fps))
    n = 0
    for b in batches(path):
        an.update(tfun(b), from_batch(b))
        n += 1
        if progress is not None and n % 500 == 0:
            progress(n)
    an.finish()
    return an, an.counter.all_bins()
