"""Fisheye intrinsics (K, D) from checkerboard photos with ``cv2.fisheye.calibrate``.

``CALIB_CHECK_COND`` makes OpenCV raise on a view whose extrinsic Jacobian is ill-conditioned
(typically a board nearly edge-on or badly detected) and names the view's index in the message; we
drop that view and retry, so one bad photo does not sink the calibration, and report it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..io import images

@dataclass
class IntrinsicsResult:
    K: np.ndarray
    D: np.ndarray
    rms_px: float
    image_size: tuple[int, int]  # (width, height)
    used: list[str]
    not_found: list[str] = field(default_factory=list)
    ill_conditioned: list[str] = field(default_factory=list)  # or inconsistent (high RMS)
    per_view_rms: dict[str, float] = field(default_factory=dict)


def board_points(cols: int, rows: int, square: float) -> np.ndarray:
    """(cols*rows, 3) inner-corner coordinates in the board plane, OpenCV's detection order."""
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float64) * square
    return np.c_[g, np.zeros(len(g))]


def find_corners(gray: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    """Sub-pixel inner corners (N,2) or None."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, c = cv2.findChessboardCorners(gray, (cols, rows), flags=flags)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    c = cv2.cornerSubPix(gray, c.astype(np.float32), (5, 5), (-1, -1), crit)
    return c.reshape(-1, 2).astype(np.float64)


def list_images(d: str | Path) -> list[Path]:
    """The calibration photos in folder ``d`` (rspu.io's lister; a missing folder is an error)."""
    if not Path(d).is_dir():
        raise FileNotFoundError(f"{d}: not a directory")
    return images.list_images(d)


def _fisheye_calibrate(views: dict[str, np.ndarray], names: list[str], obj: np.ndarray,
                       size: tuple[int, int]):
    flags = (cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_CHECK_COND
             | cv2.fisheye.CALIB_FIX_SKEW)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-9)
    op = [obj.reshape(-1, 1, 3) for _ in names]
    ip = [views[n].reshape(-1, 1, 2) for n in names]
    return cv2.fisheye.calibrate(op, ip, size, np.eye(3), np.zeros(4), flags=flags, criteria=crit)


def _view_rms(obj, views, names, K, D, rv, tv) -> dict[str, float]:
    per = {}
    for n, r, t in zip(names, rv, tv):
        proj, _ = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), r, t, K, D)
        per[n] = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - views[n]) ** 2, axis=1))))
    return per


def calibrate_views(views: dict[str, np.ndarray], size: tuple[int, int], cols: int, rows: int,
                    square: float, not_found: list[str] | None = None,
                    max_view_rms: float = 1.0) -> IntrinsicsResult:
    """Calibrate from detected corners {name: (N,2)}.

    A view OpenCV names as ill-conditioned (CALIB_CHECK_COND) is dropped and the calibration
    retried; an error that names no view is resolved by leaving views out one at a time. Views
    whose own RMS is far above the rest (> max(max_view_rms, 4x median)) are dropped too (a
    mis-detected board drags K away without making it ill-conditioned)."""
    obj = board_points(cols, rows, square)
    names = list(views)
    bad: list[str] = []

    def need(k: int) -> None:
        if k < 3:
            raise ValueError(f"only {k} usable views (need >= 3; 8-15 recommended)"
                             + (f"; rejected: {bad}" if bad else "")
                             + (f"; board not found in: {not_found}" if not_found else ""))

    while True:
        need(len(names))
        try:
            rms, K, D, rv, tv = _fisheye_calibrate(views, names, obj, size)
        except cv2.error as e:
            m = re.search(r"input array (\d+)", str(e))
            if m and int(m.group(1)) < len(names):
                bad.append(names.pop(int(m.group(1))))
                continue
            for k in range(len(names)):  # unnamed failure: find the view whose removal fixes it
                trial = names[:k] + names[k + 1:]
                if len(trial) < 3:
                    break
                try:
                    _fisheye_calibrate(views, trial, obj, size)
                except cv2.error:
                    continue
                bad.append(names.pop(k))
                break
            else:
                raise ValueError(f"cv2.fisheye.calibrate failed: {str(e).strip()}") from None
            continue
        per = _view_rms(obj, views, names, K, D, rv, tv)
        med = float(np.median(list(per.values())))
        worst = max(per, key=per.get)
        if len(names) > 3 and per[worst] > max(max_view_rms, 4 * med):
            bad.append(names.pop(names.index(worst)))
            continue
        # a good view can be dropped while a bad one still distorts the fit: re-check the
        # rejected views against the current K, D and put back those that now fit
        back = []
        for n in bad:
            try:
                ok, r_, t_ = cv2.fisheye.solvePnP(obj.reshape(-1, 1, 3), views[n].reshape(-1, 1, 2), K, D)
            except cv2.error:
                continue
            if ok and _view_rms(obj, views, [n], K, D, [r_], [t_])[n] <= max(max_view_rms, 4 * med):
                back.append(n)
        if back:
            try:
                trial = names + back
                rms2, K2, D2, rv2, tv2 = _fisheye_calibrate(views, trial, obj, size)
                per2 = _view_rms(obj, views, trial, K2, D2, rv2, tv2)
                if max(per2.values()) <= max(max_view_rms, 4 * float(np.median(list(per2.values())))):
                    names, bad = trial, [n for n in bad if n not in back]
                    rms, K, D, per = rms2, K2, D2, per2
            except cv2.error:
                pass
        break
    return IntrinsicsResult(np.asarray(K, float), np.asarray(D, float).reshape(4), float(rms),
                            size, names, list(not_found or []), bad, per)


def calibrate_images(paths: list[Path], cols: int, rows: int, square: float) -> IntrinsicsResult:
    views: dict[str, np.ndarray] = {}
    not_found: list[str] = []
    size = None
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            not_found.append(p.name)
            continue
        s = (img.shape[1], img.shape[0])
        if size is None:
            size = s
        elif s != size:
            raise ValueError(f"{p.name}: size {s} differs from the first image's {size}")
        c = find_corners(img, cols, rows)
        if c is None:
            not_found.append(p.name)
        else:
            views[p.name] = c
    if size is None:
        raise ValueError("no readable images")
    return calibrate_views(views, size, cols, rows, square, not_found)
