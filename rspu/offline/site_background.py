"""A site's empty road from its own video: the per-pixel temporal median of frames spread over
a clip. Vehicles that pass are gone from it; what stands still for more than half of the
sampled frames (a parked car, a queue held at a red light for most of the clip) stays: look at
the result before pasting vehicles into it.

For site adaptation (pasting vehicles into the site's own road, issue 24 item 3) and for
proposing labels; it is not the background model of the contour path (that one adapts frame by
frame and keeps stopped vehicles as foreground)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..io.images import list_images


def sample_frames(source: str | Path, n: int = 60) -> list[np.ndarray]:
    """Up to ``n`` frames evenly spread over a video file or an image folder (BGR)."""
    p = Path(source)
    if p.is_dir():
        files = list_images(p)
        if not files:
            raise ValueError(f"{p}: no images")
        pick = np.unique(np.linspace(0, len(files) - 1, min(n, len(files))).round().astype(int))
        out = [cv2.imread(str(files[i]), cv2.IMREAD_COLOR) for i in pick]
        bad = [files[i].name for i, f in zip(pick, out) if f is None]
        if bad:
            raise ValueError(f"{p}: unreadable image {bad[0]}")
        return out
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        raise ValueError(f"{p}: cannot open the video")
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    every = max(1, total // n) if total > 0 else 1
    out, k = [], 0
    while len(out) < n:
        ok, f = cap.read()
        if not ok:
            break
        if k % every == 0:
            out.append(f)
        k += 1
    cap.release()
    if not out:
        raise ValueError(f"{p}: no frame could be read")
    return out


def temporal_median(frames: list[np.ndarray], rows: int = 96) -> np.ndarray:
    """Per-pixel, per-channel median of equally sized uint8 frames (computed in row bands to
    bound memory: 60 frames of 1280x960 need ~220 MB, a band a tenth of it)."""
    if not frames:
        raise ValueError("no frames")
    shape = frames[0].shape
    if any(f.shape != shape for f in frames):
        raise ValueError("frames differ in size")
    out = np.empty(shape, np.uint8)
    for y in range(0, shape[0], rows):
        band = np.stack([f[y:y + rows] for f in frames])
        out[y:y + rows] = np.median(band, axis=0).round().astype(np.uint8)
    return out


def site_background(source: str | Path, n: int = 60) -> np.ndarray:
    """The empty-road image of a clip: :func:`temporal_median` of :func:`sample_frames`."""
    return temporal_median(sample_frames(source, n))
