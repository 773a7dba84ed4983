"""Fisheye intrinsics (K, D) from checkerboard photos with ``cv2.fisheye.calibrate``.

Each view is judged on its own evidence, never by which view the solver happens to complain
about first (OpenCV's CALIB_CHECK_COND names one index, and which one differs between versions):

1. before the fit, its corners must form the board's grid: cells of a usable size, no fold (every
   cell turns the same way), each corner where its neighbours put it (corner order, planarity);
2. after the fit, its held-out reprojection error: the camera fitted to the *other* views must see
   the board where this view saw it (leave-one-out); the worst view beyond the limit goes, and the
   rest is judged again;
3. the result must be a plausible camera: a reprojection error, focal lengths and principal point
   that no real lens would give refuse the calibration, with the reason.
"""

from __future__ import annotations

import math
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
    rejected: dict[str, str] = field(default_factory=dict)  # view -> why it was left out
    per_view_rms: dict[str, float] = field(default_factory=dict)  # of the final fit
    held_out_rms: dict[str, float] = field(default_factory=dict)  # camera of the other views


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


MIN_CELL_PX = 2.0  # a board cell shorter than this in the image cannot be located
MAX_BEND = 1.0  # a corner farther than this many cell lengths from where its neighbours put it
MAX_FOCAL_OVER_SIZE = 2.0  # fx, fy above 2x the image's longer side: a ~28 deg lens, not a fisheye
MIN_FOCAL_OVER_SIZE = 0.05
MAX_ASPECT = 1.25  # fx / fy (pixels are square to a few per cent on any real sensor)


def grid_problem(pts: np.ndarray, cols: int, rows: int) -> str:
    """Why the corners cannot be the board's inner corners seen by a camera, or "".

    Camera-free: any lens maps the board plane smoothly and one-to-one, so the corners, in
    OpenCV's detection order, must form a grid whose cells have a size, all turn the same way
    (no fold), and bend little from one cell to the next."""
    g = np.asarray(pts, float).reshape(rows, cols, 2)
    u, v = np.diff(g, axis=1), np.diff(g, axis=0)  # steps along the board's rows and columns
    step = float(np.median(np.r_[np.hypot(*u.reshape(-1, 2).T), np.hypot(*v.reshape(-1, 2).T)]))
    if not step >= MIN_CELL_PX:
        return f"the corners collapse to a spot (median cell {step:.2f} px)"
    a = u[:-1, :, 0] * v[:, :-1, 1] - u[:-1, :, 1] * v[:, :-1, 0]  # signed cell areas
    med = float(np.median(np.abs(a)))
    if med < 0.05 * step * step:
        return "the corners lie on a line, not on a board"
    if not (np.all(a > 0) or np.all(a < 0)):
        return (f"{int(min((a > 0).sum(), (a < 0).sum()))} of {a.size} cells fold over: the "
                "corners are not in the board's order")
    bend = max(float(np.hypot(*(g[:, 2:] - 2 * g[:, 1:-1] + g[:, :-2]).reshape(-1, 2).T).max())
               if cols > 2 else 0.0,
               float(np.hypot(*(g[2:] - 2 * g[1:-1] + g[:-2]).reshape(-1, 2).T).max())
               if rows > 2 else 0.0)
    if bend > MAX_BEND * step:
        return (f"a corner lies {bend / step:.1f} cells from where its neighbours put it: the "
                "corners are not in the board's order")
    return ""


@dataclass
class _Fit:
    rms: float
    K: np.ndarray
    D: np.ndarray
    per_view: dict[str, float]


