"""Straight-down photos at a known scale (drone images): detection and scoring.

A photo is scaled to the model's cell size and laid into the model's fixed input (tiles with
overlap if it is larger), with position channels 0: a straight-down view has no lean. Results
come back in the photo's pixels.

Scoring against YOLO labels (one ``cls cx cy w h`` line per car, normalised): a match is a
detected centre within ``match_m`` of a labelled centre (Hungarian, one to one). A labelled car
cut by the image border has the centre of its visible part as its label, so it is compared with
the centre of our box clipped to the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

BORDER_PX = 1.5  # a label box this close to the image edge is cut by it


def read_yolo(path: Path, w: int, h: int) -> np.ndarray:
    """(N, 5): centre x, y, box width, height (pixels) and 1 if the box touches the border."""
    rows = []
    if Path(path).exists():
        for line in Path(path).read_text().splitlines():
            p = line.split()
            if len(p) < 5:
                continue
            cx, cy, bw, bh = (float(v) for v in p[1:5])
            cx, cy, bw, bh = cx * w, cy * h, bw * w, bh * h
            cut = (cx - bw / 2 <= BORDER_PX or cy - bh / 2 <= BORDER_PX
                   or cx + bw / 2 >= w - BORDER_PX or cy + bh / 2 >= h - BORDER_PX)
            rows.append([cx, cy, bw, bh, float(cut)])
    return np.asarray(rows, np.float64).reshape(-1, 5)


@dataclass
class PhotoVehicle:
    u: float  # footprint centre, photo pixels (continuous: the image spans 0..width)
    v: float
    length_m: float
    width_m: float
    yaw_deg: float  # long axis, clockwise from the photo's up direction, [0, 180)
    cls: str
    score: float

    def box_px(self, m_per_px: float) -> tuple[float, float, float, float]:
        """Axis-aligned extent (x0, y0, x1, y1) of the rotated footprint in pixels."""
        a = math.radians(self.yaw_deg)
        L, W = self.length_m / m_per_px, self.width_m / m_per_px
        hx = 0.5 * (abs(L * math.sin(a)) + abs(W * math.cos(a)))
        hy = 0.5 * (abs(L * math.cos(a)) + abs(W * math.sin(a)))
        return self.u - hx, self.v - hy, self.u + hx, self.v + hy


def match_photo(dets: list[PhotoVehicle], labels: np.ndarray, w: int, h: int, m_per_px: float,
                match_m: float = 1.0) -> tuple[int, int, int]:
    """(true positives, false positives, false negatives) of one photo."""
    if not len(dets) or not len(labels):
        return 0, len(dets), len(labels)
    d = np.zeros((len(labels), len(dets)))
    for j, v in enumerate(dets):
        x0, y0, x1, y1 = v.box_px(m_per_px)
        cu = 0.5 * (max(x0, 0.0) + min(x1, float(w)))
        cv = 0.5 * (max(y0, 0.0) + min(y1, float(h)))
        for i, (lx, ly, _, _, cut) in enumerate(labels):
            u, vv = (cu, cv) if cut else (v.u, v.v)
            d[i, j] = math.hypot(u - lx, vv - ly) * m_per_px
    big = 1e6
    r, c = linear_sum_assignment(np.where(d <= match_m, d, big))
    tp = int(np.sum(d[r, c] <= match_m))
    return tp, len(dets) - tp, len(labels) - tp


MAX_CELLS_PER_PX = 4.0  # a photo pixel spans at most this many model cells (upsampling adds
# no detail: at 1000 m/px a car is a thousandth of a pixel, and the grid was terabytes)
MIN_GRID_CELLS = 16  # the photo's shorter side on the grid: at least the network's stride block
MAX_GRID_CELLS = 8192  # ...and its longer side at most this (a 260 px photo at 20 m/px: 13,900)


def scale_problem(m_per_px: float, cell_m: float) -> str:
    """Why ``--top-down m_per_px`` is no scale the model can use ("" if it is)."""
    if not (math.isfinite(m_per_px) and m_per_px > 0):
        return "metres per pixel must be a finite number > 0"
    if m_per_px > MAX_CELLS_PER_PX * cell_m:
        return (f"{m_per_px:g} m per pixel is coarser than the model can use: its cells are "
                f"{cell_m:g} m and a photo pixel may span at most {MAX_CELLS_PER_PX:g} of them "
                f"(--top-down <= {MAX_CELLS_PER_PX * cell_m:g}; a car would be "
                f"{4.6 / m_per_px:.2g} pixels long)")
    return ""


def grid_problem(w: int, h: int, m_per_px: float, cell_m: float) -> str:
    """Why a ``w`` x ``h`` photo at ``m_per_px`` does not fit the model's grid ("" if it does)."""
    f = m_per_px / cell_m
    gw, gh = w * f, h * f
    if min(gw, gh) < MIN_GRID_CELLS:
        return (f"{w}x{h} px at {m_per_px:g} m/px is {w * m_per_px:.3g} x {h * m_per_px:.3g} m: "
                f"the model needs at least {MIN_GRID_CELLS * cell_m:g} m a side (is "
                "--top-down right?)")
    if max(gw, gh) > MAX_GRID_CELLS:
        return (f"{w}x{h} px at {m_per_px:g} m/px is {max(gw, gh):.0f} model cells a side (at "
                f"most {MAX_GRID_CELLS}): split the photo or check --top-down")
    return ""


PAD_M = 4.5  # the photo is laid into the input with this much empty margin around it
BEYOND_M = 3.0  # a car cut by the border may have its centre this far outside the photo


