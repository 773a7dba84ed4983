"""Measuring the way it fails: random unseen sites, difficulty classes, the
steady-state split, the ground-truth-mask oracle."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from rspu import config
from rspu.eval import measure
from rspu.eval.inputs import load_gt, load_tracks
from rspu.eval.report import format_whole_steady
from rspu.eval.tracking import EvalParams, evaluate_whole_and_steady, steady_first_seq
from rspu.sim import export as sim_cli
from rspu.sim import presets
from rspu.sim.render import camera_pose, make_camera
from rspu.sim.scene import CLASSES
from tests.helpers.eval_scene import run_cli, write_scene

# ------------------------------------------------------------------------ random sites


@pytest.mark.unit
def test_random_sites_differ_per_seed_and_are_valid_cameras():
    seeds = range(101, 113)
    ps = [presets.resolve("random", s) for s in seeds]
    assert len({p.name for p in ps}) == len(ps) and ps[0].name == "random-101"
    assert presets.resolve("random", 101) == ps[0]  # the same seed draws the same site
    poses = [np.concatenate([camera_pose(p)[2], [p.height_m]]) for p in ps]
    for i in range(len(ps)):
        for j in range(i):
            assert np.abs(poses[i] - poses[j]).max() > 1e-3  # different cameras
    tods = set()
    for p in ps:
        assert 7.0 <= p.height_m <= 12.0 and 0.0 <= p.tilt_deg <= 5.0
        assert -180.0 <= p.yaw_deg <= 180.0 and p.lanes in (2, 3)
        tods.add(p.extra["time_of_day"])
        cam = make_camera(p)
        # the lens maps angle to radius monotonically out to the image circle
        th = np.linspace(0.0, math.radians(p.fov_deg / 2), 200)
        k1, k2, k3, k4 = p.D
        r = th * (1 + k1 * th**2 + k2 * th**4 + k3 * th**6 + k4 * th**8) * p.fx
        assert np.all(np.diff(r) > 0) and r[-1] < p.width / 2 + 40
        # the pole foot projects to the image centre region and ground points round-trip
        pf = cam.pole_foot
        assert math.hypot(pf[0], pf[1]) < p.height_m * math.tan(math.radians(4.5)) + 1e-6
        g = np.array([[20.0, -15.0, 0.0], [-35.0, 10.0, 0.0]])
        uv = cam.world_to_pixel(g)
        assert np.allclose(cam.pixel_to_ground(uv)[:, :2], g[:, :2], atol=1e-3)
        cfg = config.from_dict(json.loads(json.dumps(
            __import__("msgspec").to_builtins(sim_cli.site_config(p, f"sim-{p.name}")))))
        assert cfg.camera.width == p.width
    assert tods == set(presets.TIMES_OF_DAY)  # consecutive seeds cover every time of day
    with pytest.raises(ValueError):
        presets.resolve("no-such-preset", 1)


@pytest.mark.slow
def test_random_site_renders_the_same_bytes_per_seed():
    def render(seed: int, n: int = 3):
        p = replace(presets.resolve("random", seed), warmup_s=20.0)
        sim = sim_cli.Simulation(p, seed, n / p.fps)
        return [(f.tobytes(), ids.tobytes(), json.dumps(o)) for _, _, f, ids, o in sim.frames()]

    a, b = render(7), render(7)
    assert a == b
    assert any(json.loads(o) for _, _, o in a)  # vehicles in view, with difficulty fields
    obj = json.loads(a[-1][2])[0]
    for k in ("body_luma", "seen_luma", "shadow_m", "region", "region_n"):
        assert k in obj


# ------------------------------------------------------------------------ difficulty classes


@pytest.mark.unit
def test_silhouette_regions_on_a_hand_made_id_buffer():
    ids = np.zeros((60, 80), np.uint16)
    ids[5:15, 5:15] = 1
    ids[5:15, 17:27] = 2  # 2 px gap to vehicle 1: one region
    ids[40:50, 60:70] = 3  # alone
    ids[30:35, 5:12] = 4
    ids[30:35, 30:36] = 4  # vehicle 4 in two pieces (an occluder between them) ...
    ids[36:40, 30:36] = 5  # ... one of which touches vehicle 5
    ids[20:25, 40:46] = 6
    ids[20:25, 52:58] = 7  # 6 px gap: separate
    reg = sim_cli.silhouette_regions(ids)
    assert reg[1] == reg[2] == 1 and reg[3] == 3 and reg[4] == reg[5] == 4
    assert reg[6] == 6 and reg[7] == 7
    assert sim_cli.silhouette_regions(np.zeros((5, 5), np.uint16)) == {}


@pytest.fixture(scope="module")
def tiny():
    p = replace(presets.get("default"), warmup_s=5.0, trees=0, cloud_cover=0.0,
                sun_elevation_deg=12.0)
    return sim_cli.Simulation(p, seed=3, seconds=1.0)


def hand_scene() -> dict:
    """Two cars bumper to bumper (one black) 12 m from the pole, a white car alone farther on,
    a bus 45 m out."""
    xs, ys = [8.0, 13.2, -14.0, 40.0], [-10.0, -10.0, 12.0, -20.0]
    cls = ["car", "car", "car", "bus"]
    L, W, H = [4.5, 4.5, 4.5, 12.0], [1.8, 1.8, 1.8, 2.55], [1.5, 1.5, 1.5, 3.1]
    col = [[230, 230, 230], [25, 25, 28], [230, 230, 230], [30, 190, 235]]
    return {"id": np.array([1, 2, 3, 4]), "cls": np.array([CLASSES.index(c) for c in cls]),
            "x": np.array(xs), "y": np.array(ys), "hdg": np.zeros(4), "L": np.array(L),
            "Wd": np.array(W), "H": np.array(H), "v": np.zeros(4), "stopped": np.full(4, 20.0),
            "colour": np.array(col, np.uint8)}


@pytest.mark.slow
def test_difficulty_fields_and_class_recall_on_a_hand_built_scene(tiny, tmp_path):
    snap = hand_scene()
    _, ids, vis, inside = tiny.renderer.render(snap, 0.0)
    objs = {o["id"]: o for o in tiny.objects(snap, vis, inside, ids, 0.0)}
    assert objs[1]["region_n"] == objs[2]["region_n"] == 2 and objs[1]["region"] == 1
    assert objs[3]["region_n"] == 1 and objs[4]["region_n"] == 1
    assert objs[2]["body_luma"] < 30 < 200 < objs[1]["body_luma"]
    per_m = 1.0 / math.tan(math.radians(12.0))
    assert objs[1]["shadow_m"] == pytest.approx(1.5 * per_m, abs=0.02)  # 7.1 m: long
    # score: tracks on the isolated car and the bus only
    gt = [[{k: objs[i][k] for k in objs[i] if k not in ("lat", "lon")} for i in (1, 2, 3, 4)]] * 5
    tracks = [[(10 + i, objs[i]["x_m"], objs[i]["y_m"]) for i in (3, 4)]] * 5
    d, tp = write_scene(tmp_path / "s", gt, tracks)
    rc, res = run_cli(tmp_path, "--gt", str(d), "--tracks", str(tp), "--steady-from", "0")
    assert rc == 0
    cl = res["tracking"]["classes"]
    assert cl["queued"] == {"gt": 10, "matched": 0, "recall": 0.0}
    assert cl["isolated"]["recall"] == 1.0 and cl["isolated"]["gt"] == 10
    assert cl["dark"] == {"gt": 5, "matched": 0, "recall": 0.0}
    assert cl["long_shadow"]["gt"] == 20  # every vehicle at a 12 deg sun
    assert cl["far"] == {"gt": 5, "matched": 5, "recall": 1.0}  # the bus, 45 m out
    assert res["tracking"]["recall"] == 0.5


@pytest.mark.unit
def test_classes_are_empty_without_the_fields(tmp_path):
    gt = [[{"id": 1, "x_m": 5.0, "y_m": 0.0}]] * 3
    d, tp = write_scene(tmp_path / "s", gt, [[(1, 5.0, 0.0)]] * 3)
    rc, res = run_cli(tmp_path, "--gt", str(d), "--tracks", str(tp))
    assert rc == 0 and res["tracking"]["mota"] == 1.0
    cl = res["tracking"]["classes"]
    assert all(cl[c]["gt"] == 0 and cl[c]["recall"] is None for c in ("queued", "dark"))


# ------------------------------------------------------------------------ steady state


@pytest.mark.unit
def test_steady_state_split(tmp_path):
    fps, n = 10, 700  # 70 s
    gt = [[{"id": 1, "x_m": 5.0, "y_m": 0.0}, {"id": 2, "x_m": -20.0, "y_m": 8.0}]
          for _ in range(n)]
    # vehicle 2 is found only from 55 s on; vehicle 1 always
    tracks = [[(1, 5.0, 0.0)] + ([(2, -20.0, 8.0)] if k >= 550 else []) for k in range(n)]
    d, tp = write_scene(tmp_path / "s", gt, tracks)
    g, h = load_gt(d / "gt.jsonl"), load_tracks(tp)
    assert steady_first_seq(g, 60.0) == 600
    ws = evaluate_whole_and_steady(g, h, EvalParams(), 60.0, fps)
    assert ws["whole"]["frames"] == n and ws["steady"]["frames"] == 100
    assert ws["whole"]["mota"] == pytest.approx(1 - 550 / 1400)
    assert ws["steady"]["mota"] == 1.0 and ws["steady"]["params"]["first_seq"] == 600
    # a clip shorter than the split has no steady state
    short = {s: f for s, f in g.items() if s < 500}
    assert evaluate_whole_and_steady(short, h, EvalParams(), 60.0, fps)["steady"] is None
    # rspu eval prints and writes both
    rc, res = run_cli(tmp_path, "--gt", str(d), "--tracks", str(tp))
    assert rc == 0 and res["steady"]["first_seq"] == 600
    assert res["steady"]["tracking"]["mota"] == 1.0
    assert res["summary"]["whole"]["mota"] == pytest.approx(1 - 550 / 1400)
    assert res["summary"]["steady"]["mota"] == 1.0
    txt = format_whole_steady(res)
    assert "whole clip" in txt and "from 60 s" in txt


# ------------------------------------------------------------------------ oracle


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    """6 s of the default site (some vehicles queued at the stop lines)."""
    d = tmp_path_factory.mktemp("scene")
    sim_cli.write_scene(d, "default", 6.0, 4, codec="mp4v", quiet=True)
    return d


@pytest.mark.slow
def test_gt_mask_oracle_beats_a_degraded_mask(small_scene, tmp_path):
    good = measure.run_scene(small_scene, tmp_path / "good", oracle="gt-masks")
    assert good.frames == 60
    bad = measure.run_scene(small_scene, tmp_path / "bad", oracle="gt-masks",
                            degrade="drop-half")
    sg = measure.score_scene(small_scene, tmp_path / "good")
    sb = measure.score_scene(small_scene, tmp_path / "bad")
    assert sg["steady"]["tracking"] is None and sg["summary"]["steady"] is None  # 6 s clip
    mg, mb = sg["tracking"]["mota"], sb["tracking"]["mota"]
    assert mg > mb + 0.1, (mg, mb)
    assert sg["pixels"]["f_measure"] > 0.95 > sb["pixels"]["f_measure"]
    assert sg["tracking"]["classes"]["queued"]["gt"] > 0  # queued vehicles are scored
    # with the true footprints too, only the tracker can lose anything
    measure.run_scene(small_scene, tmp_path / "fp", oracle="gt-footprints")
    sf = measure.score_scene(small_scene, tmp_path / "fp", pixels=False)
    assert sf["tracking"]["mota"] > max(mg, 0.8) and sf["tracking"]["error_m"]["mean"] < 0.1
    with pytest.raises(ValueError):
        measure.run_scene(small_scene, tmp_path / "x", oracle="nope")
