"""A draft of ``[[approaches]]`` and lane ``[[zones]]`` from where vehicles travel and stop.

Why: an installer should edit a draft, not draw an intersection from nothing. From the tracks:

1. the centre: the least-squares crossing point of the moving tracks' lines of travel, then
   moved so each leg's median line lies midway between its two directions' inner lanes;
2. the legs: peaks of the azimuth (seen from the centre) of moving track points outside the box;
3. per leg, points moving towards the centre are its entry, points moving away its exit; each
   polygon spans their lateral extent (1st-99th percentile, padded by most of a half lane) from the box edge outwards;
4. the stop line: where inbound vehicles stand (the nearest stopped footprint fronts);
5. lanes: peaks of the inbound points' lateral offset near the stop line (>= 2.5 m apart), each
   with a stop-bar zone (6 m from the stop line back) and an advance presence zone.

Every polygon is kept inside the scored disc. The result is a dict of TOML tables for
``rspu.config.dumps_toml``; nothing here is trusted without an installer's look (the live view
and ``calibrate check`` draw it).
"""

from __future__ import annotations

import math

import numpy as np

STOP_MPS = 0.5
MOVING_MPS = 3.0
MIN_LANE_SEP_M = 2.5
LANE_PAD_M = 1.5
ZONE_HALF_W = 1.5
STOPBAR_LEN_M = 6.0
ADVANCE_M, ADVANCE_LEN_M = 25.0, 3.0


def _unit(az_deg: float) -> np.ndarray:
    r = math.radians(az_deg)
    return np.array([math.sin(r), math.cos(r)])


def centre_of(tracks: dict[int, np.ndarray]) -> np.ndarray:
    """Least-squares point closest to every moving track's line of travel."""
    A = np.zeros((2, 2))
    b = np.zeros(2)
    for pts in tracks.values():
        mv = pts[pts[:, 2] > MOVING_MPS]
        if len(mv) < 5:
            continue
        d = mv[-1, :2] - mv[0, :2]
        L = float(np.hypot(*d))
        if L < 10.0:
            continue
        u = d / L
        # a turning track has no single line: use straight ones only
        h = np.radians(mv[:, 3])
        dirs = np.stack([np.sin(h), np.cos(h)], 1)
        if (dirs @ u).min() < 0.97:
            continue
        n = np.array([-u[1], u[0]])
        P = np.outer(n, n) * L
        A += P
        b += P @ mv[:, :2].mean(axis=0)
    if np.linalg.matrix_rank(A) < 2:
        allp = np.concatenate([p[:, :2] for p in tracks.values()]) if tracks else np.zeros((1, 2))
        return allp.mean(axis=0)
    return np.linalg.solve(A, b)


def _peaks(values: np.ndarray, lo: float, hi: float, step: float, min_sep: float,
           min_frac: float, circular: bool = False) -> list[float]:
    bins = np.arange(lo, hi + step, step)
    h, _ = np.histogram(values, bins)
    h = h.astype(float)
    k = np.array([1, 2, 3, 2, 1], float)
    hs = np.convolve(np.concatenate([h[-2:], h, h[:2]]) if circular else np.pad(h, 2), k,
                     "valid") / k.sum()
    centres = (bins[:-1] + bins[1:]) / 2
    order = np.argsort(-hs)
    out: list[float] = []
    for i in order:
        if hs[i] < min_frac * hs.max() or hs[i] <= 0:
            break
        c = float(centres[i])
        sep = [abs((c - o + 180) % 360 - 180) if circular else abs(c - o) for o in out]
        if all(s >= min_sep for s in sep):
            out.append(c)
    return out


