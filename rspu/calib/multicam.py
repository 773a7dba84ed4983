"""Several cameras of one site: relative poses from the vehicles they both see.

Why: one camera's self-calibration leaves its yaw free (no north) and its tilt and height
uncertain; two overlapping cameras seeing the same car at the same instant must put it at the
same road point. So: (1) each camera's footprint tracks in its own local frame; (2) for each
pair, a 1-point RANSAC (one simultaneous pair of moving vehicles fixes the rotation from their
velocities and the translation from their positions) finds which tracks are the same vehicles;
(3) one least-squares adjustment over every camera's position, yaw, tilt and height (the first
camera's position and yaw fixed) makes the paired tracks coincide, with the single-camera
estimates as priors. Positions are compared at the same capture time (tracks interpolated to
the other camera's timestamps), so cameras need not be synchronised frame by frame.

Agreement is reported on held-out time (fit on the first half of the clip, measured on the
second): the median and 90th percentile distance between the two cameras' positions of one
vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..geometry.camera import FisheyeCamera
from .observe import Observations
from .selfcal import Estimate, footprints

GATE_M = 3.0  # two tracks are one vehicle if their median distance is below this
TILT_PRIOR_RAD = 0.12
HEIGHT_PRIOR_REL = 0.05
K1_PRIOR = 0.05


@dataclass
class CamData:
    """One camera's sightings and its starting model. Params p = (dwx, dwy, log h, x, y, yaw):
    the rotation is Exp(dwx, dwy, 0) R0 (R0 the camera's own estimate or config, world =
    its local frame), its centre (0, 0, h) in that frame, and the local frame sits in the site
    frame turned by yaw (counter-clockwise) at (x, y)."""

    name: str
    est: Estimate
    t: np.ndarray  # (S,) capture time, s (common clock)
    uv: np.ndarray  # (S, 2) footprint-centre pixels
    track: np.ndarray  # (S,)
    R0: np.ndarray

    @property
    def omega(self) -> np.ndarray:
        return np.zeros(2)

    def _R(self, p) -> np.ndarray:
        return cv2.Rodrigues(np.array([p[0], p[1], 0.0]))[0] @ self.R0

    def lens(self, k1: float | None):
        if k1 is None:
            return self.est.K, self.est.D
        from .selfcal import lens
        return lens(self.est.disc, self.est.fov_deg, k1)

    def ground(self, p: np.ndarray, k1: float | None = None) -> np.ndarray:
        """Site-frame road points of the sightings for params p (``k1``: a lens shared by the
        cameras, f tied to each one's disc, instead of its own estimate)."""
        est = self.est
        R = self._R(p)
        h = math.exp(p[2])
        K, D = self.lens(k1)
        cam = FisheyeCamera(K, D, R, -R @ np.array([0.0, 0.0, h]), est.width, est.height)
        g = cam.pixel_to_ground(self.uv, 0.0)[:, :2]
        c, s = math.cos(p[5]), math.sin(p[5])
        return g @ np.array([[c, s], [-s, c]]) + p[3:5]

    def camera(self, p: np.ndarray, k1: float | None = None) -> FisheyeCamera:
        """The camera in the site frame (centre above (x, y))."""
        R = self._R(p)
        c, s = math.cos(p[5]), math.sin(p[5])
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        Rw = R @ Rz.T
        C = np.array([p[3], p[4], math.exp(p[2])])
        K, D = self.lens(k1)
        return FisheyeCamera(K, D, Rw, -Rw @ C, self.est.width, self.est.height)


def cam_from_config(name: str, obs: Observations, cfg, t0: float = 0.0) -> CamData:
    """A calibrated camera (a site config) and its sightings: its own ENU frame is its local
    frame (pole foot at the origin)."""
    from .disc import Disc

    cam = FisheyeCamera.from_config(cfg.camera)
    foot = cam.pole_foot
    R = cam.R
    disc = Disc(float(cam.K[0, 2]), float(cam.K[1, 2]), 0.0, 0.0, 0, 0.0)
    est = Estimate(cam.K, cam.D, R, cam.height_m, cam.width, cam.height, disc, 0.0)
    d = cam_data(name, obs, est, t0)
    del foot
    return d


def cam_data(name: str, obs: Observations, est: Estimate, t0: float = 0.0) -> CamData:
    """Footprints of every sighting at the camera's own estimate, as road-point pixels."""
    R = est.R
    cam1 = FisheyeCamera(est.K, est.D, R, -R @ np.array([0.0, 0.0, 1.0]), est.width, est.height)
    fps, cam = footprints(obs, cam1, est.height_m, max_sightings=10 ** 9)
    idx = np.array([i for i, _ in fps], int)
    P = np.array([[d.x, d.y, 0.0] for _, d in fps]).reshape(-1, 3)
    uv = cam.world_to_pixel(P)
    t = np.array([obs.sightings[i].t for i in idx]) + t0
    trk = np.array([obs.sightings[i].track for i in idx])
    return CamData(name, est, t, uv, trk, R.copy())


# ------------------------------------------------------------------ tracks and pairing
def _tracks(t: np.ndarray, g: np.ndarray, trk: np.ndarray) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for k in np.unique(trk):
        m = (trk == k) & np.isfinite(g).all(axis=1)
        if m.sum() < 3:
            continue
        o = np.argsort(t[m])
        out[int(k)] = (t[m][o], g[m][o])
    return out


def _interp(tb: np.ndarray, gb: np.ndarray, ta: np.ndarray, slack: float = 0.15):
    ok = (ta >= tb[0] - slack) & (ta <= tb[-1] + slack)
    x = np.interp(ta, tb, gb[:, 0])
    y = np.interp(ta, tb, gb[:, 1])
    return np.c_[x, y], ok


def pair_tracks(A, B, gate: float = GATE_M, t_lo=-np.inf, t_hi=np.inf, min_common: int = 3):
    """Mutually best track pairs (a, b, distances at common times) within the gate."""
    cand = []
    for ka, (ta, ga) in A.items():
        sel = (ta >= t_lo) & (ta < t_hi)
        if sel.sum() < min_common:
            continue
        ta_, ga_ = ta[sel], ga[sel]
        for kb, (tb, gb) in B.items():
            if tb[-1] < ta_[0] or tb[0] > ta_[-1]:
                continue
            p, ok = _interp(tb, gb, ta_)
            if ok.sum() < min_common:
                continue
            d = np.hypot(*(p[ok] - ga_[ok]).T)
            md = float(np.median(d))
            if md < gate:
                cand.append((md, ka, kb, d, ta_[ok], ga_[ok], p[ok]))
    cand.sort(key=lambda c: c[0])
    used_a, used_b, out = set(), set(), []
    for c in cand:
        if c[1] in used_a or c[2] in used_b:
            continue
        used_a.add(c[1])
        used_b.add(c[2])
        out.append(c)
    return out


def ransac_pair(a: CamData, pa: np.ndarray, b: CamData, pb: np.ndarray, iters: int = 3000,
                seed: int = 0, tol: float = 2.0) -> tuple[np.ndarray, int]:
    """(x, y, yaw) of camera b's frame in camera a's site frame from simultaneous moving
    vehicles, and the number of agreeing sightings."""
    rng = np.random.default_rng(seed)
    ga, gb = a.ground(pa), b.ground(np.r_[pb[:3], 0.0, 0.0, 0.0])
    va, vb = _velocities(a.t, ga, a.track), _velocities(b.t, gb, b.track)
    ma = np.flatnonzero(np.hypot(*va.T) > 2.5)
    mb = np.flatnonzero(np.hypot(*vb.T) > 2.5)
    if len(ma) < 5 or len(mb) < 5:
        return np.zeros(3), 0
    # test set: A sightings and, for each, the B sightings within 0.12 s
    test = rng.choice(len(a.t), min(400, len(a.t)), replace=False)
    order = np.argsort(b.t)
    tb_sorted = b.t[order]
    nb = []
    for i in test:
        lo, hi = np.searchsorted(tb_sorted, [a.t[i] - 0.12, a.t[i] + 0.12])
        nb.append(order[lo:hi])
    kmax = max((len(x) for x in nb), default=0)
    if kmax == 0:
        return np.zeros(3), 0
    idx = np.full((len(test), kmax), -1)
    for r, x in enumerate(nb):
        idx[r, :len(x)] = x
    best, best_n = np.zeros(3), -1
    for _ in range(iters):
        i = int(rng.choice(ma))
        cands = mb[np.abs(b.t[mb] - a.t[i]) < 0.12]
        if not len(cands):
            continue
        j = int(rng.choice(cands))
        yaw = math.atan2(va[i, 1], va[i, 0]) - math.atan2(vb[j, 1], vb[j, 0])
        c, s = math.cos(yaw), math.sin(yaw)
        Rm = np.array([[c, -s], [s, c]])
        T = ga[i] - Rm @ gb[j]
        gbt = gb @ Rm.T + T
        P = np.where(idx[..., None] >= 0, gbt[np.maximum(idx, 0)], np.inf)
        d = np.min(np.linalg.norm(P - ga[test][:, None, :], axis=2), axis=1)
        n = int(np.sum(d < tol))
        if n > best_n:
            best, best_n = np.array([T[0], T[1], yaw]), n
    return best, best_n


def _velocities(t, g, trk) -> np.ndarray:
    v = np.zeros_like(g)
    for k in np.unique(trk):
        m = np.flatnonzero(trk == k)
        if len(m) < 3:
            continue
        o = m[np.argsort(t[m])]
        tt, gg = t[o], g[o]
        dt = np.gradient(tt)
        dt = np.where(dt > 1e-3, dt, np.nan)
        v[o] = np.c_[np.gradient(gg[:, 0]) / dt, np.gradient(gg[:, 1]) / dt]
    return np.nan_to_num(v)


# ------------------------------------------------------------------ joint adjustment
@dataclass
class SiteFit:
    params: dict[str, np.ndarray]  # name -> (wx, wy, log h, x, y, yaw)
    k1: float | None = None  # the shared lens, when fitted
    agreement: dict[str, dict] = field(default_factory=dict)  # "a-b" -> stats
    pairs_used: int = 0


def _residuals(x, cams, fixed, pairs_idx, prior, frozen=None, shared_k1=False):
    k1 = float(x[-1]) if shared_k1 else None
    P = _unpack(x[:-1] if shared_k1 else x, cams, fixed, frozen)
    G = {c.name: c.ground(P[c.name], k1) for c in cams}
    out = []
    for (an, bn, ia, tb_idx, w) in pairs_idx:
        ga = G[an][ia]
        # B positions interpolated at A's times along B's track
        tb, ib = tb_idx
        gb = G[bn][ib]
        ta = cams_by(cams, an).t[ia]
        p = np.c_[np.interp(ta, tb, gb[:, 0]), np.interp(ta, tb, gb[:, 1])]
        out.append(((p - ga) * w).ravel())
    for c in cams:
        p = P[c.name]
        out.append(np.r_[(p[0:2] - prior[c.name][0:2]) / TILT_PRIOR_RAD,
                         (p[2] - prior[c.name][2]) / HEIGHT_PRIOR_REL] * 0.5)
    if shared_k1:
        out.append(np.array([k1 / K1_PRIOR]) * 0.5)
    return np.concatenate(out)


def cams_by(cams, name):
    for c in cams:
        if c.name == name:
            return c
    raise KeyError(name)


def _unpack(x, cams, fixed, frozen=None):
    P, k = {}, 0
    for c in cams:
        if frozen and c.name in frozen:
            P[c.name] = frozen[c.name]
        elif c.name == fixed:
            P[c.name] = np.r_[x[k:k + 3], 0.0, 0.0, 0.0]
            k += 3
        else:
            P[c.name] = x[k:k + 6].copy()
            k += 6
    return P


def _pack(P, cams, fixed, frozen=None):
    return np.concatenate([np.zeros(0) if (frozen and c.name in frozen) else
                           P[c.name][:3] if c.name == fixed else P[c.name] for c in cams])


def _pair_index(cams, P, t_lo, t_hi, gate, k1=None):
    """Pairs of tracks (same vehicle) as index arrays into each camera's sightings."""
    G = {c.name: c.ground(P[c.name], k1) for c in cams}
    out, stats = [], {}
    for i, a in enumerate(cams):
        for b in cams[i + 1:]:
            A = _tracks(a.t, G[a.name], a.track)
            B = _tracks(b.t, G[b.name], b.track)
            prs = pair_tracks(A, B, gate, t_lo, t_hi)
            d_all = np.concatenate([p[3] for p in prs]) if prs else np.zeros(0)
            stats[f"{a.name}-{b.name}"] = d_all
            for md, ka, kb, d, ta, ga, pb in prs:
                ia = np.flatnonzero((a.track == ka) & (a.t >= t_lo) & (a.t < t_hi))
                ia = ia[np.argsort(a.t[ia])]
                ib = np.flatnonzero(b.track == kb)
                ib = ib[np.argsort(b.t[ib])]
                ok = (a.t[ia] >= b.t[ib][0] - 0.15) & (a.t[ia] <= b.t[ib][-1] + 0.15)
                ia = ia[ok]
                if len(ia) >= 3:
                    out.append((a.name, b.name, ia, (b.t[ib], ib), 1.0 / math.sqrt(len(ia))))
    return out, stats


def adjust(cams: list[CamData], init: dict[str, np.ndarray], t_split: float | None = None,
           rounds: int = 4, frozen: set[str] | None = None, shared_k1: bool = False,
           k1: float | None = None, log=print) -> SiteFit:
    """Joint least squares of all cameras' poses on the paired tracks before ``t_split``;
    agreement measured after it (all the clip when None: in-sample). The first camera's
    position and yaw are the gauge; ``frozen`` cameras keep their pose."""
    fixed = cams[0].name
    fz = {k: init[k].copy() for k in (frozen or set())}
    prior = {c.name: np.r_[0.0, 0.0, math.log(c.est.height_m)] for c in cams}
    P = {k: v.copy() for k, v in init.items()}
    t_hi = t_split if t_split is not None else np.inf
    n_pairs = 0
    for r in range(rounds):
        gate = [6.0, 4.0, GATE_M, GATE_M][min(r, 3)]
        pidx, _ = _pair_index(cams, P, -np.inf, t_hi, gate, k1)
        n_pairs = len(pidx)
        if not pidx:
            break
        x0 = _pack(P, cams, fixed, fz)
        if shared_k1:
            x0 = np.r_[x0, k1 or 0.0]
        if len(x0) == 0:
            break
        # robust weights (Huber, 0.5 m) fixed for the round, on the pairs only: a robust loss
        # on everything would let the height priors go, and shrinking the site to a point
        # makes every pair agree
        r0 = _residuals(x0, cams, fixed, [(a_, b_, ia, tbi, 1.0) for a_, b_, ia, tbi, _ in pidx],
                        prior, fz, shared_k1)
        k = 0
        wp = []
        for a_, b_, ia, tbi, w in pidx:
            e = np.hypot(*r0[k:k + 2 * len(ia)].reshape(-1, 2).T)
            k += 2 * len(ia)
            wp.append(w * np.sqrt(np.where(e < 0.5, 1.0, 0.5 / np.maximum(e, 1e-9)))[:, None])
        pidx = [(a_, b_, ia, tbi, ww) for (a_, b_, ia, tbi, _), ww in zip(pidx, wp)]
        lo = np.full(len(x0), -np.inf)
        hi = np.full(len(x0), np.inf)
        if shared_k1:  # unbounded, a strong k1 shrinks the whole site (f grows) and all agree
            lo[-1], hi[-1] = -0.1, 0.1
            x0[-1] = float(np.clip(x0[-1], -0.099, 0.099))
        res = least_squares(_residuals, x0, args=(cams, fixed, pidx, prior, fz, shared_k1),
                            loss="linear", x_scale="jac", max_nfev=200, bounds=(lo, hi))
        if shared_k1:
            k1 = float(res.x[-1])
        P = _unpack(res.x[:-1] if shared_k1 else res.x, cams, fixed, fz)
        log(f"  round {r + 1}: {n_pairs} track pairs, cost {res.cost:.1f}")
    fit = SiteFit(P, k1=k1, pairs_used=n_pairs)
    lo = t_split if t_split is not None else -np.inf
    _, stats = _pair_index(cams, P, lo, np.inf, GATE_M * 2, k1)
    for k, d in stats.items():
        fit.agreement[k] = {"pairs_m": int(len(d)), "median_m": float(np.median(d)) if len(d) else float("nan"),
                            "p90_m": float(np.percentile(d, 90)) if len(d) else float("nan")}
    return fit


def initial_poses(cams: list[CamData], placed_at: dict[str, np.ndarray] | None = None,
                  log=print) -> dict[str, np.ndarray]:
    """Every camera placed in the first camera's frame by pairwise RANSAC (chained through the
    best-connected camera when two do not overlap); ``placed_at``: cameras whose pose is known."""
    P = {c.name: np.r_[0.0, 0.0, math.log(c.est.height_m), 0.0, 0.0, 0.0] for c in cams}
    placed = {cams[0].name}
    for k, v in (placed_at or {}).items():
        P[k] = v.copy()
        placed.add(k)
    while len(placed) < len(cams):
        best = None
        for a in cams:
            if a.name not in placed:
                continue
            for b in cams:
                if b.name in placed:
                    continue
                T, n = ransac_pair(a, P[a.name], b, P[b.name])
                if best is None or n > best[2]:
                    best = (a, b, n, T)
        a, b, n, T = best
        if n < 10:
            raise ValueError(f"{b.name} shares no vehicles with the other cameras ({n} agreeing "
                             "sightings): do their views overlap, and do the clips cover the same "
                             "time?")
        # T maps b's local frame into a's site frame
        P[b.name][3:5] = T[:2]
        P[b.name][5] = T[2]
        log(f"  {b.name} placed from {a.name}: {n} agreeing sightings")
        placed.add(b.name)
    return P


# ------------------------------------------------------------------ the site's own geometry
def circle_centre(cams: list[CamData], P: dict[str, np.ndarray], r_lo: float = 8.0,
                  r_hi: float = 40.0) -> tuple[np.ndarray | None, float, int]:
    """(centre, radius, sightings on the ring) of a roundabout: the point about which most
    moving vehicles drive tangentially at one radius (the circulating lanes). A grid search
    over the vehicles' area, then a finer one around the best."""
    pts, dirs = [], []
    for c in cams:
        g = c.ground(P[c.name])
        v = _velocities(c.t, g, c.track)
        sp = np.hypot(*v.T)
        ok = np.isfinite(g).all(axis=1) & (sp > 2.0)
        pts.append(g[ok])
        dirs.append(v[ok] / sp[ok, None])
    if not pts:
        return None, float("nan"), 0
    Pt, Vd = np.concatenate(pts), np.concatenate(dirs)
    if len(Pt) < 50:
        return None, float("nan"), 0

    def score(cx: float, cy: float) -> tuple[int, float]:
        r = Pt - (cx, cy)
        d = np.hypot(*r.T) + 1e-9
        tang = np.abs(np.sum(Vd * r, axis=1) / d) < 0.3
        d = d[tang & (d >= r_lo) & (d <= r_hi)]
        if not len(d):
            return 0, float("nan")
        hist, edges = np.histogram(d, bins=np.arange(r_lo, r_hi + 1.5, 1.5))
        k = int(np.argmax(hist[:-1] + hist[1:])) if len(hist) > 1 else 0
        return int(hist[k] + (hist[k + 1] if k + 1 < len(hist) else 0)), float(edges[k + 1])

    lo, hi = np.percentile(Pt, 5, axis=0), np.percentile(Pt, 95, axis=0)
    best = (0, float("nan"), 0.0, 0.0)
    for step, span in ((2.0, None), (0.5, 4.0), (0.2, 1.0)):
        if span is None:
            xs, ys = np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step)
        else:
            xs = np.arange(best[2] - span, best[2] + span + 1e-9, step)
            ys = np.arange(best[3] - span, best[3] + span + 1e-9, step)
        for x in xs:
            for y in ys:
                n, r = score(float(x), float(y))
                if n > best[0]:
                    best = (n, r, float(x), float(y))
    if best[0] < 30:
        return None, float("nan"), best[0]
    return np.array([best[2], best[3]]), best[1], best[0]


