"""rspu calibrate: GCP pose (accuracy, outliers, refusals, in-place write), intrinsics, overlay."""

from __future__ import annotations

import re
import tomllib

import cv2
import msgspec
import numpy as np
import pytest

from rspu import cli, config
from rspu.calib import gcp, intrinsics, pose, synth
from rspu.calib.tomledit import set_table_keys
from rspu.geometry.camera import FisheyeCamera
from rspu.geometry.geo import LocalFrame


def _case(seed, n=None, noise=1.0, z_sd=0.0):
    rng = np.random.default_rng(seed)
    n = n or int(rng.integers(8, 13))
    cam, P, uv = synth.make_gcp_case(rng, n, noise_px=noise, z_sd=z_sd)
    return rng, cam, P, uv


def _ml_oracle(cam, P, uv):
    """The least-squares optimum found by LM started at the TRUE pose: the best any solver can do."""
    s = pose._Solver(cam.K, cam.D, P, uv, cam.width, cam.height)
    R, C, _, _ = s.refine(cam.R, cam.centre, np.arange(len(P)))
    return s.cam(R, C)


def _site(tmp_path, cam, P, uv, names=None, extra_comment=True, alt=True):
    """site.toml (intrinsics from cam, a wrong pose) + points.csv; returns (toml, csv) paths."""
    cfg = config.Config()
    c = msgspec.structs.replace(cfg.camera, K=cam.K.tolist(), D=cam.D.tolist(),
                                width=cam.width, height=cam.height)
    cfg = msgspec.structs.replace(cfg, camera=c)
    text = config.to_toml(cfg)
    if extra_comment:
        text = "# hand-written site file: keep me\n" + text.replace(
            "[roi]", "# the region of interest, keep this comment too\n[roi]")
    site = tmp_path / "site.toml"
    site.write_text(text)
    lat, lon, h = LocalFrame.from_site(cfg.site).to_wgs84(P[:, 0], P[:, 1], P[:, 2])
    names = names or [f"G{i + 1}" for i in range(len(P))]
    csvp = tmp_path / "points.csv"
    gcp.write_gcps(csvp, names, uv, lat, lon, h if alt else None)
    return site, csvp


# ------------------------------------------------------------------------ solver accuracy
@pytest.mark.unit
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_pose_reaches_least_squares_optimum(seed):
    """1 px noise, 8-12 GCPs: the robust solver finds the same optimum as LM from the truth, and
    its ground error over the 60 m disk is what that optimum gives (the information limit)."""
    rng, cam, P, uv = _case(seed)
    r = pose.solve_pose(cam.K, cam.D, P, uv, cam.width, cam.height)
    assert r.inlier.all(), r.outliers
    oracle = _ml_oracle(cam, P, uv)
    e_est, _ = synth.ground_error(cam, r.camera, np.random.default_rng(seed), n=2000)
    e_orc, _ = synth.ground_error(cam, oracle, np.random.default_rng(seed), n=2000)
    assert abs(e_est - e_orc) < 0.005
    assert e_est < 0.8
    assert abs(r.camera.height_m - cam.height_m) < 0.15
    assert abs(r.camera.tilt_deg - cam.tilt_deg) < 1.0


@pytest.mark.unit
@pytest.mark.parametrize("seed", [10, 11, 12])
def test_pose_ground_error_criterion(seed):
    """The 0.1 m mean ground-error criterion (60 m disk) at the noise where it is attainable
    (0.2 px); exact with noise-free GCPs. With 1 px noise see the report: ~0.3 m = the CRLB."""
    rng, cam, P, uv = _case(seed, noise=0.2)
    r = pose.solve_pose(cam.K, cam.D, P, uv, cam.width, cam.height)
    assert synth.ground_error(cam, r.camera, rng, n=2000)[0] < 0.1
    rng, cam, P, uv = _case(seed, noise=0.0, z_sd=0.3)
    r = pose.solve_pose(cam.K, cam.D, P, uv, cam.width, cam.height)
    assert synth.ground_error(cam, r.camera, rng, n=2000)[0] < 1e-6


