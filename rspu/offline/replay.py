"""Replay: a video or image folder through the core as fast as it goes, written like the live
service would publish it (``rspu replay``, ``rspu demo --replay``): one ``rspu.tracks/1`` JSON
line per frame, masks, and with ``cpm`` the ETSI CPMs as hex lines on the video's clock."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ..config import Config
from ..io.frames import frame_count, iter_frames
from ..io.progress import Progress
from ..pipeline import Pipeline, build_pipeline
from ..pipeline.offline import process_frames


def run_replay(cfg: Config, video: str, out: str, masks: str | None = None,
               background: np.ndarray | None = None, max_frames: int = 0,
               quiet: bool = False, cpm: str | None = None,
               pipe: Pipeline | None = None) -> tuple[dict, Pipeline]:
    """Process ``video``; returns (summary dict: frames, seconds, fps, stage medians; pipeline).
    ``pipe``: a pipeline the caller built already (to report a failure to start on its own)."""
    pipe = pipe if pipe is not None else build_pipeline(cfg, background)
    hexw = None
    if cpm:
        from ..v2x.stream import CpmHexWriter, CpmStream

        hexw = CpmHexWriter(cpm, CpmStream.from_config(cfg.site, cfg.v2x), cfg.source.fps)
    total = frame_count(video)
    if max_frames:
        total = min(total, max_frames) if total else max_frames
    prog = Progress(total, "replay") if not quiet else None

    def tick(res) -> None:
        if hexw is not None:
            hexw.feed(res.batch)
        if prog:
            prog.update(1, f"{len(res.batch.objects)} tracks")

    rejected = {"n": 0, "what": ""}
    want = (cfg.camera.height, cfg.camera.width)

    def checked(frames):
        """Frames unlike the camera config: counted and skipped, as the live service does."""
        for num, img in frames:
            if img.shape[:2] != want or img.dtype != np.uint8:
                if not rejected["n"]:
                    rejected["what"] = (f"frames are {img.shape[1]}x{img.shape[0]} {img.dtype}, "
                                        f"[camera] says {want[1]}x{want[0]} uint8")
                    print(f"rspu replay: {rejected['what']}: skipping them", file=sys.stderr)
                rejected["n"] += 1
                continue
            yield num, img

    run = None
    try:
        run = process_frames(pipe, checked(iter_frames(video)), Path(out),
                             Path(masks) if masks else None, max_frames, tick)
    finally:
        if hexw is not None:  # the same verdict as the tracks: nothing processed, nothing replaced
            hexw.close(commit=run is not None and run.frames > 0)
    if prog:
        prog.close(f"{run.last_objects} tracks")
    el, n = run.seconds, run.frames
    summary = {"frames": n, "rejected": rejected["n"], "rejected_why": rejected["what"],
               "seconds": round(el, 3), "fps": round(n / el, 2) if el > 0 else 0.0,
               "stage_ms_median": {k: round(1000 * float(np.median(v)), 2)
                                   for k, v in run.stages.items()}}
    if hexw is not None:
        st = hexw.stream.stats
        summary["cpm"] = {"messages": st.messages, "objects": st.objects, "bytes": st.bytes}
    return summary, pipe
