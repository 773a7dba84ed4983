"""``rspu adapt``: the pasting of rendered vehicles onto a site's own empty road (the truth lands
where the site's camera sees the vehicle), the placement from tracks, the shipped ONNX read back
into PyTorch, and the command's refusals of bad input (exit 2, naming what is wrong)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from rspu import cli
from rspu.config.load import load
from rspu.detector.grid import RoadGrid
from rspu.geometry.camera import FisheyeCamera
from rspu.train import site_paste

ROOT = Path(__file__).resolve().parent.parent
NW = ROOT / "configs" / "msight-state-ellsworth" / "nw.toml"


def _small_camera(scale: float = 0.25) -> FisheyeCamera:
    """The real nw camera's pose with its image scaled down (a fast render)."""
    c = load(NW).camera
    K = np.asarray(c.K, float).copy()
    K[:2] *= scale
    return FisheyeCamera.from_pose(K, c.D, c.rvec, c.tvec, int(c.width * scale),
                                   int(c.height * scale))


@pytest.mark.slow  # builds a renderer (its road texture): 5-16 s
def test_pasted_vehicle_truth_lands_where_the_camera_sees_it():
    """One car pasted 12 m east of the pole foot: the road under its footprint centre, as the
    camera projects it, shows the car in the composite and in its id buffer; pixels far from it
    are the background unchanged; the frame's truth row is the car's footprint relative to the
    pole foot, and on the network's grid the target cell shows the car."""
    cam = _small_camera()
    bg = np.full((cam.height, cam.width, 3), (90, 100, 110), np.uint8)
    bg = cv2.add(bg, np.random.default_rng(0).integers(0, 20, bg.shape, dtype=np.uint8))
    painter = site_paste.make_painter(cam, 7, pool_s=60.0)
    P = cam.pole_foot
    where = site_paste.Placement(np.array([[P[0] + 12.0, P[1] + 1.0]]), np.array([90.0]),
                                 np.array([True]))  # stopped: placed exactly there
    rng = np.random.default_rng(1)
    snap = site_paste.place(painter, where, rng, 1)
    assert len(snap["x"]) == 1
    img, ids, vis, inim = site_paste.composite(painter, snap, bg, 10.0, 5)
    vid = int(snap["id"][0])
    assert vid in inim and vis[vid] > 30
    u, v = cam.world_to_pixel(np.array([[snap["x"][0], snap["y"][0], 0.0]]))[0]
    assert ids[int(round(v)), int(round(u))] == vid  # the body covers its own footprint centre
    assert np.abs(img[ids == vid].astype(int) - bg[ids == vid]).max() > 0
    body = cv2.dilate((ids > 0).astype(np.uint8), np.ones((3, 3), np.uint8), iterations=25)
    far = (body == 0) & (cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) > 0)
    # untouched road: the background itself (shadows may only darken, within their reach)
    assert (img[far].astype(int) <= bg[far].astype(int) + 1).all()
    assert (np.abs(img[far].astype(int) - bg[far]) <= 1).mean() > 0.95
    rows = site_paste.objects(snap, vis, inim, P)
    assert rows.shape == (1, 8)
    np.testing.assert_allclose(rows[0, :2], [snap["x"][0] - P[0], snap["y"][0] - P[1]])
    assert abs(((rows[0, 4] - 90.0 + 180) % 360) - 180) < 15  # compass heading: east
    grid = RoadGrid(96, 0.375, cam)
    col, row = grid.to_cell(np.array([[snap["x"][0], snap["y"][0]]]))[0]
    gids = grid.resample_nearest(ids)
    assert gids[int(row), int(col)] == vid


