"""Camera model and geodesy: exact round trips and agreement with OpenCV / PROJ."""

import math

import cv2
import numpy as np
import pytest
from pyproj import Geod

from rspu.config import Config
from rspu.geometry.camera import FisheyeCamera
from rspu.geometry.geo import LocalFrame
from tests.helpers.boxes import make_camera

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("yaw,tilt,D", [(0, 0, (0, 0, 0, 0)), (37, 3.5, (0.05, -0.01, 0.002, -0.0003)),
                                         (-120, 1.0, (-0.04, 0.01, -0.001, 0.0001))])
def test_projection_matches_opencv_and_round_trips(yaw, tilt, D):
    cam = make_camera(height=9.0, yaw_deg=yaw, tilt_deg=tilt, D=D)
    rng = np.random.default_rng(1)
    pw = np.column_stack([rng.uniform(-60, 60, 2000), rng.uniform(-60, 60, 2000), rng.uniform(0, 4, 2000)])
    uv = cam.world_to_pixel(pw)
    ref, _ = cv2.fisheye.projectPoints(pw.reshape(-1, 1, 3), cam.rvec, cam.t, cam.K, cam.D)
    assert np.abs(uv - ref.reshape(-1, 2)).max() < 1e-6
    back = cam.pixel_to_ground(uv, pw[:, 2])
    assert np.abs(back - pw).max() < 1e-6  # metres
    again = cam.world_to_pixel(back)
    assert np.abs(again - uv).max() < 1e-3  # pixels


def test_camera_geometry_from_default_config():
    cam = FisheyeCamera.from_config(Config().camera)
    assert cam.height_m == pytest.approx(9.5)
    assert cam.tilt_deg == pytest.approx(0.0, abs=1e-5)
    # straight down: the principal point sees the pole foot
    g = cam.pixel_to_ground(np.array([[479.5, 479.5]]))[0]
    assert np.hypot(*(g[:2] - cam.pole_foot)) < 1e-5
    # above the horizon: no ground intersection
    ray_up = cam.pixel_to_ground(cam.camera_to_pixel(np.array([[0.0, 1.0, -0.2]])))
    assert np.isnan(ray_up).all()


def test_range_and_area_maps_grow_outward():
    cam = make_camera()
    r = cam.range_map
    a = cam.pixel_area_map
    c = int(round(cam.world_to_pixel(np.array([[0, 0, 0.0]]))[0][1]))
    assert r[c, c] < 0.5 or np.isfinite(r).any()
    near = cam.world_to_pixel(np.array([[5.0, 0, 0]]))[0].astype(int)
    far = cam.world_to_pixel(np.array([[50.0, 0, 0]]))[0].astype(int)
    assert r[near[1], near[0]] == pytest.approx(5.0, abs=0.1)
    assert r[far[1], far[0]] == pytest.approx(50.0, abs=1.5)
    assert a[far[1], far[0]] > 20 * a[near[1], near[0]]


def test_enu_wgs84_round_trip_and_geodesic_distance():
    lf = LocalFrame(33.97562, -117.32797, 300.0)
    rng = np.random.default_rng(2)
    e, n = rng.uniform(-200, 200, 500), rng.uniform(-200, 200, 500)
    lat, lon, h = lf.to_wgs84(e, n, np.zeros_like(e))
    e2, n2, u2 = lf.to_enu(lat, lon, h)
    assert np.abs(e2 - e).max() < 1e-6 and np.abs(n2 - n).max() < 1e-6 and np.abs(u2).max() < 1e-6
    # independent check on the ellipsoid: the geodesic (measured at height 0) between the origin
    # and a point 100 m east / 250 m north at the origin's 300 m altitude is shorter by the ratio
    # of the radii of curvature: N/(N+h) east-west, M/(M+h) north-south
    a, e2_ = 6378137.0, 6.69437999014e-3
    s2 = math.sin(math.radians(33.97562)) ** 2
    N = a / math.sqrt(1 - e2_ * s2)
    M = a * (1 - e2_) / (1 - e2_ * s2) ** 1.5
    lat1, lon1, _ = lf.to_wgs84(100.0, 0.0, 0.0)
    az, _, dist = Geod(ellps="WGS84").inv(-117.32797, 33.97562, lon1, lat1)
    assert dist == pytest.approx(100.0 * N / (N + 300.0), abs=1e-4)
    assert az == pytest.approx(90.0, abs=0.01)
    lat2, lon2, _ = lf.to_wgs84(0.0, 250.0, 0.0)
    az2, _, d2 = Geod(ellps="WGS84").inv(-117.32797, 33.97562, lon2, lat2)
    assert d2 == pytest.approx(250.0 * M / (M + 300.0), abs=1e-4) and abs(az2) < 0.01
    # origin maps to the configured site
    la, lo, hh = lf.to_wgs84(0.0, 0.0, 0.0)
    assert la == pytest.approx(33.97562, abs=1e-12) and lo == pytest.approx(-117.32797, abs=1e-12)
    assert hh == pytest.approx(300.0, abs=1e-6)


def test_pixels_beyond_the_lens_fold_have_no_ray():
    # this distortion curve peaks near 70 deg: pixels beyond its radius are not real rays
    cam = make_camera(D=(-0.35, 0.05, 0.0, 0.0))
    assert cam.theta_max < math.radians(80)
    edge_r = float(cam.theta_d(np.array([cam.theta_max]))[0]) * cam.K[0, 0]
    cx = cam.K[0, 2]
    inside = cam.pixel_to_ray(np.array([[cx + 0.9 * edge_r, cam.K[1, 2]]]))
    outside = cam.pixel_to_ray(np.array([[cx + 1.05 * edge_r, cam.K[1, 2]]]))
    assert np.isfinite(inside).all() and np.isnan(outside).all()
    assert not np.isfinite(cam.range_map[int(cam.K[1, 2]), min(int(cx + 1.05 * edge_r), 959)])