def suggest(tracks: dict[int, np.ndarray], pole_foot, max_range_m: float) -> dict:
    """``tracks``: id -> (N, 5) rows of x, y, speed, heading_deg, length_m. Returns
    ``{"approaches": [...], "zones": [...], "notes": [...]}``."""
    notes: list[str] = []
    foot = np.asarray(pole_foot, float)[:2]
    r_disc = max_range_m - 1.0
    c = centre_of(tracks)
    notes.append(f"centre ({c[0]:.1f}, {c[1]:.1f}) from the moving tracks' lines of travel")
    pts = np.concatenate([p for p in tracks.values()]) if tracks else np.zeros((0, 5))
    if len(pts) == 0:
        return {"approaches": [], "zones": [], "notes": notes + ["no tracks"]}
    hd = pts[:, 3]
    moving = pts[:, 2] > MOVING_MPS

    def frame(c):
        rel = pts[:, :2] - c
        r = np.hypot(rel[:, 0], rel[:, 1])
        az = np.degrees(np.arctan2(rel[:, 0], rel[:, 1])) % 360.0
        radial_in = np.cos(np.radians(hd - (az + 180.0)))  # 1: straight towards the centre
        return rel, r, az, radial_in

    rel, r, az, radial_in = frame(c)
    # along-leg travel: heading within ~30 deg of the leg's axis (in or out)
    far = (r > 12.0) & moving & (np.abs(radial_in) > 0.85)
    legs = sorted(_peaks(az[far], 0.0, 360.0, 5.0, 50.0, 0.15, circular=True))

    def refine(phi: float) -> float:
        """The 5-deg peak made exact: the mean direction of travel of the leg's inbound movers."""
        sel = far & (np.abs((az - phi + 180) % 360 - 180) < 20.0) & (radial_in > 0.85)
        if sel.sum() < 10:
            return phi
        h = np.radians(hd[sel])
        return (math.degrees(math.atan2(np.sin(h).mean(), np.cos(h).mean())) + 180.0) % 360.0

    legs = [refine(phi) for phi in legs]
    # the centre again: on each leg the median line lies midway between the inner lanes of the
    # inbound and the outbound traffic (least squares over the legs' cross directions)
    for _ in range(3):
        A, b = np.zeros((2, 2)), np.zeros(2)
        for phi in legs:
            u = _unit(phi)
            n = np.array([u[1], -u[0]])
            on = (np.abs((az - phi + 180) % 360 - 180) < 25.0) & (r > 12.0) & moving
            li, lo = on & (radial_in > 0.85), on & (radial_in < -0.85)
            if li.sum() < 10 or lo.sum() < 10:
                continue
            a_in, a_out = rel[li] @ n, rel[lo] @ n
            if np.median(a_in) < np.median(a_out):  # right-hand traffic: inbound on the left
                mid = 0.5 * (np.percentile(a_in, 95) + np.percentile(a_out, 5))
            else:
                mid = 0.5 * (np.percentile(a_in, 5) + np.percentile(a_out, 95))
            A += np.outer(n, n)
            b += n * mid
        if np.linalg.matrix_rank(A) < 2:
            break
        c = c + np.linalg.solve(A, b)
        rel, r, az, radial_in = frame(c)
        far = (r > 12.0) & moving & (np.abs(radial_in) > 0.85)
        legs = [refine(phi) for phi in legs]
    notes.append(f"centre refined to ({c[0]:.1f}, {c[1]:.1f}): midway between opposite "
                 "directions")
    names = _leg_names(legs)
    approaches, zones = [], []
    for name, phi in zip(names, legs):
        u_out = _unit(phi)  # from the centre outwards along the leg
        n = np.array([u_out[1], -u_out[0]])  # to the right, looking outwards
        on_leg = np.abs((az - phi + 180) % 360 - 180) < 25.0
        lon = rel @ u_out
        lat = rel @ n
        inb = on_leg & (r > 8.0) & (radial_in > 0.85)
        outb = on_leg & (r > 8.0) & moving & (radial_in < -0.85)
        if inb.sum() < 20 or outb.sum() < 20:
            notes.append(f"leg at azimuth {phi:.0f}: too few inbound ({int(inb.sum())}) or "
                         f"outbound ({int(outb.sum())}) points; no approach")
            continue
        # centres of the outer lanes +- most of a half lane: the polygons cover whole lanes
        li = np.percentile(lat[inb], [1, 99]) + np.array([-LANE_PAD_M, LANE_PAD_M])
        lo_ = np.percentile(lat[outb], [1, 99]) + np.array([-LANE_PAD_M, LANE_PAD_M])
        stopped = (on_leg & (pts[:, 2] < STOP_MPS) & (lat >= li[0] - 0.5) & (lat <= li[1] + 0.5)
                   & (r > 5.0))
        # the stop line: the front of the nearest standing vehicles (5th percentile)
        if stopped.sum() >= 10:
            fronts = lon[stopped] - pts[stopped, 4] / 2
            r_stop = float(np.percentile(fronts, 5))
        else:
            r_stop = float(np.percentile(lon[inb], 2)) + 4.0
            notes.append(f"{name}: no vehicle seen standing; stop line guessed at {r_stop:.0f} m")
        r0 = max(5.0, r_stop - 3.0)
        entry = _fit(c, u_out, n, li[0], li[1], r0, float(np.percentile(lon[inb], 98)), foot,
                     r_disc)
        exit_ = _fit(c, u_out, n, lo_[0], lo_[1], r0, float(np.percentile(lon[outb], 98)), foot,
                     r_disc)
        if entry is None or exit_ is None:
            notes.append(f"{name}: outside the scored disc; no approach")
            continue
        approaches.append({"name": name, "entry": entry, "exit": exit_,
                           "bearing_deg": round((phi + 180.0) % 360.0, 1) % 360.0})
        near = inb & (lon > r_stop) & (lon < r_stop + 25.0)
        lanes = sorted(_peaks(lat[near], float(li[0]), float(li[1]), 0.25,
                              MIN_LANE_SEP_M, 0.1)) if near.sum() >= 10 else []
        # lane 1 next to the median: the smallest offset to the right of the leg axis
        for k, lc in enumerate(sorted(lanes, key=abs)):
            for kind, a, b in (("stopbar", r_stop, r_stop + STOPBAR_LEN_M),
                               ("presence", r_stop + ADVANCE_M, r_stop + ADVANCE_M + ADVANCE_LEN_M)):
                poly = _rect(c, u_out, n, lc - ZONE_HALF_W, lc + ZONE_HALF_W, a, b)
                if _inside(poly, foot, r_disc):
                    zones.append({"name": f"{name}{k + 1}-{'stop' if kind == 'stopbar' else 'adv'}",
                                  "kind": kind, "polygon": poly, "approach": name,
                                  "lane": k + 1})
        notes.append(f"{name}: bearing {(phi + 180) % 360:.0f} deg, stop line {r_stop:.1f} m "
                     f"from the centre, {len(lanes)} lanes")
    return {"approaches": approaches, "zones": zones, "notes": notes}


