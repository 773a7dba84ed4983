"""The simulated intersection's ``[[approaches]]`` and ``[[zones]]``, from its known geometry.

Why from the geometry: the simulator knows its roads exactly (lane count, lane width, stop
lines), so a rendered scene's site.toml can carry the approaches and lane zones an installer
would draw, and ``rspu eval --analytics`` scores presence, queues and counts against the truth
without anyone drawing. Approach names are where vehicles come from (S, W, N, E), as in
:mod:`rspu.sim.scene`. Per approach: the entry (its inbound lanes from the crosswalk back), the
exit (its outbound lanes), and per inbound lane a stop-bar zone (6 m back from the stop line)
and an advance presence zone (3 m, ``ADVANCE_M`` upstream); every corner stays inside the scored
disc around the pole foot.
"""

from __future__ import annotations

import math

import numpy as np

from .scene import APPROACHES, LANE_W, MEDIAN, Geometry

ENTRY_LEN_M = 40.0  # entry / exit polygons reach this far beyond the crosswalk (less if the
#                     scored disc ends sooner)
STOPBAR_LEN_M = 6.0
ADVANCE_M = 25.0  # advance zone: this far upstream of the stop line
ADVANCE_LEN_M = 3.0
ZONE_W_M = LANE_W - 0.5  # a lane zone leaves 0.25 m each side (neighbours do not graze it)


def _rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def _fits(g: Geometry, ap: str, poly: np.ndarray, foot: np.ndarray, r_max: float) -> bool:
    w = g.to_world(ap, poly)
    return bool((np.hypot(w[:, 0] - foot[0], w[:, 1] - foot[1]) <= r_max).all())


def _far_edge(g: Geometry, ap: str, x0: float, x1: float, near: float, want: float,
              foot: np.ndarray, r_max: float) -> float:
    """The farthest distance <= want from the centre at which a strip [x0, x1] x [-far, -near]
    still lies inside the disc (0 if even a short one does not)."""
    far = want
    while far > near + 2.0:
        if _fits(g, ap, _rect(x0, x1, -far, -near), foot, r_max):
            return far
        far -= 1.0
    return 0.0


def _pts(a: np.ndarray) -> list[list[float]]:
    return [[round(float(x), 3), round(float(y), 3)] for x, y in a]


def analytics_sections(g: Geometry, pole_foot, max_range_m: float) -> dict:
    """``{"approaches": [...], "zones": [...]}`` for the site.toml of a scene with geometry ``g``
    (the config's [[approaches]] and [[zones]] tables)."""
    foot = np.asarray(pole_foot, float)[:2]
    r_max = max_range_m - 1.0
    W = g.half_width
    near = W + 1.0  # past the crosswalk's inner edge: the box is no approach's
    approaches, zones = [], []
    for ap in APPROACHES:
        # local frame of approach ap: inbound lanes at x > 0 heading +y, outbound at x < 0
        far_in = _far_edge(g, ap, MEDIAN / 2, W, near, W + ENTRY_LEN_M, foot, r_max)
        far_out = _far_edge(g, ap, -W, -MEDIAN / 2, near, W + ENTRY_LEN_M, foot, r_max)
        if far_in <= 0 or far_out <= 0:
            continue  # this leg is outside the scored disc: no approach
        entry = g.to_world(ap, _rect(MEDIAN / 2, W, -far_in, -near))
        exit_ = g.to_world(ap, _rect(-W, -MEDIAN / 2, -far_out, -near))
        d = g.to_world(ap, np.array([[0.0, 0.0], [0.0, 1.0]]))
        bearing = math.degrees(math.atan2(d[1, 0] - d[0, 0], d[1, 1] - d[0, 1])) % 360.0
        approaches.append({"name": ap, "entry": _pts(entry), "exit": _pts(exit_),
                           "bearing_deg": round(bearing, 3)})
        stop = g.stop_line
        for k in range(g.lanes):
            a = g.lane_offset(k)
            x0, x1 = a - ZONE_W_M / 2, a + ZONE_W_M / 2
            sb = _rect(x0, x1, -(stop + STOPBAR_LEN_M), -stop)
            if _fits(g, ap, sb, foot, r_max):
                zones.append({"name": f"{ap}{k + 1}-stop", "kind": "stopbar",
                              "polygon": _pts(g.to_world(ap, sb)), "approach": ap, "lane": k + 1})
            adv = _rect(x0, x1, -(stop + ADVANCE_M + ADVANCE_LEN_M), -(stop + ADVANCE_M))
            if _fits(g, ap, adv, foot, r_max):
                zones.append({"name": f"{ap}{k + 1}-adv", "kind": "presence",
                              "polygon": _pts(g.to_world(ap, adv)), "approach": ap,
                              "lane": k + 1})
    return {"approaches": approaches, "zones": zones}


def from_scene_json(scene: dict, pole_foot, max_range_m: float) -> dict:
    """The same sections for a scene rendered before site.toml carried them (its scene.json
    holds the geometry: centre, lanes, road length)."""
    p = scene.get("params") or {}
    centre = scene.get("intersection_centre_enu") or [p.get("centre_e", 0.0), p.get("centre_n", 0.0)]
    lanes = int(scene.get("lanes_per_direction") or p.get("lanes", 2))
    g = Geometry((float(centre[0]), float(centre[1])), lanes, float(p.get("road_len_m", 125.0)))
    return analytics_sections(g, pole_foot, max_range_m)
