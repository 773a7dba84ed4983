"""The site's zones and approaches as road-plane geometry, built once from the config.

Why a layout object: presence, queues and counts all need the same polygons, the approaches'
directions and the lanes' stop bars; image-pixel zones are converted here (with the camera),
so everything downstream works in metres only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import Config, ConfigError
from .geometry import Polygon, bearing_deg, turn


@dataclass
class Approach:
    name: str
    entry: Polygon
    exit: Polygon
    bearing_in: float  # travel direction into the intersection (deg clockwise from north)
    bearing_out: float  # travel direction leaving by this approach
    box_r: float = 0.0  # distance from the centre to the nearest edge of entry and exit: a
    #                     vehicle closer than this to the centre is in the intersection


@dataclass
class Zone:
    name: str
    kind: str  # presence | stopbar | count
    poly: Polygon
    approach: str
    lane: int


@dataclass
class Lane:
    """A stop-bar zone seen along its approach: the queue is followed back from ``origin``."""

    zone: str
    approach: str
    lane: int
    origin: np.ndarray  # a point on the stop line (the zone's downstream edge)
    u: np.ndarray  # unit vector of travel (towards the intersection)
    n: np.ndarray  # unit vector to the right of travel
    lat: tuple[float, float]  # the zone's extent across the lane (along n)


def _axis_bearing(poly: Polygon, towards: np.ndarray) -> float:
    """The direction of travel along a road polygon: its long axis (an entry or exit drawn
    along its lanes), oriented towards ``towards``; for a squat polygon, the bearing from its
    centroid towards ``towards``."""
    p = _dense_pts(poly.pts)
    cov = np.cov((p - p.mean(axis=0)).T)
    w, v = np.linalg.eigh(cov)
    if w[1] < 2.0 * max(w[0], 1e-9):
        return bearing_deg(poly.centroid, towards)
    a = v[:, 1]
    if a @ (towards - poly.centroid) < 0:
        a = -a
    return bearing_deg(np.zeros(2), a)


def _dense_pts(pts: np.ndarray, n: int = 20) -> np.ndarray:
    """Points along the outline (the vertex cloud alone weights corners, not the shape)."""
    out = [a + (b - a) * (np.arange(n)[:, None] / n) for a, b in zip(pts, np.roll(pts, -1, 0))]
    return np.concatenate(out)


def _unit(deg: float) -> np.ndarray:
    r = math.radians(deg)
    return np.array([math.sin(r), math.cos(r)])


class Layout:
    def __init__(self, approaches: list[Approach], zones: list[Zone]) -> None:
        self.approaches = approaches
        self.by_name = {a.name: a for a in approaches}
        self.zones = zones
        self.box_centre = self.centre()
        self.lanes: list[Lane] = []
        for z in zones:
            ap = self.by_name.get(z.approach)
            if z.kind != "stopbar" or ap is None:
                continue
            u = _unit(ap.bearing_in)
            n = np.array([u[1], -u[0]])
            p = z.poly.pts
            lon, lat = p @ u, p @ n
            origin = u * lon.max() + n * float(np.mean([lat.min(), lat.max()]))
            lat0 = origin @ n
            self.lanes.append(Lane(z.name, z.approach, z.lane, origin, u, n,
                                   (float(lat.min() - lat0), float(lat.max() - lat0))))

    def movement(self, frm: str, to: str) -> str:
        """left / through / right / uturn of an entry -> exit pair."""
        if frm == to:
            return "uturn"
        return turn(self.by_name[frm].bearing_in, self.by_name[to].bearing_out)

    def movements(self) -> list[str]:
        """Every "<from>-><to>" pair, in config order (CSV columns)."""
        return [f"{a.name}->{b.name}" for a in self.approaches for b in self.approaches]

    def centre(self) -> np.ndarray:
        if not self.approaches:
            return np.zeros(2)
        return np.mean([a.entry.centroid for a in self.approaches], axis=0)

    @classmethod
    def from_config(cls, cfg: Config) -> "Layout":
        entries = [np.asarray(a.entry, float) for a in cfg.approaches]
        exits = [np.asarray(a.exit, float) for a in cfg.approaches]
        polys_in = [Polygon(e) for e in entries]
        polys_out = [Polygon(e) for e in exits]
        centre = (np.mean([p.centroid for p in polys_in + polys_out], axis=0)
                  if cfg.approaches else np.zeros(2))
        aps = []
        for a, pin, pout in zip(cfg.approaches, polys_in, polys_out):
            b_in = a.bearing_deg if a.bearing_deg >= 0 else _axis_bearing(pin, centre)
            b_out = (_axis_bearing(pout, centre) + 180.0) % 360.0
            edge = np.concatenate([_dense_pts(pin.pts), _dense_pts(pout.pts)])
            box_r = float(np.hypot(*(edge - centre).T).min())
            aps.append(Approach(a.name, pin, pout, b_in, b_out, box_r))
        cam = None
        zones = []
        for i, z in enumerate(cfg.zones):
            if z.polygon:
                pts = np.asarray(z.polygon, float)
            else:
                if cam is None:
                    from ..geometry.camera import FisheyeCamera

                    cam = FisheyeCamera.from_config(cfg.camera)
                pts = cam.pixel_to_ground(np.asarray(z.polygon_px, float))[:, :2]
                foot = cam.pole_foot[:2]
                for j, q in enumerate(pts):
                    r = float(np.hypot(*(q - foot))) if np.isfinite(q).all() else math.inf
                    if r > cfg.roi.max_range_m:
                        raise ConfigError(f"zones[{i}].polygon_px[{j}]", (
                            f"pixel {z.polygon_px[j]} sees the road {r:.0f} m from the pole "
                            f"foot, outside the scored disc (roi.max_range_m = "
                            f"{cfg.roi.max_range_m:g})" if math.isfinite(r) else
                            f"pixel {z.polygon_px[j]} does not see the road (above the "
                            "horizon or outside the lens)"))
            zones.append(Zone(z.name, z.kind, Polygon(pts), z.approach, z.lane))
        lay = cls(aps, zones)
        lay.box_centre = centre
        return lay
