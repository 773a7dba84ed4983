"""Vehicle looks, real-data loaders, degradation and queued starts of the simulator."""

from __future__ import annotations

import math
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from rspu.sim import degrade, drone, export, presets
from rspu.sim.looks import BOX, CROP, MODEL
from rspu.sim.scene import CLASSES, box_corners, overlaps

# small, fast camera: the same lens at half the resolution
SMALL = dict(width=480, height=480, fx=147.5, warmup_s=0.0, trees=0, cloud_cover=0.0)


def snap_of(cars, centre) -> dict:
    n = len(cars)
    dims = {"car": (4.6, 1.8, 1.45), "van": (5.2, 2.0, 2.2), "truck": (9.0, 2.5, 3.2),
            "bus": (12.0, 2.55, 3.1)}
    return {"id": np.arange(1, n + 1), "cls": np.array([CLASSES.index(c[3]) for c in cars]),
            "x": np.array([c[0] for c in cars], float) + centre[0],
            "y": np.array([c[1] for c in cars], float) + centre[1],
            "hdg": np.radians([c[2] for c in cars]),
            "L": np.array([dims[c[3]][0] for c in cars]),
            "Wd": np.array([dims[c[3]][1] for c in cars]),
            "H": np.array([dims[c[3]][2] for c in cars]), "v": np.zeros(n),
            "stopped": np.zeros(n), "colour": np.full((n, 3), 200, np.uint8)}


CARS = [(3.0, -5.0, 20.0, "car"), (-8.0, 6.0, 100.0, "car"), (12.0, 9.0, 45.0, "van"),
        (-14.0, -12.0, 0.0, "truck"), (18.0, -16.0, 80.0, "bus")]


def make_drone_set(root: Path) -> None:
    """A tiny drone set in the real layout: two training photos and one measuring photo, each
    with a bright car on asphalt, one car cut by the border."""
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    for name in ("0_1", "3_2", "6_1"):
        img = np.full((640, 640, 3), 90, np.uint8)
        cv2.rectangle(img, (100, 200), (194, 240), (230, 230, 230), -1)  # 94 x 40 px: 4.6 m
        cv2.rectangle(img, (400, 0), (440, 90), (30, 30, 30), -1)  # cut by the top border
        cv2.imwrite(str(root / "images" / f"{name}.jpg"), img)
        (root / "labels" / f"{name}.txt").write_text(
            f"0 {147 / 640} {220 / 640} {94 / 640} {40 / 640}\n"
            f"0 {420 / 640} {45 / 640} {40 / 640} {90 / 640}\n")


# ------------------------------------------------------------------------------ drone set
@pytest.mark.unit
def test_footprints_from_yolo_boxes(tmp_path):
    make_drone_set(tmp_path)
    fps = drone.footprints(tmp_path / "labels" / "0_1.txt", 640, 640)
    assert len(fps) == 2
    car, cut = fps
    assert car.length_m == pytest.approx(94 * drone.M_PER_PX)
    assert car.width_m == pytest.approx(40 * drone.M_PER_PX)
    assert car.yaw_deg == 0.0 and not car.partial
    assert (car.u, car.v) == pytest.approx((147, 220))
    assert cut.yaw_deg == 90.0 and cut.partial  # taller than wide, touching the top border


@pytest.mark.unit
def test_car_bank_refuses_measuring_groups(tmp_path):
    make_drone_set(tmp_path)
    for groups in ((5,), (0, 6), (9,)):
        with pytest.raises(ValueError, match="measuring only"):
            drone.CarBank(tmp_path, groups=groups)
        with pytest.raises(ValueError, match="measuring only"):
            list(drone.training_samples(tmp_path, groups=groups))
    bank = drone.CarBank(tmp_path)
    # the two training photos' whole cars only: not the border-cut ones, not group 6
    assert len(bank) == 2 and set(bank.sources) == {"0_1.jpg", "3_2.jpg"}
    assert bank[0].shape[1] > bank[0].shape[0]  # long axis horizontal
    names = [n for n, _, _ in drone.training_samples(tmp_path)]
    assert names == ["0_1.jpg", "3_2.jpg"]


# ------------------------------------------------------------------------------ looks
def render_once(seed: int, bank=None, **kw):
    p = replace(presets.get("default"), **SMALL, **kw)
    sim = export.Simulation(p, seed, 0.1, car_bank=bank)
    snap = snap_of(CARS, sim.cam.centre)
    return sim, snap, sim.renderer.render(snap, 0.0)


