"""Scene interpreter: rendered synthetic silhouettes -> the vehicles that made them."""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest

from rspu import config as config_mod
from rspu.geometry.camera import FisheyeCamera
from rspu.interpret.interpreter import Interpreter
from rspu.interpret.lanes import LaneField
from rspu.interpret.raster import SHADOW, VEHICLE, rect_corners
from rspu.interpret.sun import SunEstimator
from rspu.objects import Track

pytestmark = pytest.mark.unit


def _cfg(budget_ms: float = 500.0, **interp) -> config_mod.Config:
    """The default scene's camera; a generous search budget (these tests check results, not
    time: a loaded test machine must not change them)."""
    return config_mod.from_dict({"interpret": {"budget_ms": budget_ms, "budget_evals": 20000,
                                               **interp}, "camera": {
        "K": [[295.0, 0.0, 479.5], [0.0, 295.0, 479.5], [0.0, 0.0, 1.0]],
        "D": [0.01, -0.002, 0.001, -0.0002],
        "rvec": [-3.1071187956081254, 0.3265713448920017, 0.0028499449511234223],
        "tvec": [0.0, -0.16579786115414955, 9.498553103985717]}})


def _box_mask(cam: FisheyeCamera, boxes, shape=(960, 960)) -> np.ndarray:
    """Image silhouettes of boxes (x, y, yaw, L, W, H): convex hull of the 8 projected corners."""
    m = np.zeros(shape, np.uint8)
    for x, y, yaw, L, W, H in boxes:
        F = rect_corners(x, y, yaw, L, W)
        pts = np.vstack([np.hstack([F, np.zeros((4, 1))]), np.hstack([F, np.full((4, 1), H)])])
        uv = cam.world_to_pixel(pts)
        cv2.fillConvexPoly(m, cv2.convexHull(uv.astype(np.float32)).astype(np.int32), 255)
    return m


def _shadow_mask(cam: FisheyeCamera, boxes, d, shape=(960, 960)) -> np.ndarray:
    """Image of the boxes' cast shadows on the road (ground polygons hull(F u F + h d))."""
    m = np.zeros(shape, np.uint8)
    for x, y, yaw, L, W, H in boxes:
        F = rect_corners(x, y, yaw, L, W)
        S = cv2.convexHull(np.vstack([F, F + H * np.asarray(d)]).astype(np.float32)).reshape(-1, 2)
        # densify the polygon edges so the fisheye curvature is followed
        pts = []
        for a, b in zip(S, np.roll(S, -1, 0)):
            for s in np.linspace(0, 1, 8, endpoint=False):
                pts.append(a + s * (b - a))
        pts = np.array(pts)
        uv = cam.world_to_pixel(np.hstack([pts, np.zeros((len(pts), 1))]))
        cv2.fillPoly(m, [uv.astype(np.int32)], 255)
    return m


def _match(found, truth, tol):
    used, hits = set(), 0
    for x, y, *_ in truth:
        best = min((k for k in range(len(found)) if k not in used),
                   key=lambda k: math.hypot(found[k][0] - x, found[k][1] - y), default=None)
        if best is not None and math.hypot(found[best][0] - x, found[best][1] - y) <= tol:
            used.add(best)
            hits += 1
    return hits


def test_queue_of_boxes_is_explained_by_as_many_vehicles():
    # the lane (a config polyline: queues are filled only along lanes the field knows)
    cfg = _cfg(chains=True, lanes=[[[-5.0, 12.0], [45.0, 12.0]]])
    cam = FisheyeCamera.from_config(cfg.camera)
    it = Interpreter(cfg.interpret, cfg.detection, cam)
    # a queue of 6 cars, bumper to bumper (0.8-1.2 m gaps) along an eastbound lane 12 m north
    xs = [6.0, 11.6, 17.0, 22.7, 28.3, 33.8]
    truth = [(x, 12.0, 90.0, 4.5, 1.8, 1.5) for x in xs]
    mask = _box_mask(cam, truth)
    assert len(cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)[0]) == 1
    # the fast path's view: one blob, one (oversized) footprint in the middle
    from rspu.objects import Detection
    big = Detection(x=20.0, y=12.0, cov=np.eye(2), length=33.0, width=1.8, yaw_deg=90.0,
                    bbox=(0, 0, 1, 1))
    t0 = time.perf_counter()
    res = it.interpret(mask, None, [big], [], 0.0)
    dt = time.perf_counter() - t0
    found = [(d.x, d.y) for d in res.detections]
    assert len(found) == 6, found
    assert _match(found, truth, 0.3) >= 5, (found, dt)
    assert _match(found, truth, 0.5) == 6, (found, dt)
    # without a lane there, the same silhouette is not filled with a chain
    it2 = Interpreter(_cfg(chains=True).interpret, cfg.detection, cam)
    assert len(it2.interpret(mask, None, [big], [], 0.0).detections) == 0


