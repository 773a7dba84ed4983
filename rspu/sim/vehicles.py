"""Vehicle models closer to real cars than a box: lofted bodies, a cabin, glass, lights, wheels.

A body is *lofted*: cross-sections (half a section from the sill up to the roof centre, mirrored)
at stations along the vehicle's length, joined by quads. Stations narrow and drop at the ends,
so the plan outline is chamfered and the hood and trunk sit below the roof; sections have a
shoulder bevel, so roofs and bonnets shade like rounded panels. Each body is convex, so back-face
culling alone orders its faces; a vehicle paints its lower body first, then its cabin, then roof
fittings (all above the lower body, and the camera is above all of them).

Everything is in unit coordinates (x forward -0.5..0.5, y left -0.5..0.5, z up 0..1) and scaled
by each vehicle's length, width and height at render time, so one mesh serves every vehicle of a
variant. Paint, glass and lights are shaded per face from the face normal, the sun and the view
(diffuse, sky light, a clear-coat / glass reflection and a sun glint).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# materials
PAINT, GLASS, TRIM, TYRE, HEAD, TAIL, FITTING, DARK = range(8)
# base colours (BGR) of the materials that are not paint
MAT_BGR = {GLASS: (26, 24, 23), TRIM: (38, 38, 40), TYRE: (26, 26, 28), HEAD: (200, 205, 210),
           TAIL: (40, 40, 150), FITTING: (150, 152, 155), DARK: (44, 44, 46)}
GLOSS = {PAINT: 1.0, GLASS: 1.6, TRIM: 0.2, TYRE: 0.0, HEAD: 1.2, TAIL: 0.8, FITTING: 0.5,
         DARK: 0.1}


@dataclass
class Mesh:
    """Faces of one vehicle variant in unit coordinates, in painting order."""

    name: str
    pts: np.ndarray  # (M, 3) face loop points, concatenated
    starts: np.ndarray  # (F + 1,) face f is pts[starts[f]:starts[f + 1]]
    mat: np.ndarray  # (F,) material
    normal: np.ndarray  # (F, 3) outward unit-box normal (before scaling)
    centre: np.ndarray  # (F, 3)
    plan: np.ndarray  # (P, 2) chamfered footprint outline (unit), for shadows and contact shade
    cabin: np.ndarray  # (Q, 3) roof outline (unit), for shadows
    parts: list[tuple[int, int]]  # point ranges of the convex solids (their union: silhouette)

    # layers a real photo is pasted on (belt height, then the cabin band at roof height):
    # share of the length (rear 0 .. front 1) and height share
    BELT = (0.0, 1.0, 0.6)

    @property
    def band(self) -> tuple[float, float, float]:
        x0, x1 = 0.5 + float(self.cabin[:, 0].min()), 0.5 + float(self.cabin[:, 0].max())
        return max(0.0, x0 - 0.1), min(1.0, x1 + 0.12), 0.92

    @property
    def extra(self) -> np.ndarray:
        """Points projected with the faces but not painted: the corners of the two photo
        layers (8), the plan grown into the contact shade's outer (P) and inner ring (P)."""
        pts = []
        for a0, a1, z in (self.BELT, self.band):
            pts += [(a0 - 0.5, 0.5, z), (a1 - 0.5, 0.5, z), (a1 - 0.5, -0.5, z), (a0 - 0.5, -0.5, z)]
        for grow in ((1.04, 1.12), (0.98, 0.98)):
            pts += [(x * grow[0], y * grow[1], 0.0) for x, y in self.plan]
        return np.array(pts, float)


def _subdivide(poly: np.ndarray, k: int) -> np.ndarray:
    if k <= 1:
        return poly
    t = np.linspace(0, 1, k, endpoint=False)[:, None]
    nxt = np.roll(poly, -1, axis=0)
    return (poly[:, None, :] * (1 - t) + nxt[:, None, :] * t).reshape(-1, 3)