@pytest.mark.slow
def test_looks_are_deterministic_from_the_seed(tmp_path):
    make_drone_set(tmp_path)
    bank = drone.CarBank(tmp_path)
    kw = dict(model_frac=0.6, crop_frac=0.4)
    sim, _, (f1, i1, v1, _) = render_once(5, bank, **kw)
    _, _, (f2, i2, v2, _) = render_once(5, bank, **kw)
    assert np.array_equal(f1, f2) and np.array_equal(i1, i2) and v1 == v2

    def looks(s) -> tuple:
        return tuple((lk.kind, lk.variant, round(lk.gloss, 3)) for lk in
                     s.renderer.looks.cache.values())

    assert set(sim.renderer.looks.cache) >= {1, 2}
    # other seeds, other looks: render seeds until one differs (each render builds a whole
    # simulation, ~3 s; the first other seed already differs, the bound keeps the old six)
    seen = {looks(sim)}
    for s in range(6):
        seen.add(looks(render_once(s, bank, **kw)[0]))
        if len(seen) > 1:
            break
    assert len(seen) > 1


@pytest.mark.parametrize("kw,kind", [(dict(model_frac=1.0), MODEL),
                                     (dict(crop_frac=1.0), CROP)])
@pytest.mark.slow
def test_model_and_crop_silhouettes_are_whole_and_inside_the_box(tmp_path, kw, kind):
    make_drone_set(tmp_path)
    sim, snap, (frame, ids, vis, inside) = render_once(3, drone.CarBank(tmp_path), **kw)
    looks = sim.renderer.looks
    assert looks.cache[1].kind == kind  # the first car
    cam = sim.cam
    for i in range(len(CARS)):
        vid = i + 1
        blob = (ids == vid).astype(np.uint8)
        assert vis[vid] == int(blob.sum()) > 30
        # no holes: the filled outer contour is the blob itself
        cnts, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        filled = cv2.drawContours(np.zeros_like(blob), cnts, -1, 1, -1)
        assert (filled > blob).sum() <= 0.01 * blob.sum()
        # the footprint centre seen from the camera lands on the vehicle
        uv = cam.world_to_pixel(np.array([[snap["x"][i], snap["y"][i], 0.0]]))[0]
        assert ids[int(round(uv[1])), int(round(uv[0]))] == vid
        # and the silhouette stays within the projected box (a pixel of slack)
        fp = box_corners(snap["x"][i], snap["y"][i], snap["hdg"][i], snap["L"][i],
                         snap["Wd"][i])[0]
        cuv = cam.world_to_pixel(np.concatenate([np.column_stack([fp, np.zeros(4)]),
                                                 np.column_stack([fp, np.full(4, snap["H"][i])])]))
        vv, uu = np.nonzero(blob)
        assert uu.min() >= cuv[:, 0].min() - 2 and uu.max() <= cuv[:, 0].max() + 2
        assert vv.min() >= cuv[:, 1].min() - 2 and vv.max() <= cuv[:, 1].max() + 2


@pytest.mark.slow
def test_box_look_is_the_default_and_models_change_the_frame():
    sim, _, (f_box, _, _, _) = render_once(3)
    assert not sim.renderer.looks.enabled
    sim2, _, (f_model, _, _, _) = render_once(3, model_frac=1.0)
    assert all(lk.kind == MODEL for lk in sim2.renderer.looks.cache.values())
    assert not np.array_equal(f_box, f_model)
    assert BOX == 0


@pytest.mark.slow
def test_real_palette_keeps_the_traffic():
    p = replace(presets.get("dense"), warmup_s=30.0)
    a = export.Simulation(p, 2, 0.1).traffic.snapshot()
    b = export.Simulation(replace(p, palette="real"), 2, 0.1).traffic.snapshot()
    for k in ("id", "x", "y", "hdg", "L", "Wd", "H", "cls"):
        assert np.array_equal(a[k], b[k]), k
    assert not np.array_equal(a["colour"], b["colour"])
    lum = 0.114 * b["colour"][:, 0] + 0.587 * b["colour"][:, 1] + 0.299 * b["colour"][:, 2]
    assert (lum < 70).mean() > 0.25  # many dark bodies


