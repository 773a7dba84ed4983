"""Synthetic cameras, GCP layouts and checkerboard photos for testing the calibration tools."""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..geometry.camera import FisheyeCamera


def look_down_rotation(yaw_deg: float, tilt_deg: float, tilt_dir_deg: float) -> np.ndarray:
    """World->camera R for a camera looking down, image +u heading ``yaw_deg`` (clockwise from
    north), then tilted by ``tilt_deg`` about a horizontal axis at ``tilt_dir_deg``."""
    y = math.radians(yaw_deg)
    xc = np.array([math.sin(y), math.cos(y), 0.0])
    zc = np.array([0.0, 0.0, -1.0])
    yc = np.cross(zc, xc)
    R0 = np.stack([xc, yc, zc])  # rows: camera axes in world coordinates
    a = math.radians(tilt_dir_deg)
    axis = np.array([math.sin(a), math.cos(a), 0.0]) * math.radians(tilt_deg)
    Rt = cv2.Rodrigues(axis)[0]  # world-frame rotation of the camera body
    return R0 @ Rt.T


def random_camera(rng: np.random.Generator, width: int = 960, height: int = 960,
                  foot_offset_m: float = 0.0) -> FisheyeCamera:
    """A held-out-like roadside camera: h 8-11 m, any yaw, tilt 0-4 deg, fx ~ 300, KB distortion."""
    f = rng.uniform(285, 315)
    K = np.array([[f, 0.0, width / 2 - 0.5 + rng.uniform(-6, 6)],
                  [0.0, f * rng.uniform(0.995, 1.005), height / 2 - 0.5 + rng.uniform(-6, 6)],
                  [0.0, 0.0, 1.0]])
    th = np.linspace(0, math.radians(100), 200)
    while True:  # a physical lens: theta_d(theta) increasing out to 100 deg (no fold in view)
        D = np.array([rng.uniform(-0.04, 0.06), rng.uniform(-0.02, 0.01),
                      rng.uniform(-0.005, 0.005), rng.uniform(-0.002, 0.002)])
        t2 = th * th
        td = th * (1 + t2 * (D[0] + t2 * (D[1] + t2 * (D[2] + t2 * D[3]))))
        if np.all(np.diff(td) > 0.2 * np.diff(th)):
            break
    R = look_down_rotation(rng.uniform(0, 360), rng.uniform(0, 4), rng.uniform(0, 360))
    a = rng.uniform(0, 2 * math.pi)
    C = np.array([foot_offset_m * math.cos(a), foot_offset_m * math.sin(a), rng.uniform(8, 11)])
    return FisheyeCamera(K, D, R, -R @ C, width, height)


def intersection_gcps(rng: np.random.Generator, n: int, rmin: float = 10.0, rmax: float = 50.0,
                      z_sd: float = 0.0) -> np.ndarray:
    """n road points (ENU) on a 4-arm intersection: lane-marking / kerb corners along the arms at
    rmin..rmax from the centre, some near the corners."""
    rot = rng.uniform(0, math.pi / 2)
    pts = []
    arms = rng.permutation(np.repeat(np.arange(4), math.ceil(n / 4)))[:n]
    for arm in arms:
        d = rng.uniform(rmin, rmax)
        lat = rng.choice([-1, 1]) * rng.uniform(2.0, 9.0)
        ang = rot + arm * math.pi / 2
        along = np.array([math.cos(ang), math.sin(ang)])
        perp = np.array([-along[1], along[0]])
        p = d * along + lat * perp
        r = np.hypot(*p)
        if r < rmin:
            p *= rmin / r
        pts.append(p)
    P = np.c_[np.array(pts), rng.normal(0, z_sd, n) if z_sd > 0 else np.zeros(n)]
    return P


def make_gcp_case(rng: np.random.Generator, n: int = 10, noise_px: float = 1.0,
                  cam: FisheyeCamera | None = None, z_sd: float = 0.0):
    """(camera, ENU (n,3), noisy pixels (n,2)); every point visible in the image."""
    cam = cam or random_camera(rng)
    while True:
        P = intersection_gcps(rng, n, z_sd=z_sd)
        uv = cam.world_to_pixel(P)
        if np.all((uv > 5) & (uv < [cam.width - 5, cam.height - 5])):
            break
    return cam, P, uv + rng.normal(0, noise_px, uv.shape)