def test_seeded_queue_keeps_track_ids():
    cfg = _cfg()
    cam = FisheyeCamera.from_config(cfg.camera)
    it = Interpreter(cfg.interpret, cfg.detection, cam)
    xs = [-30.0, -24.5, -19.0, -13.4]
    truth = [(x, -4.0, 90.0, 4.5, 1.8, 1.5) for x in xs]
    mask = _box_mask(cam, truth)
    # a creeping queue: predictions a little off (the tracker's lag), ids 11..14
    pred = [Track(id=11 + k, state="confirmed", x=x + 0.3, y=-4.2, vx=0.5, vy=0.0, cov=np.eye(2) * 0.1,
                  length=4.5, width=1.8, heading_deg=90.0, speed_mps=0.5, stopped=False, first_t=0.0,
                  last_t=0.0, hits=30, bbox=(0, 0, 1, 1)) for k, x in enumerate(xs)]
    res = it.interpret(mask, None, [], pred, 1.0)
    got = {d.track_id: (d.x, d.y) for d in res.detections}
    assert set(got) == {11, 12, 13, 14}
    for k, x in enumerate(xs):
        gx, gy = got[11 + k]
        assert math.hypot(gx - x, gy + 4.0) <= 0.3, (k, got[11 + k])


def test_seed_without_pixels_is_reported_gone_after_the_horizon():
    cfg = _cfg()
    cam = FisheyeCamera.from_config(cfg.camera)
    it = Interpreter(cfg.interpret, cfg.detection, cam)
    p = Track(id=5, state="confirmed", x=10.0, y=3.0, vx=10.0, vy=0.0, cov=np.eye(2) * 0.1,
              length=4.5, width=1.8, heading_deg=90.0, speed_mps=10.0, stopped=False, first_t=0.0,
              last_t=0.0, hits=30, bbox=(0, 0, 1, 1))
    empty = np.zeros((960, 960), np.uint8)
    gone_at = None
    for k in range(10):
        r = it.interpret(empty, None, [], [p], 0.1 * k)
        if 5 in r.gone:
            gone_at = 0.1 * k
            break
    assert gone_at is not None and 0.4 <= gone_at <= 0.7


def test_sun_direction_recovered_from_rendered_shadows():
    cfg = _cfg()
    cam = FisheyeCamera.from_config(cfg.camera)
    it = Interpreter(cfg.interpret, cfg.detection, cam)
    sun = np.array([-0.452, -0.646, 0.616])  # azimuth 215 deg, elevation 38 deg
    d = -sun[:2] / sun[2]
    est = SunEstimator(min_vehicles=3)
    rng = np.random.default_rng(0)
    for k in range(8):
        x, y = rng.uniform(-25, 25, 2)
        yaw = float(rng.choice([0.0, 90.0]))
        box = [(x, y, yaw, 4.5, 1.8, 1.5)]
        veh = _box_mask(cam, box)
        sh = cv2.bitwise_and(_shadow_mask(cam, box, d), cv2.bitwise_not(veh))
        lab = it.labels_for(veh, sh)
        assert (lab == SHADOW).any() and (lab == VEHICLE).any()
        est.observe(it.rs, lab, rect_corners(x, y, yaw, 4.5, 1.8), 1.5)
    got = est.direction()
    assert got is not None
    az = lambda v: math.degrees(math.atan2(v[0], v[1])) % 360.0  # noqa: E731
    assert abs(math.remainder(az(got) - az(d), 360.0)) <= 10.0, (got, d)
    assert abs(np.hypot(*got) - np.hypot(*d)) <= 0.35, (got, d)


def test_lane_field_learns_a_heading():
    lf = LaneField(np.zeros(2), 60.0)
    trk = lambda x, y, h: Track(id=1, state="confirmed", x=x, y=y, vx=0, vy=0, cov=np.eye(2),  # noqa: E731
                                length=4.5, width=1.8, heading_deg=h, speed_mps=10.0, stopped=False,
                                first_t=0, last_t=0, hits=10, bbox=(0, 0, 1, 1))
    for k in range(20):
        lf.update([trk(-20.0 + 2.0 * k, 7.0, 92.0), trk(10.0, -30.0 + 2 * k, 1.0)])
    a = lf.axis(0.0, 7.0)
    assert a is not None and abs(math.remainder(a - 92.0, 180.0)) < 6.0
    b = lf.axis(10.0, -10.0)
    assert b is not None and abs(math.remainder(b - 1.0, 180.0)) < 6.0
    assert lf.axis(-50.0, -50.0) is None
    lf2 = LaneField(np.zeros(2), 60.0)
    assert lf2.load_state(lf.state()) and lf2.axis(0.0, 7.0) == a


def test_interpreter_state_round_trips():
    cfg = _cfg()
    cam = FisheyeCamera.from_config(cfg.camera)
    it = Interpreter(cfg.interpret, cfg.detection, cam)
    it.lanes.add(3.0, 4.0, 45.0, 10.0)
    st = it.state()
    it2 = Interpreter(cfg.interpret, cfg.detection, cam)
    assert it2.load_state(st)
    assert it2.lanes.axis(3.0, 4.0) == it.lanes.axis(3.0, 4.0)
    assert not it2.load_state({"version": 99})
