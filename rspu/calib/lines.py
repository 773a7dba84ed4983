"""Straight road markings (lane lines, stop lines, crosswalk stripes, kerbs) from the clip's
background, as pixel polylines.

Why: a minute of traffic gives only 10-25 straight vehicle tracks, often along one road axis,
and a track's direction is noisy (its points are footprint estimates). The paint is there in
every frame: hundreds of straight edges, in both road axes, exact to a pixel. Seen through the
right tilt they fall into families of parallel lines (a wrong tilt makes each family converge
to a vanishing point), which is what :func:`rspu.calib.selfcal.fit_tilt` asks of the tracks.

How: the median of the sampled frames (vehicles vanish) is remapped to a bird's-eye view of the
road through the current camera guess (unit height, so no scale is needed); Canny edges and a
probabilistic Hough transform there find the straight pieces (a small error of the tilt or lens
bends them too little to matter at a segment's length); each piece is sampled and mapped back
to image pixels, so that any later camera hypothesis re-casts the same image evidence.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..geometry.camera import FisheyeCamera

BEV_HALF = 4.0  # bird's-eye view half-width, in units of the camera height (40 m at 10 m)
BEV_PX = 800  # its size in pixels (1 px = 0.01 height units = 1 cm at 1 m)
MIN_SEG = 0.35  # shortest segment kept, in height units (3.5 m at 10 m)
MAX_SEGMENTS = 400
BAND_PX = 3.0  # edge pixels this close to a segment's line belong to it (3 cm at 1 m)
SUPPORT = 0.6  # share of a segment's length that must be an edge across it (see _supported)


def background(frames: list[np.ndarray]) -> np.ndarray | None:
    """Grey median of the sampled frames (the road without its traffic); None without frames."""
    if not frames:
        return None
    g = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) if f.ndim == 3 else f for f in frames]
    return np.median(np.stack(g), axis=0).astype(np.uint8)


def segments(bg: np.ndarray, K, D, R, w: int, h: int, n_pts: int = 12,
             edge_points: bool = False, support: float = SUPPORT) -> list[np.ndarray]:
    """Straight edge segments of the background as (n_pts, 2) image-pixel polylines, found in
    the bird's-eye view of the camera K, D, R at unit height; each must be an edge across its
    own direction on at least ``support`` of its length (0: every Hough segment)."""
    cam = FisheyeCamera(K, D, R, -R @ np.array([0.0, 0.0, 1.0]), w, h)
    res = 2 * BEV_HALF / BEV_PX
    xs = (np.arange(BEV_PX) + 0.5) * res - BEV_HALF
    gx, gy = np.meshgrid(xs, -xs)  # image rows go south
    P = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    uv = cam.world_to_pixel(P).reshape(BEV_PX, BEV_PX, 2).astype(np.float32)
    bad = ~np.isfinite(uv).all(axis=2)
    uv[bad] = -1.0
    bev = cv2.remap(bg, uv[..., 0], uv[..., 1], cv2.INTER_LINEAR, borderValue=0)
    # the image circle's edge and the outside are not road
    valid = (~bad) & (uv[..., 0] >= 0) & (uv[..., 0] < w - 1) & (uv[..., 1] >= 0) & (uv[..., 1] < h - 1)
    valid = cv2.erode(valid.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    bev = cv2.GaussianBlur(bev, (5, 5), 1.2)
    edges = cv2.Canny(bev, 40, 110)
    edges[~valid] = 0
    min_len = int(MIN_SEG / res)
    found = cv2.HoughLinesP(edges, 1, math.pi / 720, threshold=int(0.6 * min_len),
                            minLineLength=min_len, maxLineGap=6)
    if found is None:
        return []
    segs = found.reshape(-1, 4).astype(float)
    lens = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    segs = segs[np.argsort(-lens)]
    if support > 0:
        segs = segs[_supported(bev, segs, support)]
    segs = segs[:MAX_SEGMENTS]
    ey, ex = np.nonzero(edges)
    E = np.c_[ex, ey].astype(float)
    out = []
    t = np.linspace(0.0, 1.0, n_pts)
    for x0, y0, x1, y1 in segs:
        if edge_points:
            # the edge pixels along the segment (and beyond its ends while they stay near its
            # line): measured points, so that their straightness can judge the lens too
            a, b = np.array([x0, y0]), np.array([x1, y1])
            L = float(np.hypot(*(b - a)))
            e = (b - a) / max(L, 1e-9)
            n = np.array([-e[1], e[0]])
            box = (np.abs(E - 0.5 * (a + b)) <= 0.5 * np.abs(b - a) + 0.3 * L + BAND_PX).all(axis=1)
            c = E[box] - a
            al, pe = c @ e, c @ n
            sel = (np.abs(pe) <= BAND_PX) & (al >= -0.3 * L) & (al <= 1.3 * L)
            if sel.sum() < n_pts:
                continue
            order = np.argsort(al[sel])
            pts = E[box][sel][order]
            pts = pts[np.linspace(0, len(pts) - 1, min(len(pts), 3 * n_pts)).astype(int)]
            px, py = pts[:, 0], pts[:, 1]
        else:
            px = x0 + t * (x1 - x0)
            py = y0 + t * (y1 - y0)
        G = np.c_[(px + 0.5) * res - BEV_HALF, BEV_HALF - (py + 0.5) * res, np.zeros(len(px))]
        q = cam.world_to_pixel(G)
        if np.isfinite(q).all():
            out.append(q)
    return out


def _supported(bev: np.ndarray, segs: np.ndarray, need: float, tol_deg: float = 12.0) -> np.ndarray:
    """Segments along which the image gradient is strong and across the segment (an edge of
    paint all the way), on at least ``need`` of their length: a chord that Hough drew across a
    crosswalk's stripes or through clutter touches edges only here and there, and at an angle."""
    g = bev.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.hypot(gx, gy)
    thr = 40.0  # ~ Canny's low threshold on the blurred view
    cos_tol = math.cos(math.radians(tol_deg))
    keep = np.zeros(len(segs), bool)
    H, W = bev.shape
    for k, (x0, y0, x1, y1) in enumerate(segs):
        L = math.hypot(x1 - x0, y1 - y0)
        n_s = max(int(L), 2)
        t = np.linspace(0.0, 1.0, n_s)
        e = np.array([x1 - x0, y1 - y0]) / max(L, 1e-9)
        nrm = np.array([-e[1], e[0]])
        best = np.zeros(n_s, bool)
        for off in (-1.5, -0.5, 0.5, 1.5):
            x = np.clip(np.round(x0 + t * (x1 - x0) + off * nrm[0]).astype(int), 0, W - 1)
            y = np.clip(np.round(y0 + t * (y1 - y0) + off * nrm[1]).astype(int), 0, H - 1)
            m = mag[y, x]
            c = np.abs(gx[y, x] * nrm[0] + gy[y, x] * nrm[1]) / np.maximum(m, 1e-6)
            best |= (m > thr) & (c > cos_tol)
        keep[k] = best.mean() >= need
    return keep

