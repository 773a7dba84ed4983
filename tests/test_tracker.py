"""Tracker scenarios on synthetic ground-plane detections (deterministic, fast)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from rspu.config import HeadingConfig
from rspu.config import TrackingConfig as Tracking
from rspu.objects import Detection
from rspu.track import Tracker

SIG = 0.3  # detection position noise (m), 1 sigma


def det(x: float, y: float, rng: np.random.Generator, sig: float = SIG, yaw: float | None = None,
        length: float = 4.5, width: float = 1.8) -> Detection:
    """A noisy detection whose cov is the honest noise."""
    return Detection(
        x=x + rng.normal(0, sig), y=y + rng.normal(0, sig), cov=np.eye(2) * sig**2,
        length=length + rng.normal(0, 0.2), width=width + rng.normal(0, 0.1), yaw_deg=yaw,
        bbox=(0, 0, 10, 10),
    )


def heading_of(vx: float, vy: float) -> float:
    return math.degrees(math.atan2(vx, vy)) % 360.0


def angdiff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


class Sim:
    """Runs a tracker over frames of ground-truth positions and records GT -> track ID maps."""

    def __init__(self, cfg: Tracking | None = None, fps: float = 10.0, match_m: float = 2.0) -> None:
        self.tr = Tracker(cfg or Tracking())
        self.match_m = match_m
        self.assign: dict[int, list[tuple[float, int | None]]] = {}  # gt id -> [(t, track id)]
        self.reported: list[tuple[float, list]] = []

    def step(self, t: float, gt: dict[int, tuple[float, float]], dets: list[Detection]) -> list:
        self.tr.predict(t)
        self.tr.update(dets, t)
        rep = self.tr.reportable()
        self.reported.append((t, rep))
        ids = list(gt)
        if ids and rep:
            g = np.array([gt[i] for i in ids])
            p = np.array([[r.x, r.y] for r in rep])
            d = np.linalg.norm(g[:, None] - p[None], axis=-1)
            rr, cc = linear_sum_assignment(d)
            got = {ids[a]: rep[b].id for a, b in zip(rr, cc) if d[a, b] < self.match_m}
        else:
            got = {}
        for i in ids:
            self.assign.setdefault(i, []).append((t, got.get(i)))
        return rep

    def id_switches(self) -> int:
        """Number of times a GT object's matched track ID changes (gaps ignored), CLEAR-MOT style."""
        n = 0
        for seq in self.assign.values():
            last = None
            for _, tid in seq:
                if tid is None:
                    continue
                if last is not None and tid != last:
                    n += 1
                last = tid
        return n

    def ids_of(self, gid: int) -> set[int]:
        return {tid for _, tid in self.assign.get(gid, []) if tid is not None}

    def coverage(self, gid: int, t0: float = -1e9, t1: float = 1e9) -> float:
        s = [tid for t, tid in self.assign.get(gid, []) if t0 <= t <= t1]
        return sum(x is not None for x in s) / max(len(s), 1)


@pytest.mark.unit
def test_straight_constant_speed() -> None:
    rng = np.random.default_rng(1)
    sim = Sim()
    v, hdg = 10.0, 60.0
    vx, vy = v * math.sin(math.radians(hdg)), v * math.cos(math.radians(hdg))
    errs_v, errs_h = [], []
    for k in range(100):
        t = k * 0.1
        x, y = -30 + vx * t, -20 + vy * t
        rep = sim.step(t, {1: (x, y)}, [det(x, y, rng)])
        if t >= 1.0:
            assert len(rep) == 1
        if t >= 2.0:  # 0.3 m noise at 10 Hz: ~1 s of data are needed for 0.3 m/s
            errs_v.append(abs(rep[0].speed_mps - v))
            errs_h.append(angdiff(rep[0].heading_deg, hdg))
    assert sim.ids_of(1) == {1}
    assert max(errs_v) < 0.3, max(errs_v)
    assert max(errs_h) < 3.0, max(errs_h)


