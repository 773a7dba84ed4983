"""The one offline loop: frames -> ``tracks.jsonl`` + masks, every frame through the core,
stamped and written like the live service would publish it, masks written off the main thread.
``replay``, ``bench``, the evaluation's scene runs (rspu.eval.measure.run_scene, oracles
included) and the tools use it; a new output of the offline pass goes here, once.

The tracks file is written beside its target and renamed over it only when at least one frame
was processed: a run that fails, is interrupted or rejects every frame leaves an earlier file as
it was."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io.atomic import AtomicFile
from ..io.images import MaskWriter
from ..messages import to_json, to_msgpack
from .core import FrameResult, Pipeline


@dataclass
class OfflineRun:
    """What a pass over the frames measured."""

    frames: int = 0
    seconds: float = 0.0  # wall time of the whole pass
    core_s: float = 0.0  # time in process + encode only
    stages: dict[str, list[float]] = field(default_factory=dict)  # seconds per frame
    last_objects: int = 0


def process_frames(pipe: Pipeline, frames: Iterable[tuple[int, np.ndarray]], tracks: Path,
                   masks: Path | None = None, max_frames: int = 0,
                   on_frame: Callable[[FrameResult], None] | None = None) -> OfflineRun:
    """Process ``(number, image)`` frames in order (seq = 0, 1, ...); write one rspu.tracks/1
    JSON line per frame to ``tracks`` and, with ``masks``, ``bin<number>.png``. The ``encode``
    stage is the msgpack encoding the live service puts on the wire."""
    run = OfflineRun()
    writer = MaskWriter(masks) if masks is not None else None
    t_start = time.perf_counter()
    f = AtomicFile(tracks)
    try:
        for seq, (num, img) in enumerate(frames):
            if max_frames and seq >= max_frames:
                break
            t0 = time.perf_counter()
            res = pipe.process(img, seq, time.time_ns())
            t1 = time.perf_counter()
            res.batch.publish_ns = time.time_ns()
            to_msgpack(res.batch)
            t2 = time.perf_counter()
            run.core_s += t2 - t0
            for k, v in res.timings.items():
                run.stages.setdefault(k, []).append(v)
            run.stages.setdefault("encode", []).append(t2 - t1)
            f.write(to_json(res.batch) + b"\n")
            if writer is not None:
                writer.put(num, res.mask)
            run.frames += 1
            run.last_objects = len(res.batch.objects)
            if on_frame is not None:
                on_frame(res)
        if writer is not None:
            w, writer = writer, None
            w.close()  # raises a mask write error: the tracks are then not committed either
        if run.frames:
            f.commit()
    finally:
        f.discard()
        if writer is not None:
            writer.close()
    run.seconds = time.perf_counter() - t_start
    return run
