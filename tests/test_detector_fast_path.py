"""The learned detector's faster per-frame path (issue 24 item 8) gives what the path before it
gave: the reduced pyramid levels computed only where the grid reads them, written in place,
and the fixed input channels written once per camera. Kept here: the path as it was before
(main at f4d94c4: every level whole, every channel every frame), as the reference.

Tolerance: the grid image and the network input are bit for bit the same; so the detections
are the same numbers (checked to 1e-9 m / 1e-9 in score, i.e. exactly up to float printing).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rspu.detector import channels
from rspu.detector.grid import RoadGrid, pyramid_regions
from rspu.detector.model import DEFAULT_MODEL
from rspu.sim import presets
from rspu.sim.render import make_camera

from .test_detector_stage import reference as reference_to_detections


def reference_resample(g: RoadGrid, frame: np.ndarray) -> np.ndarray:
    """RoadGrid.resample before: the frame and every reduced level whole, copied into a fresh
    atlas, one remap."""
    a = np.zeros_like(g._atlas)
    x, y, w, h = g._rects[0]
    a[y:y + h, x:x + w] = frame
    prev = frame
    for x, y, w, h in g._rects[1:]:
        prev = cv2.resize(prev, (w, h), interpolation=cv2.INTER_AREA)
        a[y:y + h, x:x + w] = prev
    m1, m2 = g._maps
    return cv2.remap(a, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=0)


def _frame(cam, seed: int) -> np.ndarray:
    """Smooth random structure at several scales (what the pyramid levels average)."""
    rng = np.random.default_rng(seed)
    f = np.zeros((cam.height, cam.width, 3), np.float32)
    for k in (8, 32, 128, 480):
        small = rng.random((max(2, cam.height // k), max(2, cam.width // k), 3), np.float32)
        f += cv2.resize(small, (cam.width, cam.height), interpolation=cv2.INTER_LINEAR)
    f += rng.random(f.shape, np.float32)  # pixel noise: every 2x2 average differs
    return np.clip(f * 255.0 / 5.0, 0, 255).astype(np.uint8)


@pytest.mark.unit
@pytest.mark.parametrize("preset", ["default", "tall"])
def test_partial_pyramid_resamples_exactly_like_the_whole_one(preset):
    cam = make_camera(presets.get(preset))
    g = RoadGrid(320, 0.375, cam)
    assert g._regions is not None  # the fast path is the one taken on these cameras
    full = sum(w * h for _, _, w, h in g._rects[1:])
    part = sum((c1 - c0) * (r1 - r0) for c0, r0, c1, r1 in g._regions)
    assert part < full  # less is computed
    for seed in (1, 2):
        f = _frame(cam, seed)
        assert np.array_equal(g.resample(f), reference_resample(g, f))
    # the whole-level path (odd level sizes, reads near a level's edge) is the same too
    regions, g._regions = g._regions, None
    assert np.array_equal(g.resample(f), reference_resample(g, f))
    g._regions = regions


@pytest.mark.unit
def test_pyramid_regions_fall_back_to_whole_levels_on_odd_sizes():
    rects = [(0, 0, 961, 960), (961, 0, 481, 480)]
    mu = np.full((4, 4), 970.0, np.float32)
    mv = np.full((4, 4), 20.0, np.float32)
    assert pyramid_regions(rects, mu, mv, np.ones((4, 4), int), np.ones((4, 4), bool)) is None


@pytest.mark.unit
def test_fixed_channels_written_once_equal_the_whole_fill():
    rng = np.random.default_rng(3)
    s = 64
    valid = rng.random((s, s)) > 0.3
    geom = channels.geometry(s, 0.375, 9.5)
    for c in (channels.V1_CH, channels.V2_CH):
        fixed = np.zeros((c, s, s), np.float32)
        channels.fill_fixed(fixed, valid.astype(np.float32), geom)
        for _ in range(2):  # frame after frame into the same buffer
            img = rng.integers(0, 256, (s, s, 3), np.uint8)
            bg = rng.integers(0, 256, (s, s, 3), np.uint8) if c == channels.V2_CH else None
            known = rng.random((s, s)) > 0.5
            whole = channels.build(img, valid, geom, c, bg, known)
            channels.fill_frame(fixed, img, valid.astype(np.float32), bg, known)
            assert np.array_equal(fixed, whole)


@pytest.mark.skipif(not DEFAULT_MODEL.exists(), reason="no shipped model in rspu/models")
@pytest.mark.slow  # renders a scene: ~4 s
def test_fast_path_gives_the_detections_of_the_old_path_on_a_rendered_frame():
    from rspu.config import LearnedDetectionConfig
    from rspu.detector.decode import decode
    from rspu.detector.load import load_model
    from rspu.detector.stage import PARTS, LearnedDetector

    from .test_detector import _queue_scene

    sim, frame, _ = _queue_scene()
    model = load_model(LearnedDetectionConfig())
    det = LearnedDetector(sim.cam, model, 0.3)  # low threshold: more boxes compared
    new = det.detect(frame)
    assert set(det.clock.parts) <= set(PARTS) and "network" in det.clock.parts
    assert all(w >= 0 and c >= 0 for w, c in det.clock.parts.values())

    # the old path, step by step
    img = reference_resample(det.grid, frame)
    assert np.array_equal(img, det.last_grid)
    blob = np.zeros_like(det._blob)
    channels.fill(blob[0], img, det.grid.valid, det._geom)
    assert np.array_equal(blob, det._blob)
    old = reference_to_detections(det, decode(model.backend.infer(blob), 0.3))

    assert len(new) == len(old) >= 5
    for a, b in zip(new, old):
        assert abs(a.x - b.x) <= 1e-9 and abs(a.y - b.y) <= 1e-9
        assert abs(a.score - b.score) <= 1e-9 and a.cls == b.cls and a.bbox == b.bbox
        assert abs(a.length - b.length) <= 1e-9 and abs(a.yaw_deg - b.yaw_deg) <= 1e-9


@pytest.mark.unit
def test_bench_breakdown_has_every_part_and_their_total():
    from rspu.cmd.bench import format_parts, parts_stats

    rng = np.random.default_rng(0)
    parts = {k: ([float(v) for v in rng.uniform(0.001, 0.002, 20)],
                 [float(v) for v in rng.uniform(0.001, 0.002, 20)])
             for k in ("atlas", "remap", "blob", "network", "decode", "to_detections")}
    st = parts_stats(parts, skip=5)
    assert list(st) == ["atlas", "remap", "blob", "network", "decode", "to_detections", "total"]
    w = np.sum([np.asarray(parts[k][0][5:]) for k in parts], 0) * 1000.0
    assert st["total"]["wall_median"] == pytest.approx(float(np.median(w)))
    assert all(v["cpu_p90"] >= v["cpu_median"] > 0 for v in st.values())
    text = format_parts({"learned": {"detection_parts_ms": st}, "cascade": {}}, 1)
    assert "learned: detection stage by part, 1 OpenCV thread" in text and "total" in text
    assert "cascade" not in text


@pytest.mark.skipif(not DEFAULT_MODEL.exists(), reason="no shipped model in rspu/models")
@pytest.mark.unit
def test_onnxruntime_backend_gives_the_opencv_backends_output():
    """The faster backend runs the same network: outputs equal to float noise (measured max
    3e-6 on a grid image; 1e-4 allowed) on the shipped model's real input layout."""
    pytest.importorskip("onnxruntime")
    from rspu.detector.backend import make_backend
    from rspu.detector.model import load_spec

    spec = load_spec(None)
    cam = make_camera(presets.get("default"))
    g = RoadGrid(spec.size, spec.cell_m, cam)
    blob = channels.build(g.resample(_frame(cam, 5)), g.valid, channels.geometry(
        spec.size, spec.cell_m, g.Hc), spec.in_ch)[None]
    a = make_backend("opencv", spec.path).infer(blob)
    b = make_backend("onnxruntime", spec.path).infer(blob)
    assert a.shape == b.shape == spec.output_shape
    assert float(np.abs(a - b).max()) <= 1e-4