@pytest.mark.unit
def test_stop_60s_then_leave() -> None:
    rng = np.random.default_rng(2)
    sim = Sim()
    # 0-4 s at 10 m/s north, brake at 2.5 m/s^2 for 4 s (20 m), stop 60 s, then accelerate at 2 m/s^2.
    t_brake, t_stop, t_go = 4.0, 8.0, 68.0
    y_brake = 40.0
    y_stop = y_brake + 20.0

    def pos(t: float) -> tuple[float, float]:
        if t < t_brake:
            return 0.0, y_brake - 10.0 * (t_brake - t)
        if t < t_stop:
            s = t - t_brake
            return 0.0, y_brake + 10.0 * s - 1.25 * s * s
        if t < t_go:
            return 0.0, y_stop
        s = t - t_go
        return 0.0, y_stop + s * s

    stopped_vals, n_rep_stop, speeds = [], 0, []
    for k in range(int(76.0 * 10)):
        t = k * 0.1
        x, y = pos(t)
        rep = sim.step(t, {1: (x, y)}, [det(x, y, rng, yaw=0.0)])
        if t_stop + 2.0 <= t <= t_go:
            assert len(rep) == 1, t
            n_rep_stop += 1
            stopped_vals.append(rep[0].stopped)
            speeds.append(rep[0].speed_mps)
            assert angdiff(rep[0].heading_deg, 0.0) < 10.0
        if t >= t_go + 2.0:
            assert len(rep) == 1 and not rep[0].stopped, t
            assert angdiff(rep[0].heading_deg, 0.0) < 10.0
    assert sim.ids_of(1) == {1}
    assert all(stopped_vals), sum(not s for s in stopped_vals)
    assert max(speeds) < 0.3, max(speeds)


@pytest.mark.unit
def test_queue_of_stopped_cars() -> None:
    rng = np.random.default_rng(3)
    sim = Sim()
    cars = {i: (3.5, 10.0 + 6.5 * i) for i in range(5)}
    for k in range(600):
        t = k * 0.1
        sim.step(t, cars, [det(x, y, rng, yaw=0.0) for x, y in cars.values()])
    assert sim.id_switches() == 0
    ids = set().union(*(sim.ids_of(i) for i in cars))
    assert len(ids) == 5
    assert all(sim.coverage(i, 0.5) == 1.0 for i in cars)
    assert all(r.stopped for r in sim.reported[-1][1])


@pytest.mark.unit
@pytest.mark.parametrize("offset_s", [0.0, 0.35, 0.7])
def test_perpendicular_crossing_no_swap(offset_s: float) -> None:
    """Two cars at 8 m/s cross the same point; offset_s apart in time (0 = both at once)."""
    rng = np.random.default_rng(4)
    sim = Sim()
    for k in range(80):
        t = k * 0.1
        a = (-32.0 + 8.0 * t, 0.0)  # eastbound
        b = (0.0, -32.0 + 8.0 * (t - offset_s))  # northbound
        dets = [det(*a, rng, yaw=90.0), det(*b, rng, yaw=0.0)]
        if offset_s == 0.0 and abs(t - 4.0) < 0.25:
            dets = [det(0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), rng)]  # merged blob at the centre
        sim.step(t, {1: a, 2: b}, dets)
    assert sim.id_switches() == 0
    assert len(sim.ids_of(1)) == 1 and len(sim.ids_of(2)) == 1
    assert sim.ids_of(1) != sim.ids_of(2)


@pytest.mark.unit
def test_occlusion_1p5s_keeps_id() -> None:
    rng = np.random.default_rng(5)
    sim = Sim()
    for k in range(80):
        t = k * 0.1
        x, y = 12.0 * t - 40.0, 5.0
        dets = [] if 3.0 <= t < 4.5 else [det(x, y, rng)]
        sim.step(t, {1: (x, y)}, dets)
    assert sim.ids_of(1) == {1}
    assert sim.coverage(1, 4.5) == 1.0


@pytest.mark.unit
def test_misses_and_clutter_never_confirmed() -> None:
    rng = np.random.default_rng(6)
    sim = Sim()
    real_ids = set()
    for k in range(600):
        t = k * 0.1
        x, y = -40.0 + 6.0 * (t % 14.0), 2.0
        dets = [det(x, y, rng)] if rng.random() > 0.05 else []
        n_cl = rng.poisson(2.0)
        dets += [det(*rng.uniform(-50, 50, 2), rng) for _ in range(n_cl)]
        rep = sim.step(t, {1: (x, y)}, dets)
        for r in rep:
            # (a track may coast <= coast_s after the car "teleports" back to the start)
            assert math.hypot(r.x - x, r.y - y) < 3.0 or t % 14.0 < 0.65, (t, r)
            real_ids.add(r.id)
    # the car "teleports" back every 14 s (5 passes); each pass is at most one new ID
    assert len(real_ids) <= 5
    assert sim.coverage(1, 0.5) > 0.9