def north_rotation(cams: list[CamData], P: dict[str, np.ndarray], centre: np.ndarray,
                   compass: dict[str, float], leg_axes_deg: float | None = 0.0,
                   min_dist: float = 30.0) -> tuple[float, dict]:
    """Rotation (rad, counter-clockwise) of the site frame that makes it true north-up.

    Coarse: each camera's bearing from the centre should be its name's compass point
    (``compass``, e.g. nw -> 315). Fine (``leg_axes_deg`` not None): the straight approach legs
    (tracks at least ``min_dist`` from the centre) should run along the compass axes turned by
    ``leg_axes_deg`` (0: north-south and east-west streets)."""
    diffs = []
    for c in cams:
        if c.name not in compass:
            continue
        v = P[c.name][3:5] - centre
        # bearing (clockwise from north) in the current frame
        b = math.degrees(math.atan2(v[0], v[1]))
        diffs.append(math.radians(compass[c.name] - b))
    if not diffs:
        return 0.0, {}
    coarse = -float(np.angle(np.mean(np.exp(1j * np.array(diffs)))))  # ccw rotation of the frame
    info = {"coarse_deg": math.degrees(coarse), "spread_deg": float(math.degrees(np.std(
        np.angle(np.exp(1j * (np.array(diffs) + coarse))))))}
    if leg_axes_deg is None:
        return coarse, info
    ang, wts = [], []
    for c in cams:
        g = c.ground(P[c.name])
        for k, (t, gg) in _tracks(c.t, g, c.track).items():
            far = np.hypot(*(gg - centre).T) >= min_dist
            if far.sum() < 5:
                continue
            q = gg[far]
            m = q.mean(axis=0)
            w_, v = np.linalg.eigh((q - m).T @ (q - m))
            if w_[1] < 25.0 or w_[0] > 0.05 * w_[1]:  # at least ~5 m long and straight
                continue
            e = v[:, 1]
            ang.append(math.atan2(e[1], e[0]))
            wts.append(math.sqrt(w_[1]))
    if len(ang) < 3:
        info["legs"] = len(ang)
        return coarse, info
    a = np.array(ang) + coarse  # math angles after the coarse rotation
    target = math.radians(leg_axes_deg)
    # axes mod 90 deg: the residual rotation that brings the legs onto the compass axes
    z = np.sum(np.array(wts) * np.exp(4j * (a - target)))
    fine = -float(np.angle(z)) / 4
    info.update(legs=len(ang), fine_deg=math.degrees(fine))
    return coarse + fine, info


