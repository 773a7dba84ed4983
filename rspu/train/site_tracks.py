"""Where a site's traffic drives, from its own video: the contour path (the thesis' method,
which needs no training) run over the video in order, its reported tracks kept per frame.
Only long, moving tracks are used (``site_paste.placement_from_tracks``)."""

from __future__ import annotations

from typing import Iterable

import numpy as np

from ..config import Config
from ..config.load import with_overrides


def contour_tracks(cfg: Config, frames: Iterable[tuple[int, np.ndarray]], max_frames: int,
                   progress=None) -> list[dict]:
    """Per frame, per confirmed reported track: id, x, y (ENU m), heading, speed, hits,
    stopped."""
    from ..pipeline import build_pipeline

    pipe = build_pipeline(with_overrides(cfg, {"detection": {"method": "contour"}}))
    out: list[dict] = []
    for seq, (_, img) in enumerate(frames):
        if seq >= max_frames:
            break
        res = pipe.process(img, seq, 0)
        for t in res.tracks:
            if t.state != "confirmed":
                continue
            out.append({"id": t.id, "x": t.x, "y": t.y, "heading_deg": t.heading_deg,
                        "speed_mps": t.speed_mps, "hits": t.hits, "stopped": bool(t.stopped)})
        if progress is not None:
            progress.update(1, f"{len(res.tracks)} tracks")
    return out