@pytest.mark.unit
def test_dropped_frames() -> None:
    rng = np.random.default_rng(7)
    sim = Sim()
    for k in range(40):
        t = k * 0.3
        x, y = 4.0, -40.0 + 13.0 * t
        rep = sim.step(t, {1: (x, y)}, [det(x, y, rng)])
        if k >= 4:
            assert len(rep) == 1
            assert abs(rep[0].speed_mps - 13.0) < 1.0
    assert sim.ids_of(1) == {1}


def turn_path(v: float = 5.0, rad: float = 12.0, ramp: float = 1.0, t_in: float = 3.0,
              t_out: float = 3.0, dt: float = 0.1) -> list[tuple[float, float, float, float]]:
    """(t, x, y, heading) of a 90 deg right turn of radius rad at speed v.

    The yaw rate ramps linearly over `ramp` seconds at entry and exit (clothoids, as real
    steering does); ramp=0 is the textbook quarter circle with a yaw-rate step.
    """
    w = v / rad
    tc = (math.pi / 2) / w - ramp
    n_sub = 50
    h, x, y = 0.0, 0.0, -v * t_in
    out = []
    for k in range(int(round((t_in + 2 * ramp + tc + t_out) / dt))):
        t = k * dt
        out.append((t, x, y, math.degrees(h)))
        for i in range(n_sub):
            tt = t + (i + 0.5) * dt / n_sub - t_in
            if tt < 0 or tt > 2 * ramp + tc:
                om = 0.0
            elif tt < ramp:
                om = w * tt / ramp
            elif tt < ramp + tc:
                om = w
            else:
                om = w * (2 * ramp + tc - tt) / ramp
            h += om * dt / n_sub
            x += v * math.sin(h) * dt / n_sub
            y += v * math.cos(h) * dt / n_sub
    return out


def _turn_errors(cfg: Tracking, sig: float, ramp: float, seed: int, yaw_sig: float | None) -> list:
    rng = np.random.default_rng(seed)
    sim = Sim(cfg)
    errs = []
    for t, x, y, h in turn_path(ramp=ramp):
        yaw = None if yaw_sig is None else (h + rng.normal(0, yaw_sig)) % 180.0
        rep = sim.step(t, {1: (x, y)}, [det(x, y, rng, sig=sig, yaw=yaw)])
        if t >= 1.0:
            assert len(rep) == 1
            errs.append(angdiff(rep[0].heading_deg, h))
    assert sim.ids_of(1) == {1}
    return errs


@pytest.mark.unit
@pytest.mark.parametrize("seed", [8, 9])
def test_turning_car_with_footprint_yaw(seed: int) -> None:
    """Quarter circle r=12 m at 5 m/s, 0.3 m noise: velocity heading + independent yaw (3 deg)."""
    cfg = Tracking(heading=HeadingConfig(yaw_fuse=1.0))
    errs = _turn_errors(cfg, 0.3, 0.0, seed, yaw_sig=3.0)
    assert max(errs) < 10.0, max(errs)


@pytest.mark.unit
@pytest.mark.parametrize("seed", [8, 9])
def test_turning_car_velocity_only(seed: int) -> None:
    """Without yaw the heading lags the turn entry (a CV/CA IMM needs ~0.5-1 s to see a turn
    in 0.15 m noise); regression bounds measured on this implementation, see the report."""
    errs = _turn_errors(Tracking(), 0.15, 1.0, seed, yaw_sig=None)
    assert max(errs) < 15.0, max(errs)
    assert float(np.mean(errs)) < 4.0, float(np.mean(errs))
    errs = _turn_errors(Tracking(), 0.3, 0.0, seed, yaw_sig=None)
    assert max(errs) < 22.0, max(errs)


@pytest.mark.unit
def test_yaw_echo_is_ignored() -> None:
    """box3d returns the heading prior as its yaw: fusing that must not bias the heading."""
    cfg = Tracking(heading=HeadingConfig(yaw_fuse=1.0))
    rng = np.random.default_rng(14)
    tr = Tracker(cfg)
    hdg = None
    for t, x, y, h in turn_path(ramp=1.0):
        tr.update([det(x, y, rng, sig=0.15, yaw=hdg)], t)
        rep = tr.reportable()
        hdg = rep[0].heading_deg if rep and rep[0].hits >= 3 else None
    assert angdiff(rep[0].heading_deg, 90.0) < 3.0


