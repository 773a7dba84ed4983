"""Fisheye camera model: pixel <-> ray <-> road-plane point.

The model is OpenCV's ``cv2.fisheye`` (Kannala-Brandt): a camera-frame point at angle theta from
the optical axis lands at distorted radius theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3
theta^6 + k4 theta^8) in normalised coordinates, then K maps to pixels. It is the thesis' eq. 3.8
with the coefficients OpenCV calibrates. Written in numpy (vectorised, exact inverse by Newton)
rather than through ``cv2.fisheye.undistortPoints`` so rays beyond 90 degrees and round trips to
1e-6 px work; tests check it against ``cv2.fisheye.projectPoints``.

World frame: local ENU metres, origin on the road surface under the camera (``[site]``), z up.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from ..config import CameraConfig


@dataclass(frozen=True, eq=False)
class FisheyeCamera:
    K: np.ndarray  # 3x3
    D: np.ndarray  # (4,)
    R: np.ndarray  # world -> camera rotation
    t: np.ndarray  # world -> camera translation (x_cam = R x_world + t)
    width: int
    height: int

    @classmethod
    def from_config(cls, c: CameraConfig) -> "FisheyeCamera":
        R, _ = cv2.Rodrigues(np.asarray(c.rvec, dtype=np.float64))
        return cls(np.asarray(c.K, float), np.asarray(c.D, float), R, np.asarray(c.tvec, float),
                   c.width, c.height)

    @classmethod
    def from_pose(cls, K, D, rvec, tvec, width: int, height: int) -> "FisheyeCamera":
        R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))
        return cls(np.asarray(K, float), np.asarray(D, float).reshape(4), R,
                   np.asarray(tvec, float).reshape(3), width, height)

    @property
    def rvec(self) -> np.ndarray:
        return cv2.Rodrigues(self.R)[0].reshape(3)

    @cached_property
    def centre(self) -> np.ndarray:
        """Camera centre in world (ENU) coordinates."""
        return -self.R.T @ self.t

    @property
    def height_m(self) -> float:
        return float(self.centre[2])

    @property
    def pole_foot(self) -> np.ndarray:
        """The road point straight below the camera centre (ENU x, y)."""
        return self.centre[:2].copy()

    @property
    def tilt_deg(self) -> float:
        """Angle between the optical axis and straight down."""
        axis_world = self.R.T @ np.array([0.0, 0.0, 1.0])
        return float(np.degrees(np.arccos(np.clip(-axis_world[2], -1.0, 1.0))))

    # ----------------------------------------------------------------- distortion polynomial
    def theta_d(self, theta: np.ndarray) -> np.ndarray:
        k1, k2, k3, k4 = self.D
        t2 = theta * theta
        return theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    @cached_property
    def theta_max(self) -> float:
        """Largest view angle (rad, <= 180 deg) up to which theta_d(theta) keeps increasing.

        Beyond it the polynomial folds back and a pixel would have two rays; such pixels
        (outside the lens' real image circle) get no ray at all.
        """
        th = np.linspace(0.0, np.pi, 4001)
        k1, k2, k3, k4 = self.D
        t2 = th * th
        df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        bad = np.nonzero(df <= 0)[0]
        return float(th[bad[0] - 1]) if len(bad) else float(np.pi)

    def _theta_from_d(self, theta_d: np.ndarray) -> np.ndarray:
        """Invert theta_d(theta) by Newton's method on [0, theta_max]; NaN outside that range."""
        k1, k2, k3, k4 = self.D
        td_max = float(self.theta_d(np.array([self.theta_max]))[0])
        out_of_range = theta_d > td_max
        theta_d = np.minimum(theta_d, td_max)
        theta = theta_d.copy()
        for _ in range(30):
            t2 = theta * theta
            f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
            df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            step = f / np.where(np.abs(df) < 1e-12, 1e-12, df)
            theta = theta - step
            theta = np.clip(theta, 0.0, self.theta_max)
            if np.all(np.abs(step) < 1e-14):
                break
        return np.where(out_of_range, np.nan, theta)

    # ----------------------------------------------------------------- projection
    def camera_to_pixel(self, pc: np.ndarray) -> np.ndarray:
        """Camera-frame points (N,3) -> pixels (N,2). Works for theta up to the lens limit."""
        pc = np.asarray(pc, dtype=np.float64).reshape(-1, 3)
        x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
        rho = np.hypot(x, y)
        theta = np.arctan2(rho, z)
        td = self.theta_d(theta)
        scale = np.where(rho > 1e-15, td / np.where(rho > 1e-15, rho, 1.0), 0.0)
        xd, yd = x * scale, y * scale
        fx, s, cx = self.K[0]
        fy, cy = self.K[1, 1], self.K[1, 2]
        return np.stack([fx * xd + s * yd + cx, fy * yd + cy], axis=1)

    def world_to_pixel(self, pw: np.ndarray) -> np.ndarray:
        """World ENU points (N,3) -> pixels (N,2)."""
        pw = np.asarray(pw, dtype=np.float64).reshape(-1, 3)
        return self.camera_to_pixel(pw @ self.R.T + self.t)

    def pixel_to_ray(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N,2) -> unit ray directions in the camera frame (N,3)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        fx, s, cx = self.K[0]
        fy, cy = self.K[1, 1], self.K[1, 2]
        yd = (uv[:, 1] - cy) / fy
        xd = (uv[:, 0] - cx - s * yd) / fx
        td = np.hypot(xd, yd)
        theta = self._theta_from_d(td)
        st = np.sin(theta)
        safe = np.where(td > 1e-15, td, 1.0)
        return np.stack([np.where(td > 1e-15, xd / safe * st, 0.0),
                         np.where(td > 1e-15, yd / safe * st, 0.0), np.cos(theta)], axis=1)

    def pixel_to_world_ray(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N,2) -> unit ray directions in the world frame (N,3)."""
        return self.pixel_to_ray(uv) @ self.R  # (R^T d)^T = d^T R

    def pixel_to_ground(self, uv: np.ndarray, z: float | np.ndarray = 0.0) -> np.ndarray:
        """Pixels (N,2) -> intersection with the horizontal plane at height z (N,3).

        Rays that never reach the plane (pointing above it) give NaN.
        """
        d = self.pixel_to_world_ray(uv)
        c = self.centre
        zz = np.broadcast_to(np.asarray(z, dtype=np.float64), (d.shape[0],))
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (zz - c[2]) / d[:, 2]
        s = np.where(s > 0, s, np.nan)
        return c[None, :] + s[:, None] * d

    # ----------------------------------------------------------------- dense maps
    @cached_property
    def ground_map(self) -> np.ndarray:
        """(H, W, 2) float32 ENU x, y of each pixel centre on the road plane (NaN: no hit)."""
        vv, uu = np.mgrid[0:self.height, 0:self.width].astype(np.float64)
        g = self.pixel_to_ground(np.stack([uu.ravel(), vv.ravel()], axis=1))
        return g[:, :2].reshape(self.height, self.width, 2).astype(np.float32)

    @cached_property
    def range_map(self) -> np.ndarray:
        """(H, W) float32 ground distance of each pixel from the pole foot (inf: no hit)."""
        g = self.ground_map
        r = np.hypot(g[..., 0] - self.pole_foot[0], g[..., 1] - self.pole_foot[1])
        return np.where(np.isfinite(r), r, np.inf).astype(np.float32)

    @cached_property
    def pixel_area_map(self) -> np.ndarray:
        """(H, W) float32 road area (m^2) one pixel covers: how big a metre is at each pixel."""
        g = self.ground_map.astype(np.float64)
        gx = np.gradient(g, axis=1)
        gy = np.gradient(g, axis=0)
        a = np.abs(gx[..., 0] * gy[..., 1] - gx[..., 1] * gy[..., 0])
        return np.where(np.isfinite(a), a, np.inf).astype(np.float32)

    def valid_mask(self, max_range_m: float) -> np.ndarray:
        """uint8 0/255: pixels that see the road within ``max_range_m`` of the pole."""
        return np.where(self.range_map <= max_range_m, 255, 0).astype(np.uint8)
