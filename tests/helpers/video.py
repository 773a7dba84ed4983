"""Generated test clips: a grey fisheye disc with coloured boxes driving across it."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def make_video(path: Path, size: int, secs: float, fps: int = 10, vehicle: bool = True,
               stopping: bool = False) -> Path:
    """A grey disc (the fisheye circle) with a dark-red rectangle driving across it for the whole
    clip (``vehicle=False``: nothing moving); ``stopping`` adds a blue one driving in from the
    north that stops after 3 s."""
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (size, size))
    base = np.full((size, size, 3), 70, np.uint8)
    cv2.circle(base, (size // 2, size // 2), int(size * 0.45), (120, 125, 120), -1)
    n = int(secs * fps)
    for i in range(n):
        f = base.copy()
        x = int(size * 0.2 + i * size * 0.5 / n)
        if vehicle:
            cv2.rectangle(f, (x, size // 2 - size // 24),
                          (x + size // 12, size // 2 + size // 24), (40, 40, 200), -1)
        if stopping:
            k = min(max(i - 10, 0), 2 * fps)
            y = int(size * 0.12 + k * size * 0.015)
            x0 = size // 2 + size // 10
            cv2.rectangle(f, (x0, y), (x0 + size // 24, y + size // 12), (200, 60, 40), -1)
        w.write(f)
    w.release()
    return path
