"""The camera's tilt and height from a running site's own published tracks, to notice a camera
that moved (wind, maintenance) since it was calibrated.

Why from the tracks and not from the config: the self-calibration's absolute error (1-2 deg of
tilt, a few % of height on a minute of traffic, docs/results.md) is larger than a nudge worth
noticing, and it is much the same every time on one site (same roads, same paint, same lens).
So the live check compares estimates with each other: the first window of traffic after the
start is the baseline, and each later window's estimate is compared with it in their combined
uncertainty. A site calibrated by GCPs is then not flagged for the self-calibration's own bias.

What a window holds: the published footprint centres of every track (road metres, mapped back
to pixels through the configured camera, which is how they were measured), the widths of the
car-sized tracks, and a few frames (grey) whose median gives the road's markings
(rspu.calib.lines). The tilt is :func:`rspu.calib.selfcal.fit_tilt` on the straight tracks and
the markings (the markings alone where there are enough of them), with the configured lens; the height is the configured height scaled so that the
median car is 1.8 m wide. Nothing here changes what the site publishes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..geometry.camera import FisheyeCamera
from . import lines
from .disc import CalibError
from .selfcal import CAR_WIDTH_M, R_DOWN, TrackPts, straight_ids, fit_tilt, road_lines, rotation

TILT_FLOOR_DEG = 0.3  # a change below this is not called a move, however certain
HEIGHT_FLOOR = 0.02  # nor a height change below 2 %
MIN_CAR_TRACKS = 8
MIN_MARKINGS = 20  # with this many straight markings the tracks are left out of the tilt


@dataclass
class Window:
    """What one window of published tracks gives the estimate (filled on the event loop: list
    appends only)."""

    t0: float
    t1: float = 0.0
    tracks: dict[int, list[tuple[float, float]]] = field(default_factory=dict)  # id -> (x, y) m
    widths: dict[int, list[float]] = field(default_factory=dict)  # car-sized, moving: id -> m
    frames: list[np.ndarray] = field(default_factory=list)  # grey

    def add(self, track_id: int, x: float, y: float, length: float, width: float,
            speed: float) -> None:
        self.tracks.setdefault(track_id, []).append((x, y))
        if speed > 2.0 and 3.6 <= length <= 5.4 and 1.2 <= width <= 2.6:
            self.widths.setdefault(track_id, []).append(width)


@dataclass
class Prepared:
    """A window reduced to what the tilt fit needs (small arrays, no frames)."""

    tracks: list[np.ndarray]  # straight tracks' footprint pixels (n, 2)
    segments: list[np.ndarray]  # straight markings as pixel polylines
    height_m: float | None
    height_sd: float
    car_tracks: int


@dataclass
class LiveEstimate:
    omega: np.ndarray  # (2,) camera-frame tilt rotation (rad) from straight down, yaw-free
    cov: np.ndarray  # (2, 2) rad^2
    height_m: float | None
    height_sd: float
    tracks: int
    segments: int
    car_tracks: int


@dataclass
class Drift:
    tilt_deg: float  # angle between the optical axis now and at the baseline
    tilt_sigma_deg: float
    height_m: float  # height now minus at the baseline (nan: no scale in one of them)
    height_sigma_m: float
    tilt_limit_deg: float
    height_limit_m: float
    moved: bool


def prepare(cam: FisheyeCamera, win: Window, bg: np.ndarray | None = None,
            R: np.ndarray | None = None) -> Prepared:
    """Footprints back to pixels, straight tracks picked, markings found in the background
    ``bg`` (the window's median frame) seen through the rotation ``R`` (the configured camera's
    by default): OpenCV and numpy, run it off the event loop."""
    w, h = cam.width, cam.height
    pts = {}
    for tid, xy in win.tracks.items():
        if len(xy) < 6:
            continue
        P = np.c_[np.asarray(xy, float), np.zeros(len(xy))]
        uv = cam.world_to_pixel(P)
        ok = np.isfinite(uv).all(axis=1)
        if ok.sum() >= 6:
            pts[tid] = TrackPts(tid, uv[ok], np.arange(int(ok.sum()), dtype=float))
    straight = straight_ids(pts, cam.K, cam.D, R_DOWN, w, h, cam.height_m, 3.0)
    segs: list[np.ndarray] = []
    bg = lines.background(win.frames) if bg is None else bg
    if bg is not None:
        segs = [s.uv for s in road_lines(bg, cam.K, cam.D, cam.R if R is None else R, w, h)]
    med = [float(np.median(v)) for v in win.widths.values() if len(v) >= 3]
    hm, hsd = None, float("nan")
    if len(med) >= MIN_CAR_TRACKS:
        m = float(np.median(med))
        hm = cam.height_m * CAR_WIDTH_M / m
        hsd = hm * 1.2533 * float(np.std(med)) / m / math.sqrt(len(med))
    # the paint is exact and the same every window; a track's direction is noisy (1-5 deg) and
    # its footprint was measured through the configured camera: where there is paint enough,
    # the tilt is the paint's (tracks only on a road without markings)
    tr = [pts[i].uv for i in sorted(straight)] if len(segs) < MIN_MARKINGS else []
    return Prepared(tr, segs, hm, hsd, len(med))


def fit(K, D, width: int, height: int, p: Prepared, omega0) -> LiveEstimate:
    """The tilt of :func:`prepare`'s window (pure Python least squares: a second or two; run it
    in a process of its own), started at ``omega0`` and weakly held there (what the window cannot
    see stays put rather than drifting to level). Raises CalibError without enough straight
    evidence."""
    tr = [TrackPts(i, uv, np.arange(len(uv), dtype=float)) for i, uv in enumerate(p.tracks)]
    tr += [TrackPts(-1 - i, uv, np.arange(len(uv), dtype=float)) for i, uv in enumerate(p.segments)]
    if len(tr) < 4:
        raise CalibError(f"{len(p.tracks)} straight tracks and {len(p.segments)} straight "
                         "markings: too few to estimate the tilt")
    om, cov, _ = fit_tilt(tr, np.asarray(K, float), np.asarray(D, float), width, height,
                          omega0=tuple(omega0), prior=tuple(omega0))
    return LiveEstimate(om[:2], cov, p.height_m, p.height_sd, len(p.tracks), len(p.segments),
                        p.car_tracks)


def estimate(cam: FisheyeCamera, win: Window, fit_fn=None) -> LiveEstimate:
    """The window's estimate in two passes: the markings found through the configured camera,
    the tilt fitted, the markings found again through that tilt and the tilt fitted again (a
    bird's-eye view through a tilt off by a degree or more finds pieces whose directions read
    the change ~30 % short: a 1.5 deg turn read 1.03 on a painted road, 0.04 deg off after the second
    pass). ``fit_fn`` runs :func:`fit` (the service: in its process; default here)."""
    fit_fn = fit if fit_fn is None else fit_fn
    om0 = tilt_omega(cam)
    bg = lines.background(win.frames)
    est = fit_fn(cam.K, cam.D, cam.width, cam.height, prepare(cam, win, bg), om0)
    if est is None or bg is None:
        return est
    p = prepare(cam, win, bg, rotation(np.r_[est.omega, 0.0]))
    return fit_fn(cam.K, cam.D, cam.width, cam.height, p, est.omega)


def tilt_omega(cam: FisheyeCamera) -> np.ndarray:
    """The yaw-free tilt of a configured camera in :func:`fit`'s terms: the rotation (x, y
    components, camera frame) that takes straight down to the camera's view of the vertical."""
    d = cam.R @ np.array([0.0, 0.0, -1.0])  # world down in camera coordinates
    d = d / np.linalg.norm(d)
    ang = math.acos(float(np.clip(d[2], -1.0, 1.0)))
    ax = np.cross([0.0, 0.0, 1.0], d)
    n = float(np.linalg.norm(ax))
    return np.zeros(2) if n < 1e-12 else (ax / n * ang)[:2]


