"""Foreground mask -> vehicle blobs.

Morphology and hole filling clean the mask; the minimum size is a road area in square metres,
converted per pixel through the camera (a far vehicle in a fisheye is a few dozen pixels, a near
one thousands). Vehicles merged in a queue are split two ways: by the tracker's predicted
positions when two or more known vehicles fall in one blob (queues form from vehicles that were
tracked apart), and otherwise by the thesis' concave points (cut between the two deepest
convexity defects).
"""

from __future__ import annotations

import cv2
import numpy as np

from ..config import ContourDetectionConfig
from ..objects import Blob


def _kernel(n: int) -> np.ndarray | None:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (n, n)) if n > 1 else None


class BlobDetector:
    """Stateless apart from cached kernels and per-pixel scale maps."""

    def __init__(self, cfg: ContourDetectionConfig, pixel_area: np.ndarray | None = None,
                 roi: np.ndarray | None = None) -> None:
        self.cfg = cfg
        self.k_open = _kernel(cfg.morph_open_px)
        self.k_close = _kernel(cfg.morph_close_px)
        self.pixel_area = pixel_area  # m^2 per pixel (H, W); None = size limits in pixels
        self.roi = roi

    def clean(self, mask: np.ndarray) -> np.ndarray:
        """Opening removes speckle, closing bridges gaps inside a vehicle, then holes are filled."""
        m = mask
        if self.roi is not None:
            m = cv2.bitwise_and(m, self.roi)
        if self.k_open is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self.k_open)
        if self.k_close is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self.k_close)
        return m

    def filled(self, mask: np.ndarray) -> np.ndarray:
        """``clean`` and the outer contours filled: the mask ``detect`` returns."""
        m = self.clean(mask)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        m = np.zeros_like(m)
        cv2.drawContours(m, contours, -1, 255, cv2.FILLED)
        return m

    def _area_m2(self, c: np.ndarray, area_px: float, cx: float, cy: float) -> float:
        if self.pixel_area is None:
            return area_px
        h, w = self.pixel_area.shape
        a = float(self.pixel_area[min(max(int(cy), 0), h - 1), min(max(int(cx), 0), w - 1)])
        return area_px * a if np.isfinite(a) else 0.0

    def detect(self, mask: np.ndarray, priors_px: np.ndarray | None = None
               ) -> tuple[list[Blob], np.ndarray]:
        """Return blobs and the cleaned, hole-filled mask.

        ``priors_px`` (N,2): image positions of vehicles the tracker expects this frame; a blob
        holding two or more of them is split between them.
        """
        m = self.clean(mask)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        if self.cfg.fill_holes:
            m = np.zeros_like(m)
            cv2.drawContours(m, contours, -1, 255, cv2.FILLED)
        blobs: list[Blob] = []
        for c in contours:
            area = cv2.contourArea(c)
            if area < 6:
                continue
            mom = cv2.moments(c)
            if mom["m00"] <= 0:
                continue
            cx, cy = mom["m10"] / mom["m00"], mom["m01"] / mom["m00"]
            a_m2 = self._area_m2(c, area, cx, cy)
            if a_m2 < self.cfg.min_area_m2:
                continue
            parts = [c]
            if self.cfg.split_merged:
                parts = self._split(c, m, priors_px)
            for p in parts:
                b = _blob(p)
                if b is None:
                    continue
                if self._area_m2(p, b.area_px, *b.centroid_px) >= self.cfg.min_area_m2:
                    blobs.append(b)
        return blobs, m

    # ------------------------------------------------------------------ splitting
    def _split(self, c: np.ndarray, full: np.ndarray, priors_px: np.ndarray | None) -> list[np.ndarray]:
        x, y, w, h = cv2.boundingRect(c)
        if priors_px is not None and len(priors_px):
            inside = [p for p in priors_px
                      if x <= p[0] < x + w and y <= p[1] < y + h
                      and cv2.pointPolygonTest(c, (float(p[0]), float(p[1])), False) >= 0]
            if len(inside) >= 2:
                return _voronoi_split(c, (x, y, w, h), np.asarray(inside, np.float32))
        return _concave_split(c, (x, y, w, h))


