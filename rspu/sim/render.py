"""Renderer: the traffic state seen through the pipeline's own FisheyeCamera.

Speed comes from doing the expensive geometry once: the road is a top-down ENU texture, turned
into the camera image by one mip-mapped ``cv2.remap`` through ``camera.ground_map`` at start-up.
Per frame only polygons are projected (``world_to_pixel`` on a few thousand points, edges
subdivided because the fisheye bends straight lines) and filled: sun shadows into a shadow mask,
vehicle faces into the frame and an id buffer (painter's order, far first), trees last; then one
multiplicative light field (clouds, dusk ramp, vignetting, shadows off the vehicles) and sensor
noise. The id buffer gives exact ground-truth masks and visible pixel counts after occlusion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..geometry.camera import FisheyeCamera
from .looks import BOX, CROP, MODEL, ModelFrame, VehicleLooks
from .presets import Preset
from .scene import CLASSES, Geometry, box_corners
from .vehicles import VARIANTS

SCORED_RANGE_M = 60.0
SKY = np.array([228, 212, 196], np.float32)  # BGR
HAZE = np.array([176, 172, 168], np.float32)


# ---------------------------------------------------------------------------------- camera
def camera_pose(p: Preset) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """K, D, rvec, tvec for the preset: R = R_tilt @ R_down @ R_yaw, camera centre (0, 0, H)."""
    K = np.array([[p.fx, 0.0, (p.width - 1) / 2], [0.0, p.fx, (p.height - 1) / 2],
                  [0.0, 0.0, 1.0]])
    D = np.array(p.D, dtype=np.float64)
    r_yaw, _ = cv2.Rodrigues(np.array([0.0, 0.0, math.radians(p.yaw_deg)]))
    r_down, _ = cv2.Rodrigues(np.array([math.pi, 0.0, 0.0]))
    az = math.radians(p.tilt_azimuth_deg)
    tilt = math.radians(p.tilt_deg)
    r_tilt, _ = cv2.Rodrigues(np.array([tilt * math.cos(az), tilt * math.sin(az), 0.0]))
    R = r_tilt @ r_down @ r_yaw
    rvec = cv2.Rodrigues(R)[0].reshape(3)
    R2, _ = cv2.Rodrigues(rvec)  # the camera is defined by rvec: use exactly its rotation
    tvec = -R2 @ np.array([0.0, 0.0, p.height_m])
    return K, D, rvec, tvec


def make_camera(p: Preset) -> FisheyeCamera:
    K, D, rvec, tvec = camera_pose(p)
    return FisheyeCamera.from_pose(K, D, rvec, tvec, p.width, p.height)


def sun_vector(p: Preset) -> np.ndarray:
    """Unit ENU vector pointing at the sun."""
    az, el = math.radians(p.sun_azimuth_deg), math.radians(p.sun_elevation_deg)
    return np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])


def camera_theta(cam: FisheyeCamera) -> np.ndarray:
    """(H, W) angle of each pixel's ray from the optical axis (radians)."""
    vv, uu = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    ray = cam.pixel_to_ray(np.stack([uu.ravel(), vv.ravel()], 1))
    return np.arccos(np.clip(ray[:, 2], -1, 1)).reshape(cam.height, cam.width)


