"""Self-calibration of a downward fisheye from its own traffic: lens, tilt, height.

Why this way (each step uses only what any clip of a road shows):

1. Lens: the image disc (rspu.calib.disc) gives the principal point and, with the lens' field
   of view (``fov_deg``, 186 by default, the usual roadside fisheye), the focal length:
   f * theta_d(fov / 2) = disc radius. One distortion term k1 (Kannala-Brandt) is left to the
   traffic.
2. Tilt, roll and k1: vehicles going straight drive straight lines on the road. Their footprint
   centres (a point at road height), cast through a candidate camera at unit height onto the
   road, must lie on lines: least squares on the perpendicular residuals of every straight track
   (relative to its length, robust loss; turning vehicles fall out as outliers), plus, when
   ``parallel`` is on, the directions of tracks of one road axis agreeing. The road's straight
   markings (lane and stop lines, crosswalk stripes: rspu.calib.lines, from the median of the
   sampled frames) join the tracks in that parallel fit: hundreds of exact edges in both road
   axes where a minute of traffic gives 10-25 noisy tracks, often along one axis (which leaves
   the tilt about that axis free). The height cannot change straightness (it only scales the
   road), so it is fitted after.
3. Height (the scale): the footprints of cars (box3d localiser, the product's own) must be
   1.8 m wide (median over every car sighting; a length of 3.6-5.4 m at the fitted height
   says car), and adjacent lanes of one direction 3.5 m apart (lane centres = clusters of the
   straight tracks' offsets). Both are priors with a spread (car widths 1.8 +- 0.06 m, lanes
   3.5 +- 0.35 m): the two estimates are combined by their variances.
4. Uncertainty: the fit's covariance for tilt and k1, the priors' spread and the sample's
   scatter for the height; positions at 10/30/50 m from sampling those.

World frame: the pole foot is the origin, z up; without a bearing the image's up direction is
"north" of a local frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..geometry.camera import FisheyeCamera
from .disc import CalibError, Disc
from . import lines
from .observe import Observations

R_DOWN = np.diag([1.0, -1.0, -1.0])  # world -> camera, looking down, image up = north
CAR_WIDTH_M, CAR_WIDTH_SD = 1.8, 0.06
CAR_LENGTH_M = 4.5
LANE_WIDTH_M, LANE_WIDTH_SD = 3.5, 0.35  # real lanes 3.0-3.7 m; the comb measured -13..+7 % off on rendered sites
MIN_TRACK_M = 12.0  # a track this long (and straight) constrains the tilt
MAX_TILT_DEG = 30.0
K1_MAX = 0.15
K1_SD_MAX = 0.04  # a lens fit less certain than this is not used
K1_PRIOR_SD = 0.025  # how far real fisheyes are from equidistant (|k1| up to ~0.05)
MAX_SIZE_SPREAD = 2.0  # log-area spread along a track beyond which the view is not downward
LINE_SUPPORT = lines.SUPPORT  # markings: share of a Hough segment that must be an edge across it
TILT_PRIOR_WEIGHT = 0.5  # direction residual ~0.03 rad per track vs a ~0.06 rad (3.5 deg) tilt prior


@dataclass
class Estimate:
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray  # world -> camera
    height_m: float
    width: int
    height: int
    disc: Disc
    fov_deg: float
    sigma: dict[str, float] = field(default_factory=dict)  # 1 sigma per parameter
    position_sigma: dict[float, float] = field(default_factory=dict)  # range m -> 1 sigma m
    stats: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def camera(self, yaw_deg: float = 0.0) -> FisheyeCamera:
        """The camera with its centre above the origin; ``yaw_deg`` turns the world so that the
        image's up direction faces that compass bearing."""
        R = self.R @ _rz(math.radians(yaw_deg))
        C = np.array([0.0, 0.0, self.height_m])
        return FisheyeCamera(self.K, self.D, R, -R @ C, self.width, self.height)

    @property
    def tilt_deg(self) -> float:
        return self.camera().tilt_deg

    @property
    def f_px(self) -> float:
        return float(self.K[0, 0])