def _blob(c: np.ndarray) -> Blob | None:
    mom = cv2.moments(c)
    if mom["m00"] <= 0:
        return None
    return Blob(contour=c, bbox=tuple(int(v) for v in cv2.boundingRect(c)), area_px=float(mom["m00"]),
                centroid_px=(mom["m10"] / mom["m00"], mom["m01"] / mom["m00"]))


def _voronoi_split(c: np.ndarray, box: tuple[int, int, int, int], seeds: np.ndarray) -> list[np.ndarray]:
    """Assign each blob pixel to the nearest expected vehicle position.

    Labels are computed on a grid of at most ~1500 cells and upsampled: a region boundary a
    pixel or two off does not move a footprint, and big blobs stay cheap.
    """
    x, y, w, h = box
    local = np.zeros((h, w), np.uint8)
    cv2.drawContours(local, [c - np.array([x, y], np.int32)], -1, 255, cv2.FILLED)
    s = max(1, int(np.sqrt(w * h / 1500.0)))
    gw, gh = max(w // s, 1), max(h // s, 1)
    u = (np.arange(gw, dtype=np.float32)[None, :] + 0.5) * (w / gw)
    v = (np.arange(gh, dtype=np.float32)[:, None] + 0.5) * (h / gh)
    sx = seeds[:, 0, None, None] - x
    sy = seeds[:, 1, None, None] - y
    lab = np.argmin((u[None] - sx) ** 2 + (v[None] - sy) ** 2, axis=0).astype(np.uint8)
    if s > 1:
        lab = cv2.resize(lab, (w, h), interpolation=cv2.INTER_NEAREST)
    out = []
    for i in range(len(seeds)):
        part = np.where((lab == i) & (local > 0), 255, 0).astype(np.uint8)
        cs, _ = cv2.findContours(part, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        if cs:
            big = max(cs, key=cv2.contourArea)
            out.append(big + np.array([x, y], np.int32))
    return out or [c]


def _concave_split(c: np.ndarray, box: tuple[int, int, int, int], depth_frac: float = 0.18,
                   max_parts: int = 4) -> list[np.ndarray]:
    """Thesis' concave-point split: cut between the two deepest convexity defects."""
    x, y, w, h = box
    if len(c) < 8 or min(w, h) < 8:
        return [c]
    hull = cv2.convexHull(c, returnPoints=False)
    if hull is None or len(hull) < 4:
        return [c]
    try:
        defects = cv2.convexityDefects(c, hull)
    except cv2.error:
        return [c]
    if defects is None:
        return [c]
    rect = cv2.minAreaRect(c)
    short = max(min(rect[1]), 1.0)
    long_ = max(rect[1])
    if long_ < 1.6 * short:  # not elongated: a single vehicle
        return [c]
    defects = defects.reshape(-1, 4)  # (start, end, farthest, depth*256); layout varies by version
    deep = [(d[3] / 256.0, int(d[2])) for d in defects if d[3] / 256.0 > depth_frac * short]
    if len(deep) < 2:
        return [c]
    deep.sort(reverse=True)
    p1 = c[deep[0][1]][0]
    p2 = None
    for _, idx in deep[1:]:
        q = c[idx][0]
        if np.hypot(*(q - p1)) < 1.2 * short:  # opposite sides of a neck, not the same side
            p2 = q
            break
    if p2 is None:
        return [c]
    local = np.zeros((h + 2, w + 2), np.uint8)
    off = np.array([x - 1, y - 1], np.int32)
    cv2.drawContours(local, [c - off], -1, 255, cv2.FILLED)
    cv2.line(local, tuple(int(v) for v in p1 - off), tuple(int(v) for v in p2 - off), 0, 2)
    cs, _ = cv2.findContours(local, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cs = [k + off for k in cs if cv2.contourArea(k) > 0.1 * cv2.contourArea(c)]
    if len(cs) < 2:
        return [c]
    if max_parts <= 2:
        return cs
    out: list[np.ndarray] = []
    for k in cs:
        out.extend(_concave_split(k, cv2.boundingRect(k), depth_frac, max_parts - 1))
    return out
