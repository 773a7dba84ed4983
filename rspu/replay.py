"""``rspu replay``: every frame of a video through the core, as fast as it goes.

Writes one ``rspu.tracks/1`` JSON object per frame (the daemon's message) and, with ``--masks``,
the final foreground mask of each frame as ``bin%06d.png``. Decoding runs ahead on one thread and
PNG writing on another, so the core has the main thread to itself.
"""

from __future__ import annotations

import argparse
import queue
import sys
import threading
import time
from pathlib import Path

import cv2

from . import config as config_mod
from .frames import frame_count, iter_frames
from .messages import to_json
from .progress import Progress


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("video", help="video file or folder of frames")
    p.add_argument("--config", required=True, help="site TOML (camera geometry is required)")
    p.add_argument("--out", required=True, help="tracks JSON-lines output")
    p.add_argument("--masks", help="folder for bin%%06d.png foreground masks (1-based)")
    p.add_argument("--background", help="start from this saved background image")
    p.add_argument("--save-background", help="write the final background image here")
    p.add_argument("--max-frames", type=int, default=0, help="stop after N frames (0 = all)")
    p.add_argument("--quiet", action="store_true", help="no progress line")


class _MaskWriter:
    """PNG encoding off the main thread, bounded so memory cannot grow."""

    def __init__(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.q: queue.Queue = queue.Queue(maxsize=8)
        self.th = threading.Thread(target=self._run, daemon=True, name="mask-writer")
        self.err: Exception | None = None
        self.th.start()

    def _run(self) -> None:
        while (item := self.q.get()) is not None:
            num, mask = item
            try:
                cv2.imwrite(str(self.folder / f"bin{num:06d}.png"), mask,
                            [cv2.IMWRITE_PNG_COMPRESSION, 1])
            except Exception as e:  # pragma: no cover - disk errors
                self.err = e

    def put(self, num: int, mask) -> None:
        self.q.put((num, mask))

    def close(self) -> None:
        self.q.put(None)
        self.th.join()
        if self.err:
            raise self.err


def run_replay(cfg, video: str, out: str, masks: str | None = None, background=None,
               max_frames: int = 0, quiet: bool = False):
    """Process ``video``; returns (summary dict: frames, seconds, fps, stage medians; pipeline)."""
    from .pipeline import Pipeline

    pipe = Pipeline(cfg, background=background)
    writer = _MaskWriter(Path(masks)) if masks else None
    total = frame_count(video)
    if max_frames:
        total = min(total, max_frames) if total else max_frames
    prog = Progress(total, "replay") if not quiet else None
    stage: dict[str, list[float]] = {}
    n = 0
    t_start = time.perf_counter()
    with open(out, "wb") as f:
        for seq, (num, img) in enumerate(iter_frames(video)):
            if max_frames and seq >= max_frames:
                break
            res = pipe.process(img, seq, time.time_ns())
            res.batch.publish_ns = time.time_ns()
            f.write(to_json(res.batch) + b"\n")
            if writer:
                writer.put(num, res.mask)
            for k, v in res.timings.items():
                stage.setdefault(k, []).append(v)
            n += 1
            if prog:
                prog.update(1, f"{len(res.batch.objects)} tracks")
    if writer:
        writer.close()
    el = time.perf_counter() - t_start
    if prog:
        prog.close(f"{len(res.batch.objects) if n else 0} tracks")
    import numpy as np

    summary = {"frames": n, "seconds": round(el, 3), "fps": round(n / el, 2) if el > 0 else 0.0,
               "stage_ms_median": {k: round(1000 * float(np.median(v)), 2) for k, v in stage.items()}}
    return summary, pipe


def main(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    bg = None
    if args.background:
        bg = cv2.imread(args.background, cv2.IMREAD_COLOR)
        if bg is None:
            print(f"rspu replay: cannot read background image {args.background}", file=sys.stderr)
            return 2
    if not Path(args.video).exists():
        print(f"rspu replay: no such video or folder: {args.video}", file=sys.stderr)
        return 2
    summary, pipe = run_replay(cfg, args.video, args.out, args.masks, bg, args.max_frames, args.quiet)
    if args.save_background:
        pipe.save_background(args.save_background)
    st = "  ".join(f"{k} {v} ms" for k, v in summary["stage_ms_median"].items())
    print(f"replay: {summary['frames']} frames in {summary['seconds']} s = {summary['fps']} FPS "
          f"(median per stage: {st}) -> {args.out}")
    return 0