def rotate_site(P: dict[str, np.ndarray], centre: np.ndarray, rot: float) -> dict[str, np.ndarray]:
    """Turn every camera's pose by ``rot`` (ccw) about ``centre`` and put the origin there."""
    c, s = math.cos(rot), math.sin(rot)
    Rm = np.array([[c, -s], [s, c]])
    out = {}
    for k, p in P.items():
        q = p.copy()
        q[3:5] = Rm @ (p[3:5] - centre)
        q[5] = p[5] + rot
        out[k] = q
    return out


def poses_from_centre(cams: list[CamData], compass: dict[str, float],
                      centre_px: dict[str, tuple[float, float]] | None = None, log=print
                      ) -> dict[str, np.ndarray]:
    """Initial poses of cameras around one roundabout: each camera finds the roundabout's
    centre alone (the circles its circulating vehicles drive), and its name says where it
    stands (``compass``: nw -> 315 deg from the centre); so the centre lies at bearing
    compass + 180 from it. Site frame: origin at the centre, north up."""
    P = {}
    for c in cams:
        p = np.r_[0.0, 0.0, math.log(c.est.height_m), 0.0, 0.0, 0.0]
        if centre_px and c.name in centre_px:  # where the central island is in the image
            cam = c.camera(p)
            cen = cam.pixel_to_ground(np.array([centre_px[c.name]], float), 0.0)[0, :2]
            r, n = float("nan"), 0
        else:
            cen, r, n = circle_centre([c], {c.name: p})
        if cen is None:
            raise ValueError(f"{c.name}: no roundabout centre seen by this camera alone")
        b_local = math.degrees(math.atan2(cen[0], cen[1]))  # clockwise from the local north
        target = (compass[c.name] + 180.0) % 360.0
        psi = math.radians(b_local - target)  # ccw turn of the local frame
        cs, sn = math.cos(psi), math.sin(psi)
        T = -np.array([[cs, -sn], [sn, cs]]) @ cen
        p[3:5], p[5] = T, psi
        P[c.name] = p
        log(f"  {c.name}: centre {np.hypot(*cen):.1f} m away at local bearing {b_local:.0f} deg "
            f"(ring radius {r:.1f} m, {n} sightings): image top faces {(-math.degrees(psi)) % 360:.0f} deg")
    return P