# ---------------------------------------------------------------------------------- texture
class RoadTexture:
    """Top-down ENU image of the intersection (pole foot at the centre), ``res`` m per pixel."""

    def __init__(self, geo: Geometry, rng: np.random.Generator, res: float = 0.075,
                 half: float = 120.0, asphalt: tuple[float, float, float] = (93, 95, 97),
                 grass: tuple[float, float, float] = (62, 118, 96),
                 detail: np.ndarray | None = None) -> None:
        """``asphalt`` / ``grass``: base colours (BGR); ``detail``: a zero-mean texture tile
        (float32, H x W x 3) of real asphalt added over the carriageway."""
        self.geo, self.res, self.half = geo, res, half
        self.asphalt, self.grass, self.detail = asphalt, grass, detail
        n = int(round(2 * half / res))
        self.n = n
        self.img = self._draw(rng)

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([(xy[..., 0] + self.half) / self.res - 0.5,
                         (self.half - xy[..., 1]) / self.res - 0.5], axis=-1)

    def _noise(self, rng, cells: int, amp: float) -> np.ndarray:
        """Smooth noise field (n, n) float32: white noise on a coarse grid, bicubic upscaled."""
        z = rng.normal(0, 1, (cells, cells)).astype(np.float32)
        return cv2.resize(z, (self.n, self.n), interpolation=cv2.INTER_CUBIC) * amp

    def _draw(self, rng: np.random.Generator) -> np.ndarray:
        g, n = self.geo, self.n
        W, L = g.half_width, g.road_len
        img = np.empty((n, n, 3), np.float32)
        grass = np.array(self.grass, np.float32)
        img[:] = grass
        img += self._noise(rng, 60, 12.0)[..., None] * np.array([0.6, 1.0, 0.8], np.float32)

        def poly(ap_or_none, pts_local, colour, target=None):
            target = img if target is None else target
            pts = np.asarray(pts_local, float)
            w = g.to_world(ap_or_none, pts) if ap_or_none else pts + np.array(g.centre)
            px = np.round(self.to_px(w) * 16).astype(np.int32)
            cv2.fillPoly(target, [px], colour, lineType=cv2.LINE_AA, shift=4)

        def rect(ap, x0, x1, y0, y1, colour, target=None):
            poly(ap, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)], colour, target)

        mask_road = np.zeros((n, n), np.float32)
        mask_walk = np.zeros((n, n), np.float32)
        sw = 3.5
        for ap in ("S", "W"):  # roads as two crossing strips (rotations cover all four arms)
            rect(ap, -W - sw, W + sw, -L - 10, L + 10, 1.0, mask_walk)
            rect(ap, -W, W, -L - 10, L + 10, 1.0, mask_road)
        walk = np.array([168, 170, 171], np.float32) + self._noise(rng, 300, 6)[..., None]
        asph = np.array(self.asphalt, np.float32)
        asph_img = asph + self._noise(rng, 40, 6)[..., None] + self._noise(rng, 400, 3)[..., None]
        if self.detail is not None:
            asph_img += tile_detail(self.detail, n, rng)
        mw, mr = mask_walk[..., None], mask_road[..., None]
        img = img * (1 - mw) + walk * mw
        img = img * (1 - mr) + asph_img * mr
        del walk, asph_img
        white = (228, 230, 230)
        yellow = (60, 190, 220)
        cw0, cw1 = g.crosswalk
        stop = g.stop_line
        for ap in ("S", "W", "N", "E"):
            # kerb line on both sides of the arm
            for sgn in (-1, 1):
                rect(ap, sgn * W - 0.12, sgn * W + 0.12, -L - 10, -W, (190, 192, 193))
            # double yellow centre line up to the crosswalk
            for x in (-0.2, 0.1):
                rect(ap, x, x + 0.1, -L - 10, -cw1 - 0.3, yellow)
            # edge lines
            rect(ap, W - 0.45, W - 0.3, -L - 10, -cw1 - 0.3, white)
            rect(ap, -W + 0.3, -W + 0.45, -L - 10, -cw1 - 0.3, white)
            # lane dividers: dashed, solid for the last 20 m before the stop line
            for k in range(1, g.lanes):
                for sgn in (1, -1):
                    x = sgn * (0.25 + k * 3.5)
                    y = -L - 10.0
                    end = -stop - 20 if sgn > 0 else -cw1 - 1
                    while y < end:
                        rect(ap, x - 0.075, x + 0.075, y, min(y + 3.0, end), white)
                        y += 9.0
                    if sgn > 0:
                        rect(ap, x - 0.075, x + 0.075, -stop - 20, -stop, white)
            # stop line across the approach lanes
            rect(ap, 0.25, W - 0.3, -stop - 0.25, -stop + 0.25, white)
            # zebra crosswalk
            x = -W + 0.5
            while x + 0.5 < W - 0.3:
                rect(ap, x, x + 0.5, -cw1, -cw0, white)
                x += 1.1
            # straight arrows in the middle of each approach lane
            for k in range(g.lanes):
                a = g.lane_offset(k)
                y0 = -stop - 9.0
                arrow = [(a - 0.12, y0), (a + 0.12, y0), (a + 0.12, y0 + 3.2), (a + 0.45, y0 + 3.2),
                         (a, y0 + 5.0), (a - 0.45, y0 + 3.2), (a - 0.12, y0 + 3.2)]
                poly(ap, arrow, white)
        # oil stains where vehicles wait, patches and manholes
        for _ in range(60):
            ap = ("S", "W", "N", "E")[int(rng.integers(4))]
            k = int(rng.integers(g.lanes))
            yy = -stop - rng.uniform(1, 60)
            cxy = g.to_world(ap, np.array([[g.lane_offset(k) + rng.normal(0, 0.3), yy]]))[0]
            c = self.to_px(cxy)
            ax = (int(rng.uniform(0.3, 0.8) / self.res), int(rng.uniform(0.2, 0.5) / self.res))
            dark = float(rng.uniform(10, 22))
            cv2.ellipse(img, (int(c[0]), int(c[1])), ax, float(rng.uniform(0, 180)), 0, 360,
                        tuple(float(v) for v in asph - dark), -1, cv2.LINE_AA)
        for _ in range(14):
            ap = ("S", "W", "N", "E")[int(rng.integers(4))]
            loc = np.array([[rng.uniform(-W + 1, W - 1), -rng.uniform(cw1 + 2, L)]])
            cxy = g.to_world(ap, loc)[0]
            c = self.to_px(cxy)
            shade = float(rng.uniform(-14, 10))
            if rng.random() < 0.5:
                cv2.circle(img, (int(c[0]), int(c[1])), int(0.35 / self.res),
                           (70, 72, 74), -1, cv2.LINE_AA)
            else:
                sz = rng.uniform(1, 4, 2) / self.res
                cv2.rectangle(img, (int(c[0]), int(c[1])), (int(c[0] + sz[0]), int(c[1] + sz[1])),
                              tuple(float(v) for v in asph + shade), -1)
        grain = rng.normal(0, 4.0, (n, n)).astype(np.float32)
        img += grain[..., None]
        return np.clip(img, 0, 255).astype(np.uint8)


