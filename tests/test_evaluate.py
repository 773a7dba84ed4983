"""rspu eval: hand-made cases with known answers, a motmetrics cross-check, CDnet pixel rules."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from rspu import cli, config
from rspu.eval.inputs import GtFrame, HypFrame
from rspu.eval.pixels import cdnet_ratios
from rspu.eval.tracking import EvalParams, evaluate_tracking
from tests.helpers.eval_scene import run_cli, write_scene

# ------------------------------------------------------------------------------ fixtures


def score(tmp: Path, gt, tracks, cfg=None, *extra: str) -> dict:
    d, tp = write_scene(tmp / "scene", gt, tracks, cfg)
    rc, res = run_cli(tmp, "--gt", str(d), "--tracks", str(tp), *extra)
    assert rc == 0
    return res["tracking"]


def straight(n: int, obj_id: int, x0: float, y0: float, vx: float = 1.0, **kw) -> list[dict]:
    return [{"id": obj_id, "x_m": x0 + vx * k, "y_m": y0, **kw} for k in range(n)]


def frames_of(*seqs: list[dict]) -> list[list[dict]]:
    n = max(len(s) for s in seqs)
    return [[s[k] for s in seqs if k < len(s) and s[k] is not None] for k in range(n)]


N = 20
A = straight(N, 1, -10.0, 5.0)
B = straight(N, 2, 0.0, -8.0, vx=-0.5)


def tracks_for(gt_frames, idmap=lambda gid, k: 100 + gid, dx=0.0, dy=0.0, skip=lambda gid, k: False):
    return [[(idmap(o["id"], k), o["x_m"] + dx, o["y_m"] + dy) for o in objs if not skip(o["id"], k)]
            for k, objs in enumerate(gt_frames)]


# ------------------------------------------------------------------------ tracking cases


@pytest.mark.unit
def test_perfect_tracks(tmp_path):
    gt = frames_of(A, B)
    t = score(tmp_path, gt, tracks_for(gt))
    assert (t["gt"], t["tp"], t["fp"], t["fn"], t["idsw"], t["frames"]) == (40, 40, 0, 0, 0, 20)
    assert t["mota"] == 1.0 and t["idf1"] == 1.0 and t["motp_m"] == 0.0
    assert t["error_m"]["mean"] == 0.0 and t["error_m"]["p95"] == 0.0
    assert (t["mostly_tracked"], t["partially_tracked"], t["mostly_lost"]) == (2, 0, 0)


@pytest.mark.unit
def test_constant_offset(tmp_path):
    gt = frames_of(A, B)
    t = score(tmp_path, gt, tracks_for(gt, dx=0.3, dy=0.4))
    assert t["mota"] == 1.0
    assert t["motp_m"] == pytest.approx(0.5)
    for k in ("mean", "median", "p95", "max"):
        assert t["error_m"][k] == pytest.approx(0.5)


@pytest.mark.unit
def test_one_id_switch(tmp_path):
    gt = frames_of(A, B)
    # A is followed by track 10 for frames 0-9 and by track 11 from frame 10 on; B by 20
    idmap = lambda gid, k: (10 if k < 10 else 11) if gid == 1 else 20  # noqa: E731
    t = score(tmp_path, gt, tracks_for(gt, idmap=idmap))
    assert t["idsw"] == 1 and t["fp"] == 0 and t["fn"] == 0
    assert t["mota"] == pytest.approx(1 - 1 / 40)
    # identity: A<->10 (or 11) gives 10 IDTP, B<->20 gives 20: IDTP 30 of 40 GT and 40 hyps
    assert t["idtp"] == 30 and t["idfn"] == 10 and t["idfp"] == 10
    assert t["idf1"] == pytest.approx(2 * 30 / 80)


@pytest.mark.unit
def test_missed_object_and_spurious_track(tmp_path):
    gt = frames_of(A, B)
    tr = tracks_for(gt, skip=lambda gid, k: gid == 2 and 5 <= k < 10)  # B missed 5 frames
    for k in range(4):
        tr[k].append((99, 30.0, 30.0))  # nothing there
    t = score(tmp_path, gt, tr)
    assert (t["fn"], t["fp"], t["idsw"]) == (5, 4, 0)
    assert t["mota"] == pytest.approx(1 - 9 / 40)
    # IDF1: GT 40, hyps 35 + 4; IDTP = 20 (A) + 15 (B)
    assert t["idf1"] == pytest.approx(2 * 35 / (40 + 39))
    assert t["recall"] == pytest.approx(35 / 40)


@pytest.mark.unit
def test_previous_correspondence_is_kept(tmp_path):
    # frame 0: A with track 1; frame 1: track 1 is 2.5 m off, a new track 2 sits on A.
    # CLEAR-MOT keeps 1 (inside the gate): no switch, track 2 is a false positive.
    gt = [[{"id": 1, "x_m": 0.0, "y_m": 0.0}], [{"id": 1, "x_m": 1.0, "y_m": 0.0}]]
    tr = [[(1, 0.0, 0.0)], [(1, 3.5, 0.0), (2, 1.1, 0.0)]]
    t = score(tmp_path, gt, tr)
    assert (t["tp"], t["fp"], t["idsw"]) == (2, 1, 0)
    assert t["motp_m"] == pytest.approx(1.25)


@pytest.mark.unit
def test_gate(tmp_path):
    gt = [[{"id": 1, "x_m": 0.0, "y_m": 0.0}]] * 2
    t = score(tmp_path, gt, [[(1, 3.01, 0.0)], [(1, 2.99, 0.0)]])
    assert (t["tp"], t["fp"], t["fn"]) == (1, 1, 1)


@pytest.mark.unit
def test_range_and_visibility_are_dont_care(tmp_path):
    # a scored car, a car at 70 m (don't care), a car hidden behind a bus (visible 10 px)
    gt = [[{"id": 1, "x_m": 10.0, "y_m": 0.0},
           {"id": 2, "x_m": 70.0, "y_m": 0.0},
           {"id": 3, "x_m": 0.0, "y_m": 20.0, "visible_px": 10},
           {"id": 4, "x_m": 0.0, "y_m": -59.0},
           {"id": 5, "x_m": 0.0, "y_m": 30.0, "visible_px": 5}]] * 3
    tr = [[(1, 10.0, 0.0),
           (3, 0.0, 20.5),  # on the hidden car: neither TP nor FP
           (4, 0.0, -61.5),  # outside the range but 2.5 m from scored car 4: TP
           (7, 61.5, 0.0),  # beyond the range, nothing near: don't care, not FP
           (8, 80.0, 0.0)]] * 3  # far beyond range + gate: dropped
    t = score(tmp_path, gt, tr)
    assert (t["gt"], t["tp"], t["fp"], t["fn"], t["idsw"]) == (6, 6, 0, 0, 0)
    assert t["dontcare_matches"] == 3
    assert t["mota"] == 1.0 and t["idf1"] == 1.0
    assert t["error_m"]["max"] == pytest.approx(2.5)
    assert t["trajectories"] == 2
    # a tighter visibility threshold makes car 5 scored: then it is a miss
    t = score(tmp_path, gt, tr, None, "--min-visible-px", "5")
    assert (t["gt"], t["fn"], t["dontcare_matches"]) == (12, 3, 0)


@pytest.mark.unit
def test_range_is_measured_from_the_pole_foot(tmp_path):
    # camera centre 20 m east of the ENU origin (R = diag(1, -1, -1): centre = (-tx, ty, tz))
    cfg = config.Config(camera=config.CameraConfig(tvec=[-20.0, 0.0, 9.5]))
    gt = [[{"id": 1, "x_m": 75.0, "y_m": 0.0}, {"id": 2, "x_m": -45.0, "y_m": 0.0}]]
    t = score(tmp_path, gt, [[]], cfg)
    assert t["params"]["pole_foot"] == pytest.approx([20.0, 0.0], abs=1e-6)
    assert (t["gt"], t["fn"]) == (1, 1)  # 1 is 55 m from the pole, 2 is 65 m


@pytest.mark.unit
def test_error_by_range_band(tmp_path):
    gt = [[{"id": 1, "x_m": 5.0, "y_m": 0.0}, {"id": 2, "x_m": 0.0, "y_m": 25.0},
           {"id": 3, "x_m": -60.0, "y_m": 0.0}]]
    t = score(tmp_path, gt, [[(1, 5.2, 0.0), (2, 0.0, 26.0), (3, -60.0, 0.6)]])
    bands = t["error_by_range"]
    assert [(b["lo_m"], b["hi_m"]) for b in bands] == [(float(a), float(a + 10)) for a in range(0, 60, 10)]
    assert bands[0]["n"] == 1 and bands[0]["mean"] == pytest.approx(0.2)
    assert bands[2]["n"] == 1 and bands[2]["mean"] == pytest.approx(1.0)
    assert bands[5]["n"] == 1 and bands[5]["mean"] == pytest.approx(0.6)  # 60 m is in 50-60
    assert bands[1]["n"] == 0 and bands[1]["mean"] is None
    assert t["error_m"]["median"] == pytest.approx(0.6)


@pytest.mark.unit
def test_stopped_and_moving_recall_and_mt_pt_ml(tmp_path):
    n = 10
    stopped = [{"id": 1, "x_m": 5.0, "y_m": 5.0, "speed_mps": 0.0, "stopped_s": 8.0 + k}
               for k in range(n)]  # stopped >= 10 s from frame 2 on
    moving = straight(n, 2, -20.0, 0.0, speed_mps=8.0)
    lost = straight(n, 3, -20.0, 20.0, speed_mps=8.0)
    gt = frames_of(stopped, moving, lost)
    # the stopped car is found only in frames 0-4 (50 %: partially tracked), moving car always,
    # third car in 1 frame (10 %: mostly lost)
    skip = lambda gid, k: (gid == 1 and k >= 5) or (gid == 3 and k != 0)  # noqa: E731
    t = score(tmp_path, gt, tracks_for(gt, skip=skip))
    assert t["stopped"] == {"gt": 8, "matched": 3, "recall": pytest.approx(3 / 8)}
    assert t["moving"] == {"gt": 20, "matched": 11, "recall": pytest.approx(11 / 20)}
    assert (t["mostly_tracked"], t["partially_tracked"], t["mostly_lost"]) == (1, 1, 1)


@pytest.mark.unit
def test_first_seq_and_missing_batches(tmp_path):
    gt = frames_of(A)
    tr = tracks_for(gt)
    tr[3] = []
    t = score(tmp_path, gt, tr[:15])  # no batches for frames 15-19: misses
    assert (t["fn"], t["tp"]) == (6, 14)
    t = score(tmp_path, gt, tr[:15], None, "--first-seq", "5")
    assert (t["frames"], t["fn"], t["tp"]) == (15, 5, 10)


# ---------------------------------------------------------------------------- motmetrics


def _random_sequence(rng: np.random.Generator, n_frames: int = 150, n_obj: int = 25):
    gt: list[list[dict]] = [[] for _ in range(n_frames)]
    tr: list[list[tuple[int, float, float]]] = [[] for _ in range(n_frames)]
    next_tid = 1000
    for oid in range(n_obj):
        start = int(rng.integers(0, n_frames - 10))
        length = int(rng.integers(10, n_frames - start + 1))
        p = rng.uniform(-35, 35, 2)
        v = rng.normal(0, 0.6, 2)
        tid = next_tid
        next_tid += 1
        for k in range(start, start + length):
            q = p + v * (k - start)
            if np.hypot(*q) > 50:
                break
            gt[k].append({"id": oid, "x_m": float(q[0]), "y_m": float(q[1])})
            if rng.random() < 0.03:  # identity switch
                tid = next_tid
                next_tid += 1
            if rng.random() < 0.12:  # missed
                continue
            e = rng.normal(0, 0.7, 2)
            tr[k].append((tid, float(q[0] + e[0]), float(q[1] + e[1])))
    for k in range(n_frames):  # false positives, some of which fall near real cars
        for _ in range(int(rng.poisson(1.0))):
            q = rng.uniform(-40, 40, 2)
            tr[k].append((int(rng.integers(5000, 5020)), float(q[0]), float(q[1])))
    return gt, tr


@pytest.mark.unit
@pytest.mark.parametrize("seed", [1, 2])
def test_against_motmetrics(tmp_path, seed):
    mm = pytest.importorskip("motmetrics")
    gt, tr = _random_sequence(np.random.default_rng(seed))
    t = score(tmp_path, gt, tr)

    acc = mm.MOTAccumulator(auto_id=True)
    for g, h in zip(gt, tr):
        gxy = np.array([[o["x_m"], o["y_m"]] for o in g]).reshape(-1, 2)
        hxy = np.array([[x, y] for _, x, y in h]).reshape(-1, 2)
        d = np.sqrt(((gxy[:, None] - hxy[None]) ** 2).sum(-1))
        d[d > 3.0] = np.nan
        acc.update([o["id"] for o in g], [i for i, _, _ in h], d)
    mh = mm.metrics.create()
    s = mh.compute(acc, metrics=["mota", "motp", "idf1", "num_switches", "num_false_positives",
                                 "num_misses", "num_objects", "num_detections"], name="x")
    r = s.loc["x"]
    assert t["gt"] == r["num_objects"]
    assert t["mota"] == pytest.approx(r["mota"], abs=0.01)
    assert t["idf1"] == pytest.approx(r["idf1"], abs=0.01)
    assert abs(t["idsw"] - r["num_switches"]) <= 2
    assert abs(t["fp"] - r["num_false_positives"]) <= 2
    assert abs(t["fn"] - r["num_misses"]) <= 2
    ev_ = acc.mot_events
    dists = ev_[ev_["Type"].isin(["MATCH", "SWITCH"])]["D"].to_numpy()
    assert t["motp_m"] == pytest.approx(dists.mean(), abs=0.01)
    assert t["error_m"]["median"] == pytest.approx(np.median(dists), abs=0.01)
    assert t["idsw"] > 0 and t["fp"] > 0 and t["fn"] > 0  # the case exercises everything


# -------------------------------------------------------------------------------- pixels


def write_cdnet(d: Path, gts: list[np.ndarray], roi: np.ndarray | None, troi: tuple[int, int] | None):
    (d / "groundtruth").mkdir(parents=True)
    for n, g in enumerate(gts, 1):
        cv2.imwrite(str(d / "groundtruth" / f"gt{n:06d}.png"), g.astype(np.uint8))
    if roi is not None:
        cv2.imwrite(str(d / "ROI.bmp"), roi.astype(np.uint8))
    if troi is not None:
        (d / "temporalROI.txt").write_text(f"{troi[0]} {troi[1]}\n")


def write_masks(d: Path, masks: list[np.ndarray]) -> None:
    d.mkdir(parents=True)
    for n, m in enumerate(masks, 1):
        cv2.imwrite(str(d / f"bin{n:06d}.png"), m.astype(np.uint8))


@pytest.mark.unit
def test_pixel_counts_by_hand(tmp_path):
    g2 = np.array([[255, 255, 0, 50],
                   [85, 170, 0, 255],
                   [0, 0, 50, 255]])
    p2 = np.array([[255, 0, 255, 255],
                   [255, 255, 0, 0],
                   [0, 0, 0, 255]])
    g3 = np.array([[255, 0, 0, 0],
                   [0, 0, 0, 0],
                   [0, 0, 0, 255]])
    p3 = np.array([[255, 255, 0, 0],
                   [0, 0, 0, 0],
                   [255, 0, 0, 0]])
    roi = np.full((3, 4), 255)
    roi[:, 0] = 0  # first column is not scored
    g1 = np.full((3, 4), 255)  # frame 1 is outside temporalROI: would be all FN
    p1 = np.zeros((3, 4))
    gdir, mdir = tmp_path / "cd", tmp_path / "masks"
    write_cdnet(gdir, [g1, g2, g3], roi, (2, 3))
    write_masks(mdir, [p1, p2, p3])
    # frame 2, columns 1-3: gt 255@(0,1) p0 -> FN; 0@(0,2) p255 -> FP; 50@(0,3) p255 -> FP;
    #   170@(1,1) skipped; 0@(1,2) p0 TN; 255@(1,3) p0 FN; 0@(2,1) TN; 50@(2,2) TN; 255@(2,3) TP
    #   -> TP 1, FP 2, TN 3, FN 2
    # frame 3, columns 1-3: 0@(0,1) p255 FP; six more 0 p0 TN ... (0,2),(0,3),(1,1),(1,2),(1,3),
    #   (2,1),(2,2) = 7 TN; 255@(2,3) p0 FN -> TP 0, FP 1, TN 7, FN 1
    rc, res = run_cli(tmp_path, "--gt", str(gdir), "--masks", str(mdir))
    assert rc == 0
    px = res["pixels"]
    assert (px["tp"], px["fp"], px["tn"], px["fn"]) == (1, 3, 10, 3)
    assert (px["first"], px["last"], px["frames"]) == (2, 3, 2)
    assert px["precision"] == pytest.approx(1 / 4)
    assert px["recall"] == pytest.approx(1 / 4)
    assert px["fpr"] == pytest.approx(3 / 13)
    assert px["fnr"] == pytest.approx(3 / 4)
    assert px["pwc"] == pytest.approx(100 * 6 / 17)
    assert px["f_measure"] == pytest.approx(0.25)
    assert "tracking" not in res


@pytest.mark.unit
def test_pixels_without_roi_files_and_resize(tmp_path, capsys):
    g = np.zeros((4, 4))
    g[:2, :2] = 255
    p = np.zeros((8, 8))
    p[:4, :4] = 255  # twice the size: nearest-neighbour resize gives exactly the GT
    gdir, mdir = tmp_path / "cd", tmp_path / "masks"
    write_cdnet(gdir, [g, g], None, None)
    write_masks(mdir, [p, p])
    rc, res = run_cli(tmp_path, "--gt", str(gdir), "--masks", str(mdir))
    assert rc == 0
    px = res["pixels"]
    assert (px["tp"], px["fp"], px["tn"], px["fn"], px["frames"]) == (8, 0, 24, 0, 2)
    assert px["f_measure"] == 1.0
    assert "resized" in capsys.readouterr().err


@pytest.mark.unit
def test_missing_mask_exits_2(tmp_path, capsys):
    g = np.zeros((4, 4))
    gdir, mdir = tmp_path / "cd", tmp_path / "masks"
    write_cdnet(gdir, [g] * 4, None, (2, 4))
    write_masks(mdir, [g] * 2)
    assert cli.run(["eval", "--gt", str(gdir), "--masks", str(mdir)]) == 2
    err = capsys.readouterr().err
    assert "frame 3" in err and "bin000003.png" in err


@pytest.mark.unit
def test_bad_inputs_exit_2(tmp_path):
    gdir = tmp_path / "cd"
    write_cdnet(gdir, [np.zeros((2, 2))], None, None)
    (tmp_path / "t.jsonl").write_text("")
    assert cli.run(["eval", "--gt", str(gdir)]) == 2  # nothing to score
    assert cli.run(["eval", "--gt", str(gdir), "--tracks", str(tmp_path / "t.jsonl")]) == 2
    d, tp = write_scene(tmp_path / "s", [[]], [[]])
    tp.write_text('{"not": "a batch"}\n')
    assert cli.run(["eval", "--gt", str(d), "--tracks", str(tp)]) == 2


@pytest.mark.unit
def test_cdnet_ratio_formulas():
    r = cdnet_ratios(tp=30, fp=10, tn=50, fn=10)
    assert r["fnr"] == pytest.approx(10 / 40)  # FN / (TP + FN), not the thesis' FN / (FP + TN)
    assert r["fpr"] == pytest.approx(10 / 60)
    assert r["specificity"] == pytest.approx(50 / 60)
    assert r["pwc"] == pytest.approx(20.0)
    assert r["f_measure"] == pytest.approx(0.75)
    assert cdnet_ratios(0, 0, 5, 0)["f_measure"] is None


# --------------------------------------------------------------------- end to end + plot


@pytest.mark.slow
def test_full_run_with_plot_and_table(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    gt = frames_of(A, B)
    d, tp = write_scene(tmp_path / "scene", gt, tracks_for(gt, dx=0.2))
    gts = []
    for _ in gt:
        g = np.zeros((16, 16))
        g[4:8, 4:8] = 255
        g[0, :] = 85
        gts.append(g)
    write_cdnet(d, gts, np.full((16, 16), 255), (1, len(gt)))
    write_masks(tmp_path / "m", gts)
    png = tmp_path / "eval.png"
    rc, res = run_cli(tmp_path, "--gt", str(d), "--tracks", str(tp), "--masks",
                      str(tmp_path / "m"), "--plot", str(png))
    assert rc == 0
    out = capsys.readouterr().out
    assert "MOTA 1.000" in out and "F-measure 1.0000" in out and "50-60 m" in out
    assert res["tracking"]["motp_m"] == pytest.approx(0.2)
    assert res["pixels"]["tp"] == 16 * len(gt)
    assert not any(k.startswith("_") for k in res["tracking"])
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 300


@pytest.mark.unit
def test_heading_and_speed_error_of_matched_pairs(tmp_path, capsys):
    """Heading error: matched pairs whose GT vehicle moves faster than 1 m/s, the difference
    wrapped to [0, 180] (350 vs 10 deg is 20); speed error: |track - GT| over all matched pairs."""
    n = 10
    fast = straight(n, 1, -10.0, 5.0, heading_deg=10.0, speed_mps=5.0)
    slow = straight(n, 2, 0.0, -8.0, vx=0.0, heading_deg=90.0, speed_mps=0.5)
    gt = frames_of(fast, slow)
    tracks = [[(101, o["x_m"], o["y_m"], 350.0, 3.0) if o["id"] == 1
               else (102, o["x_m"], o["y_m"], 270.0, 0.0) for o in objs] for objs in gt]
    t = score(tmp_path, gt, tracks)
    assert t["heading_error_deg"]["n"] == n  # the slow vehicle's pairs have no heading to score
    assert t["heading_error_deg"]["p95"] == pytest.approx(20.0)
    assert t["speed_error_mps"]["n"] == 2 * n
    assert t["speed_error_mps"]["mean"] == pytest.approx((2.0 + 0.5) / 2)
    assert "heading error p95 20.0 deg (10 matched pairs moving faster than 1 m/s), speed " \
           "error mean 1.25 m/s (20 matched pairs)" in capsys.readouterr().out


@pytest.mark.unit
def test_speed_1200_frames(tmp_path):
    """1200 frames x 30 objects must evaluate in a few seconds (the task's budget)."""
    import time

    rng = np.random.default_rng(0)
    gt = {}
    hyp = {}
    for k in range(1200):
        ids = np.arange(k // 40, k // 40 + 30)
        a, r = rng.uniform(0, 2 * np.pi, 30), 50 * np.sqrt(rng.uniform(0, 1, 30))
        xy = np.stack([r * np.cos(a), r * np.sin(a)], 1)
        gt[k] = GtFrame(k, ids, xy, np.full(30, 500.0), np.full(30, 5.0), np.zeros(30))
        hyp[k] = HypFrame(k, ids + 1000, xy + rng.normal(0, 0.5, (30, 2)))
    t0 = time.process_time()  # CPU time: wall time on a shared box measures the neighbours
    r = evaluate_tracking(gt, hyp, EvalParams())
    assert time.process_time() - t0 < 5.0
    assert r["gt"] == 36000 and r["mota"] > 0.9 and not math.isnan(r["idf1"])


@pytest.mark.unit
def test_switch_during_occlusion_is_counted(tmp_path):
    """A track change while the car is hidden (don't-care) is an ID switch once it is scored again."""
    gt = [[{"id": 1, "x_m": float(k), "y_m": 0.0, "visible_px": 5 if 3 <= k < 6 else 500}]
          for k in range(9)]
    t = score(tmp_path, gt, [[(1 if k < 3 else 2, float(k), 0.0)] for k in range(9)])
    assert (t["gt"], t["tp"], t["idsw"], t["dontcare_matches"], t["fp"]) == (6, 6, 1, 3, 0)
    t = score(tmp_path, gt, [[(1, float(k), 0.0)] for k in range(9)])
    assert (t["idsw"], t["idf1"]) == (0, 1.0)
