"""rspu simulate: geometry of the rendered boxes, ground truth, config round trip, traffic."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from rspu import config
from rspu.cmd import simulate as simulate_cmd
from rspu.geometry.camera import FisheyeCamera
from rspu.sim import export as cli
from rspu.sim import presets
from rspu.sim.render import SCORED_RANGE_M
from rspu.sim.scene import CLASSES, Traffic, box_corners, overlaps


@pytest.fixture(scope="module")
def sim():
    p = replace(presets.get("default"), warmup_s=5.0, trees=0, cloud_cover=0.0)
    return cli.Simulation(p, seed=3, seconds=1.0)


def one_vehicle(x, y, hdg_deg, cls="van", L=5.2, W=2.0, H=2.2, vid=7) -> dict:
    return {
        "id": np.array([vid]), "cls": np.array([CLASSES.index(cls)]), "x": np.array([x]),
        "y": np.array([y]), "hdg": np.array([math.radians(hdg_deg)]), "L": np.array([L]),
        "Wd": np.array([W]), "H": np.array([H]), "v": np.array([0.0]),
        "stopped": np.array([12.0]), "colour": np.array([[200, 200, 200]], np.uint8),
    }


def empty() -> dict:
    snap = one_vehicle(0, 0, 0)
    return {k: v[:0] for k, v in snap.items()}


@pytest.mark.slow
@pytest.mark.parametrize("x,y,hdg", [(6.0, -14.0, 90.0), (-20.0, 8.0, 30.0), (3.0, 2.0, -60.0),
                                     (30.0, -40.0, 0.0)])
def test_box_footprint_projects_where_the_camera_says(sim, x, y, hdg):
    cam = sim.cam
    snap = one_vehicle(x, y, hdg)
    frame, ids, vis, inside = sim.renderer.render(snap, 0.0)
    blob = ids == 7
    assert inside == {7} and vis[7] == int(blob.sum()) > 50
    # the footprint centre, seen through the camera, lands inside the blob, and its ground
    # point is the gt position
    uv = cam.world_to_pixel(np.array([[x, y, 0.0]]))[0]
    assert blob[int(round(uv[1])), int(round(uv[0]))]
    g = cam.pixel_to_ground(uv[None])[0]
    objs = sim.objects(snap, vis, inside)
    assert objs[0]["x_m"] == pytest.approx(g[0], abs=1e-4)
    assert objs[0]["y_m"] == pytest.approx(g[1], abs=1e-4)
    # the 3D corners bound the blob (edges are subdivided: allow a pixel or two of bulge)
    fp = box_corners(x, y, math.radians(hdg), 5.2, 2.0)[0]
    corners = np.concatenate([np.column_stack([fp, np.zeros(4)]),
                              np.column_stack([fp, np.full(4, 2.2)])])
    cuv = cam.world_to_pixel(corners)
    vv, uu = np.nonzero(blob)
    lo, hi = cuv.min(0), cuv.max(0)
    assert uu.min() >= lo[0] - 2 and uu.max() <= hi[0] + 2
    assert vv.min() >= lo[1] - 2 and vv.max() <= hi[1] + 2
    # and the blob fills most of the corners' bounding box in each direction
    assert (uu.max() - uu.min()) >= 0.8 * (hi[0] - lo[0]) - 2
    assert (vv.max() - vv.min()) >= 0.8 * (hi[1] - lo[1]) - 2


@pytest.mark.unit
def test_heading_is_clockwise_from_north(sim):
    snap = one_vehicle(5.0, -15.0, 0.0)  # math angle 0 = facing east
    _, _, vis, inside = sim.renderer.render(snap, 0.0)
    assert sim.objects(snap, vis, inside)[0]["heading_deg"] == pytest.approx(90.0)


@pytest.mark.unit
def test_shadows_are_dark_but_not_in_the_mask(sim):
    r = sim.renderer
    assert r.p.sun
    snap = one_vehicle(8.0, -12.0, 90.0, cls="truck", L=9.0, W=2.5, H=3.2)
    frame, ids, _, _ = r.render(snap, 0.0)
    base, _, _, _ = r.render(empty(), 0.0)
    # shadow polygon on the ground: footprint swept along the sun, minus the truck itself
    fp = box_corners(8.0, -12.0, math.radians(90.0), 9.0, 2.5)[0]
    top = fp + r._shadow_d * 3.2
    hull = cv2.convexHull(np.concatenate([fp, top]).astype(np.float32))[:, 0, :]
    uv = sim.cam.world_to_pixel(np.column_stack([hull, np.zeros(len(hull))]))
    sh = np.zeros(ids.shape, np.uint8)
    cv2.fillPoly(sh, [np.round(uv).astype(np.int32)], 1)
    region = (sh > 0) & (ids == 0)
    region = cv2.erode(region.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert region.sum() > 100
    ratio = frame[region].mean() / base[region].mean()
    assert ratio < 0.75  # darkened (ambient share only)
    mask = cli.gt_mask(ids, r.roi255, r.notroi85)
    assert np.all(mask[region & r.roi] == 0)
    assert np.all(mask[(ids > 0) & r.roi] == 255)
    assert set(np.unique(mask).tolist()) <= {0, 85, 255}


@pytest.mark.unit
def test_gt_mask_outside_circle_and_range_is_85(sim):
    r = sim.renderer
    mask = cli.gt_mask(np.zeros((960, 960), np.uint16), r.roi255, r.notroi85)
    far = sim.cam.range_map > SCORED_RANGE_M
    assert np.all(mask[far] == 85) and np.all(mask[~r.circle] == 85)
    assert np.all(mask[r.roi] == 0) and r.roi.sum() > 300_000


@pytest.mark.unit
def test_site_toml_round_trips_to_the_renderer_camera(sim, tmp_path):
    path = tmp_path / "site.toml"
    path.write_text(config.to_toml(sim.cfg))
    cfg = config.load(path)
    cam2 = FisheyeCamera.from_config(cfg.camera)
    cam = sim.cam
    assert np.array_equal(cam2.R, cam.R) and np.array_equal(cam2.t, cam.t)
    assert np.array_equal(cam2.K, cam.K) and np.array_equal(cam2.D, cam.D)
    uv = np.stack(np.meshgrid(np.arange(0, 960, 37.0), np.arange(0, 960, 41.0)), -1).reshape(-1, 2)
    g1, g2 = cam.pixel_to_ground(uv), cam2.pixel_to_ground(uv)
    ok = np.isfinite(g1[:, 0])
    assert np.array_equal(ok, np.isfinite(g2[:, 0]))
    np.testing.assert_allclose(g2[ok], g1[ok], atol=1e-9, rtol=0)
    assert cam.height_m == pytest.approx(9.5)


@pytest.mark.unit
def test_presets_camera_pose():
    from rspu.sim.render import make_camera

    for name in presets.PRESETS:
        p = presets.get(name)
        cam = make_camera(p)
        assert cam.height_m == pytest.approx(p.height_m)
        assert np.allclose(cam.pole_foot, 0.0, atol=1e-9)
        assert cam.tilt_deg == pytest.approx(p.tilt_deg, abs=1e-6)
        # equidistant-like lens: the horizon (90 deg) lands near r = 470 px
        r90 = p.fx * (math.pi / 2) * (1 + sum(k * (math.pi / 2) ** (2 * i + 2)
                                              for i, k in enumerate(p.D)))
        assert 430 < r90 < 500
    assert len(presets.PRESETS) >= 5


@pytest.mark.slow
def test_queues_wait_at_red_and_nobody_overlaps():
    p = presets.get("default")
    tr = Traffic(p, np.random.default_rng(5))
    assert 30 <= tr.signals.red_s(0) <= 60
    bad = []
    while tr.t < 200.0:
        tr.step(0.1)
        if int(round(tr.t * 10)) % 10 == 0:
            bad += overlaps(tr.snapshot())
    assert not bad
    assert tr.max_stopped_s >= 30.0
    assert tr.next_id > 100  # a steady stream of vehicles was generated


def run_cli(out, seed, seconds=0.4, preset="default", codec="auto") -> int:
    parser = argparse.ArgumentParser()
    simulate_cmd.add_arguments(parser)
    args = parser.parse_args(["--out", str(out), "--seconds", str(seconds), "--seed", str(seed),
                              "--preset", preset, "--codec", codec, "--quiet"])
    return simulate_cmd.main(args)


@pytest.mark.slow
def test_cli_layout_and_reproducibility(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert run_cli(a, 11) == 0 and run_cli(b, 11, codec="mp4v") == 0  # video differs only
    for d in (a, b):
        for f in ("video.mp4", "site.toml", "scene.json", "gt.jsonl", "ROI.bmp",
                  "temporalROI.txt", "groundtruth/gt000001.png", "groundtruth/gt000004.png"):
            assert (d / f).exists(), f
    assert (a / "temporalROI.txt").read_text().split() == ["1", "4"]
    la = (a / "gt.jsonl").read_text().splitlines()
    assert la == (b / "gt.jsonl").read_text().splitlines() and len(la) == 4
    rec = json.loads(la[2])
    assert rec["seq"] == 2 and rec["t_s"] == pytest.approx(0.2)
    assert rec["objects"]
    keys = {"id", "cls", "x_m", "y_m", "lat", "lon", "heading_deg", "speed_mps", "length_m",
            "width_m", "height_m", "stopped_s", "visible_px",
            # difficulty classes: extra fields, the readers ignore what they do not use
            "body_luma", "seen_luma", "shadow_m", "region", "region_n"}
    for o in rec["objects"]:
        assert set(o) == keys and o["cls"] in CLASSES
    for k in (1, 4):
        ma = cv2.imread(str(a / f"groundtruth/gt{k:06d}.png"), cv2.IMREAD_UNCHANGED)
        mb = cv2.imread(str(b / f"groundtruth/gt{k:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert ma.shape == (960, 960) and np.array_equal(ma, mb)
        assert set(np.unique(ma).tolist()) <= {0, 85, 255} and (ma == 255).any()
    roi = cv2.imread(str(a / "ROI.bmp"), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(roi == 255, ma != 85)
    sa, sb = json.loads((a / "scene.json").read_text()), json.loads((b / "scene.json").read_text())
    assert sa["frames"] == 4 and sa["seed"] == 11 and sa["preset"] == "default"
    assert sa["vehicles_seen"] == sb["vehicles_seen"]
    for d in (a, b):  # both encoders give a readable 960x960 video with every frame
        cap = cv2.VideoCapture(str(d / "video.mp4"))
        frames = 0
        while True:
            ok, fr = cap.read()
            if not ok:
                break
            assert fr.shape == (960, 960, 3)
            frames += 1
        assert frames == 4
    assert json.loads((b / "scene.json").read_text())["codec"] == "mp4v"
    cfg = config.load(a / "site.toml")
    assert cfg.source.fps == 10.0 and cfg.roi.max_range_m >= SCORED_RANGE_M
    # the simulated roads' approaches and lane zones (rspu.sim.approaches)
    assert [ap.name for ap in cfg.approaches] == ["S", "W", "N", "E"]
    assert {z.kind for z in cfg.zones} == {"stopbar", "presence"}


@pytest.mark.slow
def test_same_seed_same_frames_other_seed_other_scene():
    p = replace(presets.get("cloudy"), warmup_s=20.0)
    runs = []
    for seed in (4, 4):
        s = cli.Simulation(p, seed=seed, seconds=0.2)
        runs.append([(f.copy(), ids.copy(), objs) for _, _, f, ids, objs in s.frames()])
    for (f1, i1, o1), (f2, i2, o2) in zip(runs[0], runs[1]):
        assert np.array_equal(f1, f2) and np.array_equal(i1, i2) and o1 == o2
    t4, t5 = (Traffic(p, np.random.default_rng(s)) for s in (4, 5))
    t4.run_until(20.0, 0.1)
    t5.run_until(20.0, 0.1)
    assert not np.array_equal(t4.snapshot()["x"], t5.snapshot()["x"])


@pytest.mark.unit
def test_trees_occlude_vehicles_in_the_mask(sim):
    from rspu.sim.render import Tree

    r = sim.renderer
    snap = one_vehicle(-18.0, -16.0, 45.0, cls="car", L=4.5, W=1.8, H=1.5)
    _, ids0, vis0, _ = r.render(snap, 0.0)
    saved = r.trees
    c = sim.cam.centre
    s = (c[2] - 5.0) / (c[2] - 0.75)  # canopy at 5 m on the line of sight to the car
    tx, ty = c[0] + s * (-18.0 - c[0]), c[1] + s * (-16.0 - c[1])
    try:
        r.trees = [Tree(tx, ty, 5.0, 2.2, np.zeros(4), np.zeros(4), 0.5, 0.0)]
        frame, ids1, vis1, inside = r.render(snap, 0.0)
    finally:
        r.trees = saved
    assert 7 in inside
    assert vis1[7] < 0.7 * vis0[7]
    assert vis1[7] == int((ids1 == 7).sum())
    hidden = (ids0 == 7) & (ids1 == 0)
    assert hidden.sum() > 0.3 * vis0[7]
    g = frame[hidden].astype(float).mean(0)  # those pixels show foliage (green dominant)
    assert g[1] > g[0] and g[1] > g[2]