def _leg_names(legs: list[float]) -> list[str]:
    """A leg is named for where its vehicles come from: N, E, S, W (NE... when two share one)."""
    comp = ["N", "NE", "E", "SE", "S", "SW", "W", "NW"]
    out = []
    for phi in legs:
        nm = comp[int(((phi + 22.5) % 360) // 45)]
        base, k = nm, 2
        while nm in out:
            nm, k = f"{base}{k}", k + 1
        out.append(nm)
    return out


def _rect(c, u, n, l0, l1, a, b) -> list[list[float]]:
    q = [c + u * a + n * l0, c + u * b + n * l0, c + u * b + n * l1, c + u * a + n * l1]
    return [[round(float(p[0]), 2), round(float(p[1]), 2)] for p in q]


def _inside(poly, foot, r_disc) -> bool:
    p = np.asarray(poly)
    return bool((np.hypot(p[:, 0] - foot[0], p[:, 1] - foot[1]) <= r_disc).all())


def _fit(c, u, n, l0, l1, a, b, foot, r_disc):
    """The rectangle [l0, l1] x [a, b'] with the largest b' <= b inside the disc."""
    while b > a + 3.0:
        poly = _rect(c, u, n, l0, l1, a, b)
        if _inside(poly, foot, r_disc):
            return poly
        b -= 1.0
    return None


def tracks_from_batches(batches) -> dict[int, np.ndarray]:
    """id -> rows (x, y, speed, heading, length) of an iterable of TrackBatch."""
    acc: dict[int, list] = {}
    for b in batches:
        for o in b.objects:
            acc.setdefault(o.track_id, []).append((o.x_m, o.y_m, o.speed_mps, o.heading_deg,
                                                   o.length_m))
    return {k: np.asarray(v, float) for k, v in acc.items() if len(v) >= 5}