class _Builder:
    def __init__(self, name: str) -> None:
        self.name = name
        self.faces: list[tuple[np.ndarray, int, np.ndarray]] = []
        self.plan = np.zeros((0, 2))
        self.cabin = np.zeros((0, 3))
        self.part_starts: list[int] = [0]

    def part(self) -> None:
        """Faces from here on belong to the next convex solid."""
        self.part_starts.append(len(self.faces))

    def face(self, pts, mat: int, inside: np.ndarray, k: int = 1) -> None:
        """A planar-ish polygon; its normal points away from ``inside`` (a point in the body)."""
        p = np.asarray(pts, float)
        c = p.mean(0)
        n = np.zeros(3)
        for a, b in zip(p, np.roll(p, -1, axis=0)):  # Newell's normal: robust for any polygon
            n += np.cross(a - c, b - c)
        ln = np.linalg.norm(n)
        if ln < 1e-12:
            return
        n /= ln
        if np.dot(n, c - inside) < 0:
            n = -n
        self.faces.append((_subdivide(p, k), mat, n))

    def loft(self, stations: list[tuple[float, list[tuple[float, float]]]], mats, cap_front: int,
             cap_rear: int, k: int = 1) -> None:
        """Stations ``(x, [(y0, z0), ..., (ym, zm)])`` (half-sections from the sill to the roof
        edge, y >= 0); ``mats(seg, edge)`` gives the material of the quad between stations
        ``seg`` and ``seg + 1`` on half-section edge ``edge`` (``m`` = the top across the centre
        line), or -1 to leave it out. Caps close the ends (-1: none)."""
        secs = []
        for x, half in stations:
            h = np.asarray(half, float)
            full = np.concatenate([h, h[::-1] * np.array([-1.0, 1.0])])  # right half mirrored
            secs.append(np.column_stack([np.full(len(full), x), full]))
        inside = np.mean([s.mean(0) for s in secs], axis=0)
        m = len(stations[0][1])
        for s in range(len(secs) - 1):
            a, b = secs[s], secs[s + 1]
            for e in range(m):  # left-side edges e (y > 0), the top, and the mirrored edges
                if e < m - 1:
                    pairs = [(e, e + 1), (2 * m - 2 - e, 2 * m - 1 - e)]
                else:
                    pairs = [(m - 1, m)]
                mt = mats(s, e)
                if mt < 0:
                    continue
                for i0, i1 in pairs:
                    self.face([a[i0], a[i1], b[i1], b[i0]], mt, inside, k)
        if cap_front >= 0:
            self.face(secs[0][::-1], cap_front, inside)
        if cap_rear >= 0:
            self.face(secs[-1], cap_rear, inside)

    def quad(self, x0, x1, y0, y1, z, mat: int, up: bool = True) -> None:
        """A horizontal decal a hair above height z (roof fittings, truck roof ribs)."""
        z = z + 0.004
        self.face([(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)], mat,
                  np.array([(x0 + x1) / 2, (y0 + y1) / 2, z - (1 if up else -1)]))

    def side_decal(self, x0, x1, z0, z1, mat: int, y: float = 0.5) -> None:
        """A decal on both vertical sides (wheels, windows), slightly outside the side."""
        for s in (1.0, -1.0):
            yy = s * (y + 0.006)
            self.face([(x0, yy, z0), (x1, yy, z0), (x1, yy, z1), (x0, yy, z1)], mat,
                      np.array([(x0 + x1) / 2, 0.0, (z0 + z1) / 2]))

    def end_decal(self, x, y0, y1, z0, z1, mat: int) -> None:
        """A decal on a vertical end face at x (lights, windscreen of a bus)."""
        xx = x + (0.004 if x > 0 else -0.004)
        self.face([(xx, y0, z0), (xx, y1, z0), (xx, y1, z1), (xx, y0, z1)], mat,
                  np.array([0.0, (y0 + y1) / 2, (z0 + z1) / 2]))

    def build(self) -> Mesh:
        pts = np.concatenate([f[0] for f in self.faces])
        starts = np.cumsum([0] + [len(f[0]) for f in self.faces])
        fs = sorted(set(self.part_starts + [len(self.faces)]))
        parts = [(int(starts[a]), int(starts[b])) for a, b in zip(fs[:-1], fs[1:])]
        return Mesh(self.name, pts, starts, np.array([f[1] for f in self.faces]),
                    np.array([f[2] for f in self.faces]),
                    np.array([f[0].mean(0) for f in self.faces]), self.plan, self.cabin, parts)


def _half(wb, zb, ws, zs, wt, zt) -> list[tuple[float, float]]:
    """Half-section: sill (wb, zb), shoulder (ws, zs), roof / bonnet edge (wt, zt)."""
    return [(wb, zb), (ws, zs), (wt, zt)]