def tile_detail(detail: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, n, 3) float32: the detail tile repeated over the texture, each copy turned by a
    random multiple of 90 degrees and mirrored at random, so no seam lines up."""
    th, tw = detail.shape[:2]
    s = min(th, tw)
    out = np.empty((n, n, 3), np.float32)
    for y in range(0, n, s):
        for x in range(0, n, s):
            t = np.rot90(detail[:s, :s], int(rng.integers(4)))
            if rng.random() < 0.5:
                t = t[:, ::-1]
            h, w = min(s, n - y), min(s, n - x)
            out[y:y + h, x:x + w] = t[:h, :w]
    return out


# ---------------------------------------------------------------------------------- vehicles
def _face_loop(c0, c1, c2, c3, k: int) -> np.ndarray:
    """Closed quad (4 corners) with each edge subdivided into k points: (4k, 3)."""
    cs = [np.asarray(c, float) for c in (c0, c1, c2, c3)]
    t = np.linspace(0, 1, k, endpoint=False)[:, None]
    return np.concatenate([cs[i] * (1 - t) + cs[(i + 1) % 4] * t for i in range(4)])


# unit box: x forward [-.5, .5], y left [-.5, .5], z up [0, 1]
_FACES = {  # name: (corners, outward normal)
    "front": ([(.5, .5, 0), (.5, -.5, 0), (.5, -.5, 1), (.5, .5, 1)], (1, 0, 0)),
    "rear": ([(-.5, -.5, 0), (-.5, .5, 0), (-.5, .5, 1), (-.5, -.5, 1)], (-1, 0, 0)),
    "left": ([(-.5, .5, 0), (.5, .5, 0), (.5, .5, 1), (-.5, .5, 1)], (0, 1, 0)),
    "right": ([(.5, -.5, 0), (-.5, -.5, 0), (-.5, -.5, 1), (.5, -.5, 1)], (0, -1, 0)),
    "top": ([(-.5, -.5, 1), (.5, -.5, 1), (.5, .5, 1), (-.5, .5, 1)], (0, 0, 1)),
}
FACE_NAMES = list(_FACES)


def _decals(cls: str) -> list[tuple[str, list, str]]:
    """(face, unit-box quad, kind) overlays: glass bands, roof fittings."""
    def top(x0, x1, y0=-0.42, y1=0.42, kind="glass"):
        return ("top", [(x0, y0, 1), (x1, y0, 1), (x1, y1, 1), (x0, y1, 1)], kind)

    def side(x0, x1, z0, z1):
        return [("left", [(x0, .5, z0), (x1, .5, z0), (x1, .5, z1), (x0, .5, z1)], "glass"),
                ("right", [(x1, -.5, z0), (x0, -.5, z0), (x0, -.5, z1), (x1, -.5, z1)], "glass")]

    def front(z0, z1, y=0.44):
        return ("front", [(.5, y, z0), (.5, -y, z0), (.5, -y, z1), (.5, y, z1)], "glass")

    def rear(z0, z1, y=0.42):
        return ("rear", [(-.5, -y, z0), (-.5, y, z0), (-.5, y, z1), (-.5, -y, z1)], "glass")

    if cls == "car":
        return [top(0.08, 0.27), top(-0.37, -0.25), *side(-0.3, 0.22, 0.62, 0.92),
                front(0.66, 0.95), rear(0.66, 0.93)]
    if cls == "van":
        return [top(0.34, 0.46), *side(0.08, 0.44, 0.58, 0.86), front(0.55, 0.92)]
    if cls == "truck":
        return [top(0.36, 0.40, -0.5, 0.5, "gap"), *side(0.40, 0.48, 0.52, 0.8),
                front(0.5, 0.82), top(-0.46, 0.34, -0.4, 0.4, "roofbox")]
    return [*side(-0.46, 0.46, 0.45, 0.86), front(0.32, 0.9), rear(0.6, 0.85),
            top(-0.1, 0.12, -0.3, 0.3, "roofbox"), top(-0.4, -0.28, -0.25, 0.25, "roofbox")]


@dataclass
class _ClassGeom:
    pts: np.ndarray  # (M, 3) unit-box points of every face and decal loop, concatenated
    spans: list[tuple[int, int, str, str]]  # (start, end, face, kind); kind "" = the face itself
    spans_i: list | None = None  # same with face index and kind code


def _class_geom(cls: str, k: int = 8) -> _ClassGeom:
    loops, spans, at = [], [], 0
    for f in FACE_NAMES:
        lp = _face_loop(*_FACES[f][0], k)
        loops.append(lp)
        spans.append((at, at + len(lp), f, ""))
        at += len(lp)
    for f, quad, kind in _decals(cls):
        lp = _face_loop(*quad, 4)
        loops.append(lp)
        spans.append((at, at + len(lp), f, kind))
        at += len(lp)
    return _ClassGeom(np.concatenate(loops), spans)


_GEOMS = {c: _class_geom(c) for c in CLASSES}
_KINDS = {"": 0, "glass": 1, "gap": 2, "roofbox": 3}
for _g in _GEOMS.values():
    _g.spans_i = [(a, b, FACE_NAMES.index(f), _KINDS[k]) for a, b, f, k in _g.spans]
_NORMALS = np.array([_FACES[f][1] for f in FACE_NAMES], float)
_FCEN = np.array([np.mean(_FACES[f][0], axis=0) for f in FACE_NAMES], float)


# ---------------------------------------------------------------------------------- trees
@dataclass
class Tree:
    x: float
    y: float
    h: float  # canopy centre height
    r: float
    phase: np.ndarray  # harmonics phases
    amp: np.ndarray  # harmonic amplitudes
    freq: float
    sway: float


def place_trees(geo: Geometry, rng: np.random.Generator, n: int, sway: float) -> list[Tree]:
    """Trees and bushes on the verges, not on the carriageway, not right under the camera."""
    out: list[Tree] = []
    W = geo.half_width
    tries = 0
    while len(out) < n and tries < 5000:
        tries += 1
        if len(out) < n // 2:  # half of them near the pole, where they look big
            rad, ang = rng.uniform(13.0, 32.0), rng.uniform(0, 2 * np.pi)
            x, y = rad * math.cos(ang), rad * math.sin(ang)
        else:
            x, y = rng.uniform(-70, 70, 2)
        lx, ly = x - geo.centre[0], y - geo.centre[1]
        if min(abs(lx), abs(ly)) < W + 4.5:  # carriageway or sidewalk
            continue
        if math.hypot(x, y) < 13.0 or math.hypot(x, y) > 68:
            continue
        if any(math.hypot(x - t.x, y - t.y) < 5.0 for t in out):
            continue
        bush = rng.random() < 0.35
        h = float(rng.uniform(0.7, 1.3) if bush else rng.uniform(3.8, 6.5))
        r = float(rng.uniform(0.9, 1.6) if bush else rng.uniform(1.8, 3.2))
        out.append(Tree(float(x), float(y), h, r, rng.uniform(0, 2 * np.pi, 4),
                        rng.uniform(0.03, 0.09, 4), float(rng.uniform(0.25, 0.7)),
                        sway * (0.4 if bush else 1.0) * float(rng.uniform(0.6, 1.2))))
    return out


def tree_rings(tr: Tree, t: float, wind_dir: np.ndarray) -> list[np.ndarray]:
    """World polygons (3 stacked wobbly rings) forming the canopy silhouette at time t."""
    phi = np.linspace(0, 2 * np.pi, 28, endpoint=False)
    sw = tr.sway * math.sin(2 * math.pi * tr.freq * t + tr.phase[0])
    off = wind_dir * sw
    wob = np.ones_like(phi)
    for k in range(4):
        wob += tr.amp[k] * np.sin((k + 2) * phi + tr.phase[k] + 2 * math.pi * tr.freq * t * 0.7)
    rings = []
    for dz, rs, so in ((-0.6, 0.75, 0.4), (0.0, 1.0, 0.8), (0.5, 0.7, 1.0)):
        rr = tr.r * rs * wob
        z = max(0.2, tr.h + dz * tr.r)
        rings.append(np.stack([tr.x + off[0] * so + rr * np.cos(phi),
                               tr.y + off[1] * so + rr * np.sin(phi), np.full_like(phi, z)], 1))
    return rings


# ---------------------------------------------------------------------------------- renderer
@dataclass
class Projected:
    """One frame's vehicles after projection (see ``Renderer._project_vehicles``)."""

    offs: np.ndarray = field(default_factory=lambda: np.zeros(1, int))  # i: uv[offs[i]:offs[i+1]]
    uv: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # every face-loop point
    face_vis: np.ndarray = field(default_factory=lambda: np.zeros((0, 5), bool))  # (n, 5)
    body: np.ndarray = field(default_factory=lambda: np.zeros((0, 5, 3)))  # shaded paint per face
    glass: np.ndarray = field(default_factory=lambda: np.zeros((0, 5, 3)))  # shaded glass per face
    draw_order: list[int] = field(default_factory=list)  # vehicles in view, far first
    in_image: set[int] = field(default_factory=set)  # their ids
    kinds: np.ndarray | None = None  # look of each vehicle (None: all boxes)
    models: ModelFrame | None = None  # projected models of the non-box vehicles