def _rz(a: float) -> np.ndarray:
    """World rotation about z: a world point p appears at Rz(a)^T p in the turned frame; with
    R' = R Rz(a) a direction that was 'north' in the camera's local frame becomes bearing a."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def lens(disc: Disc, fov_deg: float, k1: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """K, D of a lens whose field of view ends at the disc edge."""
    th = math.radians(fov_deg / 2)
    f = disc.radius / (th * (1.0 + k1 * th * th))
    K = np.array([[f, 0.0, disc.cx], [0.0, f, disc.cy], [0.0, 0.0, 1.0]])
    return K, np.array([k1, 0.0, 0.0, 0.0])


def rotation(omega) -> np.ndarray:
    """World -> camera rotation: straight down, then tilted by the camera-frame rotation omega."""
    return cv2.Rodrigues(np.asarray(omega, float).reshape(3))[0] @ R_DOWN


def ground_unit(K, D, R, uv: np.ndarray, w: int, h: int) -> np.ndarray:
    """Road points (N,2) of pixels for a camera 1 m above the origin (NaN: no hit)."""
    cam = FisheyeCamera(K, D, R, -R @ np.array([0.0, 0.0, 1.0]), w, h)
    return cam.pixel_to_ground(uv, 0.0)[:, :2]


# ------------------------------------------------------------------ tracks on the road
@dataclass
class TrackPts:
    id: int
    uv: np.ndarray  # (n,2) footprint-centre pixels
    t: np.ndarray


def _line_fit(g: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """(centre, unit direction, extent, perpendicular residuals) of points on a line."""
    m = g.mean(axis=0)
    c = g - m
    w, v = np.linalg.eigh(c.T @ c)
    e = v[:, 1]
    n = np.array([-e[1], e[0]])
    along = c @ e
    return m, e, float(along.max() - along.min()), c @ n


def _pixel_scale(cam: FisheyeCamera, uv: np.ndarray) -> np.ndarray:
    """Road metres one pixel spans at each pixel (geometric mean of the two image axes)."""
    g = cam.pixel_to_ground(uv, 0.0)[:, :2]
    gu = cam.pixel_to_ground(uv + [1.0, 0.0], 0.0)[:, :2]
    gv = cam.pixel_to_ground(uv + [0.0, 1.0], 0.0)[:, :2]
    return np.sqrt(np.hypot(*(gu - g).T) * np.hypot(*(gv - g).T))


def straightness_px(tracks: list[TrackPts], K, D, w: int, h: int, max_pts: int = 30) -> np.ndarray:
    """Perpendicular residuals (in pixels: metres over the local metres-per-pixel) of each track's
    road points from its fitted line, for the lens K, D looking straight down. A rotation of the
    camera maps road lines to road lines (rays -> plane is a homography), so this sees only the
    lens; pixel units keep the far, coarse points from dominating."""
    cam = FisheyeCamera(K, D, R_DOWN, -R_DOWN @ np.array([0.0, 0.0, 1.0]), w, h)
    out = []
    for tr in tracks:
        uv = tr.uv if len(tr.uv) <= max_pts else tr.uv[np.linspace(0, len(tr.uv) - 1, max_pts).astype(int)]
        g = cam.pixel_to_ground(uv, 0.0)[:, :2]
        sc = _pixel_scale(cam, uv)
        ok = np.isfinite(g).all(axis=1) & np.isfinite(sc) & (sc > 0)
        if ok.sum() < 4:
            continue
        _, _, _, r = _line_fit(g[ok])
        out.append(r / sc[ok])
    return np.concatenate(out) if out else np.zeros(0)


def fit_lens(tracks: list[TrackPts], disc: Disc, fov_deg: float, w: int, h: int,
             clip_px: float = 6.0) -> tuple[float, float, float]:
    """(k1, its 1-sigma, RMS residual px): the distortion that makes straight tracks straightest
    (a truncated quadratic cost, robust to a turning vehicle left among the straight ones)."""
    from scipy.optimize import minimize_scalar

    def cost(k1: float) -> float:
        K, D = lens(disc, fov_deg, k1)
        r = straightness_px(tracks, K, D, w, h)
        return float(np.mean(np.minimum(r * r, clip_px ** 2))) if len(r) else 1e9

    ks = np.linspace(-K1_MAX, K1_MAX, 13)
    cs = [cost(k) for k in ks]
    i = int(np.argmin(cs))
    lo, hi = ks[max(i - 1, 0)], ks[min(i + 1, len(ks) - 1)]
    res = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    k1 = float(res.x)
    # curvature of the cost -> sigma of k1 (residual variance / (n * second derivative / 2))
    K, D = lens(disc, fov_deg, k1)
    r = straightness_px(tracks, K, D, w, h)
    dk = 0.01
    c0, cp, cm = cost(k1), cost(k1 + dk), cost(k1 - dk)
    curv = max((cp + cm - 2 * c0) / dk ** 2, 1e-9)
    s2 = float(np.mean(np.minimum(r * r, clip_px ** 2)))
    # the residuals of one track are correlated: count tracks, not points
    sd = math.sqrt(2 * s2 / (curv * max(len(tracks), 1)))
    return k1, sd, float(np.sqrt(s2))


def track_directions(tracks: list[TrackPts], K, D, R, w: int, h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(angle mod pi, extent, centre (n,2)) of each track's road line at unit height."""
    ang, ext, cen = [], [], []
    for tr in tracks:
        g = ground_unit(K, D, R, tr.uv, w, h)
        g = g[np.isfinite(g).all(axis=1)]
        if len(g) < 4:
            ang.append(np.nan); ext.append(0.0); cen.append((np.nan, np.nan))
            continue
        m, e, L, _ = _line_fit(g)
        ang.append(math.atan2(e[1], e[0]) % math.pi)
        ext.append(L)
        cen.append(tuple(m))
    return np.array(ang), np.array(ext), np.array(cen)


def direction_groups(ang: np.ndarray, tol_deg: float = 8.0, min_n: int = 3) -> list[np.ndarray]:
    """Tracks of one road axis: greedy clusters of directions (mod 180) within ``tol_deg``."""
    z = np.exp(2j * ang)
    left = np.flatnonzero(np.isfinite(ang))
    groups = []
    while len(left):
        best = None
        for i in left:
            sel = left[np.abs(np.angle(z[left] * np.conj(z[i]))) < math.radians(2 * tol_deg)]
            if best is None or len(sel) > len(best):
                best = sel
        if len(best) < min_n:
            break
        groups.append(best)
        left = np.setdiff1d(left, best)
    return groups