def axis_angle_deg(om_a: np.ndarray, om_b: np.ndarray) -> float:
    """Angle between the optical axes of two yaw-free tilts."""
    z = np.array([0.0, 0.0, 1.0])
    a = rotation(np.r_[om_a, 0.0]).T @ z
    b = rotation(np.r_[om_b, 0.0]).T @ z
    return math.degrees(math.acos(float(np.clip(a @ b, -1.0, 1.0))))


def compare(base: LiveEstimate, now: LiveEstimate, k: float = 3.0) -> Drift:
    """How far ``now`` is from ``base`` in their combined uncertainty; ``moved`` beyond ``k``
    sigma (and the floors: 0.3 deg, 2 % of the height)."""
    d = now.omega - base.omega
    C = base.cov + now.cov
    n = float(np.linalg.norm(d))
    u = d / n if n > 1e-12 else np.array([1.0, 0.0]) / 1.0
    s_t = math.degrees(math.sqrt(max(float(u @ C @ u) if n > 1e-12 else float(np.trace(C)) / 2,
                                     0.0)))
    t = axis_angle_deg(base.omega, now.omega)
    lim_t = max(k * s_t, TILT_FLOOR_DEG)
    dh = sh = float("nan")
    lim_h = float("nan")
    h_moved = False
    if base.height_m is not None and now.height_m is not None:
        dh = now.height_m - base.height_m
        sh = math.hypot(base.height_sd, now.height_sd)
        lim_h = max(k * sh, HEIGHT_FLOOR * base.height_m)
        h_moved = abs(dh) > lim_h
    return Drift(t, s_t, dh, sh, lim_t, lim_h, bool(t > lim_t or h_moved))