def ground_error(true_cam: FisheyeCamera, est_cam: FisheyeCamera, rng: np.random.Generator,
                 n: int = 5000, max_range_m: float = 60.0) -> tuple[float, float]:
    """(mean, 95th pct) horizontal error of road points (uniform in a 60 m disk around the pole
    foot) pushed through the true camera to pixels and back through the estimated one."""
    r = max_range_m * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * math.pi, n)
    P = np.c_[true_cam.pole_foot[0] + r * np.cos(a), true_cam.pole_foot[1] + r * np.sin(a), np.zeros(n)]
    uv = true_cam.world_to_pixel(P)
    ok = np.all((uv >= 0) & (uv < [true_cam.width, true_cam.height]), axis=1)
    d = P @ true_cam.R.T + true_cam.t
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ok &= np.sum(true_cam.pixel_to_ray(uv) * d, axis=1) > 0.9999  # pixel really sees the point
    g = est_cam.pixel_to_ground(uv[ok], 0.0)
    e = np.hypot(g[:, 0] - P[ok, 0], g[:, 1] - P[ok, 1])
    e = np.where(np.isfinite(e), e, 1e3)
    return float(e.mean()), float(np.percentile(e, 95))


# ------------------------------------------------------------------ checkerboard photos
class CheckerboardRenderer:
    """Grey images of a checkerboard with ``cols x rows`` inner corners seen by ``cam`` (its R, t
    are ignored): board-frame point X (z=0; inner corner (i, j) at (i*square, j*square)) is at
    ``R_board X + t_board`` in the camera frame. Inverse mapping (pixel -> ray -> plane ->
    colour), supersampled for anti-aliasing; the rays are computed once per camera."""

    def __init__(self, cam: FisheyeCamera, supersample: int = 2) -> None:
        s = self.s = supersample
        self.cam = cam
        vv, uu = np.mgrid[0:cam.height * s, 0:cam.width * s].astype(np.float64)
        uv = np.stack([(uu.ravel() + 0.5) / s - 0.5, (vv.ravel() + 0.5) / s - 0.5], axis=1)
        self.rays = cam.pixel_to_ray(uv)

    def render(self, R_board: np.ndarray, t_board: np.ndarray, cols: int, rows: int,
               square: float) -> np.ndarray:
        cam, s = self.cam, self.s
        H, W = cam.height * s, cam.width * s
        rays = self.rays.reshape(H, W, 3)
        # only trace the board's bounding box (forward-projected outline, padded)
        g = np.linspace(-2, 1, 60)
        e = np.concatenate([np.c_[g * 0 - 2, g], np.c_[g * 0 + 1, g], np.c_[g, g * 0 - 2],
                            np.c_[g, g * 0 + 1]])  # unit square outline, scaled below
        outline = np.c_[(e[:, 0] + 2) / 3 * (cols + 3) - 2, (e[:, 1] + 2) / 3 * (rows + 3) - 2,
                        np.zeros(len(e))] * square
        pc = outline @ R_board.T + t_board
        img_full = np.full((H, W), 90.0)
        if np.all(pc[:, 2] > 0.05 * np.linalg.norm(pc, axis=1)):
            uv = cam.camera_to_pixel(pc) * s
            u0, v0 = np.clip(np.floor(uv.min(axis=0)).astype(int) - 4 * s, 0, [W, H])
            u1, v1 = np.clip(np.ceil(uv.max(axis=0)).astype(int) + 4 * s, 0, [W, H])
        else:
            u0, v0, u1, v1 = 0, 0, W, H
        ray = rays[v0:v1, u0:u1].reshape(-1, 3)
        nrm = R_board[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (t_board @ nrm) / (ray @ nrm)
            X = ray * lam[:, None] - t_board
        ok = np.isfinite(lam) & (lam > 0)
        X = np.where(ok[:, None], X, 1e9) @ R_board  # board frame
        bx, by = X[:, 0] / square + 1.0, X[:, 1] / square + 1.0  # squares from the board corner
        inside = (bx >= 0) & (bx < cols + 1) & (by >= 0) & (by < rows + 1)
        margin = (bx >= -1) & (bx < cols + 2) & (by >= -1) & (by < rows + 2)
        dark = (np.floor(np.clip(bx, -5, cols + 5)).astype(np.int64)
                + np.floor(np.clip(by, -5, rows + 5)).astype(np.int64)) % 2 == 0
        sub = np.full(ray.shape[0], 90.0)
        sub[margin] = 235.0
        sub[inside & dark] = 25.0
        img_full[v0:v1, u0:u1] = sub.reshape(v1 - v0, u1 - u0)
        img = img_full.reshape(cam.height, s, cam.width, s).mean(axis=(1, 3))
        return np.clip(img, 0, 255).astype(np.uint8)


def board_poses(rng: np.random.Generator, n: int, cols: int, rows: int, square: float):
    """Plausible calibration poses: board 0.25-0.4 m away, tilted up to ~30 deg, spread over the
    image (some near the edge, where the distortion shows)."""
    out = []
    cx, cy = (cols - 1) * square / 2, (rows - 1) * square / 2
    for k in range(n):
        ang = rng.uniform(-0.5, 0.5, 3) * np.array([1, 1, 0.6])
        Rb = cv2.Rodrigues(ang)[0]
        dist = rng.uniform(0.25, 0.4)
        off = rng.uniform(-0.8, 0.8, 2) * dist * np.array([1.0, 0.75])
        centre = np.array([off[0], off[1], dist])
        t = centre - Rb @ np.array([cx, cy, 0.0])
        out.append((Rb, t))
    return out


# ------------------------------------------------------------------ traffic seen by a camera
def box_silhouette(cam: FisheyeCamera, centre_xy, heading_rad: float, L: float = 4.5,
                   W: float = 1.8, H: float = 1.5, n_edge: int = 6) -> np.ndarray | None:
    """Pixel convex hull (N,2) of a box vehicle on the road as ``cam`` sees it (None if any
    corner is out of view)."""
    u = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    v = np.array([-u[1], u[0]])
    pts = []
    for a in np.linspace(-0.5, 0.5, n_edge):
        for b in (-0.5, 0.5):
            for z in (0.0, H):
                pts.append(np.r_[centre_xy + a * L * u + b * W * v, z])
                pts.append(np.r_[centre_xy + b * L * u + a * W * v, z])
    uv = cam.world_to_pixel(np.array(pts))
    if not np.all(np.isfinite(uv)) or np.any(uv < 0) or np.any(uv >= [cam.width, cam.height]):
        return None
    return cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)


