"""The geo anchor and north of a calibrated camera from two or more road points read off a map.

Why: a self-calibrated camera (``calibrate auto``) knows its lens, tilt and height but not where
it stands nor which way it faces. An installer who can see two road points in a frame (a stop
line's end, a manhole, a lane arrow's tip) and read their lat/lon off any web map gives both:
each pixel goes through the camera to a road point in the config's frame, and a 2-D rigid
motion (rotation = north, translation = the pole foot's lat/lon) takes those onto the map's.

The scale is not applied by default: the points' spacing against the calibration's is reported
as a check of the height (a prior of the calibration's height uncertainty keeps the fit honest
about it); ``rescale`` takes the points' scale instead. Each point's error is its click
(``sigma_px``, pushed through the camera: metres grow with range) plus the map's (``sigma_map_m``);
the bearing's and anchor's uncertainties follow from the fit's covariance.

Conventions: ``bearing`` is the clockwise rotation (deg) taking the config frame's north onto true
north; for a ``calibrate auto`` frame (its north = the image's up direction) it is exactly the
``--bearing`` value. The written frame's origin is the pole foot.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # cv2, scipy and pyproj load when a fit runs, not when the CLI parses
    from ..geometry.camera import FisheyeCamera

MIN_SPREAD_M = 10.0  # the points must span at least this on the road (bearing from their line)
MIN_DEPRESSION_DEG = 2.0  # rays flatter than this below the horizon: a pixel is metres there
P_REFUSE = 0.999  # the consistency tests' level (calibrate pose uses the same)
SCALE_WARN_SIGMA = 2.0
DEFAULT_SIGMA_PX = 2.0
DEFAULT_SIGMA_MAP_M = 0.5
DEFAULT_HEIGHT_SIGMA = 0.02  # fraction, when the config does not say (calibrate auto writes it)
FLAG = "--map-point"


class AnchorError(ValueError):
    """Bad --map-point input; the command exits 2 with the message (it names the argument)."""


@dataclass(frozen=True)
class MapPoint:
    u: float
    v: float
    lat: float
    lon: float
    text: str = ""
    src: str = FLAG  # the argument it came from (--map-point, or --map-points FILE)

    def label(self, i: int) -> str:
        return f"{self.src} #{i + 1} ({self.text or f'{self.u:g},{self.v:g}={self.lat:g},{self.lon:g}'})"


def parse_map_point(s: str) -> MapPoint:
    """argparse type of ``--map-point U,V=LAT,LON`` (pixel = WGS84 degrees)."""
    import argparse

    try:
        px, ll = s.split("=")
        u, v = (float(x) for x in px.split(","))
        lat, lon = (float(x) for x in ll.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r}: expected U,V=LAT,LON (pixel column,row = "
                                         "latitude,longitude in degrees)") from None
    if not all(math.isfinite(x) for x in (u, v, lat, lon)):
        raise argparse.ArgumentTypeError(f"{s!r}: every number must be finite")
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise argparse.ArgumentTypeError(f"{s!r}: latitude must be in -90..90 and longitude in "
                                         "-180..180 (LAT,LON order)")
    return MapPoint(u, v, lat, lon, s)


@dataclass
class Disc:
    cx: float
    cy: float
    radius: float


_DISC_RE = re.compile(r"principal point \(([-+\d.]+), ([-+\d.]+)\) px.*?radius ([\d.]+) px")
_HSIG_RE = re.compile(r"^#\s*height ([\d.]+) m \+- ([\d.]+)", re.M)


def disc_from_comments(text: str) -> Disc | None:
    """The lens disc ``calibrate auto`` wrote into a config's comments (None: not written)."""
    m = _DISC_RE.search(text)
    return Disc(float(m.group(1)), float(m.group(2)), float(m.group(3))) if m else None


def height_sigma_from_comments(text: str) -> float | None:
    """The height's relative 1-sigma ``calibrate auto`` wrote into the comments (None: none)."""
    m = _HSIG_RE.search(text)
    if not m or float(m.group(1)) <= 0 or not math.isfinite(float(m.group(2))):
        return None
    return float(m.group(2)) / float(m.group(1))