def _car(name: str, hood_x: float, roof_x0: float, roof_x1: float, rear_x: float,
         belt: float, nose_z: float, tail_z: float, roof_w: float = 0.34,
         bed: bool = False) -> Mesh:
    """A passenger car: lower body (bonnet, belt, trunk) and a greenhouse from the windscreen
    base ``hood_x`` over the roof ``roof_x0..roof_x1`` to the rear window base ``rear_x``."""
    b = _Builder(name)
    lower = [
        (0.5, _half(0.26, 0.26, 0.3, nose_z - 0.09, 0.22, nose_z - 0.02)),
        (0.49, _half(0.38, 0.22, 0.41, nose_z - 0.06, 0.32, nose_z + 0.0)),
        (0.47, _half(0.45, 0.19, 0.47, nose_z - 0.03, 0.39, nose_z + 0.03)),
        (0.43, _half(0.48, 0.17, 0.495, nose_z - 0.01, 0.42, nose_z + 0.06)),
        (hood_x, _half(0.5, 0.15, 0.5, belt - 0.06, 0.44, belt)),
        (rear_x, _half(0.5, 0.15, 0.5, belt - 0.05, 0.44, belt + 0.01)),
        (-0.44, _half(0.48, 0.18, 0.495, tail_z - 0.04, 0.42, tail_z)),
        (-0.475, _half(0.45, 0.2, 0.47, tail_z - 0.06, 0.39, tail_z - 0.01)),
        (-0.492, _half(0.39, 0.22, 0.42, tail_z - 0.08, 0.33, tail_z - 0.03)),
        (-0.5, _half(0.28, 0.25, 0.32, tail_z - 0.1, 0.24, tail_z - 0.05)),
    ]
    last = len(lower) - 2

    def lmat(seg, e):
        if e == 0:
            return PAINT
        if e == 1:  # shoulder bevel: lamps at the corners
            return HEAD if seg <= 1 else TAIL if seg >= last - 1 else PAINT
        if bed and seg == last - 1:
            return DARK
        return PAINT

    b.loft(lower, lmat, TRIM, TRIM, k=2)
    b.side_decal(0.24, 0.40, 0.0, 0.30, TYRE)
    b.side_decal(-0.40, -0.24, 0.0, 0.30, TYRE)
    b.end_decal(0.5, -0.30, 0.30, 0.24, nose_z - 0.12, TRIM)  # grille / bumper
    b.end_decal(-0.5, -0.30, 0.30, 0.30, tail_z - 0.15, TRIM)
    b.part()
    cz = belt
    wbase = 0.44
    cab = [
        (hood_x, [(wbase, cz), (wbase - 0.01, cz + 0.02)]),
        (roof_x0, [(wbase - 0.02, cz), (roof_w, 1.0)]),
        (roof_x1, [(wbase - 0.02, cz), (roof_w, 1.0)]),
        (rear_x, [(wbase, cz + 0.01), (wbase - 0.01, cz + 0.03)]),
    ]

    def cmat(seg, e):
        if e == 0:  # cabin sides: A-pillar, side windows, C-pillar
            return GLASS if seg == 1 else PAINT
        return GLASS if seg in (0, 2) else PAINT  # windscreen, roof, rear window

    b.loft(cab, cmat, -1, -1, k=2)
    half = [(0.5, 0.3), (0.49, 0.41), (0.47, 0.47), (0.43, 0.495), (-0.44, 0.495),
            (-0.475, 0.47), (-0.492, 0.42), (-0.5, 0.32)]
    b.plan = np.array(half + [(x, -y) for x, y in half[::-1]])
    b.cabin = np.array([(roof_x0, roof_w, 1.0), (roof_x1, roof_w, 1.0), (roof_x1, -roof_w, 1.0),
                        (roof_x0, -roof_w, 1.0)])
    return b.build()