@pytest.mark.unit
def test_placement_keeps_long_moving_tracks_only():
    tr = []
    for k in range(10):  # a long moving track, then stopped
        tr.append({"id": 1, "x": float(k), "y": 0.0, "heading_deg": 90.0, "speed_mps": 5.0,
                   "hits": k + 1, "stopped": False})
    tr.append({"id": 1, "x": 10.0, "y": 0.0, "heading_deg": 0.0, "speed_mps": 0.0, "hits": 11,
               "stopped": True})
    for k in range(3):  # short
        tr.append({"id": 2, "x": 5.0, "y": float(k), "heading_deg": 0.0, "speed_mps": 5.0,
                   "hits": k + 1, "stopped": False})
    for k in range(20):  # long but never moved (parked, or a false blob)
        tr.append({"id": 3, "x": 50.0, "y": 5.0, "heading_deg": 0.0, "speed_mps": 0.1,
                   "hits": k + 1, "stopped": True})
    w = site_paste.placement_from_tracks(tr)
    assert len(w) == 11 and w.stopped.sum() == 1
    assert w.heading_deg[-1] == 90.0  # a stopped point keeps the heading it arrived with
    assert np.all(w.xy[:, 1] == 0.0)


@pytest.mark.slow  # imports PyTorch: ~3 s
def test_shipped_onnx_read_back_into_pytorch_computes_the_same():
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    import json

    from rspu.detector.model import resolve
    from rspu.train.from_onnx import load_onnx_weights

    p = resolve(None)
    spec = json.loads(p.with_suffix(".json").read_text())
    m = load_onnx_weights(p, dict(spec["network"], n_out=spec["outputs"])).eval()
    x = np.random.default_rng(0).normal(0, 0.5, (1,) + tuple(spec["input"][1:])).astype(np.float32)
    with torch.no_grad():
        a = m(torch.from_numpy(x)).numpy()
    net = cv2.dnn.readNetFromONNX(str(p))
    net.setInput(x)
    b = net.forward()
    assert np.abs(a - b).max() < 1e-3 * max(1.0, float(np.abs(b).max()))


# ------------------------------------------------------------------------------ refusals
def _frames(d: Path, w: int, h: int, n: int = 3) -> Path:
    d.mkdir()
    for k in range(n):
        cv2.imwrite(str(d / f"{k:03d}.jpg"), np.full((h, w, 3), 90, np.uint8))
    return d


@pytest.mark.unit
def test_adapt_refuses_bad_input_naming_it(tmp_path, capsys):
    out = tmp_path / "out"
    small = _frames(tmp_path / "small", 64, 48)

    def run(*argv: str) -> tuple[int, str]:
        rc = cli.run(["adapt", *argv])
        return rc, capsys.readouterr().err

    rc, err = run(str(tmp_path / "missing"), "--config", str(NW), "--out", str(out))
    assert rc == 2 and "missing: no such video or folder" in err
    rc, err = run(str(small), "--config", str(tmp_path / "nope.toml"), "--out", str(out))
    assert rc == 2 and "nope.toml" in err
    # a config of another camera (1280x960) for 64x48 frames
    rc, err = run(str(small), "--config", str(NW), "--out", str(out))
    assert rc == 2 and "64x48" in err and "1280x960" in err and "nw.toml" in err
    rc, err = run(str(_frames(tmp_path / "empty", 8, 8, 0)), "--config", str(NW), "--out",
                  str(out))
    assert rc == 2 and "no frames" in err
    rc, err = run(str(small), "--config", str(NW), "--out", str(out), "--model",
                  str(tmp_path / "m.onnx"))
    assert rc == 2 and "m.onnx: no such file" in err
    rc, err = run(str(small), "--config", str(NW), "--out", str(out), "--drone", str(tmp_path))
    assert rc == 2 and "no images/ folder" in err
    with pytest.raises(SystemExit) as e:  # argparse: out of bounds
        cli.run(["adapt", str(small), "--config", str(NW), "--out", str(out), "--minutes", "0"])
    assert e.value.code == 2
    # the output folder may not be the input
    rc, err = run(str(small), "--config", str(NW), "--out", str(small))
    assert rc == 2 and "--out" in err
    assert not out.exists()