def traffic_observations(cam: FisheyeCamera, rng: np.random.Generator, n_vehicles: int = 60,
                         fps: float = 5.0, lane_w: float = 3.5, lanes: int = 2,
                         centre=(0.0, 0.0), axis_deg: float = 20.0, noise_px: float = 0.7,
                         reach_m: float = 45.0):
    """Observations of box cars driving straight through a 4-arm intersection (two roads,
    ``lanes`` lanes per direction of ``lane_w`` m) at 8-14 m/s, their silhouettes as the camera
    sees them (rounded to pixels plus noise): what the contour path gives the self-calibration,
    without rendering."""
    from .observe import Observations, Sighting

    obs = Observations(cam.width, cam.height)
    c0 = np.asarray(centre, float)
    t0 = 0.0
    for k in range(n_vehicles):
        road = int(rng.integers(2))
        ang = math.radians(axis_deg) + road * math.pi / 2
        sgn = 1 if rng.uniform() < 0.5 else -1
        e = np.array([math.cos(ang), math.sin(ang)]) * sgn
        n = np.array([-e[1], e[0]])
        lane = int(rng.integers(lanes))
        off = -(0.25 + (lane + 0.5) * lane_w)  # right-hand traffic: right of the road axis
        L = rng.uniform(4.2, 4.8)
        W = rng.uniform(1.75, 1.85)
        v = rng.uniform(8.0, 14.0)
        t0 += rng.uniform(0.5, 3.0)
        s = -reach_m
        t = t0
        while s <= reach_m:
            p = c0 + s * e + (off + rng.normal(0, 0.1)) * n
            hull = box_silhouette(cam, p, math.atan2(e[1], e[0]), L, W)
            if hull is not None:
                hull = np.round(hull + rng.normal(0, noise_px, hull.shape)).astype(np.int32)
                m = cv2.moments(hull.reshape(-1, 1, 2))
                if m["m00"] > 20:
                    obs.sightings.append(Sighting(k + 1, t, int(round(t * fps)), hull,
                                                  (m["m10"] / m["m00"], m["m01"] / m["m00"])))
            s += v / fps
            t += 1.0 / fps
    obs.frames_used = int(round(t0 * fps)) + 1
    return obs
