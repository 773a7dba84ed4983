"""Draw the calibrated ENU geometry over a real frame, to eyeball a pose.

Everything on the ground is drawn as densely sampled polylines through the exact fisheye model, so
straight road lines appear as the curves the lens makes of them; a projected point is kept only if
it is in the image and its pixel maps back to the same ray (guards against the distortion
polynomial folding back beyond the lens' field of view).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..geometry.camera import FisheyeCamera

GRID = (0, 200, 255)
GRID10 = (0, 255, 255)
ROI = (255, 0, 255)
GCP_SURVEY = (0, 255, 0)
GCP_PIXEL = (0, 0, 255)


def project_valid(cam: FisheyeCamera, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pixels (N,2), valid mask): in the image and the pixel round-trips to the point's ray."""
    P = np.asarray(P, float).reshape(-1, 3)
    pc = P @ cam.R.T + cam.t
    n = np.linalg.norm(pc, axis=1)
    d = pc / np.where(n > 0, n, 1)[:, None]
    uv = cam.camera_to_pixel(pc)
    inside = np.all(np.isfinite(uv), axis=1) & (uv[:, 0] >= -0.5) & (uv[:, 1] >= -0.5) \
        & (uv[:, 0] <= cam.width - 0.5) & (uv[:, 1] <= cam.height - 0.5)
    back = cam.pixel_to_ray(np.where(inside[:, None], uv, 0.0))
    ok = inside & (np.sum(back * d, axis=1) > math.cos(math.radians(0.5)))
    return uv, ok


def _polyline(img, cam, P, colour, thick=1, shift=4):
    uv, ok = project_valid(cam, P)
    runs, cur = [], []
    for p, good in zip(uv, ok):
        if good:
            cur.append(p)
        elif cur:
            runs.append(cur)
            cur = []
    if cur:
        runs.append(cur)
    f = 1 << shift
    for r in runs:
        if len(r) >= 2:
            pts = np.round(np.array(r) * f).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(img, [pts], False, colour, thick, cv2.LINE_AA, shift)