def _van(name: str, glass_sides: bool) -> Mesh:
    b = _Builder(name)
    lower = [(0.5, _half(0.42, 0.16, 0.46, 0.36, 0.38, 0.42)),
             (0.42, _half(0.49, 0.12, 0.5, 0.44, 0.45, 0.48)),
             (-0.5, _half(0.49, 0.12, 0.5, 0.44, 0.45, 0.48))]
    b.loft(lower, lambda s, e: HEAD if (s == 0 and e == 1) else PAINT, TRIM, -1, k=2)
    b.side_decal(0.30, 0.42, 0.0, 0.26, TYRE)
    b.side_decal(-0.40, -0.28, 0.0, 0.26, TYRE)
    b.part()
    body = [(0.42, [(0.5, 0.47), (0.48, 0.50), (0.46, 0.52)]),
            (0.27, [(0.5, 0.47), (0.44, 0.96), (0.40, 1.0)]),
            (-0.5, [(0.5, 0.47), (0.47, 0.96), (0.43, 1.0)])]

    def vmat(seg, e):
        if seg == 0:
            return GLASS if e >= 1 else PAINT  # windscreen
        if e == 0:
            return GLASS if glass_sides else PAINT
        return PAINT

    b.loft(body, vmat, -1, PAINT, k=3)
    b.side_decal(0.28, 0.40, 0.55, 0.85, GLASS)  # cab doors
    b.end_decal(-0.5, 0.34, 0.44, 0.45, 0.6, TAIL)
    b.end_decal(-0.5, -0.44, -0.34, 0.45, 0.6, TAIL)
    b.plan = np.array([(0.5, 0.42), (0.42, 0.5), (-0.5, 0.5), (-0.5, -0.5), (0.42, -0.5),
                       (0.5, -0.42)])
    b.cabin = np.array([(0.27, 0.4, 1.0), (-0.5, 0.43, 1.0), (-0.5, -0.43, 1.0),
                        (0.27, -0.4, 1.0)])
    return b.build()


def _box_body(b: _Builder, x0: float, x1: float, z0: float, z1: float, w: float, mat_side: int,
              ribs: int, k: int) -> None:
    """A cargo box / trailer from x1 (rear) to x0 (front) with roof ribs."""
    st = [(x0, [(w, z0), (w, z1 - 0.02), (w - 0.02, z1)]),
          (x1, [(w, z0), (w, z1 - 0.02), (w - 0.02, z1)])]
    b.loft(st, lambda s, e: mat_side if e == 0 else PAINT, PAINT, PAINT, k=k)
    for r in range(ribs):
        xr = x1 + (x0 - x1) * (r + 0.5) / ribs
        b.quad(xr - 0.006, xr + 0.006, -w + 0.03, w - 0.03, z1, DARK)


def _truck(name: str, trailer: bool) -> Mesh:
    b = _Builder(name)
    cab_len = 0.22 if trailer else 0.2
    xc = 0.5 - cab_len
    cab = [(0.5, [(0.46, 0.12), (0.48, 0.5), (0.44, 0.82)]),
           (0.47, [(0.49, 0.12), (0.5, 0.55), (0.46, 0.86)]),
           (xc, [(0.49, 0.12), (0.5, 0.55), (0.46, 0.88)])]

    b.loft(cab, lambda s, e: GLASS if (s == 0 and e == 1) else PAINT, TRIM, DARK, k=2)
    b.side_decal(0.36, 0.46, 0.52, 0.78, GLASS)
    b.end_decal(0.5, -0.44, 0.44, 0.5, 0.8, GLASS)
    b.quad(xc + 0.03, 0.44, -0.3, 0.3, 0.88, FITTING)  # roof fairing / sleeper
    b.part()
    if trailer:
        _box_body(b, xc - 0.04, -0.5, 0.2, 1.0, 0.5, PAINT, 12, 6)
        b.side_decal(0.30, 0.38, 0.0, 0.2, TYRE)
        for x in (-0.34, -0.42):
            b.side_decal(x - 0.035, x + 0.035, 0.0, 0.2, TYRE)
    else:
        _box_body(b, xc - 0.03, -0.5, 0.16, 1.0, 0.5, PAINT, 6, 5)
        b.side_decal(0.30, 0.40, 0.0, 0.22, TYRE)
        b.side_decal(-0.36, -0.24, 0.0, 0.22, TYRE)
    b.end_decal(-0.5, 0.38, 0.48, 0.2, 0.3, TAIL)
    b.end_decal(-0.5, -0.48, -0.38, 0.2, 0.3, TAIL)
    b.plan = np.array([(0.5, 0.46), (0.47, 0.5), (-0.5, 0.5), (-0.5, -0.5), (0.47, -0.5),
                       (0.5, -0.46)])
    b.cabin = np.array([(0.5 - cab_len - 0.04, 0.5, 1.0), (-0.5, 0.5, 1.0), (-0.5, -0.5, 1.0),
                        (0.5 - cab_len - 0.04, -0.5, 1.0)])
    return b.build()