@pytest.mark.unit
@pytest.mark.parametrize("seed,kind", [(20, "px30"), (21, "px30"), (22, "m5"), (23, "m5"),
                                       (24, "m5"), (25, "two")])
def test_outliers_detected_and_named(seed, kind):
    rng, cam, P, uv = _case(seed)
    n = len(P)
    bad = list(rng.choice(n, 2 if kind == "two" else 1, replace=False))
    for i in bad:
        a = rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(a), np.sin(a)])
        if kind == "px30":
            uv[i] += 30 * d
        else:
            # a 5 m survey mistake; keep it off the radial direction (a far radial 5 m is < 5 px)
            rad = P[i, :2] / np.linalg.norm(P[i, :2])
            tang = np.array([-rad[1], rad[0]])
            P[i, :2] += 5 * (0.5 * rad + 0.87 * tang) * rng.choice([-1, 1])
    names = [f"pt{i}" for i in range(n)]
    r = pose.solve_pose(cam.K, cam.D, P, uv, cam.width, cam.height, names=names)
    assert sorted(r.outliers) == sorted(names[i] for i in bad)
    good = np.ones(n, bool)
    good[bad] = False
    clean = _ml_oracle(cam, P[good], uv[good])
    e_est = synth.ground_error(cam, r.camera, np.random.default_rng(0), n=2000)[0]
    e_cln = synth.ground_error(cam, clean, np.random.default_rng(0), n=2000)[0]
    assert abs(e_est - e_cln) < 0.005  # excluded, not averaged in


@pytest.mark.unit
def test_refusals():
    rng, cam, P, uv = _case(30, n=10)
    with pytest.raises(gcp.GcpError, match="at least 4"):
        pose.solve_pose(cam.K, cam.D, P[:3], uv[:3], cam.width, cam.height)
    L = np.c_[np.linspace(10, 45, 8), np.linspace(-3, 20, 8) + rng.normal(0, 0.05, 8), np.zeros(8)]
    with pytest.raises(gcp.GcpError, match="line"):
        pose.solve_pose(cam.K, cam.D, L, cam.world_to_pixel(L), cam.width, cam.height)
    r = pose.solve_pose(cam.K, cam.D, P[:5], uv[:5], cam.width, cam.height)
    assert any("6+ recommended" in w for w in r.warnings)


@pytest.mark.unit
def test_rays_beyond_90_degrees():
    """GCPs behind the image plane (theta > 90 deg, tilted camera) are handled through the rays."""
    rng = np.random.default_rng(40)
    R = synth.look_down_rotation(30.0, 12.0, 75.0)
    K = np.array([[300.0, 0, 479.5], [0, 300.0, 479.5], [0, 0, 1]])
    cam = FisheyeCamera(K, np.zeros(4), R, -R @ np.array([0, 0, 9.0]), 960, 960)
    P = synth.intersection_gcps(rng, 10, rmin=10, rmax=50)
    a = np.radians(np.arange(0, 360, 10))
    ring = np.c_[55 * np.sin(a), 55 * np.cos(a), np.zeros_like(a)]
    pc = ring @ cam.R.T + cam.t
    theta = np.degrees(np.arctan2(np.hypot(pc[:, 0], pc[:, 1]), pc[:, 2]))
    behind = ring[theta > 91][:2]
    assert len(behind) == 2
    P = np.vstack([P, behind])
    r = pose.solve_pose(cam.K, cam.D, P, cam.world_to_pixel(P), 960, 960)
    assert r.inlier.all() and r.rms_px < 1e-6


# ------------------------------------------------------------------------ CLI
def _table(out: str) -> dict[str, list[str]]:
    rows = {}
    for ln in out.splitlines():
        f = ln.split()
        if len(f) == 10 and f[-1] in ("inlier", "OUTLIER") and f[0] != "name":
            rows[f[0]] = f
    return rows


