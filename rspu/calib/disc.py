"""The fisheye lens' image disc (centre, radius) from the frames themselves.

Why: a fisheye's image circle is the one hard fact about its intrinsics a frame always shows —
outside it the sensor is black (or nearly), inside it the scene. Its centre is the principal
point to a few pixels and its radius fixes the focal length once the lens' field of view is
known (f * theta_d(fov / 2) = radius). The disc may be cut by the frame (a 1280x960 sensor under
a 1000 px circle): only the edge points away from the frame border are fitted.

A frame that is not fisheye (no dark surround) or whose circle does not fit is refused with
:class:`CalibError` naming what was missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


class CalibError(ValueError):
    """Input the self-calibration cannot work from; the message says what was missing."""


@dataclass(frozen=True)
class Disc:
    cx: float
    cy: float
    radius: float
    rms_px: float  # RMS distance of the edge points from the fitted circle
    n_points: int
    clipped: float  # share of the circle outside the frame (0: the whole circle is visible)


def brightness_image(frames: list[np.ndarray]) -> np.ndarray:
    """Per-pixel maximum of the grey frames (a car passing never darkens the disc)."""
    acc = None
    for f in frames:
        g = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) if f.ndim == 3 else f
        acc = g.copy() if acc is None else np.maximum(acc, g)
    if acc is None:
        raise CalibError("no frames to find the lens disc in")
    return acc


def _circle_lsq(pts: np.ndarray) -> tuple[float, float, float]:
    """Algebraic (Kasa) circle fit, then a few Gauss-Newton steps on the geometric distance."""
    x, y = pts[:, 0], pts[:, 1]
    A = np.c_[2 * x, 2 * y, np.ones(len(x))]
    b = x * x + y * y
    (cx, cy, c), *_ = np.linalg.lstsq(A, b, rcond=None)
    r = math.sqrt(max(c + cx * cx + cy * cy, 1e-9))
    p = np.array([cx, cy, r])
    for _ in range(10):
        dx, dy = x - p[0], y - p[1]
        d = np.hypot(dx, dy) + 1e-12
        res = d - p[2]
        J = np.c_[-dx / d, -dy / d, -np.ones(len(x))]
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        p = p + step
        if np.abs(step).max() < 1e-6:
            break
    return float(p[0]), float(p[1]), float(p[2])


def fit_disc(frames: list[np.ndarray], seed: int = 0) -> Disc:
    """Fit the image circle: threshold the brightness, take the largest bright component's
    outer boundary, drop points on the frame border, RANSAC + least squares circle."""
    img = brightness_image(frames)
    h, w = img.shape[:2]
    blur = cv2.GaussianBlur(img, (5, 5), 0)
    # the surround: the darkest tenth of the frame (corners); the scene: the median inside
    corners = np.concatenate([blur[: h // 10, : w // 10].ravel(), blur[: h // 10, -w // 10:].ravel(),
                              blur[-h // 10:, : w // 10].ravel(), blur[-h // 10:, -w // 10:].ravel()])
    dark = float(np.median(corners))
    scene = float(np.median(blur[h // 4: 3 * h // 4, w // 4: 3 * w // 4]))
    if scene - dark < 25.0:
        raise CalibError(f"not a fisheye frame: no dark surround around a lens disc (corners "
                         f"grey {dark:.0f}, centre {scene:.0f}); a downward fisheye camera is "
                         "needed (or give the intrinsics with `calibrate intrinsics`)")
    thr = dark + 0.35 * (scene - dark)
    mask = (blur > thr).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((9, 9), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        raise CalibError("not a fisheye frame: no bright lens disc found")
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    comp = (lab == k).astype(np.uint8)
    # fill holes (dark objects in the scene) so only the outer edge remains
    cs, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    m = 3
    keep = (c[:, 0] > m) & (c[:, 0] < w - 1 - m) & (c[:, 1] > m) & (c[:, 1] < h - 1 - m)
    pts = c[keep]
    if len(pts) < 50:
        raise CalibError("not a fisheye frame: the bright area fills the frame (no disc edge "
                         "visible)")
    rng = np.random.default_rng(seed)
    best, best_in = None, None
    tol = max(2.0, 0.004 * max(h, w))
    for _ in range(200):
        idx = rng.choice(len(pts), 3, replace=False)
        try:
            cx, cy, r = _circle_lsq(pts[idx])
        except np.linalg.LinAlgError:
            continue
        if not np.isfinite(r) or r < 0.2 * min(h, w) or r > max(h, w):
            continue
        inl = np.abs(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - r) < tol
        if best_in is None or inl.sum() > best_in.sum():
            best, best_in = (cx, cy, r), inl
    if best is None or best_in.sum() < 0.5 * len(pts):
        raise CalibError("not a fisheye frame: the bright area's edge is not a circle")
    cx, cy, r = _circle_lsq(pts[best_in])
    d = np.hypot(pts[best_in, 0] - cx, pts[best_in, 1] - cy) - r
    a = np.linspace(0, 2 * math.pi, 720, endpoint=False)
    u, v = cx + r * np.cos(a), cy + r * np.sin(a)
    clipped = float(np.mean((u < 0) | (u > w - 1) | (v < 0) | (v > h - 1)))
    return Disc(cx, cy, r, float(np.sqrt(np.mean(d * d))), int(best_in.sum()), clipped)
