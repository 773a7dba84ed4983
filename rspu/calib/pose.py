"""Camera pose (rvec, tvec) from ground control points, robust to a few gross mistakes.

Why this way:
- Rays, not normalised pinhole coordinates: GCPs at 50 m from an 8 m pole are ~81 deg off the
  optical axis (more with tilt), where x/z blows up or flips sign. Every pixel is turned into an
  exact unit ray with ``FisheyeCamera.pixel_to_ray``; each minimal 3-point subset is rotated into a
  *virtual* camera looking along the subset's mean ray (so its rays are well inside a hemisphere)
  and solved with ``cv2.solveP3P`` there; the result is rotated back.
- Hypotheses from all 3-point subsets (or 2000 random ones, fixed seed) are scored MSAC-style on the
  pixel reprojection error of *all* points through the real fisheye model; the best is refined by
  Levenberg-Marquardt (scipy ``least_squares``) on pixel residuals, parameterised as a rotation
  increment on the current R and the camera centre (well conditioned for any attitude).
- Outliers: RANSAC only catches very gross ones (default > 8 sigma). A 5 m survey error 50 m out
  radially is only ~5 px, so the final decision uses *studentised leave-one-out* residuals: each
  point is predicted by the fit of all the others, and its residual is normalised by the noise
  plus the prediction uncertainty (2x2 covariance) -> a chi^2 (2 dof) statistic. The worst point
  above ``outlier_k`` (default 3.72 = p 0.001) is removed and the loop repeats; rejected points whose
  residual against the final fit is acceptable are put back. The noise sigma is the larger of the
  prior (``sigma_px``, default 1 px) and a robust (median) estimate from the inlier residuals.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..geometry.camera import FisheyeCamera
from .gcp import GcpError

CHI2_2DOF_P001 = math.sqrt(13.815510557964274)  # sqrt(chi2.ppf(0.999, 2)) = 3.717


@dataclass
class PoseResult:
    camera: FisheyeCamera
    names: list[str]
    uv: np.ndarray  # measured pixels (N,2)
    enu: np.ndarray  # surveyed ENU (N,3)
    inlier: np.ndarray  # bool (N,)
    reproj: np.ndarray  # (N,2) surveyed point projected through the final camera
    err_px: np.ndarray  # (N,) |reproj - uv|
    ground_err_m: np.ndarray  # (N,) horizontal distance pixel_to_ground(uv, z_i) <-> surveyed
    loo_px: np.ndarray  # (N,) residual of the point against a fit that excludes it
    loo_stat: np.ndarray  # (N,) studentised LOO residual (sigmas, chi 2 dof); nan if not computed
    sigma_px: float  # noise sigma used for the outlier test
    outlier_k: float
    rms_px: float  # over inliers
    warnings: list[str] = field(default_factory=list)

    @property
    def rvec(self) -> np.ndarray:
        return self.camera.rvec

    @property
    def tvec(self) -> np.ndarray:
        return self.camera.t.copy()

    @property
    def outliers(self) -> list[str]:
        return [n for n, ok in zip(self.names, self.inlier) if not ok]


def yaw_deg(cam: FisheyeCamera) -> float:
    """Heading of the camera x axis (image +u direction) projected on the ground, degrees
    clockwise from north in [0, 360). For a camera looking straight down, image +u points there."""
    x_axis = cam.R[0]  # R^T e_x in world coordinates
    return float(np.degrees(np.arctan2(x_axis[0], x_axis[1])) % 360.0)


def check_layout(enu: np.ndarray, min_points: int = 4) -> list[str]:
    """Refuse layouts the pose cannot come from; return warnings for weak ones."""
    n = len(enu)
    if n < min_points:
        raise GcpError(f"need at least {min_points} GCPs for a pose (3 give up to 4 ambiguous "
                       f"solutions); got {n}. 6 or more, spread around the camera, are recommended")
    c = enu - enu.mean(axis=0)
    sv = np.linalg.svd(c, compute_uv=False) / math.sqrt(n)  # RMS spread along principal axes
    if sv[0] < 1.0 or sv[1] < max(0.05 * sv[0], 0.5):
        raise GcpError(f"degenerate GCP layout: the points lie (nearly) on a line (RMS spread "
                       f"{sv[0]:.2f} m along it, {sv[1]:.2f} m across it); spread them over the "
                       f"intersection")
    warn = []
    if n < 6:
        warn.append(f"only {n} GCPs: the pose has little redundancy and outliers cannot be "
                    f"detected; 6+ recommended")
    if sv[1] < 0.2 * sv[0]:
        warn.append(f"GCPs are nearly collinear (spread across {sv[1]:.1f} m vs {sv[0]:.1f} m "
                    f"along): the pose may be poorly constrained")
    return warn


def _rot_to_z(m: np.ndarray) -> np.ndarray:
    """Rotation taking unit vector m onto +z."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(m, z)
    s, c = np.linalg.norm(axis), float(m @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return cv2.Rodrigues(axis / s * math.atan2(s, c))[0]


def _exp(w: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(w, float).reshape(3))[0]


class _Solver:
    def __init__(self, K, D, enu, uv, width, height):
        self.K, self.D = np.asarray(K, float), np.asarray(D, float).reshape(4)
        self.P, self.uv = np.asarray(enu, float), np.asarray(uv, float)
        self.w, self.h = width, height
        self.intr = FisheyeCamera(self.K, self.D, np.eye(3), np.zeros(3), width, height)
        self.rays = self.intr.pixel_to_ray(self.uv)
        theta = np.arccos(np.clip(self.rays[:, 2], -1, 1))
        self.theta_lim = min(float(theta.max()) + math.radians(15), math.radians(175))

    def cam(self, R, C) -> FisheyeCamera:
        return FisheyeCamera(self.K, self.D, R, -R @ C, self.w, self.h)

    def errors(self, R, C, idx=None) -> np.ndarray:
        """Pixel error of each point; points beyond the lens' plausible angle get +inf."""
        P = self.P if idx is None else self.P[idx]
        uv = self.uv if idx is None else self.uv[idx]
        pc = (P - C) @ R.T
        th = np.arctan2(np.hypot(pc[:, 0], pc[:, 1]), pc[:, 2])
        e = np.linalg.norm(self.intr.camera_to_pixel(pc) - uv, axis=1)
        return np.where(th < self.theta_lim, e, np.inf)

    # ------------------------------------------------------------- hypotheses
    def hypotheses(self, max_subsets: int = 2000, seed: int = 0):
        n = len(self.P)
        combos = list(itertools.combinations(range(n), 3))
        if len(combos) > max_subsets:
            rng = np.random.default_rng(seed)
            combos = [combos[i] for i in rng.choice(len(combos), max_subsets, replace=False)]
        for c in combos:
            idx = list(c)
            P3, b3 = self.P[idx], self.rays[idx]
            if np.linalg.norm(np.cross(P3[1] - P3[0], P3[2] - P3[0])) < 1e-3:
                continue
            m = b3.sum(axis=0)
            if np.linalg.norm(m) < 1e-6:
                continue
            Rv = _rot_to_z(m / np.linalg.norm(m))
            bv = b3 @ Rv.T
            if np.any(bv[:, 2] < 0.05):
                continue
            img = (bv[:, :2] / bv[:, 2:3]).reshape(3, 1, 2)
            try:
                nsol, rvecs, tvecs = cv2.solveP3P(P3.reshape(3, 1, 3), img, np.eye(3), None,
                                                  flags=cv2.SOLVEPNP_P3P)
            except cv2.error:
                continue
            for k in range(int(nsol)):
                Rp = _exp(rvecs[k])
                R = Rv.T @ Rp
                t = Rv.T @ np.asarray(tvecs[k], float).reshape(3)
                yield R, -R.T @ t

    # ------------------------------------------------------------- refinement
    def refine(self, R0, C0, idx, iters: int = 2):
        """LM on pixel residuals of points ``idx``; returns (R, C, jac (2n,6), residuals (2n,))."""
        idx = np.asarray(idx)
        P, uv = self.P[idx], self.uv[idx]
        R, C = R0, np.asarray(C0, float)
        res = None
        for _ in range(iters):  # re-base the rotation increment so it stays small
            def fun(x, R=R, C=C):
                Rx = _exp(x[:3]) @ R
                return (self.intr.camera_to_pixel((P - (C + x[3:])) @ Rx.T) - uv).ravel()
            res = least_squares(fun, np.zeros(6), method="lm", x_scale=np.r_[[0.01] * 3, [1.0] * 3],
                                xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000)
            R, C = _exp(res.x[:3]) @ R, C + res.x[3:]
        # jacobian and residuals at the final solution, same parameterisation (increment on R)
        def fun0(x):
            Rx = _exp(x[:3]) @ R
            return (self.intr.camera_to_pixel((P - (C + x[3:])) @ Rx.T) - uv).ravel()
        J = _num_jac(fun0, np.zeros(6))
        return R, C, J, fun0(np.zeros(6))

    def point_jac(self, R, C, i) -> np.ndarray:
        """2x6 jacobian of point i's pixel wrt (rotation increment, centre)."""
        def f(x):
            Rx = _exp(x[:3]) @ R
            return self.intr.camera_to_pixel(((self.P[i] - (C + x[3:])) @ Rx.T)[None])[0]
        return _num_jac(f, np.zeros(6))


def _num_jac(f, x0, h=(1e-7,) * 3 + (1e-5,) * 3) -> np.ndarray:
    f0 = f(x0)
    J = np.empty((f0.size, x0.size))
    for k in range(x0.size):
        dx = np.zeros_like(x0)
        dx[k] = h[k]
        J[:, k] = (f(x0 + dx) - f(x0 - dx)) / (2 * h[k])
    return J


def _robust_sigma(resid2n: np.ndarray, n: int) -> float:
    """Median-based noise sigma (per axis) from 2n residuals of a 6-parameter fit."""
    r = np.linalg.norm(resid2n.reshape(-1, 2), axis=1)
    dof = max(1.0 - 3.0 / max(n, 4), 0.25)
    return float(np.median(r) / 1.1774 / math.sqrt(dof))


def _studentised(s: _Solver, R, C, J, sigma, i) -> tuple[float, float]:
    """(pixel residual, studentised chi(2) statistic) of point i against a fit (R, C, J)."""
    e = s.cam(R, C).world_to_pixel(s.P[i][None])[0] - s.uv[i]
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(J.T @ J)
    Ji = s.point_jac(R, C, i)
    S = sigma**2 * (np.eye(2) + Ji @ cov @ Ji.T)
    return float(np.linalg.norm(e)), float(math.sqrt(max(e @ np.linalg.solve(S, e), 0.0)))


def solve_pose(K, D, enu, uv, width: int, height: int, names: list[str] | None = None,
               sigma_px: float = 1.0, outlier_k: float = CHI2_2DOF_P001,
               ransac_px: float | None = None, max_outliers: int | None = None) -> PoseResult:
    """Robust fisheye pose from GCPs (ENU metres <-> measured pixels). Raises GcpError on refusal."""
    enu, uv = np.asarray(enu, float).reshape(-1, 3), np.asarray(uv, float).reshape(-1, 2)
    n = len(enu)
    names = list(names) if names is not None else [f"#{i + 1}" for i in range(n)]
    warnings = check_layout(enu)
    s = _Solver(K, D, enu, uv, width, height)
    T = ransac_px if ransac_px is not None else max(8.0, 8.0 * sigma_px)
    min_inl = 4 if n < 6 else 5
    if max_outliers is None:
        max_outliers = max(0, min(n - min_inl, n // 3))

    # 1. MSAC over minimal subsets
    best, best_score = None, np.inf
    for R, C in s.hypotheses():
        e = s.errors(R, C)
        score = float(np.sum(np.minimum(e, T) ** 2))
        if score < best_score:
            best, best_score = (R, C), score
    if best is None:
        raise GcpError("no pose hypothesis: the GCP pixels/positions are inconsistent with the "
                       "intrinsics (check K, D and the lat/lon columns)")
    R, C = best
    # 2. refine on the consensus set, re-evaluate, until stable
    inl = s.errors(R, C) < T
    for _ in range(6):
        if inl.sum() < min_inl:
            order = np.argsort(s.errors(R, C))
            inl = np.zeros(n, bool)
            inl[order[:min_inl]] = True
        R, C, J, r = s.refine(R, C, np.flatnonzero(inl))
        new = s.errors(R, C) < T
        if new.sum() >= min_inl and np.array_equal(new, inl):
            break
        if new.sum() >= min_inl:
            inl = new
    if n - inl.sum() > max_outliers:  # keep the best max_outliers... as outliers, rest back in
        e = s.errors(R, C)
        inl = np.zeros(n, bool)
        inl[np.argsort(e)[: n - max_outliers]] = True
        R, C, J, r = s.refine(R, C, np.flatnonzero(inl))

    loo_px = np.full(n, np.nan)
    loo_st = np.full(n, np.nan)
    sigma = sigma_px

    def fit(mask):
        return s.refine(R, C, np.flatnonzero(mask))

    # 3. studentised leave-one-out outlier removal (needs redundancy)
    if n >= 6:
        for _round in range(2 * n):
            R, C, J, r = fit(inl)
            sigma = max(sigma_px, _robust_sigma(r, int(inl.sum())))
            changed = False
            # rejected points: residual against the fit without them; put back the acceptable
            for i in np.flatnonzero(~inl):
                loo_px[i], loo_st[i] = _studentised(s, R, C, J, sigma, i)
            back = [i for i in np.flatnonzero(~inl) if loo_st[i] <= outlier_k * 0.9]
            if back:
                inl[min(back, key=lambda i: loo_st[i])] = True
                continue
            if inl.sum() > min_inl and (n - inl.sum()) < max_outliers:
                for i in np.flatnonzero(inl):
                    m = inl.copy()
                    m[i] = False
                    Ri, Ci, Ji, _ = s.refine(R, C, np.flatnonzero(m), iters=1)
                    loo_px[i], loo_st[i] = _studentised(s, Ri, Ci, Ji, sigma, i)
                worst = int(np.nanargmax(np.where(inl, loo_st, -np.inf)))
                if loo_st[worst] > outlier_k:
                    inl[worst] = False
                    changed = True
            if not changed:
                break
        R, C, J, r = fit(inl)
        sigma = max(sigma_px, _robust_sigma(r, int(inl.sum())))
        for i in np.flatnonzero(~inl):
            loo_px[i], loo_st[i] = _studentised(s, R, C, J, sigma, i)
        for i in np.flatnonzero(inl):  # final leave-one-out of every inlier, for the report
            m = inl.copy()
            m[i] = False
            Ri, Ci, Ji, _ = s.refine(R, C, np.flatnonzero(m), iters=1)
            loo_px[i], loo_st[i] = _studentised(s, Ri, Ci, Ji, sigma, i)
    else:
        R, C, J, r = fit(inl)
        for i in np.flatnonzero(~inl):
            loo_px[i] = float(np.linalg.norm(s.cam(R, C).world_to_pixel(enu[i][None])[0] - uv[i]))

    cam = FisheyeCamera.from_pose(K, D, cv2.Rodrigues(R)[0], -R @ C, width, height)
    reproj = cam.world_to_pixel(enu)
    err = np.linalg.norm(reproj - uv, axis=1)
    g = cam.pixel_to_ground(uv, z=enu[:, 2])
    gerr = np.hypot(g[:, 0] - enu[:, 0], g[:, 1] - enu[:, 1])
    rms = float(np.sqrt(np.mean(err[inl] ** 2)))
    if (~inl).any():
        warnings.append("outliers excluded: " + ", ".join(n_ for n_, ok in zip(names, inl) if not ok))
    return PoseResult(cam, names, uv, enu, inl, reproj, err, gerr, loo_px, loo_st, float(sigma),
                      float(outlier_k), rms, warnings)


def site_checks(res: PoseResult, frame, tol_m: float = 0.5) -> list[str]:
    """Origin sanity: is the configured [site] origin really the road under the camera?"""
    out = []
    cam = res.camera
    foot = cam.pole_foot
    off = float(np.hypot(*foot))
    if off > tol_m:
        lat, lon, _ = frame.to_wgs84(float(foot[0]), float(foot[1]), 0.0)
        out.append(f"the camera centre is {off:.2f} m (E {foot[0]:+.2f}, N {foot[1]:+.2f}) from the "
                   f"configured origin; the convention is origin = road under the camera, so "
                   f"[site] latitude/longitude should be {lat:.8f}, {lon:.8f} (then re-run pose)")
    # road height at the pole foot from a plane through the surveyed points (if they vary)
    P = res.enu[res.inlier]
    if np.ptp(P[:, 2]) > 1e-6 or abs(P[:, 2]).max() > 1e-6:
        A = np.c_[np.ones(len(P)), P[:, 0], P[:, 1]]
        coef, *_ = np.linalg.lstsq(A, P[:, 2], rcond=None)
        z_foot = float(coef @ [1.0, foot[0], foot[1]])
        if abs(z_foot) > 0.2:
            out.append(f"the GCPs' road surface extrapolates to {z_foot:+.2f} m at the pole foot: "
                       f"[site] altitude_m ({frame.h0:.2f}) looks off; ~{frame.h0 + z_foot:.2f} would "
                       f"put the origin on the road (camera {cam.height_m - z_foot:.2f} m above it)")
    h = cam.height_m
    if not 2.0 <= h <= 40.0:
        out.append(f"camera height {h:.2f} m above the origin is implausible for a roadside pole: "
                   f"check [site] altitude_m, the alt_m column and the intrinsics")
    return out


def ground_uncertainty(res: PoseResult, ranges=(20.0, 40.0, 60.0), n_dir: int = 72) -> dict[float, float]:
    """Predicted RMS horizontal ground error (m, 1 sigma) caused by the pose's own uncertainty, on
    rings of road points at ``ranges`` around the pole foot: linear propagation of the fit's
    covariance sigma^2 (J^T J)^-1 through pixel_to_ground. Tells whether more/farther GCPs are
    needed before trusting positions far out."""
    cam = res.camera
    s = _Solver(cam.K, cam.D, res.enu, res.uv, cam.width, cam.height)
    idx = np.flatnonzero(res.inlier)
    R, C = cam.R, cam.centre
    _, _, J, _ = s.refine(R, C, idx, iters=1)
    cov = res.sigma_px**2 * np.linalg.pinv(J.T @ J)
    out = {}
    a = np.linspace(0, 2 * math.pi, n_dir, endpoint=False)
    for rr in ranges:
        P = np.c_[C[0] + rr * np.cos(a), C[1] + rr * np.sin(a), np.zeros(n_dir)]
        uv = cam.world_to_pixel(P)
        ok = np.all((uv >= 0) & (uv < [cam.width, cam.height]), axis=1)
        if not ok.any():
            continue
        uv = uv[ok]
        G = np.empty((len(uv), 2, 6))
        for k in range(6):
            h = 1e-6 if k < 3 else 1e-4
            g = []
            for sgn in (1, -1):
                x = np.zeros(6)
                x[k] = sgn * h
                Rx = _exp(x[:3]) @ R
                cx = FisheyeCamera(cam.K, cam.D, Rx, -Rx @ (C + x[3:]), cam.width, cam.height)
                g.append(cx.pixel_to_ground(uv, 0.0)[:, :2])
            G[:, :, k] = (g[0] - g[1]) / (2 * h)
        var = np.einsum("nik,kl,nil->n", G, cov, G)
        out[float(rr)] = float(np.sqrt(np.nanmean(var)))
    return out