def road_lines(bg: np.ndarray, K, D, R, w: int, h: int) -> list[TrackPts]:
    """The background's straight markings (rspu.calib.lines) as point sequences beside the
    vehicle tracks (negative ids): the tilt fit treats both alike."""
    return [TrackPts(-1 - i, q, np.arange(len(q), dtype=float))
            for i, q in enumerate(lines.segments(bg, K, D, R, w, h, support=LINE_SUPPORT))]


def fit_tilt(tracks: list[TrackPts], K, D, w: int, h: int, omega0=(0.0, 0.0), prior=(0.0, 0.0)
             ) -> tuple[np.ndarray, np.ndarray, float]:
    """(omega (3,), covariance (2,2) rad^2, RMS direction deviation deg): the tilt that makes
    the straight tracks of each road axis parallel (a wrong tilt makes them converge); a weak
    prior holds what they cannot see at ``prior`` (level; a running site: its configured tilt)."""
    ang0, _, _ = track_directions(tracks, K, D, rotation(np.r_[omega0, 0.0]), w, h)
    groups = direction_groups(ang0)
    p0 = np.asarray(prior, float)
    if not groups or sum(len(g) for g in groups) < 4:
        raise CalibError("too few straight vehicle tracks along one road (parallel lanes) to "
                         "fit the tilt; a longer clip with traffic along the roads is needed")

    def fun(x):
        a, L, _ = track_directions(tracks, K, D, rotation(np.r_[x, 0.0]), w, h)
        out = []
        for g in groups:
            zz = np.exp(2j * a[g])
            mean = np.angle(np.nanmean(zz)) / 2
            d = np.sin(a[g] - mean)
            out.append(np.where(np.isfinite(d), d, 0.0) * np.sqrt(np.maximum(L[g], 1e-3) / max(np.median(L[g]), 1e-3)))
        # a weak prior toward level (poles are installed near plumb): only a tilt the tracks
        # cannot see (one road axis constrains one tilt component) is held by it
        out.append((np.asarray(x, float) - p0) * TILT_PRIOR_WEIGHT)
        return np.concatenate(out)

    res = least_squares(fun, np.asarray(omega0, float), loss="soft_l1", f_scale=0.01,
                        x_scale=0.01, diff_step=1e-4, bounds=([-0.6, -0.6], [0.6, 0.6]))
    J, rr = res.jac, res.fun
    s2 = float(np.median(rr ** 2) / 0.455) if len(rr) else 1.0
    n_par = len(rr) - 2 - len(groups)  # every group has its own free mean direction
    s2 *= len(rr) / max(n_par, 1)
    try:
        cov = np.linalg.inv(J.T @ J) * s2
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(J.T @ J) * s2
    return np.r_[res.x, 0.0], cov, float(math.degrees(math.sqrt(np.mean(rr ** 2))))


# ------------------------------------------------------------------ footprints
def localiser_at(cam1: FisheyeCamera, height_m: float):
    """The product's box3d localiser for the camera ``cam1`` (1 m high) raised to ``height_m``:
    the road map scales with the height, so it is computed once."""
    from ..config import LocalisationConfig
    from ..vision.localise import Localiser

    R = cam1.R
    cam = FisheyeCamera(cam1.K, cam1.D, R, -R @ np.array([0.0, 0.0, height_m]), cam1.width,
                        cam1.height)
    cam.__dict__["ground_map"] = cam1.ground_map * np.float32(height_m)
    cam.__dict__["pixel_area_map"] = cam1.pixel_area_map * np.float32(height_m ** 2)
    return Localiser(LocalisationConfig(split_queues=False), cam), cam


def footprints(obs: Observations, cam1: FisheyeCamera, height_m: float,
               max_sightings: int = 6000, seed: int = 0):
    """Footprints of the sightings at a height: list of (sighting index, Detection), using each
    track's direction of travel as the heading prior."""
    from ..objects import Blob

    loc, cam = localiser_at(cam1, height_m)
    tracks = obs.tracks()
    idx_of = {id(s): i for i, s in enumerate(obs.sightings)}
    # heading prior per sighting from the track's centroids on the road
    heading: dict[int, float | None] = {}
    for tid, ss in tracks.items():
        uv = np.array([s.centroid for s in ss])
        g = cam.pixel_to_ground(uv, 0.0)[:, :2]
        for k, s in enumerate(ss):
            a, b = max(0, k - 2), min(len(ss) - 1, k + 2)
            d = g[b] - g[a]
            heading[idx_of[id(s)]] = (float(math.degrees(math.atan2(d[0], d[1])) % 360.0)
                                      if np.isfinite(d).all() and np.hypot(*d) > 1.0 else None)
    order = np.arange(len(obs.sightings))
    if len(order) > max_sightings:
        order = np.sort(np.random.default_rng(seed).choice(order, max_sightings, replace=False))
    out = []
    for i in order:
        s = obs.sightings[int(i)]
        c = s.contour.reshape(-1, 1, 2)
        x, y, bw, bh = cv2.boundingRect(c)
        blob = Blob(c, (x, y, bw, bh), float(cv2.contourArea(c)), s.centroid)
        d = loc.locate(blob, heading.get(int(i)))
        if d is not None:
            out.append((int(i), d))
    return out, cam


