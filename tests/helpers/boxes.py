"""Test helper: exact silhouettes of box-shaped vehicles through a fisheye camera."""

from __future__ import annotations

import math

import cv2
import numpy as np

from rspu.geometry.camera import FisheyeCamera


def box_corners(x: float, y: float, heading_deg: float, L: float, W: float, H: float) -> np.ndarray:
    """(8,3) ENU corners; heading clockwise from north."""
    h = math.radians(heading_deg)
    u = np.array([math.sin(h), math.cos(h)])
    v = np.array([u[1], -u[0]])
    pts = []
    for z in (0.0, H):
        for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
            p = np.array([x, y]) + a * L / 2 * u + b * W / 2 * v
            pts.append([p[0], p[1], z])
    return np.array(pts)


_FACES = [(0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]


def draw_box(mask: np.ndarray, cam: FisheyeCamera, corners: np.ndarray, value: int = 255,
             n: int = 12) -> None:
    """Fill every face (edges densified: straight lines bend in a fisheye)."""
    for f in _FACES:
        pts = []
        for i in range(4):
            a, b = corners[f[i]], corners[f[(i + 1) % 4]]
            for k in range(n):
                pts.append(a + (b - a) * k / n)
        uv = cam.world_to_pixel(np.array(pts))
        cv2.fillPoly(mask, [np.round(uv * 16).astype(np.int32)], value, lineType=cv2.LINE_8, shift=4)


def make_camera(height: float = 9.5, yaw_deg: float = 20.0, tilt_deg: float = 2.0,
                D=(0.02, -0.005, 0.001, -0.0002), f: float = 300.0, size: int = 960) -> FisheyeCamera:
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    Rd, _ = cv2.Rodrigues(np.array([math.pi, 0, 0]))
    Ry, _ = cv2.Rodrigues(np.array([0, 0, math.radians(yaw_deg)]))
    Rt, _ = cv2.Rodrigues(np.array([math.radians(tilt_deg), 0, 0]))
    R = Rt @ Rd @ Ry
    C = np.array([0.0, 0.0, height])
    return FisheyeCamera.from_pose(K, np.array(D), cv2.Rodrigues(R)[0], -R @ C, size, size)
