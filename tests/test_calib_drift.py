"""The running unit's calibration check (rspu.service.calib_drift, rspu.calib.refine): the
camera's tilt estimated from the live tracks and the road's markings, window after window; a
camera turned mid-way is reported (metric and one log line), a still one is not."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from rspu import config
from rspu.calib import refine, synth
from rspu.geometry.camera import FisheyeCamera
from tests.helpers.daemon import scrape, start_daemon, stop_daemon, write_config
from tests.helpers.net import free_port, wait_for
from tests.helpers.nudge import nudged_clip, painted_road


@pytest.mark.unit
def test_tilt_omega_and_compare():
    """The configured camera's yaw-free tilt is the fit's parametrisation (the axis angle from
    straight down equals the camera's tilt), and two estimates differing by more than the limit
    are a move, by less are not."""
    for tilt, d, yaw in ((3.0, 60.0, 30.0), (7.5, 200.0, 290.0)):
        R = synth.look_down_rotation(yaw, tilt, d)
        cam = FisheyeCamera(np.diag([300.0, 300.0, 1.0]), np.zeros(4), R, -R @ [0, 0, 9.0], 960, 960)
        om = refine.tilt_omega(cam)
        assert abs(refine.axis_angle_deg(np.zeros(2), om) - cam.tilt_deg) < 1e-6
    C = np.eye(2) * math.radians(0.1) ** 2
    a = refine.LiveEstimate(np.zeros(2), C, 9.0, 0.05, 10, 80, 12)
    b = refine.LiveEstimate(np.array([math.radians(1.0), 0.0]), C, 9.05, 0.05, 10, 80, 12)
    d = refine.compare(a, b)
    assert d.moved and abs(d.tilt_deg - 1.0) < 1e-3 and abs(d.tilt_sigma_deg - 0.1414) < 1e-3
    c = refine.LiveEstimate(np.array([math.radians(0.2), 0.0]), C, 9.05, 0.05, 10, 80, 12)
    assert not refine.compare(a, c).moved  # within the 0.3 deg floor and 3 sigma


@pytest.mark.unit
def test_window_of_a_turned_camera_is_a_move():
    """refine on its own (no daemon): windows of painted-road frames (no tracks) from a camera,
    from the same camera again, and from it turned 1.5 deg: the same camera is within its limit,
    the turned one is beyond it and measured within 0.2 deg (one pass read it 1.03)."""
    W = H = 480
    K = np.array([[150.0, 0, W / 2 - 0.5], [0, 150.0, H / 2 - 0.5], [0, 0, 1.0]])
    D = np.array([-0.03, 0, 0, 0.0])
    R = synth.look_down_rotation(30.0, 3.0, 60.0)
    cam = FisheyeCamera(K, D, R, -R @ np.array([0, 0, 9.0]), W, H)
    R2 = cv2.Rodrigues(np.array([math.radians(1.5), 0.0, 0.0]))[0] @ R  # about its own x axis
    turned = FisheyeCamera(K, D, R2, -R2 @ np.array([0, 0, 9.0]), W, H)
    est = []
    for c in (cam, cam, turned):
        w = refine.Window(0.0)
        w.frames = [painted_road(c)[..., 1]] * 3
        p = refine.prepare(cam, w)  # measured through the configured camera, as live
        assert not p.tracks and len(p.segments) >= 20
        est.append(refine.estimate(cam, w))
    assert refine.axis_angle_deg(refine.tilt_omega(cam), est[0].omega) < 0.3
    same, moved = refine.compare(est[0], est[1]), refine.compare(est[0], est[2])
    assert not same.moved and same.tilt_deg < 0.05
    assert moved.moved and abs(moved.tilt_deg - 1.5) < 0.2, moved


@pytest.mark.slow
@pytest.mark.parametrize("deg", [0.0, 3.0])
def test_running_unit_notices_a_turned_camera(tmp_path: Path, deg: float):
    """`rspu run` on a rendered 30 s clip (random site 201) whose camera is turned ``deg`` about
    a horizontal axis at 10 s (a remap of the real frames): with 10 s windows the first one is
    the baseline and the second is judged. Turned: rspu_calibration_moved 1, the drift near
    ``deg`` and beyond its limit, one "camera moved" line; still: none of that."""
    from rspu.sim import cache

    d = cache.scene("random", 30.0, 201)
    raw = tomllib.loads((d / "site.toml").read_text())
    cam = FisheyeCamera.from_config(config.load(d / "site.toml", site=False).camera)
    clip = nudged_clip(d / "video.mp4", tmp_path / "clip.mp4", cam, 100, deg)
    mport = free_port()
    cfg = write_config(tmp_path, clip, cam.width, metrics=f"127.0.0.1:{mport}",
                       source={"realtime": False, "fps": 10.0},
                       zenoh_sec={"mode": "peer", "listen": [f"tcp/127.0.0.1:{free_port()}"],
                                  "connect": []},
                       extra={"camera": raw["camera"], "site": raw["site"] | {"id": "drift"},
                              "view": {"enabled": False},
                              "calibration": {"window_s": 10.0, "frames": 12}})
    logf = tmp_path / "daemon.log"
    proc = start_daemon(cfg, logf)
    try:
        key = 'rspu_calibration_estimates_total{outcome="%s"}'

        def judged() -> bool:
            try:
                m = scrape(mport)
            except OSError:
                return False
            return m.get(key % "ok", 0) + m.get(key % "failed", 0) >= 2

        assert wait_for(judged, 150), logf.read_text()[-3000:]
        m = scrape(mport)
        assert proc.poll() is None
        assert stop_daemon(proc, 10) < 10 and proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = logf.read_text()
    assert m[key % "ok"] == 2, text[-3000:]
    drift = m['rspu_calibration_drift{quantity="tilt_deg"}']
    sigma = m['rspu_calibration_drift_sigma{quantity="tilt_deg"}']
    moved = text.count("camera moved")
    print(f"turned {deg} deg: drift {drift:.2f} deg, sigma {sigma:.2f}, moved "
          f"{m['rspu_calibration_moved']:.0f}, log lines {moved}")
    if deg:
        assert m["rspu_calibration_moved"] == 1 and moved == 1, text[-3000:]
        assert abs(drift - deg) < 1.0 and drift > 3 * sigma
    else:
        assert m["rspu_calibration_moved"] == 0 and moved == 0, text[-3000:]
        assert drift < max(3 * sigma, refine.TILT_FLOOR_DEG)
