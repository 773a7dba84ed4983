"""The real top-down drone photos (``shared/data/drone-nadir-cars``) as training material.

The set is read from a path at run time and never copied: it has no licence. Its groups ``0_*``
to ``4_*`` may train; ``5_*`` to ``9_*`` only measure, so everything here that feeds training
refuses them (:data:`TRAIN_GROUPS`). Labels are YOLO boxes ``0 cx cy w h`` normalised to the
image (axis-aligned, one car a line); the photos look straight down at about 0.049 m/px.

- :func:`footprints` turns a label file into vehicle footprints (centre, length = long side,
  width = short side, yaw from the box aspect, ``partial`` when the box touches the border).
- :func:`training_samples` yields the photos of the training groups with their footprints.
- :class:`CarBank` cuts the whole (not partial) cars of the training groups out of the photos,
  long axis horizontal, for the renderer to paste onto its vehicles.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

M_PER_PX = 0.049
TRAIN_GROUPS = (0, 1, 2, 3, 4)
MEASURE_GROUPS = (5, 6, 7, 8, 9)
BORDER_PX = 2  # a box this close to the image edge is a car cut by the border


def group_of(image: Path | str) -> int:
    """Group number of a drone image name ``G_N.jpg``."""
    return int(Path(image).stem.split("_")[0])


def check_training_groups(groups: Iterable[int]) -> tuple[int, ...]:
    g = tuple(int(x) for x in groups)
    bad = sorted(set(g) - set(TRAIN_GROUPS))
    if bad:
        raise ValueError(f"drone groups {bad} are for measuring only: training may use groups "
                         f"{TRAIN_GROUPS[0]}-{TRAIN_GROUPS[-1]}")
    return g


@dataclass(frozen=True)
class Footprint:
    u: float  # centre, image pixels
    v: float
    length_m: float  # long side of the box
    width_m: float  # short side
    yaw_deg: float  # long axis: 0 = along the image u axis, 90 = along v (up to 180 deg)
    partial: bool  # the box touches the image border: the car is cut
    box: tuple[int, int, int, int]  # u0, v0, u1, v1 (pixels, exclusive end)


def footprints(label: Path, width: int, height: int, m_per_px: float = M_PER_PX
               ) -> list[Footprint]:
    """The cars of one YOLO label file as footprints (see :class:`Footprint`)."""
    out = []
    text = label.read_text() if label.exists() else ""
    for line in text.splitlines():
        f = line.split()
        if len(f) < 5:
            continue
        cx, cy, w, h = (float(x) for x in f[1:5])
        u, v, bw, bh = cx * width, cy * height, w * width, h * height
        u0, v0 = int(round(u - bw / 2)), int(round(v - bh / 2))
        u1, v1 = int(round(u + bw / 2)), int(round(v + bh / 2))
        partial = (u0 <= BORDER_PX or v0 <= BORDER_PX or u1 >= width - BORDER_PX
                   or v1 >= height - BORDER_PX)
        long_, short = max(bw, bh), min(bw, bh)
        out.append(Footprint(u, v, long_ * m_per_px, short * m_per_px,
                             0.0 if bw >= bh else 90.0, partial,
                             (max(u0, 0), max(v0, 0), min(u1, width), min(v1, height))))
    return out


def _images(root: Path, groups: tuple[int, ...]) -> list[Path]:
    imgs = sorted((root / "images").glob("*.jpg"))
    if not imgs:
        raise FileNotFoundError(f"no drone images under {root / 'images'}")
    return [p for p in imgs if group_of(p) in groups]


def training_samples(root: Path | str, groups: Iterable[int] = TRAIN_GROUPS
                     ) -> Iterator[tuple[str, np.ndarray, list[Footprint]]]:
    """(image name, BGR photo, footprints) for every photo of the training ``groups``
    (groups 5-9 are refused). The photos keep their scale, :data:`M_PER_PX`."""
    root = Path(root)
    for p in _images(root, check_training_groups(groups)):
        img = cv2.imread(str(p))
        if img is None:
            raise OSError(f"cannot read {p}")
        h, w = img.shape[:2]
        yield p.name, img, footprints(root / "labels" / f"{p.stem}.txt", w, h)


class CarBank:
    """Real cars cut out of the drone photos of the training groups (never 5-9).

    Each crop is the car's box turned so its long axis is horizontal (uint8 BGR, about
    94 x 40 px at 0.049 m/px); cars cut by the image border are left out."""

    def __init__(self, root: Path | str, groups: Iterable[int] = TRAIN_GROUPS,
                 min_long_px: int = 50) -> None:
        self.root = Path(root)
        self.groups = check_training_groups(groups)
        self.crops: list[np.ndarray] = []
        self.sources: list[str] = []
        for name, img, fps in training_samples(self.root, self.groups):
            for f in fps:
                u0, v0, u1, v1 = f.box
                if f.partial or max(u1 - u0, v1 - v0) < min_long_px:
                    continue
                c = img[v0:v1, u0:u1]
                if c.shape[0] > c.shape[1]:
                    c = cv2.rotate(c, cv2.ROTATE_90_CLOCKWISE)
                self.crops.append(np.ascontiguousarray(c))
                self.sources.append(name)
        if not self.crops:
            raise ValueError(f"no whole cars in drone groups {self.groups} under {self.root}")

    def __len__(self) -> int:
        return len(self.crops)

    def __getitem__(self, i: int) -> np.ndarray:
        return self.crops[i]