def _bus(name: str) -> Mesh:
    b = _Builder(name)
    half = [(0.5, 0.1), (0.5, 0.42), (0.5, 0.86), (0.47, 0.97), (0.42, 1.0)]
    st = [(0.5, [(0.46, 0.1), (0.47, 0.42), (0.47, 0.84), (0.44, 0.95), (0.39, 0.98)]),
          (0.48, half), (-0.48, half),
          (-0.5, [(0.46, 0.1), (0.47, 0.42), (0.47, 0.84), (0.44, 0.95), (0.39, 0.98)])]

    def bmat(seg, e):
        if e == 1 and seg == 1:
            return GLASS  # window band
        if seg == 0 and e in (1, 2):
            return GLASS  # front: windscreen wraps over the corners
        return PAINT

    b.loft(st, bmat, PAINT, PAINT, k=8)
    b.end_decal(0.5, -0.44, 0.44, 0.34, 0.9, GLASS)
    b.end_decal(-0.5, -0.4, 0.4, 0.6, 0.85, GLASS)
    b.quad(-0.12, 0.1, -0.3, 0.3, 1.0, FITTING)  # air conditioning units
    b.quad(-0.4, -0.28, -0.25, 0.25, 1.0, FITTING)
    b.quad(0.28, 0.36, -0.18, 0.18, 1.0, DARK)  # roof hatch
    b.side_decal(0.3, 0.38, 0.0, 0.22, TYRE)
    b.side_decal(-0.32, -0.24, 0.0, 0.22, TYRE)
    b.plan = np.array([(0.5, 0.46), (0.48, 0.5), (-0.48, 0.5), (-0.5, 0.46), (-0.5, -0.46),
                       (-0.48, -0.5), (0.48, -0.5), (0.5, -0.46)])
    b.cabin = np.array([(0.48, 0.42, 1.0), (-0.48, 0.42, 1.0), (-0.48, -0.42, 1.0),
                        (0.48, -0.42, 1.0)])
    return b.build()


# variants per class with their shares: (mesh, weight)
VARIANTS: dict[str, list[tuple[Mesh, float]]] = {
    "car": [
        (_car("sedan", 0.22, 0.05, -0.2, -0.32, 0.62, 0.56, 0.66), 0.36),
        (_car("hatchback", 0.24, 0.06, -0.36, -0.47, 0.6, 0.55, 0.6, 0.35), 0.24),
        (_car("suv", 0.27, 0.13, -0.38, -0.47, 0.62, 0.58, 0.62, 0.37), 0.30),
        (_car("pickup", 0.26, 0.12, -0.06, -0.13, 0.6, 0.58, 0.6, 0.36, bed=True), 0.10),
    ],
    "van": [(_van("panel van", False), 0.6), (_van("minibus", True), 0.4)],
    "truck": [(_truck("box truck", False), 0.55), (_truck("tractor-trailer", True), 0.45)],
    "bus": [(_bus("city bus"), 1.0)],
}


# realistic paint: BGR, weight. Many white, black, grey and silver bodies, some red and blue,
# and a good share of very dark ones (black, anthracite, dark blue, dark red)
REAL_PALETTE = [
    ((236, 236, 234), 0.20), ((215, 218, 220), 0.05),  # white, pearl
    ((22, 22, 24), 0.15), ((34, 32, 30), 0.06),  # black, soft black
    ((58, 58, 60), 0.08), ((82, 84, 86), 0.07),  # anthracite, dark grey
    ((120, 120, 122), 0.08), ((172, 172, 175), 0.10),  # grey, silver
    ((70, 40, 28), 0.04), ((120, 70, 30), 0.03),  # dark blue, blue
    ((30, 30, 150), 0.04), ((28, 24, 90), 0.03),  # red, dark red
    ((110, 140, 160), 0.02), ((60, 80, 60), 0.01),  # beige / champagne, dark green
    ((40, 130, 200), 0.01), ((60, 60, 40), 0.01),  # orange / gold, dark teal
]


def real_colour(rng: np.random.Generator) -> np.ndarray:
    """One body colour from :data:`REAL_PALETTE`, slightly varied (uint8 BGR)."""
    w = np.array([c[1] for c in REAL_PALETTE])
    base = np.array(REAL_PALETTE[int(rng.choice(len(w), p=w / w.sum()))][0], float)
    return np.clip(base * rng.uniform(0.92, 1.06) + rng.normal(0, 3, 3), 0, 255).astype(np.uint8)


def pick_variant(cls: str, u: float) -> int:
    """Variant index of class ``cls`` for a uniform draw ``u``."""
    w = np.array([v[1] for v in VARIANTS[cls]])
    return int(min(np.searchsorted(np.cumsum(w) / w.sum(), u), len(w) - 1))
