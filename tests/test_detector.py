"""The learned footprint detector: grid, targets <-> decode conventions, export, model checks,
and the shipped model on rendered scenes."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from rspu.detector import model as model_mod
from rspu.detector.decode import decode
from rspu.detector.grid import RoadGrid, tiles
from rspu.detector.layout import IN_CH, N_OUT, OUT_CLS, OUT_HEAT, OUT_OFF, OUT_SIZE, OUT_YAW
from rspu.detector.topdown import PhotoVehicle, match_photo, read_yolo
from rspu.sim import presets
from rspu.sim.render import make_camera
from rspu.train.targets import make_targets

ROOT = Path(__file__).resolve().parent.parent


def _camera(name: str = "tall"):
    return make_camera(presets.get(name))


# ------------------------------------------------------------------------------ grid
@pytest.mark.unit
def test_grid_cell_reads_the_pixel_its_road_point_projects_to():
    cam = _camera()
    g = RoadGrid(320, 0.375, cam)
    frame = np.zeros((cam.height, cam.width, 3), np.uint8)
    # a bright 3x3 m square on the road, 20 m east and 10 m south of the pole foot
    P = cam.pole_foot
    xs, ys = np.meshgrid(np.linspace(-1.5, 1.5, 60), np.linspace(-1.5, 1.5, 60))
    pts = np.c_[P[0] + 20 + xs.ravel(), P[1] - 10 + ys.ravel(), np.zeros(xs.size)]
    uv = np.round(cam.world_to_pixel(pts)).astype(int)
    frame[uv[:, 1], uv[:, 0]] = 255
    frame = cv2.dilate(frame, np.ones((3, 3), np.uint8))
    img = g.resample(frame)
    c = g.to_cell(np.array([[P[0] + 20, P[1] - 10]]))[0]
    assert img[int(c[1]), int(c[0])].min() > 200
    far = g.to_cell(np.array([[P[0] + 20, P[1] + 10]]))[0]  # mirrored: nothing there
    assert img[int(far[1]), int(far[0])].max() < 30
    back = g.to_enu(g.to_cell(np.array([[3.0, -7.0]])))
    assert np.allclose(back, [[3.0, -7.0]])


@pytest.mark.unit
def test_grid_blob_layout_and_position_channels():
    cam = _camera()
    g = RoadGrid(64, 1.0, cam)
    b = g.blob(np.full((64, 64, 3), 255, np.uint8))
    assert b.shape == (1, IN_CH, 64, 64) and b.dtype == np.float32
    v = g.valid
    assert np.allclose(b[0, 0][v], 0.5) and np.allclose(b[0, 0][~v], 0.0)
    # east grows to the right, north upwards, both over the camera height
    assert b[0, 3, 10, 40] > b[0, 3, 10, 20] and b[0, 4, 10, 20] > b[0, 4, 40, 20]
    assert b[0, 3, 0, 63] == pytest.approx((63.5 - 32) / cam.height_m, rel=1e-5)


@pytest.mark.unit
def test_tiles_cover_with_overlap():
    assert tiles(100, 320, 32) == [0]
    t = tiles(700, 320, 32)
    assert t[0] == 0 and t[-1] == 700 - 320
    assert all(b - a <= 320 - 32 for a, b in zip(t, t[1:]))


# ------------------------------------------------------------------------------ targets/decode
def _ideal_output(t: dict) -> np.ndarray:
    """What a perfect network would output for these targets."""
    heat = np.clip(t["heat"], 1e-6, 1 - 1e-6)
    n = heat.shape[0]
    out = np.zeros((N_OUT, n, n), np.float32)
    out[OUT_HEAT] = np.log(heat / (1 - heat)) - 1e-3 * (heat < 0.999)
    out[OUT_OFF] = t["reg"][0:2]
    out[OUT_SIZE] = t["reg"][2:4]
    out[OUT_YAW] = t["reg"][4:6]
    cls = np.zeros((4, n, n), np.float32)
    ok = t["cls"] >= 0
    cls[t["cls"].clip(0)[ok], np.nonzero(ok)[0], np.nonzero(ok)[1]] = 5.0
    out[OUT_CLS] = cls
    return out


@pytest.mark.unit
def test_targets_decode_round_trip_recovers_every_footprint():
    # col, row (input cells), L, W, heading (deg cw from north), class: a queue 5.5 m apart
    # in one lane and a bus beside it, a car at an odd angle
    objs = np.array([[40.3, 30.0 + k * 5.5 / 0.375, 4.5, 1.8, 0.0, 0] for k in range(4)]
                    + [[50.0, 40.0, 12.0, 2.5, 180.0, 3], [100.7, 90.2, 4.4, 1.9, 123.0, 1]])
    t = make_targets(objs, np.zeros((0, 4)), 160, 0.375)
    b = decode(_ideal_output(t), threshold=0.5)
    assert len(b) == len(objs)
    for o in objs:
        k = int(np.argmin(np.hypot(b.col - o[0], b.row - o[1])))
        assert math.hypot(b.col[k] - o[0], b.row[k] - o[1]) < 1e-3
        assert b.length[k] == pytest.approx(o[2], rel=1e-4)
        assert b.width[k] == pytest.approx(o[3], rel=1e-4)
        assert (b.yaw_deg[k] - o[4] % 180 + 90) % 180 - 90 == pytest.approx(0, abs=1e-3)
        assert b.cls[k] == o[5]


@pytest.mark.unit
def test_ignored_vehicle_has_no_heatmap_weight():
    t = make_targets(np.zeros((0, 6)), np.array([[80.0, 80.0, 4.5, 1.8]]), 160, 0.375)
    assert t["weight"][20, 20] == 0 and t["weight"][0, 0] == 1 and t["heat"].max() == 0


@pytest.mark.unit
def test_rotation_augmentation_keeps_labels_on_their_pixels():
    from rspu.train.samples import _rotate_objs, _warp

    size, cell = 160, 0.5
    img = np.zeros((size, size), np.uint8)
    o = np.array([[12.0, -7.0, 4.5, 1.8, 30.0, 0, 1.5, 999]])  # east, north
    col, row = (o[0, 0] + 40) / cell, (40 - o[0, 1]) / cell
    cv2.circle(img, (int(col), int(row)), 2, 255, -1)
    for ang, flip in ((0.0, False), (33.0, False), (250.0, True)):
        r = _rotate_objs(o, ang, flip)
        w = _warp(img, ang, flip, size, 20, 10, 120, cv2.INTER_LINEAR)
        c, rr = (r[0, 0] + 40) / cell - 20, (40 - r[0, 1]) / cell - 10
        assert w[int(rr), int(c)] > 100, (ang, flip)


# ------------------------------------------------------------------------------ top-down scoring
@pytest.mark.unit
def test_yolo_border_cut_cars_match_the_clipped_box(tmp_path):
    lab = tmp_path / "a.txt"
    # a car cut by the left border: its label is the visible part, 1.2 m wide
    lab.write_text("0 0.01875 0.5 0.0375 0.0375\n0 0.5 0.5 0.14 0.06\n")
    L = read_yolo(lab, 640, 640)
    assert L[:, 4].tolist() == [1.0, 0.0]
    mpp = 0.049
    whole = PhotoVehicle(u=320, v=320, length_m=4.4, width_m=1.9, yaw_deg=90, cls="car",
                         score=0.9)
    # our car sticks out of the image: centre 1 m left of the border
    cut = PhotoVehicle(u=-1.0 / mpp, v=320, length_m=4.5, width_m=1.8, yaw_deg=90, cls="car",
                       score=0.9)
    assert match_photo([whole, cut], L, 640, 640, mpp) == (2, 0, 0)
    assert match_photo([whole], L, 640, 640, mpp) == (1, 0, 1)


@pytest.mark.unit
def test_a_label_cut_by_the_border_is_completed_to_a_whole_car():
    from rspu.detector.topdown import complete_label

    mpp = 0.05
    # 2 m of a car's length visible at the left edge (a horizontal car): its centre is 0.3 m
    # outside the image, its length a typical car's
    u, v, L, W, yaw = complete_label(np.array([20.0, 300.0, 40.0, 36.0, 1.0]), 640, 640, mpp)
    assert u == pytest.approx(40.0 - 2.3 / mpp) and v == 300.0
    assert (L, W, yaw) == (pytest.approx(4.6), pytest.approx(1.8), 90.0)
    # a vertical car cut at the bottom by its width? no: cut along its length
    u, v, L, W, yaw = complete_label(np.array([100.0, 620.0, 38.0, 40.0, 1.0]), 640, 640, mpp)
    assert yaw == 0.0 and v == pytest.approx(600.0 + 2.3 / mpp)
    # a vertical car whose side is cut by the right border: the length is all there
    u, v, L, W, yaw = complete_label(np.array([630.0, 200.0, 20.0, 90.0, 1.0]), 640, 640, mpp)
    assert yaw == 0.0 and L == pytest.approx(4.5) and u == pytest.approx(620 + 1.85 / mpp / 2)
    assert complete_label(np.array([10.0, 10.0, 20.0, 20.0, 1.0]), 640, 640, mpp) is None
    whole = complete_label(np.array([300.0, 300.0, 92.0, 38.0, 0.0]), 640, 640, mpp)
    assert whole == (300.0, 300.0, pytest.approx(4.6), pytest.approx(1.9), 90.0)


# ------------------------------------------------------------------------------ model file
def _fake_model(tmp_path: Path, payload: bytes, good_sum: bool = True) -> Path:
    p = tmp_path / "m.onnx"
    p.write_bytes(payload)
    import hashlib

    spec = {"format": "rspu.footprint/1", "input": [1, IN_CH, 64, 64], "cell_m": 0.375,
            "outputs": N_OUT, "classes": ["car", "van", "truck", "bus"], "threshold": 0.3,
            "sha256": hashlib.sha256(payload).hexdigest() if good_sum else "0" * 64}
    p.with_suffix(".json").write_text(json.dumps(spec))
    return p


@pytest.mark.unit
def test_missing_damaged_and_unreadable_models_name_the_file(tmp_path):
    from rspu.detector.backend import make_backend

    with pytest.raises(model_mod.ModelError, match="nope.onnx: model file not found"):
        model_mod.load_spec(tmp_path / "nope.onnx")
    bad = _fake_model(tmp_path, b"not a model", good_sum=False)
    with pytest.raises(model_mod.ModelError, match="m.onnx: checksum"):
        model_mod.load_spec(bad)
    junk = _fake_model(tmp_path, b"\x08\x07junk" * 50)
    spec = model_mod.load_spec(junk)
    with pytest.raises(model_mod.ModelError, match="m.onnx: OpenCV cannot load"):
        make_backend("opencv", spec.path)
    e = model_mod.ModelError("x")
    assert e.path == "detection.learned.model"  # a config error: every command exits 2 on it


@pytest.mark.unit
def test_replay_with_a_missing_model_exits_2_at_start_naming_it(tmp_path):
    from rspu import config

    raw = {"site": {"id": "t", "latitude": 52.0, "longitude": 13.0}, "camera": {"width": 64, "height": 64, "K": [[30, 0, 31.5], [0, 30, 31.5], [0, 0, 1]],
                      "D": [0, 0, 0, 0], "rvec": [3.14159, 0, 0], "tvec": [0, 0, 9]},
           "roi": {"max_range_m": 10.0},  # a camera that can be: its disc inside the picture
           "detection": {"method": "learned", "learned": {"model": str(tmp_path / "gone.onnx")}}}
    cfgf = tmp_path / "site.toml"
    cfgf.write_text(config.dumps_toml(raw))
    vid = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 64))
    for _ in range(3):
        w.write(np.zeros((64, 64, 3), np.uint8))
    w.release()
    r = subprocess.run([sys.executable, "-m", "rspu", "replay", str(vid), "--config", str(cfgf),
                        "--out", str(tmp_path / "t.jsonl")], capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    assert r.returncode == 2, r.stderr
    assert "detection.learned.model" in r.stderr and "gone.onnx" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "t.jsonl").exists() or (tmp_path / "t.jsonl").stat().st_size == 0


# ------------------------------------------------------------------------------ export
@pytest.mark.slow  # imports PyTorch and exports: ~4 s
@pytest.mark.parametrize("inputs,target", [("v1", "centre"), ("v2", "votes")])
def test_onnx_in_opencv_equals_pytorch(tmp_path, inputs, target):
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    from rspu.train.loop import TrainConfig, export, in_channels, out_channels
    from rspu.train.net import build

    cfg = TrainConfig(grid=96, inputs=inputs, target=target)
    torch.manual_seed(3)
    net = build({"in_ch": in_channels(cfg), "widths": cfg.widths, "head": cfg.head,
                 "depth": cfg.depth, "n_out": out_channels(cfg)})
    with torch.no_grad():  # non-trivial BatchNorm statistics, so folding is exercised
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 1.5)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.1, 0.1)
    net.eval()
    path = export(net, cfg, tmp_path)
    c = in_channels(cfg)
    x = np.random.default_rng(0).uniform(-0.5, 0.5, (1, c, 96, 96)).astype(np.float32)
    with torch.no_grad():
        ref = net(torch.from_numpy(x)).numpy()[0]
    from rspu.detector.backend import make_backend

    spec = model_mod.load_spec(path)
    assert (spec.in_ch, spec.n_out) == (c, out_channels(cfg))
    got = make_backend("opencv", spec.path).infer(x)
    assert got.shape == ref.shape == (out_channels(cfg), 24, 24)
    assert np.max(np.abs(got - ref)) < 1e-4


@pytest.mark.slow  # imports PyTorch, exports and renders: ~10 s
def test_v2_detector_holds_what_it_detects_out_of_its_background(tmp_path):
    """A v2 model in the unit: the detector builds its 13 input channels, keeps a background
    estimate that becomes known after its warm-up, and the cells of its own detections are
    held out of it."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    from rspu.detector.background import WARM_FRAMES
    from rspu.detector.layout import OUT_HEAT
    from rspu.detector.stage import LearnedDetector
    from rspu.train.loop import TrainConfig, export, in_channels, out_channels
    from rspu.train.net import build

    cfg = TrainConfig(grid=320, inputs="v2", target="votes")
    torch.manual_seed(0)
    net = build({"in_ch": in_channels(cfg), "widths": [8, 8, 8, 8], "head": 8,
                 "depth": [0, 0, 0, 0], "n_out": out_channels(cfg)})
    with torch.no_grad():  # one confident peak at output cell (40, 52): heat bias high there
        net.out.weight.zero_()
        net.out.bias.zero_()
        net.out.bias[OUT_HEAT] = -9.0
    net.eval()

    class OnePeak(torch.nn.Module):
        def __init__(self, inner):
            super().__init__()
            self.inner = inner
            m = torch.zeros(1, out_channels(cfg), 80, 80)
            m[0, OUT_HEAT, 40, 52] = 18.0
            self.register_buffer("bump", m)
            self.config = inner.config

        def forward(self, x):
            return self.inner(x) + self.bump

    path = export(OnePeak(net).eval(), cfg, tmp_path, threshold=0.5)
    from rspu.config import LearnedDetectionConfig
    from rspu.detector.load import load_model

    det = LearnedDetector(_camera("default"), load_model(LearnedDetectionConfig(model=str(path))),
                          0.5)
    assert det.background is not None
    frame = np.full((det.cam.height, det.cam.width, 3), 90, np.uint8)
    for _ in range(WARM_FRAMES + 2):
        dets = det.detect(frame)
    assert len(dets) == 1
    held = det.background.held()
    assert held.sum() > 20  # the detection's leaning box
    assert held[40 * 4 + 2, 52 * 4 + 2]
    known = det.background.known.astype(bool)
    assert known[det.grid.valid & ~held].all() and not known[held].any()
    assert det._blob[0, 12][known].min() == 1.0  # the known channel the network read
    # the pipeline's learned stage holds what the tracker holds (a vehicle the network missed)
    from rspu.config import Config
    from rspu.detector.thresholds import Thresholds
    from rspu.objects import Track
    from rspu.pipeline.learned import LearnedFootprints

    stage = LearnedFootprints(Config(), det, Thresholds(0.5, 0.5))
    x, y = det.grid.to_enu(np.array([[100.0, 100.0]]))[0]  # a road cell nothing detected
    assert not det.background.held()[100, 100]
    trk = Track(id=7, state="lost", x=float(x), y=float(y), vx=0.0, vy=0.0, cov=np.eye(2),
                length=4.5, width=1.8, heading_deg=0.0, speed_mps=0.0, stopped=True,
                first_t=0.0, last_t=1.0, hits=30, bbox=(0, 0, 1, 1))
    stage.settle([trk], [], {})
    assert det.background.held()[100, 100]
    tent = Track(**{**trk.__dict__, "id": 8, "state": "tentative", "x": float(x) + 20.0})
    stage.settle([tent], [], {})  # a tentative track is not held (it may be a false one)
    c, r = det.grid.to_cell(np.array([[x + 20.0, y]]))[0]
    assert not det.background.held()[int(r), int(c)]