def detect_photo(infer, img: np.ndarray, m_per_px: float, cell_m: float, size: int | None,
                 threshold: float = 0.3, overlap: int = 32) -> list[PhotoVehicle]:
    """Detect vehicles in a straight-down photo. ``infer(blob) -> (N_OUT, h, w)`` runs the
    network on one (1, IN_CH, S, S) blob; ``size`` = the model's fixed input size (tiles of it
    with ``overlap`` cells), or None for a network that takes any multiple of 16. The photo
    gets an empty margin, so a car cut by its border is found with its centre outside it."""
    from .decode import decode
    from .grid import tiles, top_down_to_grid
    from .layout import CLASSES, IN_CH

    small = top_down_to_grid(img, m_per_px, cell_m)
    h, w = small.shape[:2]
    pad = int(math.ceil(PAD_M / cell_m))
    H, W = h + 2 * pad, w + 2 * pad
    if size is None:
        sh, sw = -(-H // 16) * 16, -(-W // 16) * 16
        starts = [(0, 0)]
    else:
        sh = sw = size
        starts = [(y, x) for y in tiles(H, size, overlap) for x in tiles(W, size, overlap)]
    f = m_per_px / cell_m  # cells per photo pixel
    beyond = BEYOND_M / cell_m
    found: list[tuple[float, PhotoVehicle]] = []
    for y0, x0 in starts:
        blob = np.zeros((1, IN_CH, sh, sw), np.float32)
        # the photo's part in this window (window coordinates = padded canvas - offset)
        py0, px0 = pad - y0, pad - x0
        a0, b0 = max(0, py0), max(0, px0)
        a1, b1 = min(sh, py0 + h), min(sw, px0 + w)
        if a1 > a0 and b1 > b0:
            part = small[a0 - py0:a1 - py0, b0 - px0:b1 - px0]
            blob[0, :3, a0:a1, b0:b1] = part.transpose(2, 0, 1) * (1.0 / 255.0) - 0.5
            blob[0, 5, a0:a1, b0:b1] = 1.0
        b = decode(infer(blob), threshold)
        th, tw = min(sh, H - y0), min(sw, W - x0)
        for k in range(len(b)):
            c, r = float(b.col[k]), float(b.row[k])
            if not (0 <= c < tw and 0 <= r < th):
                continue
            pc, pr = c - px0, r - py0  # photo cells
            if not (-beyond <= pc < w + beyond and -beyond <= pr < h + beyond):
                continue
            edge = min(c, r, tw - c, th - r) if len(starts) > 1 else 1e9
            found.append((edge, PhotoVehicle(
                u=pc / f, v=pr / f, length_m=float(b.length[k]), width_m=float(b.width[k]),
                yaw_deg=float(b.yaw_deg[k]), cls=CLASSES[int(b.cls[k])],
                score=float(b.score[k]))))
    if len(starts) == 1:
        return [v for _, v in found]
    # overlapping windows: keep the detection farthest from its window's edge among close ones
    found.sort(key=lambda t: -t[0])
    out: list[PhotoVehicle] = []
    for _, v in found:
        if all(math.hypot(v.u - o.u, v.v - o.v) * m_per_px > 1.5 for o in out):
            out.append(v)
    return out


CAR_LENGTH_M, CAR_WIDTH_M = 4.6, 1.85  # a typical car: what a cut-off label is completed to
FULL_LENGTH_M = 3.2  # a visible extent this long is a car's whole length


def complete_label(box: np.ndarray, w: int, h: int, m_per_px: float
                   ) -> tuple[float, float, float, float, float] | None:
    """A label box (cx, cy, bw, bh, cut; pixels) -> the whole car it shows: centre (may lie
    outside the image), length, width (m) and yaw (0 = along the image's up axis, 90 = across).
    A car cut by one border is completed to a typical car on the far side of the visible part;
    one cut at a corner is unknown (None)."""
    cx, cy, bw, bh, cut = (float(v) for v in box)
    x0, y0, x1, y1 = cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2
    bwm, bhm = bw * m_per_px, bh * m_per_px
    if not cut:
        return cx, cy, max(bwm, bhm), min(bwm, bhm), 90.0 if bw >= bh else 0.0
    left, right = x0 <= BORDER_PX, x1 >= w - BORDER_PX
    top, bottom = y0 <= BORDER_PX, y1 >= h - BORDER_PX
    if (left or right) and (top or bottom) or (left and right) or (top and bottom):
        return None
    if left or right:  # cut across x
        if bhm >= FULL_LENGTH_M:  # its length runs along y: the width is cut
            L, W, yaw, full_x = bhm, max(bwm, CAR_WIDTH_M), 0.0, max(bwm, CAR_WIDTH_M)
        else:
            L, W, yaw, full_x = max(bwm, CAR_LENGTH_M), bhm, 90.0, max(bwm, CAR_LENGTH_M)
        ux = (x1 - full_x / m_per_px / 2) if left else (x0 + full_x / m_per_px / 2)
        return ux, cy, L, W, yaw
    if bwm >= FULL_LENGTH_M:  # cut across y, length along x: the width is cut
        L, W, yaw, full_y = bwm, max(bhm, CAR_WIDTH_M), 90.0, max(bhm, CAR_WIDTH_M)
    else:
        L, W, yaw, full_y = max(bhm, CAR_LENGTH_M), bwm, 0.0, max(bhm, CAR_LENGTH_M)
    uy = (y1 - full_y / m_per_px / 2) if top else (y0 + full_y / m_per_px / 2)
    return cx, uy, L, W, yaw