# ------------------------------------------------------------------------------------ checks
def road_points(points: list[MapPoint], cam: FisheyeCamera, disc: Disc | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Each point's road position in the config frame (N,2) and d(road)/d(pixel) (N,2,2);
    AnchorError for a pixel no road point comes from (naming it)."""
    if len(points) < 2:
        raise AnchorError(f"{FLAG}: need at least two points (got {len(points)}): the bearing "
                          "comes from the line between them")
    edge = 1.0
    P, J = [], []
    for i, p in enumerate(points):
        where = p.label(i)
        if not (-edge <= p.u <= cam.width + edge and -edge <= p.v <= cam.height + edge):
            raise AnchorError(f"{where}: pixel outside the {cam.width}x{cam.height} image")
        if disc is not None and math.hypot(p.u - disc.cx, p.v - disc.cy) > disc.radius:
            raise AnchorError(f"{where}: pixel outside the lens disc (centre {disc.cx:.0f}, "
                              f"{disc.cy:.0f}, radius {disc.radius:.0f} px): it sees nothing")
        uv = np.array([[p.u, p.v]])
        if not np.isfinite(cam.pixel_to_ray(uv)).all():
            raise AnchorError(f"{where}: pixel outside the lens' image circle (no ray of "
                              "[camera] K, D reaches it)")
        d = cam.pixel_to_world_ray(uv)[0]
        dep = math.degrees(math.asin(float(np.clip(-d[2], -1, 1))))
        if dep <= 0:
            raise AnchorError(f"{where}: pixel above the horizon ({-dep:.1f} deg up): it sees "
                              "no road")
        if dep < MIN_DEPRESSION_DEG:
            raise AnchorError(f"{where}: pixel {dep:.1f} deg below the horizon (road "
                              f"{cam.height_m / math.tan(math.radians(dep)):.0f} m away): too "
                              f"flat to place (need >= {MIN_DEPRESSION_DEG:g} deg; pick a nearer "
                              "point)")
        g = cam.pixel_to_ground(uv)[0, :2]
        h = 0.5
        du = (cam.pixel_to_ground(uv + [h, 0])[0, :2] - cam.pixel_to_ground(uv - [h, 0])[0, :2]) / (2 * h)
        dv = (cam.pixel_to_ground(uv + [0, h])[0, :2] - cam.pixel_to_ground(uv - [0, h])[0, :2]) / (2 * h)
        P.append(g)
        J.append(np.c_[du, dv])
    P = np.asarray(P)
    D = np.hypot(*(P[:, None, :] - P[None, :, :]).transpose(2, 0, 1))
    if D.max() < MIN_SPREAD_M:
        raise AnchorError(f"{FLAG}: the points are at most {D.max():.1f} m apart on the road; "
                          f"need >= {MIN_SPREAD_M:g} m (farther apart = a better bearing)")
    return P, np.asarray(J)


# ------------------------------------------------------------------------------------ fit
def rb(a: float) -> np.ndarray:
    """Clockwise rotation by ``a`` rad: takes north (0, 1) to bearing a (sin a, cos a)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s], [-s, c]])


def _drb(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[-s, c], [-c, -s]])


@dataclass
class _Fit:
    x: np.ndarray  # bearing rad, T east, T north, log scale
    cov: np.ndarray  # 4x4 (zeros for a fixed scale)
    chi2: float
    dof: int
    Sigma: np.ndarray  # (N,2,2) each point's covariance at the solution


