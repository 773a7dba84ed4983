"""The pipeline takes built stages: any detector behind the FootprintDetector interface runs
through the same process tail, and the frame's result carries what each stage produced (tools
draw from it instead of patching a stage)."""

from __future__ import annotations

import numpy as np
import pytest

from rspu import config
from rspu.objects import Detection
from rspu.pipeline import DETECTORS, Footprints, Pipeline, build_detector

pytestmark = pytest.mark.unit


def _cfg(size: int = 160, **detection) -> config.Config:
    s = size / 960
    return config.with_overrides(config.Config(), {
        "camera": {"width": size, "height": size,
                   "K": [[310.0 * s, 0.0, (size - 1) / 2], [0.0, 310.0 * s, (size - 1) / 2],
                         [0.0, 0.0, 1.0]]},
        "background": {"bootstrap_frames": 2}, "detection": detection})


class OneCar:
    """A third detector: one car driving east at 10 m/s, seen every frame."""

    name = "one-car"
    keeps_background = False
    labels = ("vehicle",)

    def __init__(self) -> None:
        self.settled = 0

    def detect(self, frame, pred, t, timings, defer_learning=False) -> Footprints:
        d = Detection(x=-20.0 + 10.0 * t, y=3.0, cov=np.eye(2) * 0.04, length=4.5, width=1.8,
                      yaw_deg=90.0, bbox=(10, 10, 8, 8), area_px=64.0, height=1.5)
        timings["detection"] = 0.0
        return Footprints([d], [d], [d], lambda dets: np.full(frame.shape[:2], 255, np.uint8))

    def settle(self, tracks, dets, timings) -> None:
        self.settled += 1

    def learn(self) -> None:
        pass

    def background_image(self):
        return None


def test_a_detector_of_its_own_runs_through_the_same_tail(tmp_path):
    cfg = _cfg()
    det = OneCar()
    pipe = Pipeline(cfg, detector=det)
    frame = np.zeros((160, 160, 3), np.uint8)
    for seq in range(8):
        res = pipe.process(frame, seq, 0)
    assert det.settled == 8
    assert [round(d.x, 3) for d in res.detections] == [round(-20.0 + 10.0 * 0.7, 3)]
    assert res.raw_detections == res.detections and res.n_detections == 1
    assert len(res.batch.objects) == 1 and abs(res.batch.objects[0].speed_mps - 10.0) < 1.5
    assert res.mask.shape == (160, 160) and res.shadow is None and res.view("heatmap") is None
    # it keeps no background: nothing is saved, and the pipeline says so
    assert not pipe.keeps_background and pipe.background_image() is None
    assert not pipe.save_background(tmp_path / "bg.png") and not (tmp_path / "bg.png").exists()


def test_the_registry_builds_each_configured_detector():
    assert set(DETECTORS) == {"contour", "learned"}
    for method in DETECTORS:
        cfg = _cfg(method=method)
        det = build_detector(cfg)
        assert det.name == method
        assert det.keeps_background == (method == "contour")
        assert ("shadow" in det.labels) == (method == "contour")
        pipe = Pipeline(cfg, detector=det)
        res = pipe.process(np.full((160, 160, 3), 90, np.uint8), 0, 0)
        assert res.mask.shape == (160, 160)
        assert (res.view("heatmap") is not None) == (method == "learned")
        assert (pipe.background_image() is not None) == (method == "contour")


def test_contour_result_keeps_the_oversize_footprints_apart():
    """raw_detections: every footprint the detector found; detections: what the tracker got
    (a merged region larger than one vehicle is not one vehicle)."""
    cfg = _cfg(320, max_length_m=5.0)
    pipe = Pipeline(cfg)
    base = np.full((320, 320, 3), 90, np.uint8)
    res = None
    for seq in range(6):
        f = base.copy()
        if seq >= 3:
            f[140:180, 100:220] = (30, 30, 200)  # a long block: more than 5 m
            f[60:72, 150:162] = (200, 40, 40)  # a small one
        res = pipe.process(f, seq, 0)
    assert res is not None and res.raw_detections
    assert all(d.length <= 5.0 and d.width <= cfg.detection.max_width_m for d in res.detections)
    assert len(res.raw_detections) > len(res.detections)