def centroid_tracks(obs: Observations) -> dict[int, TrackPts]:
    """Each track's silhouette centroids in time order."""
    out = {}
    for tid, ss in obs.tracks().items():
        ss = sorted(ss, key=lambda z: z.t)
        out[tid] = TrackPts(tid, np.array([z.centroid for z in ss], float), np.array([z.t for z in ss]))
    return out


def footprint_pixels(obs: Observations, fps, cam) -> dict[int, TrackPts]:
    """Tracks of footprint-centre pixels (the road point under each vehicle, seen by ``cam``)."""
    by: dict[int, list[tuple[float, np.ndarray]]] = {}
    for i, d in fps:
        s = obs.sightings[i]
        by.setdefault(s.track, []).append((s.t, np.array([d.x, d.y, 0.0])))
    out = {}
    for tid, lst in by.items():
        lst.sort(key=lambda z: z[0])
        P = np.array([p for _, p in lst])
        out[tid] = TrackPts(tid, cam.world_to_pixel(P), np.array([t for t, _ in lst]))
    return out


def car_sizes(fps, max_range_m: float = 40.0, cam=None) -> tuple[np.ndarray, np.ndarray]:
    """Lengths and widths of the footprints that are cars (fitted at car height, 3.6-5.4 m)."""
    L, W = [], []
    for _, d in fps:
        if d.height > 1.8 or not 3.6 <= d.length <= 5.4 or not 1.2 <= d.width <= 2.6:
            continue
        if cam is not None and math.hypot(d.x - cam.pole_foot[0], d.y - cam.pole_foot[1]) > max_range_m:
            continue
        L.append(d.length)
        W.append(d.width)
    return np.asarray(L), np.asarray(W)


def lane_width(tracks: dict[int, TrackPts], cam, lo: float = 2.8, hi: float = 4.2
               ) -> tuple[float | None, float, int]:
    """(lane width m, its 1-sigma, straight tracks used): the spacing of the comb that the
    lateral offsets of straight tracks of one direction of travel fit best (a periodogram:
    lanes of one carriageway are equally wide, and every vehicle drives near a lane centre, so
    one vehicle per lane is enough)."""
    items = []
    for tid, tr in tracks.items():
        if len(tr.uv) < 6:
            continue
        g = cam.pixel_to_ground(tr.uv, 0.0)[:, :2]
        g = g[np.isfinite(g).all(axis=1)]
        if len(g) < 6:
            continue
        m, e, L, r = _line_fit(g)
        if L < MIN_TRACK_M or np.sqrt(np.mean(r * r)) > 0.3:
            continue
        mv = g[-1] - g[0]
        if mv @ e < 0:
            e = -e
        n = np.array([-e[1], e[0]])
        items.append((math.atan2(e[1], e[0]), float((m - cam.pole_foot) @ n), L))
    if len(items) < 4:
        return None, float("nan"), len(items)
    a = np.array([it[0] for it in items])
    off = np.array([it[1] for it in items])
    z = np.exp(1j * a)
    groups, used = [], np.zeros(len(a), bool)
    for i in np.argsort(-np.array([it[2] for it in items])):
        if used[i]:
            continue
        sel = np.flatnonzero((~used) & (np.abs(np.angle(z * np.conj(z[i]))) < math.radians(10)))
        used[sel] = True
        if len(sel) >= 3 and np.ptp(off[sel]) > 0.6 * lo:
            groups.append(sel)
    if not groups:
        return None, float("nan"), len(items)
    S = np.arange(lo, hi + 1e-9, 0.005)
    power = np.zeros(len(S))
    nsum = 0
    for gi in groups:
        o = off[gi]
        ph = np.exp(2j * math.pi * o[None, :] / S[:, None])
        power += np.abs(ph.sum(axis=1)) ** 2 / len(o)
        nsum += len(o)
    k = int(np.argmax(power))
    s_best = float(S[k])
    # scatter of the offsets about the comb -> sigma of the spacing
    res = []
    for gi in groups:
        o = off[gi]
        c = np.angle(np.exp(2j * math.pi * o / s_best).sum()) / (2 * math.pi) * s_best
        kk = np.round((o - c) / s_best)
        res.append((o - c - kk * s_best, kk))
    r = np.concatenate([x for x, _ in res])
    spread = np.concatenate([k_ - k_.mean() for _, k_ in res])
    den = math.sqrt(max(float(np.sum(spread ** 2)), 1e-9))
    sd = float(np.sqrt(np.mean(r * r))) / den if den > 0 else float("nan")
    if not np.isfinite(sd) or float(np.max(np.abs(spread))) < 0.5:
        return None, float("nan"), nsum  # one lane only: no spacing
    return s_best, sd, nsum


