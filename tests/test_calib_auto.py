"""rspu calibrate auto: the self-calibration's pieces on synthetic data (disc, lens, tilt,
height, lanes), its refusals (no vehicles, not fisheye, horizon, existing --out) and one
rendered end-to-end site (slow)."""

from __future__ import annotations

import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from rspu import cli, config
from rspu.calib import selfcal, synth
from rspu.calib.disc import CalibError, Disc, fit_disc
from rspu.calib.observe import Observations
from rspu.geometry.camera import FisheyeCamera
from rspu.offline import calib_bench as autobench
from tests.helpers.nudge import painted_road

W = H = 480  # small frames keep the road maps cheap
F = 150.0
K1 = -0.03


def _camera(tilt=3.0, tilt_dir=60.0, yaw=30.0, h=9.0, k1=K1) -> FisheyeCamera:
    K = np.array([[F, 0, W / 2 - 0.5], [0, F, H / 2 - 0.5], [0, 0, 1.0]])
    R = synth.look_down_rotation(yaw, tilt, tilt_dir)
    return FisheyeCamera(K, np.array([k1, 0, 0, 0.0]), R, -R @ np.array([0, 0, h]), W, H)


def _disc(cam: FisheyeCamera) -> Disc:
    th = math.radians(93)
    r = cam.K[0, 0] * th * (1 + cam.D[0] * th * th)
    return Disc(cam.K[0, 2], cam.K[1, 2], r, 0.3, 1000, 0.0)


def _disc_image(w=640, h=480, cx=331.0, cy=236.0, r=262.0, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), 6, np.uint8)
    scene = rng.integers(60, 200, (h, w, 3)).astype(np.uint8)
    scene = cv2.GaussianBlur(scene, (9, 9), 0)
    m = np.zeros((h, w), np.uint8)
    cv2.circle(m, (int(cx * 16), int(cy * 16)), int(r * 16), 255, -1, cv2.LINE_AA, 4)
    img[m > 127] = scene[m > 127]
    return img


@pytest.mark.unit
def test_disc_fit_finds_a_clipped_circle():
    img = _disc_image()  # the circle leaves the frame at the top and bottom
    d = fit_disc([img])
    assert abs(d.cx - 331.0) < 1.0 and abs(d.cy - 236.0) < 1.0
    assert abs(d.radius - 262.0) < 1.0
    assert d.clipped > 0.05


@pytest.mark.unit
def test_disc_fit_refuses_a_frame_that_is_not_fisheye():
    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur(rng.integers(60, 200, (480, 640, 3)).astype(np.uint8), (9, 9), 0)
    with pytest.raises(CalibError, match="not a fisheye"):
        fit_disc([img])


@pytest.mark.unit
def test_lens_from_straight_tracks():
    """k1 (with f tied to the disc) from straight box-car tracks seen by a tilted camera."""
    cam = _camera()
    obs = synth.traffic_observations(cam, np.random.default_rng(3), n_vehicles=30, centre=(-5, 4))
    tracks = selfcal.centroid_tracks(obs)
    k1, sd, rms = selfcal.fit_lens(list(tracks.values()), _disc(cam), 186.0, W, H)
    assert abs(k1 - K1) < 0.008, (k1, sd)
    assert rms < 2.0


@pytest.mark.unit
def test_tilt_from_parallel_tracks():
    cam = _camera(tilt=3.0)
    obs = synth.traffic_observations(cam, np.random.default_rng(4), n_vehicles=40, centre=(-5, 4))
    tracks = list(selfcal.centroid_tracks(obs).values())
    om, cov, rms = selfcal.fit_tilt(tracks, cam.K, cam.D, W, H)
    est = FisheyeCamera(cam.K, cam.D, selfcal.rotation(om), np.zeros(3), W, H)
    assert abs(est.tilt_deg - 3.0) < 0.4
    assert math.degrees(math.sqrt(cov[0, 0])) < 1.0


@pytest.mark.unit
def test_height_from_known_boxes_and_lane_comb():
    """With the lens and tilt known, box cars of 1.75-1.85 m width put the height within 5 %
    (silhouettes rounded to pixels), the lane comb (3.5 m lanes) 3.5 m at the true height."""
    cam = _camera(tilt=0.0, h=10.0)
    obs = synth.traffic_observations(cam, np.random.default_rng(5), n_vehicles=30, centre=(3, -2),
                                     noise_px=0.0)
    cam1 = FisheyeCamera(cam.K, cam.D, cam.R, -cam.R @ np.array([0, 0, 1.0]), W, H)
    h, L, Wd, fps, c = selfcal._scale_from_cars(obs, cam1, 8.0)
    assert h is not None and abs(h - 10.0) / 10.0 < 0.05, h
    fps, c = selfcal.footprints(obs, cam1, 10.0)
    lw, sd, n = selfcal.lane_width(selfcal.footprint_pixels(obs, fps, c), c)
    assert lw is not None and abs(lw - 3.5) < 0.25, (lw, sd, n)