@pytest.mark.unit
def test_cli_pose_write_in_place(tmp_path, capsys):
    rng, cam, P, uv = _case(50, n=10, z_sd=0.2)
    uv[3] += [25.0, -18.0]
    site, csvp = _site(tmp_path, cam, P, uv)
    other = site.read_text().split("[background]")[1]
    assert cli.run(["calibrate", "pose", "--config", str(site), "--gcps", str(csvp), "--write"]) == 0
    out = capsys.readouterr().out
    assert "OUTLIERS (excluded from the fit): G4" in out
    text = site.read_text()
    assert text.startswith("# hand-written site file: keep me\n")
    assert "# the region of interest, keep this comment too\n[roi]" in text
    assert text.split("[background]")[1] == other  # the rest untouched
    cfg = config.load(site)
    est = FisheyeCamera.from_config(cfg.camera)
    assert np.allclose(est.rvec, [float(x) for x in re.search(r"rvec = \[(.*)\]", out).group(1).split(",")])
    # printed residuals == an independent computation from the written file
    rows = _table(out)
    assert len(rows) == 10
    g = gcp.read_gcps(csvp, cfg.site)
    proj = est.world_to_pixel(g.enu)
    for i, nm in enumerate(g.names):
        f = rows[nm]
        assert abs(float(f[3]) - proj[i, 0]) < 0.006 and abs(float(f[4]) - proj[i, 1]) < 0.006
        assert abs(float(f[5]) - np.linalg.norm(proj[i] - g.uv[i])) < 0.006
        gp = est.pixel_to_ground(g.uv[i][None], z=g.enu[i, 2])[0]
        assert abs(float(f[8]) - np.hypot(*(gp - g.enu[i])[:2])) < 0.006
    assert synth.ground_error(cam, est, rng, n=2000)[0] < 0.8


@pytest.mark.unit
def test_cli_pose_out_and_refusals(tmp_path, capsys):
    rng, cam, P, uv = _case(51, n=9)
    site, csvp = _site(tmp_path, cam, P, uv, alt=False)
    before = site.read_text()
    new = tmp_path / "new.toml"
    assert cli.run(["calibrate", "pose", "--config", str(site), "--gcps", str(csvp),
                    "--out", str(new)]) == 0
    assert site.read_text() == before
    assert config.load(new).camera.tvec != config.load(site).camera.tvec
    # 3 points
    lines = csvp.read_text().splitlines()
    few = tmp_path / "few.csv"
    few.write_text("\n".join(lines[:4]) + "\n")
    assert cli.run(["calibrate", "pose", "--config", str(site), "--gcps", str(few)]) == 2
    assert "at least 4" in capsys.readouterr().err
    # collinear points
    L = np.c_[np.linspace(10, 45, 8), np.linspace(-3, 20, 8), np.zeros(8)]
    (tmp_path / "x").mkdir()
    _, line_csv = _site(tmp_path / "x", cam, L, cam.world_to_pixel(L))
    assert cli.run(["calibrate", "pose", "--config", str(site), "--gcps", str(line_csv)]) == 2
    assert "line" in capsys.readouterr().err
    assert site.read_text() == before


@pytest.mark.unit
def test_origin_check(tmp_path, capsys):
    rng = np.random.default_rng(60)
    cam = synth.random_camera(rng, foot_offset_m=2.0)
    cam, P, uv = synth.make_gcp_case(rng, 10, noise_px=0.3, cam=cam)
    site, csvp = _site(tmp_path, cam, P, uv)
    assert cli.run(["calibrate", "pose", "--config", str(site), "--gcps", str(csvp)]) == 0
    out = capsys.readouterr().out
    m = re.search(r"latitude/longitude should be ([-\d.]+), ([-\d.]+)", out)
    assert m
    fr = LocalFrame.from_site(config.load(site).site)
    e, n, _ = fr.to_enu(float(m.group(1)), float(m.group(2)))
    assert np.hypot(e - cam.pole_foot[0], n - cam.pole_foot[1]) < 0.3


