"""The learned detector's slow background estimate: the empty road on its own grid.

An approximate running median (each frame moves every channel of every cell one step towards
the current value: McFarlane and Schofield's estimator; moving traffic, which covers a cell
less than half the time, never pulls it) on the 320 x 320 road-plane grid, ~1 ms with numpy.
Cells under what the detector holds (the leaning 3-D boxes of its recent detections, and any
footprints the caller adds, e.g. the tracker's) are not updated while held, and for
``hold_frames`` after, so a vehicle waiting at a red light for minutes never becomes road. A
cell is *known* once it has been updated ``warm_frames`` times; before that the network reads
"unknown" there (start-up, a cell a vehicle stood on since the first frame) and falls back on
appearance, as it was trained to (background dropout).

On a real site the temporal median of its own video is the same thing (``seed``).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

WARM_FRAMES = 30  # updates before a cell's estimate is used (3 s at 10 fps)
FAST_FRAMES = 20  # the first updates of a cell take larger steps (a quick start)
FAST_STEP = 6
HOLD_FRAMES = 50  # a cell stays held this long after the last detection covering it
HOLD_MARGIN_M = 0.8  # held boxes are grown by this much (a box is never exactly right)


class GridBackground:
    """Background estimate of one grid (``valid`` (S, S) bool: the cells the camera sees)."""

    def __init__(self, valid: np.ndarray, warm_frames: int = WARM_FRAMES,
                 hold_frames: int = HOLD_FRAMES) -> None:
        self.valid = valid.astype(bool)
        self.warm = int(warm_frames)
        self.hold_frames = int(hold_frames)
        s = valid.shape
        self.bg: np.ndarray | None = None  # (S, S, 3) int16 while estimating
        self.count = np.zeros(s, np.uint16)
        self.hold = np.zeros(s, np.uint16)  # frames left until a cell may update again

    def reset(self) -> None:
        self.bg = None
        self.count[:] = 0
        self.hold[:] = 0

    def seed(self, image: np.ndarray) -> None:
        """Start from a known empty road (a site's temporal median): every cell known."""
        self.bg = image.astype(np.int16)
        self.count[:] = self.warm

    @property
    def image(self) -> np.ndarray | None:
        return None if self.bg is None else self.bg.astype(np.uint8)

    @property
    def known(self) -> np.ndarray:
        """(S, S) uint8 0/1: where the estimate may be used."""
        return ((self.count >= self.warm) & self.valid).astype(np.uint8)

    def held(self) -> np.ndarray:
        return self.hold > 0

    def hold_mask(self, mask: np.ndarray) -> None:
        """Hold the cells of ``mask`` (S, S, nonzero = held) for ``hold_frames``."""
        self.hold[mask > 0] = self.hold_frames

    def update(self, image: np.ndarray) -> None:
        """One frame's grid image (S, S, 3) uint8: a step towards it where not held."""
        if self.bg is None:
            self.bg = image.astype(np.int16)
            return
        free = self.valid & (self.hold == 0)
        d = np.sign(image.astype(np.int16) - self.bg)
        step = np.where(self.count < FAST_FRAMES, FAST_STEP, 1).astype(np.int16)
        self.bg += d * (step * free)[..., None]
        np.clip(self.bg, 0, 255, out=self.bg)
        c = self.count
        c[free & (c < 65535)] += 1
        np.subtract(self.hold, 1, out=self.hold, where=self.hold > 0)


def box_cells_mask(shape: tuple[int, int], boxes: list[tuple[float, ...]], to_cell, pole,
                   hc: float, cell_m: float, margin_m: float = HOLD_MARGIN_M) -> np.ndarray:
    """(S, S) uint8 mask of the cells each box covers on the road-plane grid as the camera
    sees it: the footprint and its roof leaned outward (a point at height h over ground
    distance r from the pole foot shows at r Hc / (Hc - h)), grown by ``margin_m``.
    ``boxes``: (x, y, length, width, yaw_deg clockwise from north, height) in ENU metres;
    ``to_cell``: ENU (N, 2) -> grid (col, row); ``pole``: the pole foot (x, y)."""
    m = np.zeros(shape, np.uint8)
    for x, y, L, W, yaw, h in boxes:
        a = math.radians(yaw)
        u = np.array([math.sin(a), math.cos(a)])
        v = np.array([u[1], -u[0]])
        c = np.array([x, y])
        hl, hw = 0.5 * L + margin_m, 0.5 * W + margin_m
        F = np.array([c + hl * u + hw * v, c + hl * u - hw * v, c - hl * u - hw * v,
                      c - hl * u + hw * v])
        s = hc / max(hc - min(h, 0.8 * hc), 1e-3)
        R = pole + (F - pole) * s
        cr = to_cell(np.concatenate([F, R])) - 0.5  # pixel centres at integers
        hull = cv2.convexHull(np.round(cr * 16).astype(np.int32))
        cv2.fillConvexPoly(m, hull, 1, cv2.LINE_8, shift=4)
    return m