@pytest.mark.unit
def test_whole_estimate_with_given_intrinsics():
    """With the lens given (as `calibrate intrinsics` writes it), the tilt and height come from
    the traffic alone: tilt within 0.5 deg, height within 8 % on box cars (measured -6 %: at
    150 px focal length a car is ~10 px wide, and the noisy silhouettes' hulls widen it)."""
    cam = _camera(tilt=3.0, h=9.0)
    obs = synth.traffic_observations(cam, np.random.default_rng(8), n_vehicles=30, centre=(-5, 4))
    est = selfcal.calibrate(obs, _disc(cam), intrinsics=(cam.K, cam.D), passes=1,
                            log=lambda *_: None)
    assert np.allclose(est.K, cam.K) and np.allclose(est.D, cam.D)
    e, yaw = autobench.ring_errors(cam, est.camera())
    assert autobench._axis_angle_deg(cam, est.camera(), yaw) < 0.5
    assert abs(est.height_m - 9.0) / 9.0 < 0.08, est.height_m


@pytest.mark.unit
def test_drift_notices_a_nudged_camera():
    cam = _camera(tilt=2.0, h=9.0)
    est = selfcal.Estimate(cam.K, cam.D, cam.R, 9.05, W, H, _disc(cam), 186.0,
                           sigma={"tilt_deg": 0.2, "height_m": 0.2})
    assert not selfcal.drift(est, cam)["moved"]
    nudged = synth.look_down_rotation(30.0, 4.5, 60.0)  # 2.5 deg more tilt
    est2 = selfcal.Estimate(cam.K, cam.D, nudged, 9.05, W, H, _disc(cam), 186.0,
                            sigma={"tilt_deg": 0.2, "height_m": 0.2})
    d = selfcal.drift(est2, cam)
    assert d["moved"] and abs(d["tilt_drift_deg"] - 2.5) < 0.05


@pytest.mark.unit
def test_no_vehicles_is_refused():
    obs = Observations(W, H)
    with pytest.raises(CalibError, match="no vehicles"):
        selfcal.calibrate(obs, Disc(W / 2, H / 2, 230.0, 0.3, 500, 0.0), log=lambda *_: None)


@pytest.mark.unit
def test_camera_at_the_horizon_is_refused():
    cam = _camera(tilt=60.0, tilt_dir=0.0, h=9.0)
    obs = synth.traffic_observations(cam, np.random.default_rng(6), n_vehicles=30, centre=(0, 12),
                                     reach_m=60)
    with pytest.raises(CalibError, match="horizon"):
        selfcal.calibrate(obs, _disc(cam), log=lambda *_: None)


@pytest.mark.unit
def test_ring_errors_are_zero_for_the_true_camera_and_yaw_free():
    cam = _camera()
    e, yaw = autobench.ring_errors(cam, cam)
    assert max(e.values()) < 1e-6 and abs(yaw) < 1e-6
    R2 = cam.R @ selfcal._rz(math.radians(40))  # same camera, world turned by 40 deg
    e2, yaw2 = autobench.ring_errors(cam, FisheyeCamera(cam.K, cam.D, R2, cam.t, W, H))
    assert max(e2.values()) < 1e-6 and abs(abs(yaw2) - 40) < 1e-4


def _video(path, frames):
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0,
                         (frames[0].shape[1], frames[0].shape[0]))
    for f in frames:
        vw.write(f)
    vw.release()


@pytest.mark.unit
def test_cli_refuses_a_video_that_is_not_fisheye(tmp_path, capsys):
    rng = np.random.default_rng(2)
    base = cv2.GaussianBlur(rng.integers(60, 200, (240, 320, 3)).astype(np.uint8), (9, 9), 0)
    clip = tmp_path / "flat.mp4"
    _video(clip, [base] * 12)
    out = tmp_path / "site.toml"
    rc = cli.run(["calibrate", "auto", str(clip), "--out", str(out), "--quiet"])
    assert rc == 2
    assert "not a fisheye" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.unit