# ------------------------------------------------------------------ the whole estimate
def straight_ids(tracks: dict[int, TrackPts], K, D, R, w: int, h: int, height_m: float,
                  tol_px: float) -> set[int]:
    """Tracks at least MIN_TRACK_M long whose points lie on a line to ``tol_px`` (RMS, pixels)."""
    cam = FisheyeCamera(K, D, R, -R @ np.array([0.0, 0.0, 1.0]), w, h)
    ids = set()
    for tid, tr in tracks.items():
        if len(tr.uv) < 6:
            continue
        g = cam.pixel_to_ground(tr.uv, 0.0)[:, :2]
        sc = _pixel_scale(cam, tr.uv)
        ok = np.isfinite(g).all(axis=1) & np.isfinite(sc) & (sc > 0)
        if ok.sum() < 6:
            continue
        _, _, L, r = _line_fit(g[ok])
        if L * height_m >= MIN_TRACK_M and float(np.sqrt(np.mean((r / sc[ok]) ** 2))) <= tol_px:
            ids.add(tid)
    return ids


def _scale_from_cars(obs, cam1, h0: float, iters: int = 10, sil: Silhouettes | None = None):
    """Height at which the median car footprint is CAR_WIDTH_M wide (damped fixed point on the
    fast box3d closed form, headings from the tracks); the cars are the tracks whose median
    footprint is 3.6-5.4 x 1.2-2.6 m at the current height, within 40 m of the pole."""
    sil = sil if sil is not None else silhouettes(obs)
    K, D, R, w, hh = cam1.K, cam1.D, cam1.R, cam1.width, cam1.height
    h = h0
    Lc = Wc = np.zeros(0)
    for _ in range(iters):
        cam = FisheyeCamera(K, D, R, -R @ np.array([0.0, 0.0, h]), w, hh)
        hd = track_headings(sil, obs, cam)
        fs = footprint_sizes(sil, K, D, R, h, w, hh, heading=hd)
        L, Wd = fs[:, 0], fs[:, 1]
        r = np.hypot(fs[:, 2], fs[:, 3])
        ok = np.isfinite(L) & np.isfinite(hd).all(axis=1) & (r <= 40.0 * h / 10.0)
        car = car_sightings(sil.track, L, Wd, ok)
        Lc, Wc = L[car], Wd[car]
        if len(Wc) < 20:
            return None, Lc, Wc, None, None
        h_new = h * (CAR_WIDTH_M / float(np.median(Wc))) ** 0.8  # damped: the car set moves with h
        done = abs(h_new - h) < 1e-3 * h
        h = h_new
        if done:
            break
    fps, cam = footprints(obs, cam1, h)
    return h, Lc, Wc, fps, cam


def size_change_along_tracks(obs: Observations, K, D, w: int, h: int) -> float:
    """Median over tracks of the standard deviation of log footprint area along the track, seen
    by a downward camera with the lens K, D: about 0.3 for a downward view (1.3 with the contour
    path's fragments), far more when the camera looks at the horizon (a vehicle coming closer
    grows tenfold)."""
    sil = silhouettes(obs, max_sightings=3000)
    fs = footprint_sizes(sil, K, D, R_DOWN, 10.0, w, h)
    A = fs[:, 0] * fs[:, 1]
    ok = np.isfinite(A) & (A > 0)
    wt = []
    for t in np.unique(sil.track[ok]):
        m = ok & (sil.track == t)
        if m.sum() >= 5:
            wt.append(float(np.std(np.log(A[m]))))
    return float(np.median(wt)) if wt else 0.0