# ------------------------------------------------------------------------------ shipped model
needs_model = pytest.mark.skipif(not model_mod.DEFAULT_MODEL.exists(),
                                 reason="no shipped model in rspu/models")


def _queue_scene():
    """8 cars standing bumper to bumper, 4 in each of two adjacent lanes of one approach."""
    from rspu.sim import export as simx
    from rspu.sim.scene import CLASSES

    p = replace(presets.get("default"), warmup_s=0.0, trees=0, cloud_cover=0.0,
                arrivals_per_lane_h=1.0)
    sim = simx.Simulation(p, seed=5, seconds=1.0)
    geo = sim.traffic.geo
    rng = np.random.default_rng(1)
    xs, ys, L, W = [], [], [], []
    for lane in (0, 1):
        y = -geo.stop_line - 0.5
        for k in range(4):
            Lk = float(rng.uniform(4.2, 4.9))
            y -= Lk / 2
            xs.append(geo.lane_offset(lane))
            ys.append(y)
            L.append(Lk)
            W.append(float(rng.uniform(1.75, 1.95)))
            y -= Lk / 2 + 1.2
    world = geo.to_world("W", np.c_[xs, ys])
    n = len(xs)
    cols = np.array([[200, 200, 200], [30, 30, 30], [40, 40, 160], [150, 60, 20]] * 2, np.uint8)
    snap = {"id": np.arange(1, n + 1), "cls": np.full(n, CLASSES.index("car")),
            "x": world[:, 0], "y": world[:, 1], "hdg": np.zeros(n),  # heading east (math angle)
            "L": np.array(L), "Wd": np.array(W), "H": np.full(n, 1.5), "v": np.zeros(n),
            "stopped": np.full(n, 30.0), "colour": cols}
    frame, ids, vis, inside = sim.renderer.render(snap, 0.0)
    return sim, frame, world