def test_cli_refuses_a_clip_without_vehicles(tmp_path, capsys):
    img = _disc_image(320, 240, 161.0, 120.0, 130.0)
    clip = tmp_path / "empty.mp4"
    _video(clip, [img] * 30)
    rc = cli.run(["calibrate", "auto", str(clip), "--out", str(tmp_path / "s.toml"), "--quiet"])
    assert rc == 2
    assert "no vehicles" in capsys.readouterr().err


@pytest.mark.unit
def test_cli_never_overwrites_out_without_force(tmp_path, capsys):
    out = tmp_path / "site.toml"
    out.write_text("# mine\n")
    clip = tmp_path / "x.mp4"
    _video(clip, [_disc_image(320, 240, 161.0, 120.0, 130.0)] * 3)
    rc = cli.run(["calibrate", "auto", str(clip), "--out", str(out), "--quiet"])
    assert rc == 2
    assert "--force" in capsys.readouterr().err
    assert out.read_text() == "# mine\n"


@pytest.mark.unit
def test_site_toml_is_a_complete_config(tmp_path):
    cam = _camera(tilt=2.0)
    est = selfcal.Estimate(cam.K, cam.D, selfcal.rotation([0.02, 0.01, 0.0]), 9.0, W, H,
                           _disc(cam), 186.0, sigma={"height_m": 0.2, "tilt_deg": 0.3, "k1": 0.01,
                                                     "f_px": 2.0, "cx_px": 0.5, "cy_px": 0.5},
                           position_sigma={10.0: 0.2, 30.0: 0.5, 50.0: 1.0})
    from rspu.calib.auto import site_toml

    text = site_toml(est, "rtsp://cam/stream", "corner-1", 10.0, (42.2, -83.7), 90.0)
    p = tmp_path / "s.toml"
    p.write_text(text)
    cfg = config.load(p, site=False)
    c = FisheyeCamera.from_config(cfg.camera)
    assert abs(c.height_m - 9.0) < 1e-9 and abs(c.pole_foot).max() < 1e-9
    assert "30 m: 0.50 m" in text and "--bearing" in text
    # the image's up direction faces the given bearing (90 = east)
    up = c.pixel_to_ground(np.array([[W / 2 - 0.5, H / 2 - 100.0]]))[0]
    assert up[0] > 5 * abs(up[1])
    r = subprocess.run([sys.executable, "-m", "rspu", "check-config", str(p)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.slow
def test_auto_on_a_rendered_random_site(tmp_path):
    """End to end on a short rendered random site (seed 201, 30 s, from the scene cache or
    rendered): height and f within 8 % (measured on this site: +2.3 % / +2.9 % from 60 s, +5 % /
    +4 % from 30 s; docs/results.md), and the written config is one rspu loads."""
    from rspu.calib import auto
    from rspu.offline.selfcal import run
    from rspu.sim import cache

    d = cache.scene("random", 30.0, 201)
    truth = FisheyeCamera.from_config(config.load(d / "site.toml", site=False).camera)
    res = run(str(d / "video.mp4"), progress=False, log=lambda *_: None)
    est = res.estimate
    assert abs(est.height_m - truth.height_m) / truth.height_m < 0.08
    assert abs(est.f_px - truth.K[0, 0]) / truth.K[0, 0] < 0.08
    out = tmp_path / "site.toml"
    out.write_text(auto.site_toml(est, str(d / "video.mp4"), "t", res.fps, None, None))
    config.load(out, site=False)


@pytest.mark.unit
def test_tilt_from_painted_road_lines():
    """The background's straight markings alone (no vehicle) give the tilt: the two families
    of stripes are parallel only through the right tilt (3 deg here, found within 0.3)."""
    from rspu.calib import lines

    cam = _camera(tilt=3.0, h=9.0)
    bg = lines.background([painted_road(cam)] * 3)
    segs = selfcal.road_lines(bg, cam.K, cam.D, selfcal.R_DOWN, W, H)
    assert len(segs) >= 20
    om, cov, rms = selfcal.fit_tilt(segs, cam.K, cam.D, W, H)
    est = FisheyeCamera(cam.K, cam.D, selfcal.rotation(om), np.zeros(3), W, H)
    assert abs(est.tilt_deg - 3.0) < 0.3, est.tilt_deg
    ang, _, _ = selfcal.track_directions(segs, cam.K, cam.D, selfcal.rotation(om), W, H)
    assert len(selfcal.direction_groups(ang)) >= 2  # both axes: the whole tilt is constrained