def _text(img, s, uv, colour=(255, 255, 255), scale=0.4):
    x, y = int(round(uv[0])), int(round(uv[1]))
    cv2.putText(img, s, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, s, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def _cross(img, uv, colour, r=6, thick=2):
    x, y = int(round(uv[0])), int(round(uv[1]))
    cv2.line(img, (x - r, y - r), (x + r, y + r), colour, thick, cv2.LINE_AA)
    cv2.line(img, (x - r, y + r), (x + r, y - r), colour, thick, cv2.LINE_AA)


def draw_overlay(img: np.ndarray, cam: FisheyeCamera, grid_range_m: float, roi=None,
                 gcps=None, step_m: float = 5.0, label_every_m: float = 10.0,
                 max_range_m: float | None = None) -> tuple[np.ndarray, dict]:
    """Return (annotated copy of ``img``, summary dict). The grid reaches ``grid_range_m`` from
    the pole foot; the range ring is drawn at ``max_range_m`` (default: the grid range)."""
    out = img.copy()
    foot = cam.pole_foot
    R = grid_range_m
    Rr = max_range_m if max_range_m is not None else (roi.max_range_m if roi is not None else R)
    summary: dict = {}
    # --- ENU grid every step_m, clipped to the range disk around the pole foot
    lo = math.floor((min(foot) - R) / step_m) * step_m
    hi = math.ceil((max(foot) + R) / step_m) * step_m
    vals = np.arange(lo, hi + step_m / 2, step_m)
    s = np.linspace(-R, R, int(4 * R) + 1)
    for axis in (0, 1):
        for v in vals:
            if axis == 0:  # line x = v (north-south)
                P = np.c_[np.full_like(s, v), foot[1] + s, np.zeros_like(s)]
            else:
                P = np.c_[foot[0] + s, np.full_like(s, v), np.zeros_like(s)]
            P = P[np.hypot(P[:, 0] - foot[0], P[:, 1] - foot[1]) <= R]
            if len(P) < 2:
                continue
            major = abs(v / label_every_m - round(v / label_every_m)) < 1e-9
            _polyline(out, cam, P, GRID10 if major else GRID, 1)
    # labels every label_every_m along the two axes through the origin
    for v in np.arange(-math.floor(R / label_every_m) * label_every_m, R + 1e-9, label_every_m):
        if v == 0:
            continue
        for P, lab in (((v, 0.0, 0.0), f"{v:+.0f}E"), ((0.0, v, 0.0), f"{v:+.0f}N")):
            if math.hypot(P[0] - foot[0], P[1] - foot[1]) > R:
                continue
            uv, ok = project_valid(cam, np.array([P]))
            if ok[0]:
                _text(out, lab, uv[0] + 3, GRID10, 0.35)
    # --- range ring, ROI
    a = np.linspace(0, 2 * math.pi, 721)
    ring = np.c_[foot[0] + Rr * np.cos(a), foot[1] + Rr * np.sin(a), np.zeros_like(a)]
    drew_roi = False
    if roi is not None:
        for poly in roi.polygons_px:
            pts = np.round(np.array(poly, float)).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(out, [pts], True, ROI, 2, cv2.LINE_AA)
            drew_roi = True
        for poly in roi.polygons_enu:
            p = np.array(poly, float)
            p = np.vstack([p, p[:1]])
            dense = np.concatenate([np.linspace(p[i], p[i + 1], 100, endpoint=False) for i in range(len(p) - 1)]
                                   + [p[-1:]])
            _polyline(out, cam, np.c_[dense, np.zeros(len(dense))], ROI, 2)
            drew_roi = True
        if roi.png:
            m = cv2.imread(str(roi.png), cv2.IMREAD_GRAYSCALE)
            if m is None:
                summary["roi_png_error"] = f"cannot read {roi.png}"
            else:
                if m.shape[:2] != out.shape[:2]:
                    m = cv2.resize(m, (out.shape[1], out.shape[0]), interpolation=cv2.INTER_NEAREST)
                cs, _ = cv2.findContours((m > 127).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                cv2.drawContours(out, cs, -1, ROI, 2, cv2.LINE_AA)
                drew_roi = True
    _polyline(out, cam, ring, ROI if not drew_roi else (160, 160, 160), 2 if not drew_roi else 1)
    summary["roi"] = "config ROI" if drew_roi else f"max_range circle {Rr:.0f} m"
    _, okr = project_valid(cam, ring)
    if not okr.any():
        summary["roi"] += " (outside the image)"
    # --- origin, pole foot, north arrow
    uv, ok = project_valid(cam, np.array([[0.0, 0.0, 0.0]]))
    if ok[0]:
        cv2.circle(out, tuple(int(round(x)) for x in uv[0]), 7, (255, 255, 255), 2, cv2.LINE_AA)
        _text(out, "origin", uv[0] + [8, 14])
    uvf, okf = project_valid(cam, np.array([[foot[0], foot[1], 0.0]]))
    if okf[0]:
        _cross(out, uvf[0], (255, 255, 0), 9, 2)
        _text(out, "pole foot", uvf[0] + [10, -8], (255, 255, 0))
    base = np.array([foot[0] + 2.0, foot[1] + 2.0])
    arrow = np.c_[np.full(40, base[0]), base[1] + np.linspace(0, 6.0, 40), np.zeros(40)]
    uva, oka = project_valid(cam, arrow)
    if oka.all():
        _polyline(out, cam, arrow, (255, 255, 255), 2)
        tip, prev = uva[-1], uva[-6]
        cv2.arrowedLine(out, tuple(int(round(x)) for x in prev), tuple(int(round(x)) for x in tip),
                        (255, 255, 255), 2, cv2.LINE_AA, tipLength=1.0)
        _text(out, "N", tip + (tip - prev) / max(np.linalg.norm(tip - prev), 1e-6) * 12 - [4, -4],
              (255, 255, 255), 0.6)
    # --- GCPs: surveyed (circle) -> measured (cross)
    if gcps is not None and len(gcps):
        prj, okg = project_valid(cam, gcps.enu)
        err = np.where(okg, np.linalg.norm(prj - gcps.uv, axis=1), np.nan)
        for i, name in enumerate(gcps.names):
            m = gcps.uv[i]
            _cross(out, m, GCP_PIXEL, 5, 2)
            if okg[i]:
                cv2.line(out, tuple(int(round(x)) for x in prj[i]), tuple(int(round(x)) for x in m),
                         (255, 255, 255), 1, cv2.LINE_AA)
                cv2.circle(out, tuple(int(round(x)) for x in prj[i]), 6, GCP_SURVEY, 2, cv2.LINE_AA)
            _text(out, f"{name} {err[i]:.1f}px" if okg[i] else f"{name} (not visible)", m + [7, -7],
                  (200, 255, 200))
        summary["gcp_err_px"] = dict(zip(gcps.names, [float(e) for e in err]))
    summary["grid_lines"] = int(len(vals) * 2)
    return out, summary


FOOTPRINT = (0, 255, 0)
ROOF = (0, 160, 0)


def draw_footprints(img: np.ndarray, cam: FisheyeCamera, dets, label: bool = True) -> np.ndarray:
    """Draw each detection's footprint rectangle on the road (and its roof at the fitted height,
    thin) through the camera model, with its length x width: a wrong calibration shows as
    boxes that miss the vehicles or have sizes no car has."""
    from ..vision.localise import heading_to_axis

    out = img
    for d in dets:
        u = heading_to_axis(d.yaw_deg or 0.0)
        v = np.array([u[1], -u[0]])
        c = np.array([d.x, d.y])
        corners = [c + a * d.length / 2 * u + b * d.width / 2 * v
                   for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1), (1, 1))]
        dense = np.concatenate([np.linspace(corners[i], corners[i + 1], 12) for i in range(4)])
        _polyline(out, cam, np.c_[dense, np.zeros(len(dense))], FOOTPRINT, 2)
        _polyline(out, cam, np.c_[dense, np.full(len(dense), d.height)], ROOF, 1)
        if label:
            uv, ok = project_valid(cam, np.array([[d.x, d.y, d.height]]))
            if ok[0]:
                _text(out, f"{d.length:.1f}x{d.width:.1f}", uv[0] + [6, -6], (200, 255, 200), 0.35)
    return out