def _fit(d: np.ndarray, J: np.ndarray, q: np.ndarray, sigma_px: float, sigma_map: float,
         scale: str, sigma_s: float) -> _Fit:
    """Weighted fit of q ~ T + s Rb(a) d. ``scale``: 'free', 'prior' (log s ~ N(0, sigma_s)),
    or 'fixed' (s = 1)."""
    from scipy.optimize import least_squares

    n = len(d)
    dc, qc = d - d.mean(0), q - q.mean(0)
    U, _, Vt = np.linalg.svd(dc.T @ qc)
    R = (U @ Vt).T
    if np.linalg.det(R) < 0:
        Vt[-1] *= -1
        R = (U @ Vt).T
    a0 = math.atan2(R[0, 1], R[0, 0])
    x = np.r_[a0, q.mean(0) - R @ d.mean(0), 0.0]
    free = scale != "fixed"

    def sigmas(x):
        A = math.exp(x[3]) * rb(x[0])
        return sigma_map ** 2 * np.eye(2) + sigma_px ** 2 * np.einsum(
            "ij,njk,nlk,ml->nim", A, J, J, A)

    for _ in range(2):  # the click errors turn with the bearing: re-weight and refit
        Sig = sigmas(x)
        Linv = np.linalg.inv(np.linalg.cholesky(Sig))  # whitening: Linv @ r

        def resid(p, Linv=Linv):
            xx = np.r_[p, 0.0] if not free else p
            m = xx[1:3] + math.exp(xx[3]) * d @ rb(xx[0]).T
            r = np.einsum("nij,nj->ni", Linv, q - m).ravel()
            if scale == "prior":
                r = np.r_[r, xx[3] / sigma_s]
            return r

        sol = least_squares(resid, x if free else x[:3], method="lm", xtol=1e-12, ftol=1e-12)
        x = np.r_[sol.x, 0.0] if not free else sol.x
    Jw = sol.jac
    k = len(sol.x)
    cov = np.zeros((4, 4))
    cov[:k, :k] = np.linalg.pinv(Jw.T @ Jw)
    nobs = 2 * n + (1 if scale == "prior" else 0)
    return _Fit(x, cov, float(np.sum(sol.fun ** 2)), nobs - k, sigmas(x))