@pytest.mark.unit
def test_toml_edit_multiline_and_missing():
    text = ("# top\n[site]\nid = \"x\"\n\n[camera]  # cam\nK = [\n  [300.0, 0.0, 479.5],\n"
            "  [0.0, 300.0, 479.5],\n  [0.0, 0.0, 1.0],\n]\nrvec = [1, 2, 3]  # old pose\n"
            "# trailing comment\n\n[roi]\nmax_range_m = 60.0\n")
    new = set_table_keys(text, "camera", {"K": [[301.0, 0.0, 480.0], [0.0, 302.0, 470.0],
                                                [0.0, 0.0, 1.0]], "rvec": [3.0, 0.1, 0.2],
                                          "tvec": [0.0, 0.0, 9.0]})
    d = tomllib.loads(new)
    assert d["camera"]["K"][1][1] == 302.0 and d["camera"]["tvec"] == [0.0, 0.0, 9.0]
    assert d["roi"]["max_range_m"] == 60.0 and "# old pose" in new and "# trailing comment" in new
    assert new.index("tvec") < new.index("[roi]")
    assert config.from_dict(d).camera.rvec == [3.0, 0.1, 0.2]
    assert "[camera]\nrvec = [0.5" in set_table_keys("[site]\nid = \"a\"\n", "camera", {"rvec": [0.5, 0, 0]})


# ------------------------------------------------------------------------ intrinsics
@pytest.mark.slow
def test_intrinsics_recovered(tmp_path, capsys):
    K = np.array([[205.0, 0.0, 322.5], [0.0, 204.0, 237.0], [0.0, 0.0, 1.0]])
    D = np.array([0.03, -0.01, 0.004, -0.001])
    cam = FisheyeCamera(K, D, np.eye(3), np.zeros(3), 640, 480)
    cols, rows, sq = 9, 6, 0.04
    rend = synth.CheckerboardRenderer(cam, supersample=1)
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for k, (Rb, tb) in enumerate(synth.board_poses(np.random.default_rng(0), 12, cols, rows, sq)):
        cv2.imwrite(str(imgs / f"view{k:02d}.png"), rend.render(Rb, tb, cols, rows, sq))
    cv2.imwrite(str(imgs / "blank.png"), np.full((480, 640), 90, np.uint8))
    site = tmp_path / "site.toml"
    site.write_text("# keep\n" + config.to_toml(msgspec.structs.replace(
        config.Config(), camera=msgspec.structs.replace(config.Config().camera, width=640, height=480))))
    assert cli.run(["calibrate", "intrinsics", "--images", str(imgs), "--board", f"{cols}x{rows}",
                    "--square", str(sq), "--config", str(site), "--write"]) == 0
    out = capsys.readouterr().out
    assert "blank.png" in out and "RMS reprojection error" in out
    c = config.load(site).camera
    assert site.read_text().startswith("# keep\n")
    Ke = np.array(c.K)
    assert abs(Ke[0, 0] / K[0, 0] - 1) < 0.01 and abs(Ke[1, 1] / K[1, 1] - 1) < 0.01
    assert abs(Ke[0, 2] - K[0, 2]) < 2 and abs(Ke[1, 2] - K[1, 2]) < 2
    est = FisheyeCamera(Ke, np.array(c.D), np.eye(3), np.zeros(3), 640, 480)
    th = np.radians(np.linspace(1, 55, 30))  # the angles the boards covered
    assert np.max(np.abs(est.theta_d(th) * Ke[0, 0] - cam.theta_d(th) * K[0, 0])) < 1.0


@pytest.mark.unit
def test_intrinsics_refuses_without_views(tmp_path, capsys):
    (tmp_path / "i").mkdir()
    cv2.imwrite(str(tmp_path / "i" / "a.png"), np.zeros((48, 64), np.uint8))
    assert cli.run(["calibrate", "intrinsics", "--images", str(tmp_path / "i"), "--board", "9x6",
                    "--square", "0.04"]) == 2
    assert "usable views" in capsys.readouterr().err


