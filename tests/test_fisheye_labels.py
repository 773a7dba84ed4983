"""Hand-made real-camera footprint labels (rspu.fisheye-labels/1) and their scoring: the label
files in the project load, the metric gives the known answer on hand-made detections, and
``rspu detect --labels FILE.json`` runs end to end on a synthetic fisheye frame labelled in the
same format (CI has no access to the real frames; their measurement is a documented command)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from rspu import config
from rspu.eval.fisheye_labels import load_labels
from rspu.eval.footprint_score import (DEFAULT_CRITERIA, FootprintScore, FrameDets, combine,
                                       format_score)
from rspu.eval.inputs import EvalError
from rspu.geometry.camera import FisheyeCamera
from tests.helpers.boxes import box_corners, draw_box

ROOT = Path(__file__).resolve().parent.parent
DEV = ROOT / "tests" / "data" / "msight-state-ellsworth-dev"


def _camera() -> FisheyeCamera:
    """A nadir camera 10 m up, 640x480, equidistant: a metre is tens of pixels near the pole."""
    return FisheyeCamera.from_pose([[160.0, 0, 319.5], [0, 160.0, 239.5], [0, 0, 1]],
                                   [0, 0, 0, 0], [math.pi, 0, 0], [0, 0, 10.0], 640, 480)


def _label(cam, vid, x, y, heading=0.0, L=4.5, W=1.8, **kw) -> dict:
    foot = box_corners(x, y, heading, L, W, 1.5)[:4]
    uv = cam.world_to_pixel(foot)
    return {"id": vid, "class": kw.pop("cls", "car"),
            "corners": [[round(float(u), 2), round(float(v), 2)] for u, v in uv],
            "hidden": [False, False, True, True], **kw}


def _labelset(frames: list[dict], **extra) -> dict:
    return {"format": "rspu.fisheye-labels/1", "camera": "t", "image_size": [640, 480],
            "frames": frames, **extra}


# ------------------------------------------------------------------------------ the files
@pytest.mark.unit
@pytest.mark.parametrize("cam", ["nw", "se", "sw"])
def test_project_label_files_load_and_are_complete(cam):
    ls = load_labels(DEV / f"{cam}.json")
    assert ls.camera == cam and ls.image_size == [1280, 960]
    assert len(ls.frames) >= 6 and "BSD" in ls.licence
    cx, cy, r = ls.scored_disc
    n = 0
    for fr in ls.frames:
        assert fr.image.endswith(".jpg") and fr.timestamp.startswith("2023-12-19")
        for v in fr.vehicles:
            c = np.asarray(v.corners)
            assert c.shape == (4, 2) and v.cls in ("car", "van", "truck", "bus")
            assert v.id.startswith(f"{cam}/")
            # every label is a vehicle inside the labelled disc (its centre)
            assert math.hypot(c[:, 0].mean() - cx, c[:, 1].mean() - cy) <= r + 5, v.id
            n += 1
    assert n >= 40
    assert (DEV / "PROVENANCE.md").is_file()


@pytest.mark.unit
def test_bad_label_files_name_the_vehicle_and_the_problem(tmp_path):
    cam = _camera()
    good = _label(cam, "t/0/1", 5, 5)
    for bad, words in [({**good, "corners": good["corners"][:3]}, "4 finite"),
                       ({**good, "hidden": [True]}, "4 flags"),
                       ({**good, "corners": [[1, 1]] * 4}, "no area"),
                       ({**good, "corners": [[900, 10]] + good["corners"][1:]}, "outside"),
                       ({**good, "class": "tractor"}, "class")]:
        f = tmp_path / "l.json"
        f.write_text(json.dumps(_labelset([{"image": "a.png", "vehicles": [bad]}])))
        with pytest.raises(EvalError) as e:
            load_labels(f)
        assert words in str(e.value) and "l.json" in str(e.value)
        if words != "class":
            assert "t/0/1" in str(e.value)
    f.write_text(json.dumps(_labelset([{"image": "a.png", "vehicles": [good, good]}])))
    with pytest.raises(EvalError, match="twice"):
        load_labels(f)


# ------------------------------------------------------------------------------ the metric
@pytest.mark.unit
def test_metric_on_hand_made_detections_gives_the_known_answer(tmp_path):
    """Six labelled cars at 5..35 m; detections 0.5 m, 2 m and 5 m off three of them, one on
    nothing, one in an ignore region, one on an off-road (don't-care) label."""
    cam = _camera()
    cars = [(5, 0), (0, 12), (-18, 0), (0, -22), (25, 5), (35, 0)]
    labs = [_label(cam, f"t/0/{k}", x, y, heading=90 if y == 0 else 0)
            for k, (x, y) in enumerate(cars)]
    labs.append(_label(cam, "t/0/off", -10, -10, offroad=True))
    ign_c = cam.world_to_pixel(np.array([[10.0, -15.0, 0.0]]))[0]
    ign = [[ign_c[0] - 8, ign_c[1] - 8], [ign_c[0] + 8, ign_c[1] - 8],
           [ign_c[0] + 8, ign_c[1] + 8], [ign_c[0] - 8, ign_c[1] + 8]]
    f = tmp_path / "l.json"
    f.write_text(json.dumps(_labelset([{"image": "a.png", "vehicles": labs}],
                                      ignore_regions=[ign])))
    ls = load_labels(f)
    xy = np.array([[5.5, 0.0],      # 0.5 m off car 0 (0-15 m band)
                   [0.0, 14.0],     # 2 m off car 1 (0-15 m band)
                   [-18.0, 5.0],    # 5 m off car 2 (15-30 m band): no match
                   [8.0, 8.0],      # nothing there
                   [10.0, -15.0],   # in the ignore region: don't-care
                   [-10.2, -10.0]])  # on the off-road label: don't-care
    uv = cam.world_to_pixel(np.c_[xy, np.zeros(len(xy))])
    sc = FootprintScore(cam, DEFAULT_CRITERIA)
    sc.add(ls.frames[0], FrameDets(xy, uv), ls.dont_care_px(uv))
    res = sc.result()["criteria"]
    one, three = res["1 m"], res["3 m"]
    assert one["all"]["labels"] == 6 and one["all"]["found"] == 1
    assert one["all"]["detections"] == 4  # the ignore-region and off-road ones count nowhere
    assert one["all"]["recall"] == round(1 / 6, 3) and one["all"]["precision"] == 0.25
    assert three["all"]["found"] == 2 and three["all"]["precision"] == 0.5
    assert three["bands"]["0-15"] == {"labels": 2, "found": 2, "detections": 3, "true": 2,
                                      "recall": 1.0, "precision": round(2 / 3, 3)}
    assert three["bands"]["15-30"]["found"] == 0 and three["bands"]["15-30"]["labels"] == 3
    assert three["bands"]["30-45"]["labels"] == 1
    assert three["error_m_median"] == pytest.approx(1.25, abs=0.02)
    # the image criteria: 0.5 m at 5 m from a 10 m pole is ~8 px; 2 m at 12-14 m ~16 px
    assert res["10 px"]["all"]["found"] == 1
    # inside the footprint: 0.5 m across car 0's length, 2 m along car 1's 4.5 m; not 5 m off
    assert res["in footprint"]["all"]["found"] == 2
    assert "recall/precision" in format_score(sc.result())
    both = combine([sc.result(), sc.result()])  # two cameras: counts add, rates stay
    assert both["frames"] == 2 and both["criteria"]["3 m"]["all"]["labels"] == 12
    assert both["criteria"]["3 m"]["all"]["recall"] == three["all"]["recall"]
    assert both["criteria"]["3 m"]["bands"]["0-15"]["detections"] == 6


# ------------------------------------------------------------------------------ end to end
def _synthetic_site(tmp_path: Path):
    """A rendered-looking frame: grey road, box cars drawn exactly through the camera."""
    cam = _camera()
    img = np.full((480, 640, 3), 95, np.uint8)
    mask = np.zeros((480, 640), np.uint8)
    cv2.circle(img, (320, 240), 236, (105, 105, 105), -1)
    cars = [(4.0, 3.0, 90), (-6.0, 2.0, 90), (1.5, -8.0, 0)]
    labs = []
    for k, (x, y, h) in enumerate(cars):
        mask[:] = 0
        draw_box(mask, cam, box_corners(x, y, h, 4.5, 1.8, 1.5))
        img[mask > 0] = (30 + 60 * k, 60, 200 - 50 * k)
        labs.append(_label(cam, f"t/frame/{k}", x, y, heading=h))
    cv2.imwrite(str(tmp_path / "frame.png"), img)
    raw = {"site": {"id": "t", "latitude": 42.0, "longitude": -83.0},
           "camera": {"width": 640, "height": 480, "K": cam.K.tolist(), "D": [0, 0, 0, 0],
                      "rvec": [math.pi, 0, 0], "tvec": [0, 0, 10.0]},
           "roi": {"max_range_m": 30.0}, "detection": {"method": "learned"}}
    (tmp_path / "site.toml").write_text(config.dumps_toml(raw))
    (tmp_path / "labels.json").write_text(json.dumps(_labelset(
        [{"image": "frame.png", "vehicles": labs}], scored_disc=[320, 240, 236])))
    return cam


@pytest.mark.unit
def test_detect_scores_a_synthetic_fisheye_frame_end_to_end(tmp_path):
    _synthetic_site(tmp_path)
    frames = tmp_path / "frames"
    frames.mkdir()
    (tmp_path / "frame.png").rename(frames / "frame.png")
    draw = tmp_path / "draw"
    out = tmp_path / "score.json"
    r = subprocess.run([sys.executable, "-m", "rspu", "detect", str(frames), "--config",
                        str(tmp_path / "site.toml"), "--labels", str(tmp_path / "labels.json"),
                        "--draw", str(draw), "--json", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "1 m" in r.stdout and "in footprint" in r.stdout and "0-15 m" in r.stdout
    res = json.loads(out.read_text())
    assert res["frames"] == 1 and res["method"].startswith("learned")
    for crit in ("1 m", "3 m", "10 px", "in footprint"):
        c = res["criteria"][crit]["all"]
        assert c["labels"] == 3 and 0 <= c["found"] <= 3
        assert c["true"] <= c["detections"]
    img = cv2.imread(str(draw / "t_frame.png"))
    assert img is not None and img.shape == (480, 640, 3)
    # --sequence runs every input frame in order; the shipped model keeps no state, so the same
    cv2.imwrite(str(frames / "before.png"), cv2.imread(str(frames / "frame.png")))
    seq = tmp_path / "seq.json"
    r = subprocess.run([sys.executable, "-m", "rspu", "detect", str(frames), "--config",
                        str(tmp_path / "site.toml"), "--labels", str(tmp_path / "labels.json"),
                        "--sequence", "--json", str(seq)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    rs = json.loads(seq.read_text())
    assert "sequence (2 frames)" in rs["method"] and rs["criteria"] == res["criteria"]


@pytest.mark.unit
def test_detect_labels_naming_a_frame_not_given_exits_2(tmp_path):
    _synthetic_site(tmp_path)
    other = tmp_path / "other.png"
    cv2.imwrite(str(other), np.zeros((480, 640, 3), np.uint8))
    r = subprocess.run([sys.executable, "-m", "rspu", "detect", str(other), "--config",
                        str(tmp_path / "site.toml"), "--labels", str(tmp_path / "labels.json")],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 2
    assert "frame.png" in r.stderr and "not among the input" in r.stderr
    assert "Traceback" not in r.stderr


# ------------------------------------------------------------------------------ site background
@pytest.mark.unit
def test_site_background_is_the_empty_road_of_a_clip(tmp_path):
    """A car driving through is gone from the median; one parked for most of the clip stays."""
    from rspu.offline.site_background import sample_frames, site_background

    road = np.full((48, 64, 3), 100, np.uint8)
    vid = tmp_path / "clip"
    vid.mkdir()
    for k in range(9):
        f = road.copy()
        f[10:18, 4 + 6 * k:12 + 6 * k] = 250  # moving: 8 px wide, 6 px a frame
        if k < 6:
            f[30:40, 40:56] = 20  # parked for 6 of 9 frames
        cv2.imwrite(str(vid / f"{k:03d}.png"), f)
    assert len(sample_frames(vid, n=5)) == 5
    bg = site_background(vid, n=9)
    assert np.abs(bg[10:18].astype(int) - 100).max() <= 2
    assert np.abs(bg[30:40, 40:56].astype(int) - 20).max() <= 2
    w = cv2.VideoWriter(str(tmp_path / "c.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for p in sorted(vid.iterdir()):
        w.write(cv2.imread(str(p)))
    w.release()
    bgv = site_background(tmp_path / "c.avi", n=9)
    assert np.abs(bgv[10:18].astype(int) - 100).max() <= 12  # JPEG-coded frames


@pytest.mark.slow  # 40 frames through the core three times: ~25 s
def test_contour_sequence_scores_like_a_replay_of_the_same_frames(tmp_path):
    """``--method contour`` runs the frames through the core in order; scoring an ``rspu
    replay`` of the same folder with ``--tracks`` gives the same numbers (one core, two doors).
    A car drives across an empty road after 12 frames, labelled in the last frame."""
    cam = _synthetic_site(tmp_path)
    road = cv2.imread(str(tmp_path / "frame.png"))
    road[:] = 95
    cv2.circle(road, (320, 240), 236, (105, 105, 105), -1)
    frames = tmp_path / "frames"
    frames.mkdir()
    mask = np.zeros((480, 640), np.uint8)
    n, last = 40, None
    for k in range(n):
        img = road.copy()
        if k >= 12:
            x = -12.0 + 0.5 * (k - 12)
            mask[:] = 0
            draw_box(mask, cam, box_corners(x, 4.0, 90, 4.5, 1.8, 1.5))
            img[mask > 0] = (40, 60, 200)
            last = x
        cv2.imwrite(str(frames / f"{k:03d}.png"), img)
    (tmp_path / "labels.json").write_text(json.dumps(_labelset(
        [{"image": f"{n - 1:03d}.png", "vehicles": [_label(cam, "t/39/1", last, 4.0, 90)]}],
        scored_disc=[320, 240, 236])))
    cfg = tmp_path / "site.toml"
    cfg.write_text(cfg.read_text().replace('method = "learned"', 'method = "contour"'))
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    r = subprocess.run([sys.executable, "-m", "rspu", "detect", str(frames), "--config", str(cfg),
                        "--labels", str(tmp_path / "labels.json"), "--json", str(a)],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    tr = tmp_path / "t.jsonl"
    r = subprocess.run([sys.executable, "-m", "rspu", "replay", str(frames), "--config", str(cfg),
                        "--out", str(tr), "--quiet"], capture_output=True, text=True,
                       timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "rspu", "detect", str(frames), "--config", str(cfg),
                        "--labels", str(tmp_path / "labels.json"), "--tracks", str(tr),
                        "--json", str(b)], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    ra, rb = json.loads(a.read_text()), json.loads(b.read_text())
    assert ra["method"].startswith("contour") and rb["method"].startswith("tracks of")
    assert ra["criteria"] == rb["criteria"]
    assert ra["criteria"]["3 m"]["all"]["labels"] == 1
    assert ra["criteria"]["3 m"]["all"]["found"] == 1  # the core's track is on the car
    c = tmp_path / "c.json"
    r = subprocess.run([sys.executable, "-m", "rspu", "detect", str(frames), "--config", str(cfg),
                        "--labels", str(tmp_path / "labels.json"), "--score", "detections",
                        "--json", str(c)], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    rc = json.loads(c.read_text())
    assert "detections over the whole sequence" in rc["method"]
    assert rc["criteria"]["3 m"]["all"]["found"] == 1  # its detector's footprint too


@pytest.mark.unit
def test_near_edge_centre_undoes_a_far_side_drawn_too_deep():
    """A label whose hidden far side carries the lean (1.5 m too deep): its corners' centre is
    0.75 m off, the near-edge centre (visible edge + the class width) is on the footprint."""
    from rspu.eval.footprint_score import label_arrays
    from rspu.eval.fisheye_labels import LabelFrame, LabelVehicle

    cam = _camera()
    # a car at (0, 12) lying east-west: its south (near) side is seen, the north side hidden
    near = [[-2.3, 11.075], [2.3, 11.075]]
    far = [[2.3, 12.925 + 1.5], [-2.3, 12.925 + 1.5]]
    ground = np.array(near + far)
    uv = cam.world_to_pixel(np.c_[ground, np.zeros(4)])
    v = LabelVehicle(id="t/0/1", cls="car", corners=uv.tolist(), hidden=[False, False, True, True])
    fr = LabelFrame(image="a.png", vehicles=[v])
    lab = label_arrays(fr, cam)
    assert lab.xy[0] == pytest.approx([0.0, 12.75], abs=0.02)
    lab = label_arrays(fr, cam, centre="near-edge")
    assert lab.xy[0] == pytest.approx([0.0, 12.0], abs=0.02)
    want = cam.world_to_pixel(np.array([[0.0, 12.0, 0.0]]))[0]
    assert lab.uv[0] == pytest.approx(want, abs=0.01)
    # seen end-on (the visible edge is the car's rear): the class length sets the depth
    near = [[-0.925, 9.7], [0.925, 9.7]]
    far = [[0.925, 14.3 + 2.0], [-0.925, 14.3 + 2.0]]
    uv = cam.world_to_pixel(np.c_[np.array(near + far), np.zeros(4)])
    v = LabelVehicle(id="t/0/2", cls="car", corners=uv.tolist(), hidden=[False, False, True, True])
    lab = label_arrays(LabelFrame(image="a.png", vehicles=[v]), cam, centre="near-edge")
    assert lab.xy[0] == pytest.approx([0.0, 12.0], abs=0.02)


@pytest.mark.unit
def test_detect_bad_label_inputs_exit_2_naming_the_problem(tmp_path):
    """A damaged label file, labels of another image size, tracks of another clip: exit 2, the
    file and the reason named, no traceback, nothing scored."""
    _synthetic_site(tmp_path)
    frames = tmp_path / "frames"
    frames.mkdir()
    (tmp_path / "frame.png").rename(frames / "frame.png")
    lab = json.loads((tmp_path / "labels.json").read_text())
    bad_json = tmp_path / "bad.json"
    bad_json.write_text('{"format": "rspu.fisheye-labels/1", "camera": ')
    other_size = tmp_path / "size.json"
    other_size.write_text(json.dumps({**lab, "image_size": [1280, 960]}))
    tracks = tmp_path / "t.jsonl"
    tracks.write_text("")
    for extra, words in [(["--labels", str(bad_json)], ["bad.json", "not an rspu.fisheye-labels/1"]),
                         (["--labels", str(other_size)], ["1280x960", "640x480"]),
                         (["--labels", str(tmp_path / "labels.json"), "--tracks", str(tracks)],
                          ["t.jsonl", "empty"])]:
        r = subprocess.run([sys.executable, "-m", "rspu", "detect", str(frames), "--config",
                            str(tmp_path / "site.toml"), *extra],
                           capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert r.returncode == 2, (extra, r.stderr)
        assert all(w in r.stderr for w in words), (words, r.stderr)
        assert "Traceback" not in r.stderr
