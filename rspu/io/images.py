"""Image files: the one lister (folders, CDnet layouts, printf patterns, globs), reading, and
atomic writes (a crash or a concurrent reader never sees half a file)."""

from __future__ import annotations

import glob
import os
import queue
import re
import threading
from pathlib import Path

import cv2
import numpy as np

from .atomic import write_bytes_atomic

IMAGE_EXT = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


def _printf_to_regex(name: str) -> re.Pattern[str]:
    parts = re.split(r"(%0?\d*d)", name)
    rx = "".join(r"\d+" if p.startswith("%") else re.escape(p) for p in parts)
    return re.compile(f"^{rx}$")


def list_images(path: str | Path) -> list[Path]:
    """Sorted image files of a folder, of a printf pattern (``dir/in%06d.jpg``) or of a glob.

    A folder holding CDnet inputs (``in000001.jpg``...) yields only those.
    """
    s = str(path)
    p = Path(s)
    if "%" in p.name:
        rx = _printf_to_regex(p.name)
        files = [f for f in p.parent.iterdir() if rx.match(f.name)] if p.parent.is_dir() else []
        return sorted(files, key=lambda f: (int(re.findall(r"\d+", f.name)[-1]), str(f)))
    if "*" in s or "?" in s:
        return [Path(f) for f in sorted(glob.glob(s))]
    if not p.is_dir():
        return []
    inputs = sorted(f for f in p.glob("in[0-9]*.*") if f.suffix.lower() in IMAGE_EXT)
    if inputs:  # CDnet layout: input/in000001.jpg
        return inputs
    return sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_EXT and f.is_file())


def frame_number(path: Path, default: int) -> int:
    """The number a frame file carries (CDnet ``in000123.jpg`` -> 123), else ``default``."""
    m = re.search(r"(\d+)$", path.stem)
    return int(m.group(1)) if m else default


def read_image(path: str | Path, grey: bool = False) -> np.ndarray | None:
    """BGR (or grey) uint8 image, None if the file is missing or unreadable."""
    if not path or not os.path.isfile(path):
        return None
    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR)


def fit_image(img: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``img`` as contiguous BGR uint8 of ``shape`` (H, W): grey expanded, other sizes resized."""
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.shape[:2] != shape:
        img = cv2.resize(img, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img, dtype=np.uint8)


def write_image_atomic(path: str | Path, img: np.ndarray, params: list[int] | None = None,
                       durable: bool = False) -> None:
    """Encode in memory, write a temporary file next to ``path``, rename it over ``path``.

    A full disk raises OSError (ENOSPC) from the write, not a libpng message on stderr, and
    leaves no partial temporary behind. ``durable``: fsync the file and its directory (state
    that must survive a power cut, e.g. the background)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    suffix = p.suffix or ".png"
    ok, buf = cv2.imencode(suffix, img, params or [])
    if not ok:
        raise OSError(f"could not encode {p.name} as {suffix}")
    write_bytes_atomic(p, buf.tobytes(), durable=durable)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to a temporary file next to ``path``, then rename over it."""
    write_bytes_atomic(path, text.encode())


MASK_QUEUE = 8  # masks waiting for the writer thread (bounds memory)


class MaskWriter:
    """``bin%06d.png`` masks encoded on a thread (OpenCV drops the GIL), bounded queue; the first
    write error is raised by ``close()``."""

    def __init__(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.q: queue.Queue[tuple[int, np.ndarray] | None] = queue.Queue(maxsize=MASK_QUEUE)
        self.err: Exception | None = None
        self.th = threading.Thread(target=self._run, daemon=True, name="mask-writer")
        self.th.start()

    def _run(self) -> None:
        while (item := self.q.get()) is not None:
            num, mask = item
            try:  # atomic: an interrupted run leaves whole masks (old or new), never torn ones
                write_image_atomic(self.folder / f"bin{num:06d}.png", mask,
                                   [cv2.IMWRITE_PNG_COMPRESSION, 1])
            except Exception as e:  # noqa: BLE001 - disk errors, raised by close()
                self.err = e

    def put(self, num: int, mask: np.ndarray) -> None:
        self.q.put((num, mask))

    def close(self) -> None:
        self.q.put(None)
        self.th.join()
        if self.err:
            raise self.err