def car_sightings(track: np.ndarray, L: np.ndarray, W: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Sightings of the tracks that are cars, chosen without a scale (so the height's fixed
    point is unique): a track's median footprint has a car's shape (length / width 2.0-3.1) and
    the common size (area within 0.5-1.6x the median of such tracks: no vans, trucks, or
    fragments)."""
    tids, med = [], []
    for t in np.unique(track[ok]):
        m = ok & (track == t)
        if m.sum() >= 3:
            ml, mw = float(np.median(L[m])), float(np.median(W[m]))
            if mw > 0 and 2.0 <= ml / mw <= 3.1:
                tids.append(t)
                med.append(ml * mw)
    car = np.zeros(len(L), bool)
    if not tids:
        return car
    A = np.array(med)
    a0 = float(np.median(A))
    for t, a in zip(tids, A):
        if 0.5 * a0 <= a <= 1.6 * a0:
            car |= ok & (track == t)
    return car


def _unit(K, D, R, w, h) -> FisheyeCamera:
    return FisheyeCamera(K, D, R, -R @ np.array([0.0, 0.0, 1.0]), w, h)


def calibrate(obs: Observations, disc: Disc, fov_deg: float = 186.0, parallel: bool = True,
              h0: float = 10.0, passes: int = 2, fit_k1: bool = True,
              intrinsics: tuple[np.ndarray, np.ndarray] | None = None, use_lines: bool = True,
              log=print) -> Estimate:
    """Lens, tilt and height from the observations (see the module docstring); ``intrinsics``
    (K, D, e.g. from ``calibrate intrinsics``) replace the lens from the disc and the tracks."""
    w, hh = obs.width, obs.height
    n_tracks = len(obs.tracks())
    if len(obs.sightings) < 50 or n_tracks < 5:
        raise CalibError(f"no vehicles: {n_tracks} vehicle tracks ({len(obs.sightings)} "
                         "sightings) in the clip; the self-calibration needs moving traffic "
                         "(a longer clip, or one at a busier time)")
    K, D = lens(disc, fov_deg, 0.0)
    R = R_DOWN.copy()
    spread = size_change_along_tracks(obs, K, D, w, hh)
    if spread > MAX_SIZE_SPREAD:
        raise CalibError(f"the camera is not looking down (pointing at the horizon?): seen as a "
                         f"downward fisheye, one vehicle's footprint changes {math.exp(spread):.0f}-fold "
                         "along its own track (a downward view keeps it within ~3x); rspu needs a "
                         "fisheye looking down at the road")
    om, k1, k1_sd = np.zeros(3), 0.0, 0.0
    h = h0
    cov = np.zeros((2, 2))
    rms_px = rms_dir = float("nan")
    straight: set[int] = set()
    h_car = h_lane = None
    W = np.zeros(0)
    # silhouette centroids: measured straight from the pixels (no camera needed), and on a
    # straight track the straightest (the footprint centres of a guessed camera are noisier)
    tracks = centroid_tracks(obs)
    straight = straight_ids(tracks, K, D, R, w, hh, h, 8.0)
    lens_note = ""
    for it in range(passes if intrinsics is None else 0):
        # 1. the lens: straight tracks straightest (rotation-free)
        if len(straight) < 4:
            raise CalibError(f"too few straight vehicle tracks ({len(straight)} of "
                             f"{len(tracks)} at least {MIN_TRACK_M:.0f} m long): the lens cannot "
                             "be fitted; a longer clip with traffic through the view is needed")
        sel = [tracks[i] for i in sorted(straight)]
        k1, k1_sd, rms_px = fit_lens(sel, disc, fov_deg, w, hh)
        if not fit_k1:
            k1, k1_sd = 0.0, K1_PRIOR_SD
            lens_note = "the lens is taken as equidistant (k1 = 0, not fitted)"
        elif abs(k1) >= 0.95 * K1_MAX or k1_sd > K1_SD_MAX:
            lens_note = (f"the straight tracks do not fix the distortion (k1 {k1:+.3f} +- "
                         f"{k1_sd:.3f}): an equidistant lens (k1 = 0) is assumed; its error "
                         "grows with range (a clip with more straight traffic, or `calibrate "
                         "intrinsics`, fixes it)")
            k1, k1_sd = 0.0, K1_PRIOR_SD
        K, D = lens(disc, fov_deg, k1)
        straight = straight_ids(tracks, K, D, R, w, hh, h, 3.0 if it else 5.0)
    if intrinsics is not None:
        K, D = np.asarray(intrinsics[0], float), np.asarray(intrinsics[1], float).reshape(4)
        k1, k1_sd = float(D[0]), 0.0
        lens_note = ""
        straight = straight_ids(tracks, K, D, R, w, hh, h, 3.0)
        log(f"  lens: given (f {K[0, 0]:.1f} px, D {D.round(4).tolist()}); {len(straight)} straight tracks")
    else:
        log(f"  lens: k1 {k1:+.4f}, f {K[0, 0]:.1f} px ({len(straight)} straight tracks, "
            f"{rms_px:.2f} px off their lines)")
    sel = [tracks[i] for i in sorted(straight)]
    # the road's paint (median of the sampled frames: no traffic) beside the tracks
    bg = lines.background(obs.sample_frames)
    n_lines = 0
    hc = None
    L = W = np.zeros(0)
    for it in range(passes):
        # 2. the tilt: straight tracks of one road parallel (footprint centres: at road height)
        fps, cam = footprints(obs, _unit(K, D, R, w, hh), h)
        ftracks = footprint_pixels(obs, fps, cam)
        fsel = [ftracks[i] for i in sorted(straight) if i in ftracks]
        if parallel:
            if use_lines and bg is not None:
                segs = road_lines(bg, K, D, R, w, hh)
                n_lines = len(segs)
                fsel = fsel + segs
            om, cov, rms_dir = fit_tilt(fsel, K, D, w, hh, omega0=om[:2])
        R = rotation(om)
        tilt = _unit(K, D, R, w, hh).tilt_deg
        if tilt > MAX_TILT_DEG:
            raise CalibError(f"the camera points {tilt:.0f} deg away from straight down (more "
                             f"than {MAX_TILT_DEG:.0f}): rspu needs a downward fisheye, not one "
                             "looking at the horizon")
        # 3. the height: car widths and lane gaps
        hc, L, W, fps, cam = _scale_from_cars(obs, _unit(K, D, R, w, hh), h)
        ftracks = footprint_pixels(obs, fps, cam)
        lw, lw_sd, n_lane = lane_width(ftracks, cam)
        h_car = hc
        h_lane = (hc or h) * LANE_WIDTH_M / lw if lw else None
        parts = []
        if h_car is not None:
            rel_car = math.hypot(CAR_WIDTH_SD / CAR_WIDTH_M,
                                 1.2533 * float(np.std(W)) / CAR_WIDTH_M / math.sqrt(len(W)))
            parts.append((h_car, (rel_car * h_car) ** 2))
        if h_lane is not None:
            rel_lane = math.hypot(LANE_WIDTH_SD / LANE_WIDTH_M, lw_sd / lw)
            parts.append((h_lane, (rel_lane * h_lane) ** 2))
        if not parts:
            raise CalibError("no scale: too few cars found (footprints 3.6-5.4 m long) and no "
                             "lanes; a clip with more traffic is needed")
        wsum = sum(1 / v for _, v in parts)
        h = sum(x / v for x, v in parts) / wsum
        h_sd = math.sqrt(1 / wsum)
        log(f"  pass {it + 1}: tilt {tilt:.2f} deg ({len(fsel) - n_lines} straight tracks, {n_lines} "
            f"straight road markings; directions within {rms_dir:.2f} deg), height "
            f"from cars {_fmt(h_car)} m ({len(W)} car sightings), from lanes {_fmt(h_lane)} m "
            f"(lane width {_fmt(lw)} m from {n_lane} tracks) -> {h:.2f} m")
    est = Estimate(K, D, R, float(h), w, hh, disc, fov_deg)
    if lens_note:
        est.warnings.append(lens_note)
    fps, cam = footprints(obs, _unit(K, D, R, w, hh), h)
    L, W = car_sizes(fps, cam=cam)
    lw, lw_sd, n_lane = lane_width(footprint_pixels(obs, fps, cam), cam)
    est.stats = {"tracks": n_tracks, "sightings": len(obs.sightings),
                 "straight_tracks": len(straight), "straight_rms_px": rms_px,
                 "road_lines": n_lines,
                 "parallel_rms_deg": rms_dir, "car_sightings": int(len(W)),
                 "car_length_median_m": float(np.median(L)) if len(L) else float("nan"),
                 "car_width_median_m": float(np.median(W)) if len(W) else float("nan"),
                 "lane_tracks": n_lane, "lane_width_m": lw if lw else float("nan"),
                 "height_from_cars_m": h_car, "height_from_lanes_m": h_lane}
    sd_tilt = math.degrees(math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0) / 2)) if parallel else float("nan")
    th = math.radians(fov_deg / 2)
    sd_f = abs(disc.radius / th * (1 / (1 + (k1 + k1_sd) * th * th) - 1 / (1 + k1 * th * th)))
    c_px = max(2.0 * disc.rms_px / math.sqrt(max(disc.n_points, 1)), 0.5)
    est.sigma = {"height_m": h_sd, "tilt_deg": sd_tilt, "k1": k1_sd, "f_px": sd_f,
                 "cx_px": c_px, "cy_px": c_px}
    full = np.zeros((3, 3))
    full[:2, :2] = cov if parallel else np.eye(2) * math.radians(2.0) ** 2
    full[2, 2] = k1_sd ** 2
    est.position_sigma = position_sigma(est, om, full)
    if not parallel:
        est.warnings.append("the tilt was not fitted (--no-parallel): the camera is taken as "
                            "looking straight down")
    return est


def _fmt(x) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def position_sigma(est: Estimate, om: np.ndarray, cov: np.ndarray, ranges=(10.0, 30.0, 50.0),
                   n: int = 200, seed: int = 0) -> dict[float, float]:
    """RMS horizontal error of road points at each range from the pole, sampling the height,
    tilt and k1 from their uncertainty (Monte Carlo through the camera model)."""
    rng = np.random.default_rng(seed)
    cam0 = est.camera()
    a = np.linspace(0, 2 * math.pi, 36, endpoint=False)
    out = {}
    draws = []
    c3 = cov[:3, :3] if cov.shape[0] >= 3 else np.pad(cov, ((0, 1), (0, 1)))
    for _ in range(n):
        x = rng.multivariate_normal(np.r_[om[:2], est.D[0]], c3 + 1e-14 * np.eye(3))
        x[2] = float(np.clip(x[2], -K1_MAX, K1_MAX))
        hs = est.height_m + rng.normal() * est.sigma.get("height_m", 0.0)
        K, D = lens(est.disc, est.fov_deg, x[2])
        R = rotation(np.r_[x[:2], 0.0])
        draws.append(FisheyeCamera(K, D, R, -R @ np.array([0.0, 0.0, hs]), est.width, est.height))
    for r in ranges:
        P = np.c_[r * np.cos(a), r * np.sin(a), np.zeros(len(a))]
        uv = cam0.world_to_pixel(P)
        ok = np.all((uv >= 0) & (uv < [est.width, est.height]), axis=1)
        if not ok.any():
            continue
        e2 = []
        for c in draws:
            g = c.pixel_to_ground(uv[ok], 0.0)[:, :2]
            d = np.hypot(*(g - P[ok, :2]).T)
            e2.append(np.where(np.isfinite(d), d, 100.0) ** 2)
        out[float(r)] = float(np.sqrt(np.mean(e2)))
    return out


# ------------------------------------------------------------------ flat footprints
@dataclass
class Silhouettes:
    """Sightings' contours subsampled to at most ``n`` points, concatenated (for fast
    re-projection through many camera hypotheses)."""

    uv: np.ndarray  # (M, 2) all points
    start: np.ndarray  # (S+1,) offsets
    track: np.ndarray  # (S,) track id of each sighting
    index: np.ndarray  # (S,) index into obs.sightings


def silhouettes(obs: Observations, n: int = 64, max_sightings: int = 5000,
                seed: int = 0) -> Silhouettes:
    order = np.arange(len(obs.sightings))
    if len(order) > max_sightings:
        order = np.sort(np.random.default_rng(seed).choice(order, max_sightings, replace=False))
    pts, start, trk = [], [0], []
    for i in order:
        c = obs.sightings[int(i)].contour.reshape(-1, 2)
        hull = cv2.convexHull(c.astype(np.float32)).reshape(-1, 2)
        if len(hull) > n:
            hull = hull[np.linspace(0, len(hull) - 1, n).astype(int)]
        pts.append(hull)
        start.append(start[-1] + len(hull))
        trk.append(obs.sightings[int(i)].track)
    return Silhouettes(np.concatenate(pts).astype(np.float64), np.array(start), np.array(trk),
                       order)


def footprint_sizes(sil: Silhouettes, K, D, R, height_m: float, w: int, h: int,
                    vehicle_h: float = 1.5, heading: np.ndarray | None = None) -> np.ndarray:
    """(S, 4) footprint length, width (m), centre x, y of each silhouette as the box3d closed form
    gives it for a vehicle ``vehicle_h`` tall (NaN where the silhouette leaves the road); with
    ``heading`` (S, 2) unit directions of travel, length and width are the extents along and
    across it (as the localiser measures them with a track's heading)."""
    cam = FisheyeCamera(K, D, R, -R @ np.array([0.0, 0.0, height_m]), w, h)
    g = cam.pixel_to_ground(sil.uv, 0.0)[:, :2].astype(np.float32)
    s = height_m / max(height_m - vehicle_h, 0.5)
    out = np.full((len(sil.track), 4), np.nan)
    for k in range(len(sil.track)):
        p = g[sil.start[k]:sil.start[k + 1]]
        if len(p) < 3 or not np.isfinite(p).all():
            continue
        g0 = cv2.convexHull(p)
        g1 = (g0 / s).astype(np.float32)  # T^-1 about the pole foot (origin)
        inter, poly = cv2.intersectConvexConvex(g0, g1)
        if poly is None or inter <= 1e-4 or len(poly) < 3:
            continue
        poly = poly.reshape(-1, 2)
        if heading is not None and np.isfinite(heading[k]).all():
            u = heading[k]
            v = np.array([-u[1], u[0]])
            pa, pb = poly @ u, poly @ v
            c = 0.5 * (pa.max() + pa.min()) * u + 0.5 * (pb.max() + pb.min()) * v
            out[k] = (pa.max() - pa.min(), pb.max() - pb.min(), c[0], c[1])
        else:
            (cx, cy), (a, b), _ = cv2.minAreaRect(poly)
            out[k] = (max(a, b), min(a, b), cx, cy)
    return out


def track_headings(sil: Silhouettes, obs: Observations, cam: FisheyeCamera) -> np.ndarray:
    """(S, 2) direction of travel at each silhouette from its track's centroids on the road
    (NaN where the vehicle hardly moves)."""
    out = np.full((len(sil.track), 2), np.nan)
    pos = {}
    for tid, tr in centroid_tracks(obs).items():
        g = cam.pixel_to_ground(tr.uv, 0.0)[:, :2]
        pos[tid] = (tr.t, g)
    for k, i in enumerate(sil.index):
        sgt = obs.sightings[int(i)]
        t, g = pos[sgt.track]
        j = int(np.searchsorted(t, sgt.t))
        a, b = max(0, j - 2), min(len(t) - 1, j + 2)
        d = g[b] - g[a]
        n = float(np.hypot(*d)) if np.isfinite(d).all() else 0.0
        if n > 1.0:
            out[k] = d / n
    return out


def drift(est: Estimate, cam: FisheyeCamera, k: float = 2.0) -> dict:
    """How far a fresh estimate from the traffic is from a site's configured camera, in its
    own uncertainty: tilt of the optical axis (the yaw is not observable without a bearing) and
    height. ``moved`` when either differs by more than ``k`` sigma (and a floor: 0.3 deg,
    2 %), the mark of a camera nudged by wind or maintenance."""
    a_cfg = cam.R.T @ np.array([0.0, 0.0, 1.0])
    a_new = est.R.T @ np.array([0.0, 0.0, 1.0])
    # compare the axes' tilt from the vertical (yaw-free) and their tilt direction is unknown
    t_cfg = math.degrees(math.acos(float(np.clip(-a_cfg[2], -1, 1))))
    t_new = math.degrees(math.acos(float(np.clip(-a_new[2], -1, 1))))
    d_tilt = t_new - t_cfg
    d_h = est.height_m - cam.height_m
    s_t = max(est.sigma.get("tilt_deg", float("nan")), 0.15)
    s_h = max(est.sigma.get("height_m", float("nan")), 0.01 * cam.height_m)
    lim_t = max(k * s_t, 0.3)
    lim_h = max(k * s_h, 0.02 * cam.height_m)
    return {"tilt_cfg_deg": t_cfg, "tilt_now_deg": t_new, "tilt_drift_deg": d_tilt,
            "tilt_limit_deg": lim_t, "height_cfg_m": cam.height_m, "height_now_m": est.height_m,
            "height_drift_m": d_h, "height_limit_m": lim_h,
            "moved": bool(abs(d_tilt) > lim_t or abs(d_h) > lim_h)}