def _fisheye_calibrate(views: dict[str, np.ndarray], names: list[str], obj: np.ndarray,
                       size: tuple[int, int], guess: _Fit | None = None) -> _Fit:
    """One fit (cv2.error when OpenCV cannot start or finish it), started from ``guess``'s K, D
    (the leave-one-out fits) or else in two steps: K with the distortion held at zero, then
    everything from there. Started cold, OpenCV 4.x can settle far from the minimum (37 px RMS
    on good views) where 5.x does not; from the zero-distortion K both reach the same one."""
    # no CALIB_CHECK_COND: its verdict differs between OpenCV versions and it names one view
    # where the fault may be another's; the views are judged by their own evidence instead
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-9)
    op = [obj.reshape(-1, 1, 3) for _ in names]
    ip = [views[n].reshape(-1, 1, 2) for n in names]
    if guess is None:
        fix_d = (cv2.fisheye.CALIB_FIX_K1 | cv2.fisheye.CALIB_FIX_K2 | cv2.fisheye.CALIB_FIX_K3
                 | cv2.fisheye.CALIB_FIX_K4)
        _, K0, _, _, _ = cv2.fisheye.calibrate(op, ip, size, np.eye(3), np.zeros(4),
                                               flags=flags | fix_d, criteria=crit)
        D0 = np.zeros(4)
    else:
        K0, D0 = guess.K, guess.D
    rms, K, D, rv, tv = cv2.fisheye.calibrate(
        op, ip, size, np.array(K0, float), np.array(D0, float).reshape(4, 1),
        flags=flags | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS, criteria=crit)
    K, D = np.asarray(K, float), np.asarray(D, float).reshape(4)
    per = {n: _reprojection_rms(obj, views[n], K, D, r, t) for n, r, t in zip(names, rv, tv)}
    return _Fit(float(rms), K, D, per)


def _reprojection_rms(obj: np.ndarray, pts: np.ndarray, K, D, rvec, tvec) -> float:
    proj, _ = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, K, D)
    return float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - pts) ** 2, axis=1))))


def _held_out_rms(obj: np.ndarray, pts: np.ndarray, fit: _Fit) -> float:
    """Reprojection error of a view the fit did not use, at its best pose for that camera
    (inf: no pose puts the board there)."""
    try:
        ok, r, t = cv2.fisheye.solvePnP(obj.reshape(-1, 1, 3), pts.reshape(-1, 1, 2), fit.K,
                                        fit.D)
    except cv2.error:
        return math.inf
    return _reprojection_rms(obj, pts, fit.K, fit.D, r, t) if ok else math.inf