# ------------------------------------------------------------------------ overlay
@pytest.mark.unit
def test_check_overlay(tmp_path, capsys):
    rng, cam, P, uv = _case(70, n=8)
    site, csvp = _site(tmp_path, cam, P, uv)
    assert cli.run(["calibrate", "pose", "--config", str(site), "--gcps", str(csvp), "--write"]) == 0
    frame = np.full((cam.height, cam.width, 3), 70, np.uint8)
    cv2.imwrite(str(tmp_path / "f.png"), frame)
    capsys.readouterr()
    assert cli.run(["calibrate", "check", "--config", str(site), "--image", str(tmp_path / "f.png"),
                    "--out", str(tmp_path / "o.png"), "--gcps", str(csvp)]) == 0
    out = capsys.readouterr().out
    assert "GCPs: 8/8 visible" in out and "max_range circle" in out
    o = cv2.imread(str(tmp_path / "o.png"))
    assert o.shape == frame.shape and np.count_nonzero(np.any(o != frame, axis=2)) > 5000


BAD_VIEWS = ("spot", "line", "shuffled", "swapped", "noisy", "other_camera")


def _board_views(seed: int, n: int = 8):
    """n noisy (0.1 px) views of a 9x6 board, all inside the image, by a random fisheye camera
    (f 180-320 px, 640x480)."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(180, 320)
    K = np.array([[f, 0, 320 + rng.uniform(-8, 8)], [0, f * rng.uniform(0.99, 1.01),
                                                       240 + rng.uniform(-8, 8)], [0, 0, 1.0]])
    D = np.array([0.03, -0.01, 0.004, -0.001]) * rng.uniform(0, 2, 4)
    cam = FisheyeCamera(K, D, np.eye(3), np.zeros(3), 640, 480)
    obj = intrinsics.board_points(9, 6, 0.04)
    views: dict[str, np.ndarray] = {}
    while len(views) < n:  # a photo shows the whole board (else its corners are not found)
        Rb, tb = synth.board_poses(rng, 1, 9, 6, 0.04)[0]
        uv = cam.camera_to_pixel(obj @ Rb.T + tb) + rng.normal(0, 0.1, (54, 2))
        if np.all(uv > 2) and np.all(uv < [638, 478]):
            views[f"v{len(views)}"] = uv
    return rng, cam, obj, views


def _bad_view(kind: str, rng, cam, obj, views) -> np.ndarray:
    """Corners no board view by ``cam`` can give: one spot, a line, a good view's corners
    shuffled or two of them swapped, 4 px of noise, or a board seen by a 1.3x longer lens."""
    src = views[f"v{int(rng.integers(len(views)))}"]
    if kind == "spot":
        return np.full((54, 2), 300.0) + rng.normal(0, 1e-3, (54, 2))
    if kind == "line":
        return np.c_[np.linspace(100, 500, 54), np.full(54, 240.0)]
    if kind == "shuffled":
        return src[rng.permutation(54)]
    if kind == "swapped":
        return src[np.r_[np.arange(20), 21, 20, np.arange(22, 54)]]
    if kind == "noisy":
        return src + rng.normal(0, 4.0, (54, 2))
    K2 = cam.K.copy()
    K2[0, 0] *= 1.3
    K2[1, 1] *= 1.3
    other = FisheyeCamera(K2, cam.D, np.eye(3), np.zeros(3), 640, 480)
    Rb, tb = synth.board_poses(rng, 1, 9, 6, 0.04)[0]
    return other.camera_to_pixel(obj @ Rb.T + tb)


def _judged(seed: int, kind: str) -> None:
    """Eight good views and one bad one at a random place: the bad one, and only it, is named
    with its reason, and fx comes out within 0.5 %."""
    rng, cam, obj, views = _board_views(seed)
    bad = _bad_view(kind, rng, cam, obj, views)
    items = list(views.items())
    at = int(rng.integers(len(items) + 1))
    v = dict(items[:at]) | {"bad": bad} | dict(items[at:])
    r = intrinsics.calibrate_views(v, (640, 480), 9, 6, 0.04)
    assert list(r.rejected) == ["bad"] and r.rejected["bad"], (seed, kind, r.rejected)
    assert sorted(r.used) == sorted(views)
    assert abs(r.K[0, 0] / cam.K[0, 0] - 1) < 0.005, (seed, kind, r.K[0, 0], cam.K[0, 0])


@pytest.mark.unit
def test_intrinsics_judges_the_shuffled_view_not_the_first_good_one():
    """Eight good views and one whose corners are shuffled (the order OpenCV 5's
    CALIB_CHECK_COND got wrong: it named v0 and returned fx = 5770 px for a true 205 px)."""
    K = np.array([[205.0, 0.0, 322.5], [0.0, 204.0, 237.0], [0.0, 0.0, 1.0]])
    cam = FisheyeCamera(K, np.array([0.03, -0.01, 0.004, -0.001]), np.eye(3), np.zeros(3), 640, 480)
    obj = intrinsics.board_points(9, 6, 0.04)
    views = {}
    for k, (Rb, tb) in enumerate(synth.board_poses(np.random.default_rng(0), 8, 9, 6, 0.04)):
        views[f"v{k}"] = cam.camera_to_pixel(obj @ Rb.T + tb) + np.random.default_rng(k).normal(0, 0.1, (54, 2))
    v = dict(list(views.items())[:3]) | {"shuffled": views["v1"][np.random.default_rng(0).permutation(54)]} \
        | dict(list(views.items())[3:])
    r = intrinsics.calibrate_views(v, (640, 480), 9, 6, 0.04)
    assert list(r.rejected) == ["shuffled"] and "board's order" in r.rejected["shuffled"]
    assert len(r.used) == 8 and abs(r.K[0, 0] / 205.0 - 1) < 0.005
    assert set(r.held_out_rms) == set(r.used) and max(r.held_out_rms.values()) < 0.5


@pytest.mark.unit
def test_grid_check_over_many_seeds():
    """Camera-free: every good view of 200 random cameras passes, every view that is a spot, a
    line, shuffled or has two corners swapped is named (with a reason)."""
    for seed in range(200):
        rng, cam, obj, views = _board_views(seed, n=4)
        for name, pts in views.items():
            assert intrinsics.grid_problem(pts, 9, 6) == "", (seed, name)
        for kind in ("spot", "line", "shuffled", "swapped"):
            assert intrinsics.grid_problem(_bad_view(kind, rng, cam, obj, views), 9, 6), (seed, kind)


@pytest.mark.slow
@pytest.mark.parametrize("kind", BAD_VIEWS)
def test_intrinsics_judges_bad_views_over_many_seeds(kind):
    """Each kind of bad view over 8 random cameras, board poses and places among the views."""
    for seed in range(8):
        _judged(seed, kind)


@pytest.mark.unit
def test_intrinsics_refuses_what_no_fisheye_gives():
    """A calibration is refused with the reason, not returned: corners 3 px off in every view
    (reprojection error), and a 3000 px lens on a 640 px image (not a wide-angle camera)."""
    obj = intrinsics.board_points(9, 6, 0.04)
    rng = np.random.default_rng(5)

    def view(f: float, dist: float = 1.0, noise: float = 0.1) -> np.ndarray:
        cam = FisheyeCamera(np.array([[f, 0, 320], [0, f, 240], [0, 0, 1.0]]), np.zeros(4),
                            np.eye(3), np.zeros(3), 640, 480)
        Rb, tb = synth.board_poses(rng, 1, 9, 6, 0.04)[0]
        return cam.camera_to_pixel(obj @ Rb.T + tb * np.array([1, 1, dist])) \
            + rng.normal(0, noise, (54, 2))

    with pytest.raises(ValueError, match="calibration refused: RMS reprojection error .* do not agree"):
        intrinsics.calibrate_views({k: view(220, noise=3.0) for k in "abc"}, (640, 480),
                                   9, 6, 0.04)
    with pytest.raises(ValueError, match="calibration refused: fx = 3.* wide-angle"):
        intrinsics.calibrate_views({k: view(3000, 15.0) for k in "abc"}, (640, 480), 9, 6, 0.04)
