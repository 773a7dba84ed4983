"""Frames of a camera that moved: a clip whose camera is nudged mid-way: the frames after ``at`` are what the same camera sees
once turned by ``deg`` about a horizontal axis of its own (a pure rotation of a fisheye is an
exact remap of its image: no parallax); ``half`` shrinks the clip to keep the pipeline quick."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import cv2
import numpy as np

from rspu.geometry.camera import FisheyeCamera


def half_camera(cam: FisheyeCamera) -> FisheyeCamera:
    K = cam.K.copy()
    K[:2] *= 0.5
    K[0, 2] = (cam.K[0, 2] + 0.5) / 2 - 0.5
    K[1, 2] = (cam.K[1, 2] + 0.5) / 2 - 0.5
    return FisheyeCamera(K, cam.D, cam.R, cam.t, cam.width // 2, cam.height // 2)


def rotation_map(cam: FisheyeCamera, deg: float, axis=(1.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """remap() maps: pixel of the turned camera -> pixel of the original one."""
    a = np.asarray(axis, float)
    dR = cv2.Rodrigues(a / np.linalg.norm(a) * math.radians(deg))[0]
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    uv = np.c_[u.ravel(), v.ravel()]
    ray_new = cam.pixel_to_ray(uv)  # camera frame of the turned camera
    ray_old = ray_new @ dR  # (dR^T r) row-wise
    src = cam.camera_to_pixel(ray_old)
    src = np.where(np.isfinite(src), src, -1.0).astype(np.float32).reshape(cam.height, cam.width, 2)
    return src[..., 0], src[..., 1]


def nudged_clip(video: Path, out: Path, cam: FisheyeCamera, at: int, deg: float,
                half: bool = False) -> Path:
    """``video`` with the frames from ``at`` on seen by the camera turned ``deg`` (0: none);
    H.264 like a real camera's stream. ``cam`` is the video's camera."""
    hc = half_camera(cam) if half else cam
    mx, my = rotation_map(hc, deg) if deg else (None, None)
    cap = cv2.VideoCapture(str(video))
    p = subprocess.Popen(["ffmpeg", "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24",
                          "-s", f"{hc.width}x{hc.height}", "-r", "10", "-i", "-", "-c:v",
                          "libx264", "-preset", "veryfast", "-crf", "18", "-pix_fmt", "yuv420p",
                          str(out)], stdin=subprocess.PIPE)
    k = 0
    while True:
        ok, f = cap.read()
        if not ok:
            break
        if half:
            f = cv2.resize(f, (hc.width, hc.height), interpolation=cv2.INTER_AREA)
        if mx is not None and k >= at:
            f = cv2.remap(f, mx, my, cv2.INTER_LINEAR, borderValue=0)
        p.stdin.write(f.tobytes())
        k += 1
    p.stdin.close()
    assert p.wait() == 0
    return out


def painted_road(cam: FisheyeCamera) -> np.ndarray:
    """A road seen by ``cam``: grey asphalt with white stripes 0.15 m wide along two axes 70 deg
    apart (lane lines every 3.5 m, stop lines), as a BGR frame."""
    H, W = cam.height, cam.width
    v, u = np.mgrid[0:H, 0:W]
    g = cam.pixel_to_ground(np.c_[u.ravel(), v.ravel()].astype(float), 0.0)[:, :2]
    img = np.full(len(g), 90, np.uint8)
    ok = np.isfinite(g).all(axis=1) & (np.hypot(*g.T) < 40)
    for ang, off in ((20.0, 0.4), (90.0, 1.1)):
        a = math.radians(ang)
        d = g @ np.array([-math.sin(a), math.cos(a)]) + off
        img[ok & (np.abs(d - 3.5 * np.round(d / 3.5)) < 0.075)] = 230
    img[~ok] = 0
    img = cv2.GaussianBlur(img.reshape(H, W), (3, 3), 0.7)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