class Renderer:
    """Draws frames for one preset/camera; ``render(snap, t)`` (see there)."""

    def __init__(self, p: Preset, cam: FisheyeCamera, geo: Geometry, rng: np.random.Generator,
                 duration_s: float, look_seed: int = 0, car_bank=None,
                 road_detail: np.ndarray | None = None) -> None:
        """``look_seed`` draws each vehicle's look (model variant, gloss, dirt, crop);
        ``car_bank`` (a :class:`.drone.CarBank`) gives crop-look cars their real photo;
        ``road_detail`` (:func:`.roadplate.asphalt_detail`) real asphalt texture."""
        self.p, self.cam, self.geo, self.duration = p, cam, geo, max(duration_s, 1e-6)
        self.looks = VehicleLooks(p, look_seed, car_bank)
        self.sun = sun_vector(p)
        H, Wd = cam.height, cam.width
        self.theta = camera_theta(cam)
        self.theta_max = math.radians(p.fov_deg / 2)
        self.circle = (self.theta <= self.theta_max)
        rng_m = cam.range_map
        self.roi = self.circle & (rng_m <= SCORED_RANGE_M)
        detail = None
        if road_detail is not None and p.road_detail > 0:
            detail = road_detail * np.float32(p.road_detail)
        self.tex = RoadTexture(geo, rng, asphalt=p.asphalt_bgr, grass=p.grass_bgr,
                               detail=detail)
        self.background = self._background()
        # multiplicative fields: vignetting (0 outside the image circle)
        vig = 1.0 - 0.22 * (self.theta / self.theta_max) ** 4
        self.vignette = np.where(self.circle, vig, 0.0).astype(np.float32)
        self._cloud_init(rng)
        self.trees = place_trees(geo, rng, p.trees, p.sway_amp_m)
        w = np.array(p.wind_mps, float)
        self.wind_dir = w / max(np.linalg.norm(w), 1e-9)
        self.tree_tex = self._tree_texture(rng)
        # noise bank (positive and negative parts, cropped at random offsets per frame)
        nb = rng.normal(0, 8.0, (H + 64, Wd + 64, 3))
        self._noise_unit = np.clip(np.rint(nb), -127, 127).astype(np.int16)  # sigma 8 units
        self.circle_u8 = self.circle.astype(np.uint8)
        self.roi255 = np.where(self.roi, 255, 0).astype(np.uint8)
        self.notroi85 = np.where(self.roi, 0, 85).astype(np.uint8)
        self._noise_rng = rng
        self._shadow_d = -self.sun[:2] / max(self.sun[2], 0.05)  # ground shift per metre height
        if self.looks.enabled:  # paint texture of model vehicles: dirt, orange peel, wear
            z1 = cv2.resize(rng.normal(0, 1, (H // 6, Wd // 6)).astype(np.float32), (Wd, H),
                            interpolation=cv2.INTER_CUBIC)
            z2 = rng.normal(0, 1, (H, Wd)).astype(np.float32)
            self._veh_tex = (0.045 * z1 + 0.03 * z2).astype(np.float32)

    @property
    def shadow_shift(self) -> np.ndarray:
        """How far (ENU x, y metres) a cast shadow reaches per metre of height."""
        return self._shadow_d

    # ---------------------------------------------------------------- static parts
    def _background(self) -> np.ndarray:
        """The empty road in the camera: mip-mapped remap of the texture, sky, haze, black."""
        cam, tex = self.cam, self.tex
        g = cam.ground_map
        ok = np.isfinite(g[..., 0])
        px = tex.to_px(np.where(ok[..., None], g, 0.0)).astype(np.float32)
        area = np.where(np.isfinite(cam.pixel_area_map), cam.pixel_area_map, 1e6)
        lev = np.log2(np.maximum(np.sqrt(area) / tex.res, 1.0)) * 0.85
        n_lev = 7
        lev = np.clip(lev, 0, n_lev - 1)
        acc = np.zeros(g.shape[:2] + (3,), np.float32)
        level = tex.img
        for li in range(n_lev):
            sc = 2.0 ** li
            mx = (px[..., 0] + 0.5) / sc - 0.5
            my = (px[..., 1] + 0.5) / sc - 0.5
            im = cv2.remap(level, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                           borderValue=tuple(float(v) for v in HAZE)).astype(np.float32)
            wgt = np.clip(1.0 - np.abs(lev - li), 0, 1)[..., None]
            acc += im * wgt
            level = cv2.pyrDown(level)
        rng_m = np.where(ok, cam.range_map, np.inf)
        haze = (1 - np.exp(-np.where(ok, rng_m, 1e9) / 450.0))[..., None]
        acc = acc * (1 - haze) + HAZE * haze
        # sky above the horizon: brighter towards the zenith of the view circle
        acc[~ok] = SKY
        acc[~self.circle] = 0
        return np.clip(acc, 0, 255).astype(np.uint8)

    def _cloud_init(self, rng: np.random.Generator) -> None:
        p = self.p
        n, cell = 512, 4.0
        z = rng.normal(0, 1, (n, n))
        fy = np.fft.fftfreq(n, d=cell)[:, None]
        fx = np.fft.fftfreq(n, d=cell)[None, :]
        f = np.hypot(fx, fy)
        spec = np.fft.fft2(z) * np.exp(-(f * p.cloud_scale_m) ** 2 * 2.0) * (1 + 0.0 * f)
        field = np.real(np.fft.ifft2(spec))
        field = (field - field.mean()) / (field.std() + 1e-12)
        thr = np.quantile(field, 1 - p.cloud_cover) if p.cloud_cover > 0 else 1e9
        c = np.clip((field - thr + 0.5) / 1.0, 0, 1)
        c = c * c * (3 - 2 * c)  # smoothstep: soft cloud edges
        self.cloud_tile = c.astype(np.float32)
        self.cloud_cell = cell
        step = 8
        gl = self.cam.ground_map[step // 2::step, step // 2::step]
        ok = np.isfinite(gl[..., 0])
        hh, ww = gl.shape[:2]
        vv, uu = np.mgrid[0:hh, 0:ww] * step + step // 2
        ray = self.cam.pixel_to_world_ray(np.stack([uu.ravel(), vv.ravel()], 1).astype(float))
        ray = ray.reshape(hh, ww, 3)
        rn = np.maximum(np.hypot(ray[..., 0], ray[..., 1]), 1e-9)
        # above the horizon: use the ground far away in the same direction
        gx = np.where(ok, gl[..., 0], ray[..., 0] / rn * 1e4)
        gy = np.where(ok, gl[..., 1], ray[..., 1] / rn * 1e4)
        # far ground is squeezed into a few pixels: clamp it so the sparse grid cannot alias
        sc = np.minimum(1.0, 220.0 / np.maximum(np.hypot(gx, gy), 1e-6))
        self._cl_x = (gx * sc).astype(np.float32)
        self._cl_y = (gy * sc).astype(np.float32)
        self._cl_ok = np.ones_like(ok)

    def _tree_texture(self, rng: np.random.Generator) -> np.ndarray:
        H, W = self.cam.height, self.cam.width
        z = cv2.resize(rng.normal(0, 1, (H // 3, W // 3)).astype(np.float32), (W, H),
                       interpolation=cv2.INTER_LINEAR)
        z2 = cv2.resize(rng.normal(0, 1, (H // 14, W // 14)).astype(np.float32), (W, H),
                        interpolation=cv2.INTER_CUBIC)
        base = np.array([38, 92, 52], np.float32)
        img = base * (1 + 0.28 * z[..., None] + 0.15 * z2[..., None])
        return np.clip(img, 0, 255).astype(np.uint8)

    # ---------------------------------------------------------------- per frame
    def cloud_field(self, t: float) -> np.ndarray:
        """(H, W) float32 cloud cover of the direct sun in [0, 1] at time t."""
        wx, wy = self.p.wind_mps
        n = self.cloud_tile.shape[0]
        mx = np.mod((self._cl_x - wx * t) / self.cloud_cell, n).astype(np.float32)
        my = np.mod(-(self._cl_y - wy * t) / self.cloud_cell, n).astype(np.float32)
        low = cv2.remap(self.cloud_tile, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        low[~self._cl_ok] = 0
        return cv2.resize(low, (self.cam.width, self.cam.height), interpolation=cv2.INTER_LINEAR)

    def brightness(self, t: float) -> tuple[float, np.ndarray]:
        a = min(max(t / self.duration, 0.0), 1.0)
        b0 = self.p.brightness_start
        b = b0 + (self.p.brightness_end - b0) * a
        tint = 1.0 + (np.array(self.p.tint_end) - 1.0) * a
        return b, tint

    def render(self, snap: dict, t: float, noise_rng: np.random.Generator | None = None
               ) -> tuple[np.ndarray, np.ndarray, dict[int, int], set]:
        """One frame. Returns (frame BGR uint8, id buffer uint16 of vehicle ids, visible px per
        vehicle id, ids whose box reaches into the image circle).

        ``noise_rng``: draw this frame's sensor noise from another stream than the scene's (an
        extra render, e.g. the empty road for training, then leaves the scene's frames as
        they are).

        The steps, in the order they paint: project the vehicles, cast sun shadows into a mask,
        paint the vehicle bodies far first, the trees over them, count what stays visible,
        light the frame, and pass it through the sensor."""
        H, W = self.cam.height, self.cam.width
        frame = self.background.copy()
        ids = np.zeros((H, W), np.uint16)
        veh = self._project_vehicles(snap)
        if self.looks.enabled and len(snap["x"]):
            veh.kinds = self.looks.kinds(snap)
            sel = [i for i in veh.draw_order if veh.kinds[i] != BOX]
            veh.models = self.looks.project(self.cam, snap, sel, self.sun if self.p.sun else None)
        shadow = self._shadow_mask(snap, t, veh)
        contact = self._contact_shade(snap, veh) if veh.models is not None else None
        self._paint_vehicles(frame, ids, snap, veh)
        ids, open_px = self._paint_trees(frame, ids, t)
        vis_px = self._visible_px(ids, snap, veh)
        out = self._light(frame, ids, shadow, open_px, t, contact)
        return self._sensor(out, t, self._noise_rng if noise_rng is None else noise_rng), ids, vis_px, veh.in_image

    # ---------------------------------------------------------------- render steps
    def _project_vehicles(self, snap: dict) -> Projected:
        """Every face loop of every vehicle projected in one call, which faces look at the
        camera, their shaded colours, and the painter's order (far first) of those in view."""
        cam, p = self.cam, self.p
        H, W = cam.height, cam.width
        n = len(snap["x"])
        centre = cam.centre
        pr = Projected()
        if not n:
            return pr
        cls_arr = snap["cls"].astype(int)
        offs = np.zeros(n + 1, int)
        sizes = np.array([len(_GEOMS[CLASSES[c]].pts) for c in cls_arr])
        offs[1:] = np.cumsum(sizes)
        wp = np.empty((offs[-1], 3))
        for c in np.unique(cls_arr):
            sel = np.nonzero(cls_arr == c)[0]
            pu = _GEOMS[CLASSES[c]].pts  # (M, 3)
            co, si = np.cos(snap["hdg"][sel])[:, None], np.sin(snap["hdg"][sel])[:, None]
            lx = pu[None, :, 0] * snap["L"][sel][:, None]
            ly = pu[None, :, 1] * snap["Wd"][sel][:, None]
            pts = np.stack([snap["x"][sel][:, None] + co * lx - si * ly,
                            snap["y"][sel][:, None] + si * lx + co * ly,
                            pu[None, :, 2] * snap["H"][sel][:, None]], axis=-1)
            idx = (offs[sel][:, None] + np.arange(len(pu))[None, :]).ravel()
            wp[idx] = pts.reshape(-1, 3)
        uv_all = cam.world_to_pixel(wp)
        # face visibility: outward normal towards the camera (all vehicles at once)
        co, si = np.cos(snap["hdg"]), np.sin(snap["hdg"])
        nx = _NORMALS[None, :, 0] * co[:, None] - _NORMALS[None, :, 1] * si[:, None]
        ny = _NORMALS[None, :, 0] * si[:, None] + _NORMALS[None, :, 1] * co[:, None]
        nz = np.broadcast_to(_NORMALS[None, :, 2], nx.shape)
        fcx = snap["x"][:, None] + (_FCEN[None, :, 0] * snap["L"][:, None] * co[:, None]
                                    - _FCEN[None, :, 1] * snap["Wd"][:, None] * si[:, None])
        fcy = snap["y"][:, None] + (_FCEN[None, :, 0] * snap["L"][:, None] * si[:, None]
                                    + _FCEN[None, :, 1] * snap["Wd"][:, None] * co[:, None])
        fcz = _FCEN[None, :, 2] * snap["H"][:, None]
        face_vis = (nx * (centre[0] - fcx) + ny * (centre[1] - fcy)
                    + nz * (centre[2] - fcz)) > 0  # (n, 5)
        nrm = np.stack([nx, ny, nz], -1)  # (n, 5, 3)
        if p.sun:
            shade = 0.5 + 0.55 * np.maximum(0.0, nrm @ self.sun)
        else:
            shade = 0.72 + 0.28 * np.maximum(0.0, nz)
        shade[:, 4] *= 1.08
        body = np.clip(snap["colour"].astype(np.float64)[:, None, :] * shade[..., None], 0, 255)
        glass = np.clip(np.array([52.0, 46.0, 42.0])[None, None, :] * shade[..., None], 0, 255)
        # in the image? (u, v inside the frame and the fisheye circle)
        u, v = uv_all[:, 0], uv_all[:, 1]
        ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        ui = np.clip(u, 0, W - 1).astype(int)
        vi = np.clip(v, 0, H - 1).astype(int)
        ok &= self.circle[vi, ui]
        seen = np.add.reduceat(ok.astype(int), offs[:-1]) > 0
        dist = np.hypot(np.hypot(snap["x"] - centre[0], snap["y"] - centre[1]),
                        snap["H"] / 2 - centre[2])
        for i in np.argsort(-dist):
            if seen[i]:
                pr.in_image.add(int(snap["id"][i]))
                pr.draw_order.append(int(i))
        pr.offs, pr.uv, pr.face_vis, pr.body, pr.glass = offs, uv_all, face_vis, body, glass
        return pr

    def _shadow_mask(self, snap: dict, t: float, veh: Projected | None = None) -> np.ndarray:
        """(H, W) uint8, 1 where a vehicle or a tree canopy blocks the sun on the ground (zeros
        without sun). A box casts the convex hull of its footprint and its copy shifted by its
        height along the sun; a model the hull of its chamfered plan, the plan at belt height
        and its roof, each shifted by its height."""
        cam = self.cam
        shadow = np.zeros((cam.height, cam.width), np.uint8)
        n = len(snap["x"])
        if not (self.p.sun and n):
            return shadow
        centre = cam.centre
        polys = []
        fps_ = box_corners(snap["x"], snap["y"], snap["hdg"], snap["L"], snap["Wd"])
        tops = fps_ + self._shadow_d[None, None, :] * snap["H"][:, None, None]
        both = np.concatenate([fps_, tops], axis=1).astype(np.float32)  # (n, 8, 2)
        k = 6
        tt = np.linspace(0, 1, k, endpoint=False)[:, None]
        near = np.hypot(snap["x"] - centre[0], snap["y"] - centre[1]) < 140
        for i in np.nonzero(near)[0]:
            model = veh is not None and veh.models is not None and i in veh.models.rows
            pts = self._model_shadow_pts(snap, veh, i) if model else both[i]
            hull = cv2.convexHull(pts)[:, 0, :]
            nxt = np.roll(hull, -1, axis=0)
            polys.append((hull[:, None, :] * (1 - tt) + nxt[:, None, :] * tt).reshape(-1, 2))
        su = self.sun[:2] / max(np.linalg.norm(self.sun[:2]), 1e-9)
        sv = np.array([-su[1], su[0]])
        e = 1.0 / max(self.sun[2], 0.2)
        phi = np.linspace(0, 2 * np.pi, 20, endpoint=False)
        ring = np.cos(phi)[:, None] * su * e + np.sin(phi)[:, None] * sv
        for tr in self.trees:
            c = np.array([tr.x, tr.y]) + self._shadow_d * tr.h
            sw = tr.sway * math.sin(2 * math.pi * tr.freq * t + tr.phase[0])
            polys.append(c + self.wind_dir * sw * 0.8 + tr.r * ring)
        if polys:
            lens = [len(a) for a in polys]
            gp = np.concatenate(polys)
            uvs = cam.world_to_pixel(np.column_stack([gp, np.zeros(len(gp))]))
            cut = np.cumsum(lens)[:-1]
            fills = [np.round(a * 16).astype(np.int32) for a in np.split(uvs, cut)]
            cv2.fillPoly(shadow, fills, 1, lineType=cv2.LINE_8, shift=4)
        return shadow

    def _model_shadow_pts(self, snap: dict, veh: Projected, i: int) -> np.ndarray:
        row = veh.models.rows[i]
        h = float(snap["H"][i])
        return np.concatenate([row.plan_xy, row.plan_xy + self._shadow_d * 0.6 * h,
                               row.roof_xy + self._shadow_d * h]).astype(np.float32)

    def _contact_shade(self, snap: dict, veh: Projected) -> np.ndarray:
        """(H, W) uint8 0..2: the soft dark of the road right under and around model vehicles
        (sky light blocked by the body: every real car stands on one, sun or not)."""
        m = np.zeros((self.cam.height, self.cam.width), np.uint8)
        polys: dict[int, list] = {1: [], 2: []}
        for i, row in veh.models.rows.items():
            p = len(row.mesh.plan)
            polys[1].append(np.round(row.extra_uv[8:8 + p] * 16).astype(np.int32))
            polys[2].append(np.round(row.extra_uv[8 + p:8 + 2 * p] * 16).astype(np.int32))
        for lev in (1, 2):  # one convex polygon a call: overlapping ones in one call cancel
            for poly in polys[lev]:
                cv2.fillConvexPoly(m, poly, lev, cv2.LINE_8, shift=4)
        return m

    def _paint_vehicles(self, frame: np.ndarray, ids: np.ndarray, snap: dict,
                        veh: Projected) -> None:
        """Vehicle faces and their decals (glass, roof boxes) into the frame, far first; the
        faces themselves (not the decals, which lie on them) into the id buffer."""
        for i in veh.draw_order:
            if veh.kinds is not None and veh.kinds[i] != BOX:
                row = veh.models.rows[i]
                if veh.kinds[i] == MODEL:
                    self.looks.paint_model(frame, ids, int(snap["id"][i]), row)
                elif veh.kinds[i] == CROP:
                    self.looks.paint_crop(frame, ids, self.cam, snap, i, row)
                continue
            gm = _GEOMS[CLASSES[int(snap["cls"][i])]]
            uv = np.round(veh.uv[veh.offs[i]:veh.offs[i + 1]] * 16).astype(np.int32)
            fv = veh.face_vis[i]
            face_polys = []
            for (a, b, fi, kind) in gm.spans_i:
                if not fv[fi]:
                    continue
                poly = uv[a:b]
                if kind == 0:
                    col = veh.body[i, fi]
                    face_polys.append(poly)
                elif kind == 1:  # glass
                    col = veh.glass[i, fi] * (1.5 if fi == 4 else 1.0)
                elif kind == 2:  # gap between cab and box
                    col = veh.body[i, fi] * 0.45
                else:  # roof box
                    col = np.minimum(255, veh.body[i, fi] * 0.9 + 30)
                cv2.fillPoly(frame, [poly], col.tolist(), cv2.LINE_8, shift=4)
            if face_polys:
                cv2.fillPoly(ids, face_polys, int(snap["id"][i]), cv2.LINE_8, shift=4)

    def _paint_trees(self, frame: np.ndarray, ids: np.ndarray,
                     t: float) -> tuple[np.ndarray, np.ndarray]:
        """Trees last: they occlude vehicles (and the ground-truth mask) and are not vehicles.
        Returns the id buffer with the canopies cut out and the mask (255) of what no tree
        covers."""
        H, W = self.cam.height, self.cam.width
        if not self.trees:
            return ids, np.full((H, W), 255, np.uint8)
        cam = self.cam
        tmask = np.zeros((H, W), np.uint8)
        rings, trunks = [], []
        for tr in self.trees:
            rings.extend(tree_rings(tr, t, self.wind_dir))
            if tr.h > 2.0:
                trunks.append(np.array([[tr.x, tr.y, 0.0], [tr.x, tr.y, tr.h - 0.6 * tr.r]]))
        lens = [len(r) for r in rings]
        uvs = cam.world_to_pixel(np.concatenate(rings))
        polys = [np.round(a * 16).astype(np.int32)
                 for a in np.split(uvs, np.cumsum(lens)[:-1])]
        cv2.fillPoly(tmask, polys, 1, cv2.LINE_8, shift=4)
        cv2.copyTo(self.tree_tex, tmask, frame)
        if trunks:
            tuv = cam.world_to_pixel(np.concatenate(trunks))
            for k in range(len(trunks)):
                a, b = tuv[2 * k], tuv[2 * k + 1]
                pa, pb = (int(a[0]), int(a[1])), (int(b[0]), int(b[1]))
                cv2.line(tmask, pa, pb, 1, 3)
                cv2.line(frame, pa, pb, (40, 55, 70), 3)
                # the canopy hides the top of its own trunk
            cv2.copyTo(self.tree_tex, cv2.fillPoly(np.zeros_like(tmask), polys, 1,
                                                    cv2.LINE_8, shift=4), frame)
        open_px = cv2.bitwise_not(tmask * 255)
        return cv2.bitwise_and(ids, ids, mask=open_px), open_px

    def _visible_px(self, ids: np.ndarray, snap: dict, veh: Projected) -> dict[int, int]:
        """Visible pixels per vehicle after occlusion (counted inside each vehicle's bbox)."""
        H, W = ids.shape
        vis_px: dict[int, int] = {}
        for i in veh.draw_order:
            vid = int(snap["id"][i])
            uv = veh.uv[veh.offs[i]:veh.offs[i + 1]]
            u0, v0 = np.floor(np.maximum(uv.min(0), 0)).astype(int)
            u1, v1 = np.ceil(np.minimum(uv.max(0) + 1, [W, H])).astype(int)
            if u1 <= u0 or v1 <= v0:
                vis_px[vid] = 0
                continue
            vis_px[vid] = int(cv2.countNonZero(cv2.compare(ids[v0:v1, u0:u1], vid, cv2.CMP_EQ)))
        return vis_px

    def _light(self, frame: np.ndarray, ids: np.ndarray, shadow: np.ndarray,
               open_px: np.ndarray, t: float, contact: np.ndarray | None = None) -> np.ndarray:
        """Ambient + direct light (blocked by clouds and, on the open road, by shadows) times
        vignetting, brightness and tint, then the lens blur. With model vehicles also their
        contact shade on the road and their paint texture."""
        p = self.p
        H, W = ids.shape
        b, tint = self.brightness(t)
        amb = p.ambient
        cloud = self.cloud_field(t) if p.cloud_cover > 0 else None
        direct = np.full((H, W), 1.0 - amb, np.float32) if cloud is None else \
            (1.0 - amb) * (1.0 - p.cloud_strength * cloud)
        if p.sun:
            road = cv2.bitwise_and(open_px, cv2.compare(ids, 0, cv2.CMP_EQ))
            shadow = cv2.bitwise_and(shadow, shadow, mask=road)
            cv2.subtract(direct, direct, dst=direct, mask=shadow)
        gain = (direct + amb) * (self.vignette * b)
        if contact is not None:
            veh = cv2.compare(ids, 0, cv2.CMP_GT)
            road = cv2.bitwise_and(cv2.bitwise_not(veh), open_px)
            shade = cv2.bitwise_and(contact, contact, mask=road).astype(np.float32)
            tex = cv2.bitwise_and(self._veh_tex, self._veh_tex, mask=veh)
            gain *= (1.0 - 0.2 * shade) + tex
        if np.allclose(tint, 1.0):
            gain3 = cv2.merge([gain, gain, gain])
        else:
            gain3 = cv2.merge([gain * float(tint[0]), gain * float(tint[1]),
                               gain * float(tint[2])])
        out = cv2.multiply(frame, gain3, dtype=cv2.CV_8U)
        return cv2.GaussianBlur(out, (3, 3), 0.6)  # lens MTF: no razor-sharp polygon edges

    def _sensor(self, out: np.ndarray, t: float, r: np.random.Generator) -> np.ndarray:
        """Sensor noise (more in the dark: a gain-up camera), clipped, black outside the
        image circle."""
        H, W = out.shape[:2]
        b, _ = self.brightness(t)
        sigma = self.p.noise_sigma / max(b, 0.3) ** 0.5
        oy, ox = int(r.integers(0, 64)), int(r.integers(0, 64))
        nz = self._noise_unit[oy:oy + H, ox:ox + W]
        out = cv2.addWeighted(out, 1.0, nz, float(sigma) / 8.0, 0.0, dtype=cv2.CV_8U)
        return cv2.bitwise_and(out, out, mask=self.circle_u8)