# ------------------------------------------------------------------------------ traffic
@pytest.mark.slow
def test_queue_start_fills_every_lane_at_an_all_red():
    p = replace(presets.get("default"), queue_start=True, warmup_s=1.0)
    sim = export.Simulation(p, 11, 0.1)
    tr = sim.traffic
    assert tr.signals.states(tr.t) == ["R"] * 4
    snap = tr.snapshot()
    stopped = snap["v"] < 0.5
    for li in range(len(tr.lanes_all)):
        assert (stopped & (snap["lane"] == li)).sum() >= 2, tr.lanes_all[li]
    assert overlaps(snap, 0.05) == []
    for _ in range(300):  # and they drive off without running into each other
        tr.step(0.1)
        assert overlaps(tr.snapshot(), 0.05) == []


# ------------------------------------------------------------------------------ degrade
def frames_for_degrade(n=6) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    base = cv2.GaussianBlur(rng.integers(0, 255, (240, 240, 3), dtype=np.uint8), (0, 0), 2)
    return [np.roll(base, 3 * k, axis=1) for k in range(n)]


@pytest.mark.unit
def test_degrade_is_deterministic_from_its_seed():
    d = degrade.Degradation(gain=1.1, gain_jitter=0.03, gain_wander=0.1, gamma=1.1,
                            blur_sigma=0.8, noise_sigma=2.0)
    fr = frames_for_degrade()
    a = degrade.Degrader(d, 7).sequence(fr)
    b = degrade.Degrader(d, 7).sequence(fr)
    c = degrade.Degrader(d, 8).sequence(fr)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))
    assert degrade.draw(np.random.default_rng(3)) == degrade.draw(np.random.default_rng(3))


@pytest.mark.unit
@pytest.mark.skipif(not shutil.which("ffmpeg"), reason="needs ffmpeg (libx264)")
def test_h264_degrade_is_deterministic_and_loses_more_at_low_rates():
    fr = frames_for_degrade(10)
    lo = degrade.Degrader(degrade.Degradation(h264_kbps=60), 1).sequence(fr)
    lo2 = degrade.Degrader(degrade.Degradation(h264_kbps=60), 1).sequence(fr)
    hi = degrade.Degrader(degrade.Degradation(h264_kbps=2000), 1).sequence(fr)
    assert all(np.array_equal(x, y) for x, y in zip(lo, lo2))
    p_lo = np.mean([cv2.PSNR(a, b) for a, b in zip(fr, lo)])
    p_hi = np.mean([cv2.PSNR(a, b) for a, b in zip(fr, hi)])
    assert p_lo < p_hi - 1.0
    j = degrade.jpeg_approx(fr[0], 500)
    assert j.shape == fr[0].shape and 20 < cv2.PSNR(fr[0], j) < 60


# ------------------------------------------------------------------------------ random
@pytest.mark.unit
def test_random_sites_cover_the_drawn_ranges():
    ps = [presets.random_preset(s) for s in range(101, 121)]
    assert {p.extra["time_of_day"] for p in ps} == set(presets.TIMES_OF_DAY)
    for p in ps:
        assert 7.0 <= p.height_m <= 12.0 and 0.0 <= p.tilt_deg <= 5.0
        assert p.queue_start and p.palette == "real"
        assert 0 <= p.model_frac + p.crop_frac <= 1.0 + 1e-9
        if p.extra["time_of_day"] in ("dusk", "low-sun"):
            assert 5.0 <= p.sun_elevation_deg <= 15.0
        d = degrade.from_extra(p.extra)
        assert 250 <= d.h264_kbps <= 4000 and d.active
    assert presets.random_preset(105) == presets.random_preset(105)


@pytest.mark.slow
@pytest.mark.skipif(not shutil.which("ffmpeg"), reason="random sites encode H.264 (ffmpeg)")
def test_degraded_frames_keep_the_ground_truth():
    p = replace(presets.random_preset(104), **SMALL)
    raw = list(export.Simulation(p, 104, 0.3).frames())
    deg = list(export.Simulation(p, 104, 0.3, degrade=True).frames())
    assert len(raw) == len(deg) == 3
    for (s1, t1, f1, i1, o1), (s2, t2, f2, i2, o2) in zip(raw, deg):
        assert (s1, t1) == (s2, t2) and o1 == o2 and np.array_equal(i1, i2)
        assert not np.array_equal(f1, f2)
    assert math.isfinite(cv2.PSNR(raw[0][2], deg[0][2]))
    objs = raw[0][4]
    assert objs and all(o["look"] in ("box", "model", "crop") for o in objs)