def calibrate_views(views: dict[str, np.ndarray], size: tuple[int, int], cols: int, rows: int,
                    square: float, not_found: list[str] | None = None,
                    max_view_rms: float = 1.0, max_rms_px: float = 2.0) -> IntrinsicsResult:
    """Calibrate from detected corners {name: (N,2)}; each view judged on its own evidence (see
    the module). A view is left out, with the reason, when its corners are not the board's grid
    or when the camera of the other views misses it by more than
    ``max(max_view_rms, 4 x the median held-out error)``. ValueError (with the reason) when fewer
    than 3 views remain or the result is not a plausible camera."""
    obj = board_points(cols, rows, square)
    rejected: dict[str, str] = {}
    w, h = size
    for n, pts in views.items():
        p = np.asarray(pts, float)
        why = ("corners outside the image" if not (np.all(p >= -0.5) and np.all(p[:, 0] <= w)
                                                   and np.all(p[:, 1] <= h))
               else grid_problem(p, cols, rows))
        if why:
            rejected[n] = why
    names = [n for n in views if n not in rejected]

    def need(k: int) -> None:
        if k < 3:
            raise ValueError(f"only {k} usable views (need >= 3; 8-15 recommended)"
                             + _rejected_text(rejected)
                             + (f"; board not found in: {not_found}" if not_found else ""))

    def fit_all() -> _Fit:
        """The fit of ``names``; if OpenCV cannot make it, the view without which the fit of
        the others is best goes (every view tried, not the one OpenCV's message names)."""
        while True:
            need(len(names))
            try:
                return _fisheye_calibrate(views, names, obj, size)
            except cv2.error as e:
                err = _cv_reason(e)
            if len(names) == 3:
                raise ValueError(f"cv2.fisheye.calibrate refused the last 3 views: {err}"
                                 + _rejected_text(rejected)) from None
            trials = []
            for k, n in enumerate(names):
                try:
                    trials.append((_fisheye_calibrate(views, names[:k] + names[k + 1:], obj,
                                                      size).rms, n))
                except cv2.error:
                    continue
            if not trials:
                raise ValueError(f"cv2.fisheye.calibrate failed with every view left out in turn: "
                                 f"{err}" + _rejected_text(rejected)) from None
            n = min(trials)[1]
            rejected[n] = f"the fit fails with it ({err}) and succeeds without it"
            names.remove(n)

    fit = fit_all()
    held: dict[str, float] = {}
    while len(names) > 3:
        held = {}
        for k, n in enumerate(names):
            try:
                others = _fisheye_calibrate(views, names[:k] + names[k + 1:], obj, size, fit)
            except cv2.error:
                continue  # the others cannot be fitted without it: it is needed, not wrong
            held[n] = _held_out_rms(obj, views[n], others)
        if not held:
            break
        finite = [e for e in held.values() if math.isfinite(e)]
        limit = max(max_view_rms, 4.0 * float(np.median(finite))) if finite else max_view_rms
        worst = max(held, key=held.get)
        if held[worst] <= limit:
            break
        rejected[worst] = (f"the camera of the other views misses it by {held[worst]:.2f} px "
                           f"(limit {limit:.2f} px)")
        names.remove(worst)
        fit = fit_all()
    _check_plausible(fit, size, rejected, max_rms_px)
    return IntrinsicsResult(fit.K, fit.D, fit.rms, size, list(names), list(not_found or []),
                            rejected, fit.per_view, {n: held[n] for n in names if n in held})


def _cv_reason(e: cv2.error) -> str:
    """OpenCV's message without its file/function header."""
    lines = [ln.lstrip("> ").strip() for ln in str(e).strip().splitlines()]
    return " ".join(lines[1:]) if len(lines) > 1 else (lines[0] if lines else "")


def _rejected_text(rejected: dict[str, str]) -> str:
    return ("; rejected: " + "; ".join(f"{n} ({why})" for n, why in rejected.items())
            if rejected else "")


def _check_plausible(fit: _Fit, size: tuple[int, int], rejected: dict[str, str],
                     max_rms_px: float) -> None:
    """ValueError naming what no real camera would give."""
    w, h = size
    fx, fy, cx, cy = fit.K[0, 0], fit.K[1, 1], fit.K[0, 2], fit.K[1, 2]
    side = max(w, h)
    why = ""
    if not fit.rms <= max_rms_px:
        why = (f"RMS reprojection error {fit.rms:.2f} px > {max_rms_px:g} px: the views do not "
               "agree on one camera")
    elif not (MIN_FOCAL_OVER_SIZE * side <= fx <= MAX_FOCAL_OVER_SIZE * side
              and MIN_FOCAL_OVER_SIZE * side <= fy <= MAX_FOCAL_OVER_SIZE * side):
        why = (f"fx = {fx:.1f} px, fy = {fy:.1f} px for a {w}x{h} image: a wide-angle lens has "
               f"{MIN_FOCAL_OVER_SIZE:g}-{MAX_FOCAL_OVER_SIZE:g}x the image's longer side")
    elif not 1.0 / MAX_ASPECT <= fx / fy <= MAX_ASPECT:
        why = f"fx / fy = {fx / fy:.2f}: pixels are not that far from square"
    elif not (0.0 <= cx <= w and 0.0 <= cy <= h):
        why = f"principal point ({cx:.1f}, {cy:.1f}) outside the {w}x{h} image"
    elif not np.all(np.isfinite(fit.D)):
        why = "the distortion is not finite"
    if why:
        raise ValueError("calibration refused: " + why + _rejected_text(rejected))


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
