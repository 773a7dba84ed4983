"""Traffic model of the synthetic intersection, independent of rendering.

A 4-way intersection with ``lanes`` lanes per direction (right-hand traffic), fixed-time signals
with four phases (N-S through+right, N-S protected left, E-W through+right, E-W protected left,
each followed by amber and all-red), Poisson arrivals per lane, and IDM car following. A vehicle's
leader is found geometrically (the first other body that lies on its own path ahead), so queues,
turning arcs and merges are all handled by one rule, and a vehicle never drives into another.
The signal stop is a virtual standing obstacle at the stop line. Simulating 200 s takes well
under a second, so tests run it without rendering.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .presets import Preset
from .vehicles import real_colour

CLASSES = ("car", "van", "truck", "bus")
APPROACHES = ("S", "W", "N", "E")  # where a vehicle comes from
_ROT = {"S": 0.0, "W": -math.pi / 2, "N": math.pi, "E": math.pi / 2}  # local north -> heading
LANE_W = 3.5
MEDIAN = 0.5
DS = 0.25  # path sampling (m)
LOOK_N, LOOK_STEP = 40, 1.5  # look-ahead samples for the leader search
AXIS_N = 5  # points along a body's axis used as an obstacle
A_LAT = 2.0  # comfortable lateral acceleration on arcs (m/s^2)
STOP_SPEED = 0.1  # below this a vehicle counts as stopped (gt stopped_s)


@dataclass(frozen=True)
class Geometry:
    """Where the roads are: all road-plane sizes derive from the lane count."""

    centre: tuple[float, float]
    lanes: int
    road_len: float

    @property
    def half_width(self) -> float:  # carriageway half width (kerb to road axis)
        return MEDIAN / 2 + self.lanes * LANE_W

    @property
    def crosswalk(self) -> tuple[float, float]:  # distance band from the centre
        w = self.half_width
        return w + 0.6, w + 3.6

    @property
    def stop_line(self) -> float:
        return self.half_width + 4.4

    def lane_offset(self, k: int) -> float:
        return MEDIAN / 2 + (k + 0.5) * LANE_W

    def to_world(self, approach: str, xy: np.ndarray) -> np.ndarray:
        a = _ROT[approach]
        c, s = math.cos(a), math.sin(a)
        x, y = xy[:, 0], xy[:, 1]
        return np.stack([x * c - y * s + self.centre[0], x * s + y * c + self.centre[1]], axis=1)


@dataclass
class Path:
    approach: str
    lane: int
    move: str  # straight | left | right
    phase: int  # signal phase index that lets it go
    pts: np.ndarray  # (M, 2) world, uniform DS spacing
    hdg: np.ndarray  # (M,) math angle (CCW from east), radians
    v_env: np.ndarray  # (M,) speed envelope from curvature (braking ahead of arcs)
    s_stop: float  # arclength of the stop line
    s_box_out: float  # arclength where the path leaves the intersection area

    @property
    def length(self) -> float:
        return (len(self.pts) - 1) * DS


def _local_path(g: Geometry, lane: int, move: str) -> tuple[np.ndarray, list[float]]:
    """Polyline (heading north, coming from the south) and the arc radii used."""
    L, W, a = g.road_len, g.half_width, g.lane_offset(lane)
    pieces: list[np.ndarray] = []

    def line(p0, p1):
        n = max(2, int(math.hypot(p1[0] - p0[0], p1[1] - p0[1]) / 0.1))
        t = np.linspace(0, 1, n)[:, None]
        pieces.append(np.asarray(p0) * (1 - t) + np.asarray(p1) * t)

    def arc(cx, cy, r, a0, a1):
        n = max(4, int(abs(a1 - a0) * r / 0.1))
        al = np.linspace(a0, a1, n)
        pieces.append(np.stack([cx + r * np.cos(al), cy + r * np.sin(al)], axis=1))

    radii: list[float] = []
    if move == "straight":
        line((a, -L), (a, L))
    elif move == "left":
        r = W + a
        line((a, -L), (a, -W))
        arc(a - r, -W, r, 0.0, math.pi / 2)
        line((-W, a), (-L, a))
        radii.append(r)
    else:
        r = W + 3.0 - a
        line((a, -L), (a, -a - r))
        arc(a + r, -a - r, r, math.pi, math.pi / 2)
        line((a + r, -a), (L, -a))
        radii.append(r)
    return np.concatenate(pieces), radii


def build_path(g: Geometry, approach: str, lane: int, move: str, v_max: float = 16.0) -> Path:
    raw, _ = _local_path(g, lane, move)
    seg = np.hypot(*np.diff(raw, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-9])
    raw = raw[keep]
    s_raw = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(raw, axis=0).T))])
    s = np.arange(0.0, s_raw[-1] + 1e-9, DS)
    loc = np.stack([np.interp(s, s_raw, raw[:, 0]), np.interp(s, s_raw, raw[:, 1])], axis=1)
    d = np.gradient(loc, axis=0)
    hdg_loc = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    curv = np.abs(np.gradient(hdg_loc)) / DS
    curv = np.convolve(curv, np.ones(9) / 9, mode="same")
    v_lim = np.minimum(v_max, np.sqrt(A_LAT / np.maximum(curv, 1e-6)))
    v_env = v_lim.copy()
    b = 1.5
    for k in range(len(v_env) - 2, -1, -1):  # brake ahead of an arc at b m/s^2
        v_env[k] = min(v_env[k], math.sqrt(v_env[k + 1] ** 2 + 2 * b * DS))
    W = g.half_width
    s_stop = g.road_len - g.stop_line
    inside = (np.abs(loc[:, 0]) <= W + 4.0) & (np.abs(loc[:, 1]) <= W + 4.0)
    s_box_out = float(s[np.nonzero(inside)[0][-1]])
    group = 0 if approach in ("S", "N") else 2
    phase = group + (1 if move == "left" else 0)
    pts = g.to_world(approach, loc)
    hdg = hdg_loc + _ROT[approach]
    return Path(approach, lane, move, phase, pts, hdg, v_env, s_stop, s_box_out)


class Signals:
    """Fixed-time plan: per phase green, amber, all-red, in order 0..3 (see module doc)."""

    def __init__(self, p: Preset, offset_s: float) -> None:
        self.plan: list[tuple[int, str, float]] = []
        for ph in range(4):
            g = p.green_left_s if ph % 2 else p.green_through_s
            self.plan += [(ph, "G", g), (ph, "A", p.amber_s), (-1, "R", p.all_red_s)]
        self.cycle = sum(d for _, _, d in self.plan)
        self.offset = offset_s % self.cycle

    def states(self, t: float) -> list[str]:
        """'G', 'A' or 'R' for each of the 4 phases at time t."""
        out = ["R"] * 4
        tc = (t + self.offset) % self.cycle
        for ph, st, d in self.plan:
            if tc < d:
                if ph >= 0:
                    out[ph] = st
                return out
            tc -= d
        return out

    def red_s(self, phase: int) -> float:
        """How long a phase stays red in each cycle (amber excluded)."""
        g = sum(d for ph, st, d in self.plan if ph == phase)
        return self.cycle - g


# vehicle class: (length range, width, height, v_des, a_max, b_comf)
_DIMS = {
    "car": ((4.2, 4.8), (1.75, 1.85), (1.42, 1.55), 13.9, 1.6, 2.0),
    "van": ((5.0, 5.4), (1.95, 2.05), (2.1, 2.3), 13.0, 1.3, 2.0),
    "truck": ((8.0, 10.0), (2.45, 2.55), (3.1, 3.3), 11.5, 0.9, 1.6),
    "bus": ((11.8, 12.2), (2.55, 2.55), (3.05, 3.15), 11.5, 0.9, 1.6),
}

# body colours BGR with weights: white, black, dark grey (asphalt-like), silver, grey, ...
COLOURS = [
    ((232, 232, 230), 0.22), ((28, 28, 30), 0.13), ((78, 80, 82), 0.10),
    ((165, 165, 168), 0.13), ((112, 112, 115), 0.08), ((40, 40, 170), 0.07),
    ((140, 70, 25), 0.06), ((70, 30, 20), 0.05), ((60, 100, 60), 0.03),
    ((150, 185, 205), 0.04), ((20, 160, 220), 0.03), ((30, 30, 110), 0.04),
    ((200, 200, 200), 0.02),
]


# extra dark bodies of ``Preset.dark_frac``: black, anthracite, dark blue, dark brown
DARK_COLOURS = [(22, 22, 24), (38, 36, 34), (48, 30, 26), (26, 30, 42), (40, 40, 44)]


def luma(bgr) -> np.ndarray:
    """Rec. 601 luma of BGR colours (..., 3) -> (...)."""
    c = np.asarray(bgr, float)
    return 0.114 * c[..., 0] + 0.587 * c[..., 1] + 0.299 * c[..., 2]


class Traffic:
    """The whole traffic state as arrays; ``step(dt)`` advances it by dt seconds."""

    def __init__(self, p: Preset, rng: np.random.Generator) -> None:
        self.p, self.rng = p, rng
        self.geo = Geometry((p.centre_e, p.centre_n), p.lanes, p.road_len_m)
        self.signals = Signals(p, float(rng.uniform(0, 1000)))
        self.paths: list[Path] = []
        self.lane_paths: dict[tuple[str, int], dict[str, int]] = {}
        for ap in APPROACHES:
            for k in range(p.lanes):
                moves = ["straight"]
                if k == 0:
                    moves.append("left")
                if k == p.lanes - 1:
                    moves.append("right")
                d = {}
                for m in moves:
                    d[m] = len(self.paths)
                    self.paths.append(build_path(self.geo, ap, k, m))
                self.lane_paths[(ap, k)] = d
        # all paths concatenated so positions of every vehicle come from one fancy-index
        self._off = np.cumsum([0] + [len(pp.pts) for pp in self.paths])[:-1]
        self._len = np.array([len(pp.pts) for pp in self.paths])
        self._pts = np.concatenate([pp.pts for pp in self.paths]).astype(np.float64)
        self._hdg = np.concatenate([pp.hdg for pp in self.paths])
        self._venv = np.concatenate([pp.v_env for pp in self.paths])
        self._s_stop = np.array([pp.s_stop for pp in self.paths])
        self._s_box = np.array([pp.s_box_out for pp in self.paths])
        self._phase = np.array([pp.phase for pp in self.paths])
        self.t = -p.warmup_s
        self.next_id = 1
        self.lanes_all = [(ap, k) for ap in APPROACHES for k in range(p.lanes)]
        rate = p.arrivals_per_lane_h / 3600.0
        self._rate = rate
        self._next_arrival = self.t + rng.exponential(1 / rate, len(self.lanes_all))
        self._pending = np.zeros(len(self.lanes_all), int)
        f = ("id", "cls", "L", "Wd", "H", "path", "lane", "s", "v", "v_des", "a_max", "b",
             "stopped", "committed", "colour")
        self.f = f
        self.st: dict[str, np.ndarray] = {
            "id": np.zeros(0, int), "cls": np.zeros(0, int), "L": np.zeros(0), "Wd": np.zeros(0),
            "H": np.zeros(0), "path": np.zeros(0, int), "lane": np.zeros(0, int),
            "s": np.zeros(0), "v": np.zeros(0), "v_des": np.zeros(0), "a_max": np.zeros(0),
            "b": np.zeros(0), "stopped": np.zeros(0), "committed": np.zeros(0, bool),
            "colour": np.zeros((0, 3), np.uint8),
        }
        self.max_stopped_s = 0.0
        if p.palette == "real":
            self.look_rng = np.random.default_rng(rng.bit_generator.seed_seq.spawn(1)[0])

    # ------------------------------------------------------------------ geometry helpers
    def _at(self, path: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World position and heading at arclength s (broadcast over path)."""
        q = np.clip(s / DS, 0.0, self._len[path] - 1.0)
        k0 = np.minimum(np.floor(q).astype(int), self._len[path] - 2)
        f = (q - k0)[..., None]
        k0 = k0 + self._off[path]
        pos = self._pts[k0] * (1 - f) + self._pts[k0 + 1] * f  # linear: smooth motion
        hdg = self._hdg[k0] * (1 - f[..., 0]) + self._hdg[k0 + 1] * f[..., 0]
        return pos, hdg

    @property
    def n(self) -> int:
        return len(self.st["id"])

    # ------------------------------------------------------------------ spawning
    def _spawn(self) -> None:
        rng, p, st = self.rng, self.p, self.st
        due = self._next_arrival <= self.t
        while np.any(due):
            self._pending[due] += 1
            self._next_arrival[due] += rng.exponential(1 / self._rate, int(due.sum()))
            due = self._next_arrival <= self.t
        for li in np.nonzero(self._pending)[0]:
            ap, k = self.lanes_all[li]
            cls = int(rng.choice(4, p=np.asarray(p.class_mix) / sum(p.class_mix)))
            (l0, l1), (w0, w1), (h0, h1), vd, am, bc = _DIMS[CLASSES[cls]]
            L = float(rng.uniform(l0, l1))
            # room at the entry? vehicles on this lane's entry share the first straight
            same = st["lane"] == li
            gap, v_lead = 1e9, 0.0
            if np.any(same):
                rear = st["s"][same] - st["L"][same] / 2
                j = int(np.argmin(rear))
                gap = float(rear[j] - L)
                v_lead = float(st["v"][same][j])
            if gap < 7.0:
                continue
            moves = self.lane_paths[(ap, k)]
            move = "straight"
            if len(moves) > 1 and rng.random() < p.turn_frac:
                turns = [m for m in moves if m != "straight"]
                move = turns[int(rng.integers(len(turns)))]
                if CLASSES[cls] in ("truck", "bus") and move == "right":
                    move = "straight"  # tight kerb radius: big vehicles go straight
            v_des = vd * float(rng.uniform(0.9, 1.1))
            v0 = v_des if gap > 60 else min(v_des, v_lead)
            col = self._paint(rng, cls)
            new = {"id": self.next_id, "cls": cls, "L": L, "Wd": float(rng.uniform(w0, w1)),
                   "H": float(rng.uniform(h0, h1)), "path": moves[move], "lane": li,
                   "s": L / 2, "v": v0, "v_des": v_des, "a_max": am, "b": bc, "stopped": 0.0,
                   "committed": False, "colour": col}
            self.next_id += 1
            self._add(new)
            self._pending[li] -= 1

    def _paint(self, rng: np.random.Generator, cls: int) -> np.ndarray:
        """Body colour of a new vehicle (box palette, bus liveries, the preset's dark share;
        ``palette = "real"`` draws from its own stream so the traffic stays the same)."""
        p = self.p
        ci = int(rng.choice(len(COLOURS), p=np.array([w for _, w in COLOURS]) /
                            sum(w for _, w in COLOURS)))
        col = np.clip(np.array(COLOURS[ci][0]) * rng.uniform(0.9, 1.08) +
                      rng.normal(0, 4, 3), 0, 255).astype(np.uint8)
        livery = CLASSES[cls] == "bus" and rng.random() < 0.6
        if livery:
            col = np.array([30, 190, 235], np.uint8) if rng.random() < 0.5 else \
                np.array([225, 225, 222], np.uint8)
        if p.palette == "real" and not livery:
            col = real_colour(self.look_rng)
        if p.dark_frac > 0 and rng.random() < p.dark_frac:  # extra dark vehicles (dusk)
            base = DARK_COLOURS[int(rng.integers(len(DARK_COLOURS)))]
            col = np.clip(np.array(base) * rng.uniform(0.8, 1.1), 0, 255).astype(np.uint8)
        return col

    def _add(self, new: dict) -> None:
        st = self.st
        for key in self.f:
            arr = st[key]
            val = np.asarray(new[key], dtype=arr.dtype)
            st[key] = np.concatenate([arr, val.reshape((1,) + arr.shape[1:])])

    def seed_queues(self, rng: np.random.Generator, n_queued: tuple[int, int] = (2, 12),
                    headway_m: float = 35.0) -> None:
        """Fill every entry lane now: a standing queue of ``n_queued`` vehicles (uniform) from
        its stop line back, bumper to bumper at the jam gap, and free-flowing vehicles behind
        it (exponential spacing, mean ``headway_m``) that brake for it. With
        :meth:`all_red_now` the clip starts with every approach queued at red."""
        p = self.p
        mix = np.asarray(p.class_mix) / sum(p.class_mix)
        for li, (ap, k) in enumerate(self.lanes_all):
            moves = self.lane_paths[(ap, k)]
            front = self.paths[moves["straight"]].s_stop - 0.4
            n = int(rng.integers(n_queued[0], n_queued[1] + 1))
            j = 0
            while front > 12.0:
                cls = int(rng.choice(4, p=mix))
                (l0, l1), (w0, w1), (h0, h1), vd, am, bc = _DIMS[CLASSES[cls]]
                L = float(rng.uniform(l0, l1))
                move = "straight"
                if len(moves) > 1 and rng.random() < p.turn_frac:
                    turns = [m for m in moves if m != "straight"]
                    move = turns[int(rng.integers(len(turns)))]
                    if CLASSES[cls] in ("truck", "bus") and move == "right":
                        move = "straight"
                queued = j < n
                if not queued:
                    front -= float(rng.exponential(headway_m)) + 6.0
                s = front - L / 2
                if s - L / 2 < 2.0:
                    break
                v_des = vd * float(rng.uniform(0.9, 1.1))
                self._add({"id": self.next_id, "cls": cls, "L": L,
                           "Wd": float(rng.uniform(w0, w1)), "H": float(rng.uniform(h0, h1)),
                           "path": moves[move], "lane": li, "s": s,
                           "v": 0.0 if queued else v_des * float(rng.uniform(0.5, 0.9)),
                           "v_des": v_des, "a_max": am, "b": bc,
                           "stopped": float(rng.uniform(0, 40)) if queued else 0.0,
                           "committed": False, "colour": self._paint(rng, cls)})
                self.next_id += 1
                front = s - L / 2 - (p.jam_gap_m * float(rng.uniform(0.9, 1.3)) if queued
                                     else 0.0)
                j += 1

    def all_red_now(self, rng: np.random.Generator) -> None:
        """Shift the signal plan so an all-red interval (before a random phase) starts now."""
        sg = self.signals
        starts, tc = [], 0.0
        for ph, st_, d in sg.plan:
            if st_ == "R":
                starts.append(tc)
            tc += d
        sg.offset = (starts[int(rng.integers(len(starts)))] - self.t) % sg.cycle

    # ------------------------------------------------------------------ dynamics
    def step(self, dt: float) -> None:
        """Advance by dt: spawn, find leaders, IDM, stop lines, move, retire."""
        self._spawn()
        st, n = self.st, self.n
        self.t += dt
        if n == 0:
            return
        path, s, v, L = st["path"], st["s"], st["v"], st["L"]
        front = s + L / 2
        # bodies as AXIS_N points each
        u = np.linspace(-0.5, 0.5, AXIS_N)
        axis_s = s[:, None] + L[:, None] * u[None, :]
        axis_xy, _ = self._at(np.repeat(path[:, None], AXIS_N, 1), axis_s)  # (n, A, 2)
        dk = 0.5 + LOOK_STEP * np.arange(LOOK_N)
        look_xy, _ = self._at(np.repeat(path[:, None], LOOK_N, 1), front[:, None] + dk[None, :])
        gap = np.full(n, 1e3)
        v_lead = np.zeros(n)
        com = st["committed"]
        # (1) before the stop line the only possible leader is on the same entry lane
        unc = np.nonzero(~com)[0]
        if len(unc) > 1:
            lane = st["lane"][unc]
            order = np.lexsort((s[unc], lane))
            iu = unc[order]
            same = st["lane"][iu[:-1]] == st["lane"][iu[1:]]
            fol, lead = iu[:-1][same], iu[1:][same]
            gap[fol] = (s[lead] - L[lead] / 2) - front[fol]
            v_lead[fol] = v[lead]
        # (2) vehicles past a stop line: geometric search along each path's look-ahead
        cj = np.nonzero(com)[0]
        if len(cj):
            cx = axis_xy[cj, AXIS_N // 2]
            sparse = look_xy[:, ::4]  # every 6 m
            dc = np.hypot(sparse[:, :, None, 0] - cx[None, None, :, 0],
                          sparse[:, :, None, 1] - cx[None, None, :, 1]).min(1)  # (n, ncom)
            near = dc < (L[cj][None, :] / 2 + 3.0 + 3.0)
            near[cj, np.arange(len(cj))] = False
            ii, jc = np.nonzero(near)
            jj = cj[jc]
        else:
            ii = jj = np.zeros(0, int)
        if len(ii):
            _, h_front = self._at(path, front)
            _, h_mid = self._at(path, s)
            thr = (st["Wd"][ii] + st["Wd"][jj]) / 2 + 0.25
            lx, ly = look_xy[ii][:, :, None, 0], look_xy[ii][:, :, None, 1]
            ax, ay = axis_xy[jj][:, None, :, 0], axis_xy[jj][:, None, :, 1]
            d2 = ((lx - ax) ** 2 + (ly - ay) ** 2).min(-1)
            hit = d2 < (thr ** 2)[:, None]  # (pairs, LOOK_N)
            anyh = hit.any(1)
            kf = hit.argmax(1)
            # bumper gap: exact for a leader straight ahead, generous for a crossing body
            g_pair = np.where(anyh, dk[kf] + np.sqrt(d2[np.arange(len(kf)), kf]) - 0.5, 1e3)
            order = np.lexsort((-g_pair, ii))  # per i, the smallest gap is written last
            gi, gg, gj = ii[order], g_pair[order], jj[order]
            better = gg < gap[gi]
            gi, gg, gj = gi[better], gg[better], gj[better]
            gap[gi] = gg
            v_lead[gi] = np.maximum(0.0, v[gj] * np.cos(h_mid[gj] - h_front[gi]))
            hard = np.full(n, 1e3)
            hk = np.where(anyh, dk[kf], 1e3)[order][better]
            hard[gi] = hk
        else:
            hard = np.full(n, 1e3)
        # signals and the box rule: stop-line as a standing obstacle
        states = self.signals.states(self.t)
        ph = self._phase[path]
        s_stop = self._s_stop[path]
        d_stop = s_stop - front
        st["committed"] |= d_stop < 0
        in_box = st["committed"] & (s - L / 2 < self._s_box[path])
        box_phases = set(ph[in_box].tolist())
        sig = np.array(states)[ph]
        unc = ~st["committed"]
        must_stop = unc & ((sig == "R") | ((sig == "A") & (d_stop > v ** 2 / (2 * 3.0) + 0.5)))
        # box rule: do not enter while a vehicle of another phase is still in the box
        blocked_q = np.array([bool(box_phases - {q}) for q in range(4)])
        must_stop |= unc & blocked_q[ph] & (d_stop > v ** 2 / (2 * 4.0))
        # IDM
        a, b, T = st["a_max"], st["b"], 1.3
        k_env = np.clip(np.rint(front / DS).astype(int), 0, self._len[path] - 1) + self._off[path]
        v0 = np.minimum(st["v_des"], self._venv[k_env])
        v0 = np.maximum(v0, 0.5)

        def idm_int(gp, vl, s0):
            ss = s0 + np.maximum(0.0, v * T + v * (v - vl) / (2 * np.sqrt(a * b)))
            return -a * (ss / np.maximum(gp, 0.05)) ** 2

        acc = a * (1 - (v / v0) ** 4) + idm_int(gap, v_lead, self.p.jam_gap_m)
        acc_stop = a * (1 - (v / v0) ** 4) + idm_int(d_stop, 0.0, 0.4)
        acc = np.where(must_stop, np.minimum(acc, acc_stop), acc)
        acc = np.clip(acc, -9.0, a)
        v_new = np.maximum(0.0, v + acc * dt)
        # hard guarantee: never step into an obstacle
        room = np.minimum(np.minimum(gap - 0.8, hard - 0.3), np.where(must_stop, d_stop + 0.2, 1e3))
        v_new = np.minimum(v_new, np.maximum(0.0, room) / dt)
        st["s"] = s + v_new * dt
        st["v"] = v_new
        st["stopped"] = np.where(v_new < STOP_SPEED, st["stopped"] + dt, 0.0)
        if len(st["stopped"]):
            self.max_stopped_s = max(self.max_stopped_s, float(st["stopped"].max()))
        done = st["s"] - L / 2 > (self._len[path] - 1) * DS
        if np.any(done):
            for key in self.f:
                st[key] = st[key][~done]

    def run_until(self, t_end: float, dt: float) -> None:
        while self.t < t_end - 1e-9:
            self.step(dt)

    # ------------------------------------------------------------------ read-out
    def snapshot(self) -> dict[str, np.ndarray]:
        """Current vehicles: footprint centre x, y, math heading, speed and the static fields."""
        st = self.st
        xy, hdg = self._at(st["path"], st["s"])
        out = {k: st[k].copy() for k in self.f}
        out["x"], out["y"], out["hdg"] = xy[:, 0].copy(), xy[:, 1].copy(), hdg.copy()
        return out


def box_corners(x, y, hdg, L, W) -> np.ndarray:
    """(N, 4, 2) footprint corners (front-left, front-right, rear-right, rear-left)."""
    x, y, hdg, L, W = map(np.atleast_1d, (x, y, hdg, L, W))
    c, s = np.cos(hdg), np.sin(hdg)
    fx, fy = c * L / 2, s * L / 2
    lx, ly = -s * W / 2, c * W / 2
    cen = np.stack([x, y], -1)
    f, l = np.stack([fx, fy], -1), np.stack([lx, ly], -1)
    return np.stack([cen + f + l, cen + f - l, cen - f - l, cen - f + l], axis=1)


def overlaps(snap: dict[str, np.ndarray], margin: float = 0.0) -> list[tuple[int, int]]:
    """Pairs of vehicle ids whose footprints intersect (separating-axis test)."""
    x, y = snap["x"], snap["y"]
    n = len(x)
    if n < 2:
        return []
    cs = box_corners(x, y, snap["hdg"], snap["L"] - margin, snap["Wd"] - margin)
    out = []
    d = np.hypot(x[:, None] - x[None], y[:, None] - y[None])
    rad = np.hypot(snap["L"], snap["Wd"]) / 2
    for i, j in zip(*np.nonzero(np.triu(d < rad[:, None] + rad[None, :], 1))):
        sep = False
        for poly in (cs[i], cs[j]):
            for e in range(2):
                ax = poly[e + 1] - poly[e]
                nrm = np.array([-ax[1], ax[0]])
                pi, pj = cs[i] @ nrm, cs[j] @ nrm
                if pi.max() <= pj.min() or pj.max() <= pi.min():
                    sep = True
                    break
            if sep:
                break
        if not sep:
            out.append((int(snap["id"][i]), int(snap["id"][j])))
    return out


def compass_deg(hdg: np.ndarray) -> np.ndarray:
    """Math angle (CCW from east) -> heading clockwise from north, degrees [0, 360)."""
    return np.mod(90.0 - np.degrees(hdg), 360.0)
