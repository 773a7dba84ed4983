"""A real road surface for the renderer, from the GridSmart fisheye background
(``shared/data/gridsmart-ucr``: a real downward fisheye intersection, road only, red and blue
swapped, no calibration; a predecessor tool used an equidistant fisheye with f = 331 px).

:func:`unwarp` resamples the fisheye image onto a top-down road plate (equidistant model,
``r = f theta``, optical axis straight down at an assumed pole height); :func:`asphalt_detail`
turns the best-resolved part of it (near the nadir) into a zero-mean texture tile of real
asphalt (cracks, patches, stains, wear) with lane paint removed, which ``RoadTexture`` adds
over its carriageway. Read from a path at run time; nothing of it is copied into the project.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

F_PX = 331.0
POLE_M = 10.0  # assumed camera height: sets the plate's scale (unknown for this camera)


def load_background(root: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """(BGR image with the channels put right, road mask) of the GridSmart set."""
    root = Path(root)
    bg = cv2.imread(str(root / "background" / "bg_default.png"))
    if bg is None:
        raise FileNotFoundError(f"no background/bg_default.png under {root}")
    bg = bg[..., ::-1].copy()  # stored with red and blue swapped
    mask = cv2.imread(str(root / "masks" / "mask.png"), cv2.IMREAD_GRAYSCALE)
    road = bg.max(axis=2) > 8
    if mask is not None:
        road &= mask > 0
    return bg, road


def unwarp(img: np.ndarray, res: float = 0.075, half_m: float = 12.0, f: float = F_PX,
           height_m: float = POLE_M) -> np.ndarray:
    """Top-down plate (2 half_m / res square) of a downward equidistant fisheye image."""
    h, w = img.shape[:2]
    cx, cy = (w - 1) / 2, (h - 1) / 2
    n = int(round(2 * half_m / res))
    a = (np.arange(n) + 0.5) * res - half_m
    X, Y = np.meshgrid(a, -a)
    rho = np.hypot(X, Y)
    r = f * np.arctan2(rho, height_m)
    k = np.where(rho > 1e-9, r / np.maximum(rho, 1e-9), f / height_m)
    mx = (cx + X * k).astype(np.float32)
    my = (cy - Y * k).astype(np.float32)
    interp = cv2.INTER_LINEAR if img.ndim == 3 else cv2.INTER_NEAREST
    return cv2.remap(img, mx, my, interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


# the intersection box of the plate (no poles, trees or kerbs), metres from the nadir
BOX_CENTRE_M = (-6.0, -3.5)
BOX_SIZE_M = 7.0


def asphalt_detail(root: Path | str, res: float = 0.075) -> np.ndarray:
    """Zero-mean float32 tile (BGR) of real asphalt texture at ``res`` m/px, cut from the
    intersection box of the plate: lane paint painted over with the surrounding asphalt, the
    slow shading removed (what is left: what varies over 0.1-2 m)."""
    bg, road = load_background(root)
    half = max(abs(BOX_CENTRE_M[0]), abs(BOX_CENTRE_M[1])) + BOX_SIZE_M
    full = unwarp(bg, res, half)
    okf = unwarp(road.astype(np.uint8) * 255, res, half) > 0
    n = full.shape[0]
    c = (int(round((BOX_CENTRE_M[0] + half) / res)), int(round((half - BOX_CENTRE_M[1]) / res)))
    k = int(round(BOX_SIZE_M / res / 2))
    plate = full[c[1] - k:c[1] + k, c[0] - k:c[0] + k].astype(np.float32)
    ok = okf[c[1] - k:c[1] + k, c[0] - k:c[0] + k]
    assert plate.shape[0] == 2 * k and n > 0
    ok = cv2.erode(ok.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    grey = plate.mean(axis=2)
    med = cv2.medianBlur(np.clip(grey, 0, 255).astype(np.uint8), 31).astype(np.float32)
    paint = (grey > med + 18) | ~ok
    paint = cv2.dilate(paint.astype(np.uint8), np.ones((5, 5), np.uint8))
    filled = cv2.inpaint(np.clip(plate, 0, 255).astype(np.uint8), paint, 5, cv2.INPAINT_TELEA)
    f = filled.astype(np.float32)
    slow = cv2.GaussianBlur(f, (0, 0), 2.0 / res)
    d = f - slow
    d = d.mean(axis=2, keepdims=True)  # the texture, not the camera's colour cast
    d -= d.mean()
    return np.repeat(np.clip(d, -40, 40), 3, axis=2).astype(np.float32)
