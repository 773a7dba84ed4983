"""Vehicle blob (image contour) -> footprint centre on the road, size and uncertainty.

Three methods, selectable for comparison:

- ``centroid``: the blob centroid ray-cast to the road (what a stock pipeline does). Biased
  outward: a vehicle's roof and far side project beyond its footprint.
- ``chassis``: the thesis' correction (eq. 3.5-3.6): the bounding-rectangle centre ray-cast to
  the road, pulled toward the pole by d*h/(2H) with h from the vehicle's yaw.
- ``box3d`` (default): exact for a box-shaped vehicle. Cast to the road from the camera centre,
  the silhouette of a box with footprint F and height h is G0 = hull(F u T(F)), T the radial
  scaling about the pole foot by s = H/(H-h) (the roof's "shadow" from a light at the camera).
  Because T scales about the pole, G0 n T^-1(G0) = F: the footprint follows in closed form,
  with no heading needed (its rectangle gives yaw, length and width). The height is the one of
  ``localisation.heights_m`` (car, van, bus) whose predicted silhouette best re-creates G0.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..config import LocalisationConfig
from ..geometry.camera import FisheyeCamera
from ..objects import Blob, Detection


def height_for_length(length_m: float, cfg: LocalisationConfig) -> float:
    """Typical vehicle height for a footprint length: cars 1.5, vans 2.1, trucks/buses ~3.1."""
    if length_m <= 5.0:
        return cfg.default_height_m
    if length_m <= 6.5:
        return cfg.default_height_m + (length_m - 5.0) / 1.5 * 0.6
    return min(cfg.default_height_m + 0.6 + (length_m - 6.5) * 0.45, 3.3)


def heading_to_axis(heading_deg: float) -> np.ndarray:
    """Unit ENU vector of a heading measured clockwise from north."""
    h = math.radians(heading_deg)
    return np.array([math.sin(h), math.cos(h)])


class Localiser:
    def __init__(self, cfg: LocalisationConfig, camera: FisheyeCamera) -> None:
        self.cfg = cfg
        self.cam = camera
        self.P = camera.pole_foot.astype(np.float64)
        self.Hc = camera.height_m
        self.gmap = camera.ground_map
        self.area = camera.pixel_area_map

    # ------------------------------------------------------------------ helpers
    def _ground_pts(self, contour: np.ndarray) -> np.ndarray:
        pts = contour.reshape(-1, 2)
        h, w = self.gmap.shape[:2]
        u = np.clip(pts[:, 0], 0, w - 1)
        v = np.clip(pts[:, 1], 0, h - 1)
        g = self.gmap[v, u].astype(np.float64)
        return g[np.isfinite(g).all(axis=1)]

    def _px_scale(self, blob: Blob) -> float:
        h, w = self.area.shape
        cx, cy = blob.centroid_px
        a = float(self.area[min(max(int(cy), 0), h - 1), min(max(int(cx), 0), w - 1)])
        return math.sqrt(a) if np.isfinite(a) else 1.0

    def locate(self, blob: Blob, heading_prior_deg: float | None = None) -> Detection | None:
        m = self.cfg.method
        if m == "centroid":
            return self._centroid(blob)
        if m == "chassis":
            return self._chassis(blob, heading_prior_deg)
        return self._box3d(blob, heading_prior_deg)

    def locate_all(self, blob: Blob, heading_prior_deg: float | None = None) -> list[Detection]:
        """Like ``locate``, but a footprint too long or too wide for one vehicle of the fitted
        height (a queue, or cars side by side, merged into one silhouette) is cut into the number
        of car-sized pieces that fits it best."""
        d = self.locate(blob, heading_prior_deg)
        if d is None:
            return []
        if self.cfg.method != "box3d" or not self.cfg.split_queues:
            return [d]
        n, m = _pieces(d.length, d.width, d.height)
        if n * m == 1:
            return [d]
        u = heading_to_axis(d.yaw_deg or 0.0)
        v = np.array([u[1], -u[0]])
        lp, wp = d.length / n, d.width / m
        out = []
        for i in range(n):
            for j in range(m):
                c = (np.array([d.x, d.y]) + ((i + 0.5) * lp - d.length / 2) * u
                     + ((j + 0.5) * wp - d.width / 2) * v)
                sig = math.sqrt(np.trace(d.cov) / 2) + 0.25 * lp
                out.append(self._detection(blob, c[0], c[1], lp, wp, d.yaw_deg, sig))
                out[-1].height = self.cfg.default_height_m
        return out

    def _detection(self, blob: Blob, x: float, y: float, L: float, W: float, yaw: float | None,
                   sigma_iso: float, sigma_rad: float = 0.0) -> Detection:
        r = np.array([x, y]) - self.P
        n = np.linalg.norm(r)
        rh = r / n if n > 1e-6 else np.array([1.0, 0.0])
        cov = sigma_iso ** 2 * np.eye(2) + sigma_rad ** 2 * np.outer(rh, rh)
        return Detection(x=float(x), y=float(y), cov=cov, length=float(L), width=float(W),
                         yaw_deg=yaw, bbox=blob.bbox, area_px=blob.area_px, blob=blob)

    # ------------------------------------------------------------------ methods
    def _centroid(self, blob: Blob) -> Detection | None:
        g = self.cam.pixel_to_ground(np.array([blob.centroid_px]))[0]
        if not np.isfinite(g).all():
            return None
        pts = self._ground_pts(blob.contour)
        L, W, yaw = _rect_dims(pts)
        return self._detection(blob, g[0], g[1], L, W, yaw, 0.5 + 0.05 * np.hypot(*(g[:2] - self.P)))

    def _chassis(self, blob: Blob, heading_prior_deg: float | None) -> Detection | None:
        (cx, cy), _, _ = cv2.minAreaRect(blob.contour)
        g = self.cam.pixel_to_ground(np.array([[cx, cy]]))[0]
        if not np.isfinite(g).all():
            return None
        pts = self._ground_pts(blob.contour)
        L, W, yaw = _rect_dims(pts)
        phi = heading_prior_deg if heading_prior_deg is not None else (yaw or 0.0)
        r = g[:2] - self.P
        d = float(np.hypot(*r))
        # eq. 3.6: theta = the point's azimuth, phi = the vehicle's yaw (same angular convention)
        theta = math.degrees(math.atan2(r[0], r[1]))
        hmax, hmin = self.cfg.h_max_m, self.cfg.h_min_m
        h = (hmax - hmin) / 2 * abs(math.cos(math.radians(theta - phi))) + (hmax + hmin) / 2
        err = d * h / (2 * self.Hc)  # eq. 3.5, toward the pole
        xy = g[:2] - (r / d * err if d > 1e-6 else 0.0)
        return self._detection(blob, xy[0], xy[1], L, W, yaw, 0.4 + 0.03 * d)

    def _box3d(self, blob: Blob, heading_prior_deg: float | None) -> Detection | None:
        pts = self._ground_pts(blob.contour)
        if len(pts) < 3:
            return None
        g0 = cv2.convexHull(pts.astype(np.float32))
        a0 = float(cv2.contourArea(g0))
        if a0 <= 1e-3:
            return None
        best = None
        for k, H in enumerate(self.cfg.heights_m):
            fit = self._fit_height(g0, a0, H, heading_prior_deg)
            if fit is not None and (best is None or fit[0] > best[0]):
                best = fit
            # a good fit at the lowest height with a car-sized footprint: taller ones can't win
            if k == 0 and best is not None and best[3] <= 5.3 and best[4] <= 2.2:
                break
        if best is None:
            return None
        score, H, c, L, W, yaw = best
        # Uncertainty: mask edges ~1.5 px each; height ~0.3 m wrong moves the centre radially by
        # about half the roof's extra projection; a poor silhouette fit adds its own share.
        r = float(np.hypot(*(c - self.P)))
        sig_rad = 0.5 * r * (self.Hc / max(self.Hc - H - 0.3, 0.5) - self.Hc / max(self.Hc - H, 0.5))
        sig_px = 1.5 * self._px_scale(blob) * 1.4
        sig_fit = 2.0 * (1.0 - score)
        d = self._detection(blob, c[0], c[1], L, W, yaw, math.hypot(0.12, sig_px, sig_fit), sig_rad)
        d.height = H
        return d

    def _fit_height(self, g0: np.ndarray, a0: float, H: float, yaw: float | None):
        """Footprint for an assumed height: F = G0 n T^-1(G0) (exact for a box), then how well
        hull(F u T(F)) re-creates the silhouette G0 (IoU) scores the height."""
        s = self.Hc / max(self.Hc - H, 0.5)
        P = self.P.astype(np.float32)
        g1 = (P + (g0 - P) / s).astype(np.float32)
        inter, poly = cv2.intersectConvexConvex(g0, g1)
        if poly is None or inter <= 1e-3 or len(poly) < 3:
            return None
        poly = poly.reshape(-1, 2).astype(np.float64)
        if yaw is None:
            (cx, cy), (w, h), ang = cv2.minAreaRect(poly.astype(np.float32))
            if w >= h:
                L, W, a = w, h, ang
            else:
                L, W, a = h, w, ang + 90.0
            yaw_f = (90.0 - a) % 180.0
            c = np.array([cx, cy])
        else:
            u = heading_to_axis(yaw)
            v = np.array([u[1], -u[0]])
            pa, pb = poly @ u, poly @ v
            L, W = float(pa.max() - pa.min()), float(pb.max() - pb.min())
            c = 0.5 * (pa.max() + pa.min()) * u + 0.5 * (pb.max() + pb.min()) * v
            yaw_f = float(yaw)
        L, W = max(L, 0.3), max(W, 0.3)
        corners = _rect_corners(c, yaw_f, L, W)
        sil = cv2.convexHull(np.vstack([corners, P + (corners - P) * s]).astype(np.float32))
        ia, _ = cv2.intersectConvexConvex(sil, g0)
        iou = ia / max(a0 + float(cv2.contourArea(sil)) - ia, 1e-6)
        plaus = _size_plausibility(L, W, H)
        return iou * plaus, H, c, L, W, yaw_f

    def predicted_px(self, xs: np.ndarray, ys: np.ndarray, heights: np.ndarray) -> np.ndarray:
        """Image position of vehicles at ENU (x, y) of given heights (mid-height point)."""
        if len(xs) == 0:
            return np.zeros((0, 2))
        pw = np.stack([xs, ys, 0.5 * heights], axis=1)
        return self.cam.world_to_pixel(pw)


def _rect_corners(c: np.ndarray, yaw_deg: float, L: float, W: float) -> np.ndarray:
    u = heading_to_axis(yaw_deg)
    v = np.array([u[1], -u[0]])
    return np.array([c + a * L / 2 * u + b * W / 2 * v for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1))])


# (height, length range, width range) of the vehicle classes a height hypothesis stands for
# and how common the class is (prior weight): a merged pair of cars, or a car with a shadow
# remnant, must not pass for a van or a bus - a too-tall fit pulls the footprint toward the pole,
# so the weights favour cars
_CLASSES = ((1.5, (3.0, 5.6), (1.4, 2.1), 1.0), (2.2, (4.3, 7.0), (1.7, 2.3), 0.7),
            (3.1, (6.5, 13.5), (2.2, 2.8), 0.6))


def _pieces(L: float, W: float, H: float, period: float = 6.7, lane: float = 3.4) -> tuple[int, int]:
    """How many car-sized vehicles (along, across) a fitted footprint most likely holds.

    Only low (car/van height) fits are cut: a tall fit is a truck or bus, whose length is real.
    """
    if H > 2.5:
        n = max(1, int(round((L + 2.0) / 14.5))) if L > 15.0 else 1
        return n, 1
    n = max(1, int(round((L + 2.0) / period))) if L > 7.2 else 1
    m = max(1, int(round(W / lane))) if W > 4.0 else 1
    return min(n, 6), min(m, 3)


def _size_plausibility(L: float, W: float, H: float) -> float:
    """1 for a footprint typical of vehicles of height H, falling off outside (soft prior)."""
    cls = min(_CLASSES, key=lambda c: abs(c[0] - H))
    (l0, l1), (w0, w1) = cls[1], cls[2]
    dl = max(l0 - L, 0.0, L - l1) / 2.0
    dw = max(w0 - W, 0.0, W - w1) / 0.6
    return cls[3] * (math.exp(-0.5 * (dl * dl + dw * dw)) * 0.5 + 0.5)


def _rect_dims(pts: np.ndarray) -> tuple[float, float, float | None]:
    """Length, width and long-axis heading (deg clockwise from north, mod 180) of road points."""
    if len(pts) < 3:
        return 0.0, 0.0, None
    (cx, cy), (w, h), ang = cv2.minAreaRect(pts.astype(np.float32))
    # OpenCV's angle is of the `w` side measured from +x (east) toward +y (north)
    if w >= h:
        L, W, a = w, h, ang
    else:
        L, W, a = h, w, ang + 90.0
    heading = (90.0 - a) % 180.0  # math angle from east -> clockwise from north
    return float(L), float(W), float(heading)
