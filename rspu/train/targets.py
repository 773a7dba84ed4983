"""CenterNet targets on the output grid from footprints given in input-grid cells (numpy only).

Per object: a Gaussian bump on the heatmap (sigma from the footprint size, so a bus's peak is
broader than a car's), exactly 1 at the cell holding the centre; the regression targets (sub-cell
offset, log length and width, sin/cos of twice the long axis' angle, class) on the cells whose
bump value is at least ``REG_MIN``, weighted by that value, so the decode finds sensible
values at a peak one cell off. Objects that should neither be found nor missed (barely visible,
cut by a photo's border) get a zero-weight ellipse: no heatmap loss around them.
"""

from __future__ import annotations

import math

import numpy as np

from ..detector.layout import STRIDE

REG_MIN = 0.3
MIN_SIGMA = 0.6  # output cells


def make_targets(objs: np.ndarray, ignore: np.ndarray, size_in: int, cell_m: float,
                 stride: int = STRIDE) -> dict[str, np.ndarray]:
    """``objs`` (N, 6): col, row (input cells), length, width (m), heading (deg clockwise from
    north, grid north up), class index; an optional 7th column gives the metres per input cell
    at the object where that varies (the fisheye view). ``ignore`` (M, 4): col, row, length, width of
    don't-care objects. Returns heat (H, W), weight (H, W), reg (6, H, W) = dx, dy, log L,
    log W, sin 2a, cos 2a, reg_w (H, W), cls (H, W) int64 (-1 = none)."""
    n = size_in // stride
    heat = np.zeros((n, n), np.float32)
    weight = np.ones((n, n), np.float32)
    reg = np.zeros((6, n, n), np.float32)
    reg_w = np.zeros((n, n), np.float32)
    cls = np.full((n, n), -1, np.int64)
    oc = cell_m * stride  # metres per output cell
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    for col, row, L, W in np.asarray(ignore, np.float64).reshape(-1, 4):
        cx, cy = col / stride - 0.5, row / stride - 0.5
        r = 0.5 * max(L, W) / oc + 1.0
        weight[(xx - cx) ** 2 + (yy - cy) ** 2 <= r * r] = 0.0
    objs = np.asarray(objs, np.float64)
    objs = objs.reshape(-1, objs.shape[1] if objs.ndim == 2 and objs.shape[1] == 7 else 6)
    if objs.shape[1] == 6:
        objs = np.c_[objs, np.full(len(objs), cell_m)]
    # larger objects first: a small one drawn later keeps its own regression cells
    order = np.argsort(-(objs[:, 2] * objs[:, 3])) if len(objs) else []
    for k in order:
        col, row, L, W, hdg, c, mpc = objs[k]
        cx, cy = col / stride, row / stride  # continuous, cell centres at +0.5
        ix, iy = int(math.floor(cx)), int(math.floor(cy))
        if not (0 <= ix < n and 0 <= iy < n):
            continue
        sig = max(MIN_SIGMA, 0.3 * math.sqrt(max(L * W, 0.1)) / (mpc * stride))
        r = int(math.ceil(3 * sig))
        x0, x1 = max(0, ix - r), min(n, ix + r + 1)
        y0, y1 = max(0, iy - r), min(n, iy + r + 1)
        gx = xx[y0:y1, x0:x1] + 0.5 - cx
        gy = yy[y0:y1, x0:x1] + 0.5 - cy
        g = np.exp(-(gx * gx + gy * gy) / (2 * sig * sig)).astype(np.float32)
        g[iy - y0, ix - x0] = 1.0
        heat[y0:y1, x0:x1] = np.maximum(heat[y0:y1, x0:x1], g)
        weight[y0:y1, x0:x1] = np.maximum(weight[y0:y1, x0:x1], (g > 0.05).astype(np.float32))
        sel = g >= REG_MIN
        better = sel & (g >= reg_w[y0:y1, x0:x1])
        a = math.radians(hdg)
        vals = (None, None, math.log(max(L, 0.5)), math.log(max(W, 0.3)), math.sin(2 * a),
                math.cos(2 * a))
        for ch in range(6):
            sub = reg[ch, y0:y1, x0:x1]
            if ch == 0:
                sub[better] = (cx - (xx[y0:y1, x0:x1] + 0.5))[better]
            elif ch == 1:
                sub[better] = (cy - (yy[y0:y1, x0:x1] + 0.5))[better]
            else:
                sub[better] = vals[ch]
        reg_w[y0:y1, x0:x1][better] = g[better]
        cls[y0:y1, x0:x1][better] = int(c)
    return {"heat": heat, "weight": weight, "reg": reg, "reg_w": reg_w, "cls": cls}