@pytest.mark.unit
def test_never_moving_uses_yaw() -> None:
    rng = np.random.default_rng(9)
    tr = Tracker(Tracking())
    for k in range(30):
        tr.update([det(5.0, 5.0, rng, yaw=(250.0 + rng.normal(0, 2)) % 360)], k * 0.1)
    (r,) = tr.reportable()
    assert r.stopped
    assert angdiff(r.heading_deg, 70.0) < 5.0  # 250 folded to the one nearest the default 0


@pytest.mark.unit
def test_predict_is_pure() -> None:
    rng = np.random.default_rng(10)
    a, b = Tracker(Tracking()), Tracker(Tracking())
    for k in range(50):
        t = k * 0.1
        dets = [det(8.0 * t, 0.0, rng), det(0.0, 30 - 5.0 * t, rng)]
        p1 = a.predict(t)
        p2 = a.predict(t)
        assert [(p.id, p.x, p.y) for p in p1] == [(p.id, p.x, p.y) for p in p2]
        a.predict(t + 0.05)
        ra = a.update(dets, t)
        rb = b.update(dets, t)
        assert [(r.id, r.x, r.vx, r.det_index) for r in ra] == [(r.id, r.x, r.vx, r.det_index) for r in rb]


def lane_scene(seed: int, n_cars: int = 20, t_end: float = 90.0):
    """Crossing lanes with a signal: E-W and N-S traffic alternate 20 s green each.

    Cars queue 7 m apart behind a stop line 8 m before the centre and move at 10 m/s with
    2.5 m/s^2 braking/acceleration (kinematic car-following). Yields (t, gt, dets).
    """
    rng = np.random.default_rng(seed)
    lanes = [  # (origin, direction unit vector, lateral offset vector)
        (np.array([-60.0, -1.75]), np.array([1.0, 0.0])),
        (np.array([60.0, 1.75]), np.array([-1.0, 0.0])),
        (np.array([1.75, -60.0]), np.array([0.0, 1.0])),
        (np.array([-1.75, 60.0]), np.array([0.0, -1.0])),
    ]
    cars = []
    for i in range(n_cars):
        lane = i % 4
        cars.append({"id": i + 1, "lane": lane, "s": -12.0 * (i // 4), "v": 10.0, "t0": 0.0})
    stop_s = 60.0 - 8.0 - 2.5  # front bumper at the stop line
    dt = 0.1
    t = 0.0
    while t < t_end:
        green_ew = (t // 20.0) % 2 == 0
        by_lane: dict[int, list] = {}
        for c in cars:
            by_lane.setdefault(c["lane"], []).append(c)
        for lane, cs in by_lane.items():
            cs.sort(key=lambda c: -c["s"])
            green = green_ew if lane < 2 else not green_ew
            lead_s = None
            for c in cs:
                target = 1e9
                if not green and c["s"] < stop_s + 0.5:
                    target = stop_s
                if lead_s is not None:
                    target = min(target, lead_s - 7.0)
                gap = target - c["s"]
                v_safe = math.sqrt(max(0.0, 2 * 2.5 * max(gap, 0.0)))
                v_des = min(10.0, v_safe)
                c["v"] = min(v_des, c["v"] + 2.5 * dt) if v_des > c["v"] else max(v_des, c["v"] - 4.0 * dt)
                c["s"] += c["v"] * dt
                lead_s = c["s"]
        gt, dets = {}, []
        for c in cars:
            o, u = lanes[c["lane"]]
            if 0.0 <= c["s"] <= 120.0:
                p = o + u * c["s"]
                gt[c["id"]] = (float(p[0]), float(p[1]))
                if rng.random() > 0.05:
                    yaw = heading_of(*u) % 180.0
                    dets.append(det(float(p[0]), float(p[1]), rng, yaw=yaw))
        dets += [det(*rng.uniform(-60, 60, 2), rng) for _ in range(rng.poisson(1.0))]
        yield t, gt, dets
        t = round(t + dt, 6)


@pytest.mark.slow
def test_crossing_lanes_regression() -> None:
    """20 cars, 4 approaches, signal stops, 5 % misses, clutter: ID switches <= baseline."""
    total_sw, cov = 0, []
    for seed in (11, 12):
        sim = Sim()
        for t, gt, dets in lane_scene(seed):
            sim.step(t, gt, dets)
        total_sw += sim.id_switches()
        cov += [sim.coverage(g) for g in sim.assign]
    assert total_sw <= 2, total_sw
    assert np.mean(cov) > 0.9, np.mean(cov)


@pytest.mark.unit
def test_speed_50x50() -> None:
    rng = np.random.default_rng(13)
    tr = Tracker(Tracking())
    base = np.stack(np.meshgrid(np.arange(10) * 8.0, np.arange(5) * 8.0), -1).reshape(-1, 2)
    vel = rng.normal(0, 5, (50, 2))
    times = []
    for k in range(60):
        t = k * 0.1
        dets = [det(*(base[i] + vel[i] * t), rng, sig=0.2) for i in range(50)]
        t0 = time.process_time()  # CPU time: the box is shared, wall time is noisy
        tr.predict(t)
        tr.update(dets, t)
        tr.reportable()
        times.append(time.process_time() - t0)
    assert len(tr.reportable()) >= 45
    med = float(np.median(times[10:]))
    assert med < 0.004, med  # target < 2 ms (measured ~1.4 ms); 2x headroom for a loaded box


@pytest.mark.unit
def test_queue_discharge_no_swap() -> None:
    """5 cars 6.5 m apart stand 20 s, then leave one after another (2 m/s^2, 1 s apart)."""
    rng = np.random.default_rng(15)
    sim = Sim()
    y0 = [10.0 + 6.5 * i for i in range(5)]  # car 0 at the front (north-most is last: drive south)
    for k in range(450):
        t = k * 0.1
        gt = {}
        for i in range(5):
            s = max(0.0, t - 20.0 - 1.0 * i)
            gt[i] = (3.5, y0[i] - min(s * s, 10.0 * s - 25.0 if s > 5 else s * s))
        sim.step(t, gt, [det(x, y, rng, yaw=0.0) for x, y in gt.values()])
    assert sim.id_switches() == 0
    assert len(set().union(*(sim.ids_of(i) for i in range(5)))) == 5
    assert not any(r.stopped for r in sim.reported[-1][1])


@pytest.mark.unit
def test_edge_cases_and_ids() -> None:
    tr = Tracker(Tracking())
    assert tr.predict(0.0) == [] and tr.update([], 0.0) == [] and tr.reportable() == []
    rng = np.random.default_rng(16)
    bad = det(0.0, 0.0, rng)
    bad.cov = np.full((2, 2), np.nan)  # invalid covariance -> fallback meas_sigma_m
    tr.update([bad, det(20.0, 0.0, rng)], 0.1)
    tr.update([det(0.0, 0.0, rng), det(20.0, 0.0, rng)], 0.1)  # same time again (dt = 0)
    tr.update([det(0.0, 0.0, rng), det(20.0, 0.0, rng)], 0.05)  # time going backwards
    for k in range(2, 6):
        tr.update([det(0.0, 0.0, rng), det(20.0, 0.0, rng)], k * 0.1)
    ids = sorted(r.id for r in tr.reportable())
    assert ids == [1, 2]
    for r in tr.reportable():
        assert np.all(np.isfinite(r.cov)) and 0.0 <= r.heading_deg < 360.0
    # lose everything, then a new car: a new, larger ID (never reused)
    for k in range(6, 40):
        tr.update([], k * 0.1)
    assert tr.update([], 4.0) == []
    for k in range(41, 45):
        tr.update([det(5.0, 5.0, rng)], k * 0.1)
    assert [r.id for r in tr.reportable()] == [3]


@pytest.mark.unit
def test_config_fields_load() -> None:
    from rspu import config

    cfg = config.from_dict({"tracking": {"gates": {"gate_m": 5.0}, "coast": {"coast_s": 0.3},
                                         "motion": {"imm_models": "cv2"}}})
    assert cfg.tracking.gates.gate_m == 5.0 and cfg.tracking.coast.coast_s == 0.3
    Tracker(cfg.tracking).update([], 0.0)
    with pytest.raises(config.ConfigError):
        config.from_dict({"tracking": {"motion": {"imm_models": "nope"}}})
    assert "[tracking]" in config.to_toml(cfg)