def _predict(f: _Fit, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Model positions of d (N,2) and their covariance from the fit's (N,2,2)."""
    a, s = f.x[0], math.exp(f.x[3])
    m = f.x[1:3] + s * d @ rb(a).T
    Jm = np.zeros((len(d), 2, 4))
    Jm[:, :, 0] = s * d @ _drb(a).T
    Jm[:, :, 1:3] = np.eye(2)
    Jm[:, :, 3] = s * d @ rb(a).T
    return m, np.einsum("nij,jk,nlk->nil", Jm, f.cov, Jm)


@dataclass
class PointRow:
    label: str
    u: float
    v: float
    lat: float
    lon: float
    range_m: float  # from the pole foot, on the road
    map_en: tuple[float, float]  # the map point, ENU m from the fitted pole foot
    cal_en: tuple[float, float]  # where the written config puts the pixel
    resid_m: float
    sigma_m: float  # the point's own expected error (RMS of its 1-sigma ellipse)
    loo_sigma: float  # leave-one-out studentised residual (nan with 2 points)


@dataclass
class Anchor:
    lat: float  # the pole foot
    lon: float
    bearing_deg: float  # clockwise rotation of the config frame onto true north
    sigma_bearing_deg: float
    sigma_anchor_en_m: tuple[float, float]  # 1 sigma east, north of the pole foot
    sigma_anchor_m: float  # RMS of the 1-sigma ellipse (sqrt(trace / 2))
    scale_applied: float  # 1 unless rescale
    scale_points: float  # what the points imply (free fit)
    scale_points_sigma: float
    height_sigma_frac: float  # the calibration's, used in the check
    height_m: float  # the config's
    rescale: bool
    sigma_px: float
    sigma_map_m: float
    chi2: float
    dof: int
    points: list[PointRow] = field(default_factory=list)
    sigma_at_range: dict[float, float] = field(default_factory=dict)  # anchor+bearing only
    warnings: list[str] = field(default_factory=list)

    @property
    def scale_z(self) -> float:
        return (self.scale_points - 1.0) / math.hypot(self.scale_points_sigma, self.height_sigma_frac)


def fit_anchor(points: list[MapPoint], cam: FisheyeCamera, *, sigma_px: float = DEFAULT_SIGMA_PX,
               sigma_map_m: float = DEFAULT_SIGMA_MAP_M, height_sigma: float = DEFAULT_HEIGHT_SIGMA,
               rescale: bool = False, altitude_m: float = 0.0, disc: Disc | None = None) -> Anchor:
    """The anchor (pole foot lat/lon) and bearing of ``cam`` (its config frame) from the points;
    AnchorError for points that cannot be placed or that disagree."""
    from scipy.stats import chi2

    from ..geometry.geo import LocalFrame

    if not (sigma_px > 0 or sigma_map_m > 0):
        raise AnchorError("--pixel-sigma and --map-sigma cannot both be 0")
    P, J = road_points(points, cam, disc)
    foot = cam.pole_foot
    d = P - foot
    n = len(points)
    lat = np.array([p.lat for p in points])
    lon = np.array([p.lon for p in points])
    s_h = max(float(height_sigma), 1e-6)

    # a local map frame at the points' middle, then again at the fitted pole foot: north is
    # the pole's (meridians converge ~1e-4 deg over tens of metres)
    origin = (float(np.mean(lat)), float(np.mean(lon)))
    for k in range(2):
        frame = LocalFrame(origin[0], origin[1], altitude_m)
        e, nn, _u = frame.to_enu(lat, lon)
        q = np.c_[e, nn]
        if np.max(np.hypot(*(q - q.mean(0)).T)) > 5000:
            raise AnchorError(f"{FLAG}: the map points are kilometres apart: one is not near this "
                              "camera (check the LAT,LON order and digits)")
        free = _fit(d, J, q, sigma_px, sigma_map_m, "free", s_h) if k or rescale else None
        main = free if rescale else _fit(d, J, q, sigma_px, sigma_map_m, "prior", s_h)
        la, lo, _h = frame.to_wgs84(float(main.x[1]), float(main.x[2]), 0.0)
        origin = (float(la), float(lo))

    labels = [p.label(i) for i, p in enumerate(points)]
    s_free = math.exp(free.x[3])
    s_free_sig = s_free * math.sqrt(max(free.cov[3, 3], 0.0))
    loo = np.full(n, np.nan)
    if n >= 3:  # who disagrees: each point against the fit of the others
        for i in range(n):
            keep = np.arange(n) != i
            fi = _fit(d[keep], J[keep], q[keep], sigma_px, sigma_map_m,
                      "free" if rescale or n > 3 else "prior", s_h)
            m, C = _predict(fi, d[i:i + 1])
            r = q[i] - m[0]
            Sig_i = _fit_sigma_point(fi, J[i], sigma_px, sigma_map_m) + C[0]
            loo[i] = math.sqrt(float(r @ np.linalg.solve(Sig_i, r)))
    # 1: the shape (free scale) must fit within the errors
    if free.dof > 0 and free.chi2 > chi2.ppf(P_REFUSE, free.dof):
        w = int(np.nanargmax(loo))
        raise AnchorError(
            f"{labels[w]}: the points disagree beyond their errors (chi2 {free.chi2:.1f} on "
            f"{free.dof} dof, p < {1 - P_REFUSE:g}; worst point: {loo[w]:.1f} sigma off the "
            f"others at {sigma_px:g} px and {sigma_map_m:g} m map error); check its pixel and "
            "lat/lon, or drop it")
    an = Anchor(origin[0], origin[1], math.degrees(main.x[0]) % 360.0,
                math.degrees(math.sqrt(max(main.cov[0, 0], 0.0))),
                (math.sqrt(max(main.cov[1, 1], 0.0)), math.sqrt(max(main.cov[2, 2], 0.0))),
                math.sqrt(max((main.cov[1, 1] + main.cov[2, 2]) / 2, 0.0)),
                s_free if rescale else 1.0, s_free, s_free_sig, float(height_sigma),
                cam.height_m, rescale, sigma_px, sigma_map_m, main.chi2, main.dof)
    # 2: the spacing against the calibration's scale (the height)
    z = an.scale_z
    implied = cam.height_m * s_free
    msg = (f"the points' spacing implies a height of {implied:.2f} m (scale {s_free:.3f} +- "
           f"{s_free_sig:.3f}) against the calibration's {cam.height_m:.2f} m +- "
           f"{100 * height_sigma:.1f} % ({z:+.1f} sigma)")
    if not rescale and abs(z) > math.sqrt(chi2.ppf(P_REFUSE, 1)):
        raise AnchorError(f"{FLAG}: {msg}: a point is wrong or the height is; check the points "
                          "(a third one tells which), or pass --rescale to take the points' scale")
    if not rescale and abs(z) > SCALE_WARN_SIGMA:
        an.warnings.append(msg + "; the height may be off (--rescale takes the points' scale)")
    if rescale and free.dof == 0:
        an.warnings.append(f"--rescale with {n} points: nothing is left to check them against "
                           "(a third point would)")
    if n == 2 and not rescale:
        an.warnings.append("two points: their bearing and spacing are checked only against the "
                           "calibration's height; a third point would check the points themselves")

    # the rows: where the written config puts each pixel vs the map (frame at the pole foot)
    frame = LocalFrame(an.lat, an.lon, altitude_m)
    e, nn, _u = frame.to_enu(lat, lon)
    q = np.c_[e, nn]
    cal = an.scale_applied * d @ rb(main.x[0]).T
    for i, p in enumerate(points):
        Sig = main.Sigma[i]
        an.points.append(PointRow(labels[i], p.u, p.v, p.lat, p.lon, float(np.hypot(*d[i])),
                                  (float(q[i, 0]), float(q[i, 1])), (float(cal[i, 0]), float(cal[i, 1])),
                                  float(np.hypot(*(q[i] - cal[i]))), math.sqrt(np.trace(Sig) / 2),
                                  float(loo[i])))
    # what the anchor's own uncertainty does to a road point at each range
    C = main.cov[:3, :3]
    th = np.linspace(0, 2 * math.pi, 36, endpoint=False)
    for r in (10.0, 30.0, 50.0):
        tot = 0.0
        for t in th:
            Jm = np.zeros((2, 3))
            Jm[:, 0] = r * _drb(main.x[0]) @ np.array([math.cos(t), math.sin(t)])
            Jm[:, 1:3] = np.eye(2)
            tot += float(np.trace(Jm @ C @ Jm.T))
        an.sigma_at_range[r] = math.sqrt(tot / len(th) / 2)
    return an


def _fit_sigma_point(f: _Fit, J: np.ndarray, sigma_px: float, sigma_map: float) -> np.ndarray:
    A = math.exp(f.x[3]) * rb(f.x[0])
    return sigma_map ** 2 * np.eye(2) + sigma_px ** 2 * A @ J @ J.T @ A.T


def anchored_camera(cam: FisheyeCamera, an: Anchor) -> FisheyeCamera:
    """``cam`` in the anchored frame: origin at its pole foot (``an.lat, an.lon``), true north,
    height times the applied scale."""
    from ..geometry.camera import FisheyeCamera

    Q = np.eye(3)
    Q[:2, :2] = rb(math.radians(an.bearing_deg))
    R = cam.R @ Q.T
    C = np.array([0.0, 0.0, an.scale_applied * cam.height_m])
    return FisheyeCamera(cam.K, cam.D, R, -R @ C, cam.width, cam.height)


# ------------------------------------------------------------------------------------ text
def how_text(an: Anchor) -> str:
    return (f"fitted to {len(an.points)} --map-point road points, 1 sigma: bearing +-"
            f"{an.sigma_bearing_deg:.2f} deg, pole foot +-{an.sigma_anchor_m:.2f} m")


def summary_lines(an: Anchor) -> list[str]:
    """The fit, one fact a line (printed and written as comments)."""
    out = [
        f"geo anchor from {len(an.points)} map points (errors assumed: {an.sigma_px:g} px click, "
        f"{an.sigma_map_m:g} m map; 1 sigma): pole foot {an.lat:.7f}, {an.lon:.7f} +- "
        f"{an.sigma_anchor_m:.2f} m (E {an.sigma_anchor_en_m[0]:.2f}, N {an.sigma_anchor_en_m[1]:.2f})",
        f"north: bearing {an.bearing_deg:.2f} deg +- {an.sigma_bearing_deg:.2f} (the config "
        "frame turned clockwise onto true north)",
        "anchor + north alone -> a road point at " + ", ".join(
            f"{r:.0f} m: +-{v:.2f} m" for r, v in an.sigma_at_range.items()),
        f"scale check: the points imply {an.scale_points:.3f} +- {an.scale_points_sigma:.3f} x "
        f"the calibration's (height {an.height_m * an.scale_points:.2f} m vs {an.height_m:.2f} m "
        f"+- {100 * an.height_sigma_frac:.1f} %, {an.scale_z:+.1f} sigma); "
        + (f"applied (--rescale): height {an.height_m * an.scale_applied:.2f} m" if an.rescale
           else "not applied"),
        f"residuals (map point - where the written config puts its pixel): RMS "
        f"{math.sqrt(np.mean([p.resid_m ** 2 for p in an.points])):.2f} m, worst "
        f"{max(p.resid_m for p in an.points):.2f} m",
    ]
    return out


def point_table(an: Anchor) -> list[str]:
    hdr = (f"{'point':<6} {'u':>7} {'v':>7} {'latitude':>12} {'longitude':>13} {'range_m':>7} "
           f"{'map_E':>7} {'map_N':>7} {'cfg_E':>7} {'cfg_N':>7} {'resid_m':>7} {'sigma_m':>7} "
           f"{'loo_sig':>7}")
    rows = [hdr, "-" * len(hdr)]
    for i, p in enumerate(an.points):
        rows.append(f"#{i + 1:<5} {p.u:7.1f} {p.v:7.1f} {p.lat:12.7f} {p.lon:13.7f} "
                    f"{p.range_m:7.1f} {p.map_en[0]:7.2f} {p.map_en[1]:7.2f} {p.cal_en[0]:7.2f} "
                    f"{p.cal_en[1]:7.2f} {p.resid_m:7.2f} {p.sigma_m:7.2f} "
                    + ("    n/a" if not math.isfinite(p.loo_sigma) else f"{p.loo_sigma:7.2f}"))
    return rows


def as_json(an: Anchor) -> dict:
    import dataclasses

    d = dataclasses.asdict(an)
    d["sigma_at_range"] = {str(int(k)): v for k, v in an.sigma_at_range.items()}
    return d


def enu_geometry(cfg) -> list[str]:
    """Config keys holding road-plane (ENU) geometry or bearings of the old frame, which moving
    the frame would silently misplace."""
    keys = []
    if cfg.roi.polygons_enu:
        keys.append("roi.polygons_enu")
    if getattr(cfg, "zones", None):
        keys.append("zones")
    if getattr(cfg, "approaches", None):
        keys.append("approaches")
    if cfg.interpret.lanes:
        keys.append("interpret.lanes")
    return keys


_OLD = ("# geo anchor:", "# north:", "# warning: no --pole", "# warning: no --bearing",
        "# warning: the --map-point anchor was refused",
        "# anchor:", "#   anchor:")


def retext_header(text: str, lines: list[str]) -> str:
    """``text`` with its leading comment block's anchor lines (``geo anchor:``, ``north:``, the
    no --pole/--bearing warnings, an earlier ``anchor:`` block) replaced by ``lines``."""
    src = text.splitlines(keepends=True)
    nl = "\r\n" if "\r\n" in text else "\n"
    head = 0
    while head < len(src) and src[head].lstrip().startswith("#"):
        head += 1
    kept = [ln for ln in src[:head] if not ln.lstrip().startswith(_OLD)]
    new = [f"# anchor: {x}{nl}" for x in lines]
    return "".join(kept + new + src[head:])