@needs_model
@pytest.mark.slow  # renders a scene: ~4 s
@pytest.mark.xfail(strict=True, reason="a target the shipped model does not reach yet: it finds "
                   "0 of the 8 within 0.5 m (nearest 1.6-4.2 m, the leaning bodies' ends); "
                   "strict, so the model that reaches it turns this red until the mark goes")
def test_standing_queue_of_eight_cars_in_two_lanes_is_found():
    from rspu.config import LearnedDetectionConfig
    from rspu.detector.load import load_model
    from rspu.detector.stage import LearnedDetector

    sim, frame, world = _queue_scene()
    model = load_model(LearnedDetectionConfig())
    det = LearnedDetector(sim.cam, model, model.spec.threshold)
    dets = det.detect(frame)
    xy = np.array([[d.x, d.y] for d in dets]).reshape(-1, 2)
    d = np.hypot(world[:, None, 0] - xy[None, :, 0], world[:, None, 1] - xy[None, :, 1])
    found = int((d.min(axis=1) <= 0.5).sum()) if len(xy) else 0
    assert found >= 7, (found, d.min(axis=1) if len(xy) else None)


@needs_model
@pytest.mark.unit
def test_shipped_model_is_small_and_described():
    spec = model_mod.load_spec(None)
    assert spec.path.stat().st_size <= 5_000_000
    assert spec.size % 16 == 0


@pytest.mark.slow
def test_fresh_install_runs_the_demo_with_the_learned_detector(tmp_path):
    """A non-editable ``pip install .`` carries the model (package data) and the demo runs
    the learned path on it."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)],
                   check=True, timeout=300)
    py = venv / "bin" / "python"
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "runs", "*.egg-info",
                                                             "__pycache__", "build"))
    # build isolation as a newcomer's `pip install .` has it (the venv's setuptools may predate
    # the project's metadata)
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(src)], check=True,
                   timeout=600)
    shutil.rmtree(src)
    r = subprocess.run([str(venv / "bin" / "rspu"), "demo", "--replay", "--seconds", "4",
                        "--detector", "learned", "--cache", str(tmp_path / "cache")],
                       capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    tracks = list((tmp_path / "cache").glob("*/tracks.jsonl"))
    assert tracks and sum(1 for _ in open(tracks[0])) == 40
    assert any(json.loads(line)["objects"] for line in open(tracks[0]))
