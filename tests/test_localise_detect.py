"""Localisation on exact box silhouettes, and blob splitting."""

import cv2
import numpy as np
import pytest

from rspu.config import ContourDetectionConfig as DetCfg
from rspu.config import LocalisationConfig as Localisation
from rspu.vision.detect import BlobDetector, _blob
from rspu.vision.localise import Localiser
from tests.helpers.boxes import box_corners, draw_box, make_camera


def _errors(method: str, n: int = 120, seed: int = 0):
    cam = make_camera(height=9.5, yaw_deg=25, tilt_deg=2.0)
    loc = Localiser(Localisation(method=method), cam)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        r, a = rng.uniform(3, 45), rng.uniform(0, 2 * np.pi)
        x, y, hd = r * np.sin(a), r * np.cos(a), rng.uniform(0, 360)
        m = np.zeros((960, 960), np.uint8)
        draw_box(m, cam, box_corners(x, y, hd, 4.5, 1.8, 1.5))
        cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        d = loc.locate(_blob(max(cs, key=cv2.contourArea)), hd)
        out.append((np.hypot(d.x - x, d.y - y), d.length, d.width))
    return np.array(out)


@pytest.mark.slow
def test_box3d_beats_chassis_beats_centroid():
    e_c = _errors("centroid")[:, 0].mean()
    e_ch = _errors("chassis")[:, 0].mean()
    e_b = _errors("box3d")
    assert e_b[:, 0].mean() < 0.15 < e_ch < e_c
    assert np.percentile(e_b[:, 0], 95) < 0.4
    assert abs(np.median(e_b[:, 1]) - 4.5) < 0.4 and abs(np.median(e_b[:, 2]) - 1.8) < 0.4


@pytest.mark.unit
def test_box3d_height_from_length_for_a_bus():
    cam = make_camera(height=10.0, yaw_deg=0, tilt_deg=0)
    loc = Localiser(Localisation(method="box3d"), cam)
    m = np.zeros((960, 960), np.uint8)
    draw_box(m, cam, box_corners(14.0, 20.0, 90.0, 12.0, 2.55, 3.1))
    cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    d = loc.locate(_blob(cs[0]), 90.0)
    assert np.hypot(d.x - 14.0, d.y - 20.0) < 0.4
    assert d.length == pytest.approx(12.0, abs=0.8)


@pytest.mark.unit
def test_queue_split_by_priors_and_min_area_by_range():
    cam = make_camera(height=9.5, yaw_deg=0, tilt_deg=0)
    m = np.zeros((960, 960), np.uint8)
    centres = [(3.0, 12.0 + 5.2 * k) for k in range(3)]  # bumper to bumper queue heading north
    for x, y in centres:
        draw_box(m, cam, box_corners(x, y, 0.0, 4.5, 1.8, 1.5))
    det = BlobDetector(DetCfg(), cam.pixel_area_map, None)
    blobs, _ = det.detect(m)
    assert len(blobs) < 3  # merged without help
    priors = cam.world_to_pixel(np.array([[x, y, 0.75] for x, y in centres]))
    blobs, _ = det.detect(m, priors)
    assert len(blobs) == 3
    # a 0.5 m^2 speck 40 m away is dropped, a car 40 m away is kept
    m2 = np.zeros((960, 960), np.uint8)
    draw_box(m2, cam, box_corners(0.0, 40.0, 90.0, 4.5, 1.8, 1.5))
    draw_box(m2, cam, box_corners(-30.0, -25.0, 0.0, 0.7, 0.7, 0.02))  # a flat speck
    blobs, _ = det.detect(m2)
    assert len(blobs) == 1
