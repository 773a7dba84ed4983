"""Read every frame of a video file or an image folder, decoding ahead on a thread.

For offline commands (replay, masks, bench): no pacing, no drops. Decoding releases the
GIL inside OpenCV, so prefetching overlaps it with processing on the second core.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from .images import frame_number, list_images


def numbered_images(folder: Path) -> list[tuple[int, Path]]:
    """(number, path) of the frames in a folder; CDnet's in%06d.jpg keep their own numbering."""
    return [(frame_number(p, i), p) for i, p in enumerate(list_images(folder), 1)]


def frame_count(path: str | Path) -> int:
    p = Path(path)
    if p.is_dir():
        return len(list_images(p))
    cap = cv2.VideoCapture(str(p))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    cap.release()
    return n


def decode_all(path: str | Path, max_frames: int = 0) -> tuple[list[np.ndarray], list[float]]:
    """Every frame of a video decoded into memory (``bench``: all methods see the same frames),
    with each frame's decode time in seconds."""
    frames: list[np.ndarray] = []
    dec: list[float] = []
    cap = cv2.VideoCapture(str(path))
    try:
        while True:
            t0 = time.perf_counter()
            ok, img = cap.read()
            if not ok or (max_frames and len(frames) >= max_frames):
                break
            dec.append(time.perf_counter() - t0)
            frames.append(img)
    finally:
        cap.release()
    return frames, dec


def _put(q: queue.Queue, item, stop: threading.Event) -> bool:
    """Blocking put that gives up when the consumer has gone (returns False)."""
    while not stop.is_set():
        try:
            q.put(item, timeout=0.2)
            return True
        except queue.Full:
            pass
    return False


def _produce(path: Path, q: queue.Queue, stop: threading.Event) -> None:
    try:
        if path.is_dir():
            for num, p in numbered_images(path):
                img = cv2.imread(str(p), cv2.IMREAD_COLOR)
                if img is None:  # the same policy as the live service: skipped, said so
                    print(f"rspu: unreadable image {p} skipped", file=sys.stderr)
                    continue
                if not _put(q, (num, img), stop):
                    return
        else:
            cap = cv2.VideoCapture(str(path))
            if not cap.isOpened():
                raise IOError(f"cannot open video {path} (not a video, or truncated before "
                              "its first frame)")
            num = 1
            try:
                while True:
                    ok, img = cap.read()
                    if not ok or not _put(q, (num, img), stop):
                        break
                    num += 1
            finally:
                cap.release()
        q.put(None)
    except Exception as e:  # surfaced in the consumer
        q.put(e)


def iter_frames(path: str | Path, prefetch: int = 4) -> Iterator[tuple[int, np.ndarray]]:
    """Yield (number, BGR image): 1-based for videos, the file's own number for folders."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no such video or folder: {p}")
    q: queue.Queue = queue.Queue(maxsize=prefetch)
    stop = threading.Event()
    th = threading.Thread(target=_produce, args=(p, q, stop), daemon=True, name="frame-reader")
    th.start()
    try:
        while True:
            item = q.get()
            if item is None:
                return
            if isinstance(item, Exception):
                raise item
            yield item
    finally:
        stop.set()
        th.join(timeout=2)
