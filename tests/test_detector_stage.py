"""LearnedDetector.to_detections (boxes in grid cells -> Detections in ENU): the vectorised
version gives exactly what the per-box loop it replaced gave (kept here as the reference)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rspu.config import LearnedDetectionConfig
from rspu.detector.decode import Boxes, footprint_corners
from rspu.detector.layout import CLASS_HEIGHT_M, CLASSES
from rspu.detector.load import load_model
from rspu.detector.stage import SIGMA_FLOOR_M, SIGMA_PER_M, LearnedDetector
from rspu.objects import Detection
from rspu.sim import presets
from rspu.sim.render import make_camera


def reference(det: LearnedDetector, b: Boxes) -> list[Detection]:
    """The per-box loop of rspu/detector/stage.py before it was vectorised (main at 15a9167)."""
    if not len(b):
        return []
    xy = det.grid.to_enu(np.stack([b.col, b.row], 1))
    r = np.hypot(xy[:, 0] - det.grid.P[0], xy[:, 1] - det.grid.P[1])
    keep = r <= det.range_m
    b, xy = b.select(keep), xy[keep]
    n = len(b)
    if not n:
        return []
    hs = np.array([CLASS_HEIGHT_M[CLASSES[int(c)]] for c in b.cls])
    corners = np.stack([footprint_corners(xy[i, 0], xy[i, 1], float(b.yaw_deg[i]),
                                          float(b.length[i]), float(b.width[i]))
                        for i in range(n)])
    pts = np.concatenate([np.concatenate([corners, np.zeros((n, 4, 1))], 2),
                          np.concatenate([corners, hs[:, None, None].repeat(4, 1)], 2)], 1)
    uv = det.cam.world_to_pixel(pts.reshape(-1, 3)).reshape(n, 8, 2)
    W, H = det.cam.width, det.cam.height
    out = []
    for i in range(n):
        u = uv[i]
        u = u[np.isfinite(u).all(1)]
        if len(u):
            x0, y0 = np.clip(u.min(0), 0, [W - 1, H - 1])
            x1, y1 = np.clip(u.max(0), 0, [W - 1, H - 1])
        else:
            x0 = y0 = x1 = y1 = 0.0
        bbox = (int(x0), int(y0), max(1, int(math.ceil(x1 - x0))), max(1, int(math.ceil(y1 - y0))))
        L, Wd = float(b.length[i]), float(b.width[i])
        s_w = SIGMA_FLOOR_M + SIGMA_PER_M * Wd
        s_l = SIGMA_FLOOR_M + SIGMA_PER_M * L
        grow = 1.0 + max(0.0, 0.6 - float(b.score[i]))
        a = math.radians(float(b.yaw_deg[i]))
        ax = np.array([math.sin(a), math.cos(a)])
        pe = np.array([ax[1], -ax[0]])
        cov = (grow ** 2) * (s_l ** 2 * np.outer(ax, ax) + s_w ** 2 * np.outer(pe, pe))
        out.append(Detection(x=float(xy[i, 0]), y=float(xy[i, 1]), cov=cov, length=L,
                             width=Wd, yaw_deg=float(b.yaw_deg[i]), bbox=bbox,
                             area_px=float((x1 - x0) * (y1 - y0)), height=float(hs[i]),
                             score=float(b.score[i]), cls=CLASSES[int(b.cls[i])]))
    return out


def random_boxes(rng: np.random.Generator, n: int, size: int, spread: float = 1.0) -> Boxes:
    """As decode() makes them (float32 network values, int64 classes), anywhere on the grid and,
    with ``spread`` > 1, beyond it (footprints the camera sees partly or not at all)."""
    c = size / 2
    f32 = np.float32
    return Boxes(col=(c + rng.uniform(-c, c, n) * spread).astype(np.float64),
                 row=(c + rng.uniform(-c, c, n) * spread).astype(np.float64),
                 length=np.exp(rng.uniform(0.8, 2.6, n)).astype(f32),
                 width=np.exp(rng.uniform(0.3, 1.0, n)).astype(f32),
                 yaw_deg=rng.uniform(0, 180, n).astype(f32),
                 cls=rng.integers(0, len(CLASSES), n),
                 score=rng.uniform(0, 1, n).astype(f32))


def same(a: list[Detection], b: list[Detection]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for f in ("x", "y", "length", "width", "yaw_deg", "bbox", "area_px", "height", "score",
                  "cls", "blob", "track_id"):
            assert getattr(x, f) == getattr(y, f), (f, getattr(x, f), getattr(y, f))
            assert type(getattr(x, f)) is type(getattr(y, f)), f
        assert x.cov.shape == (2, 2) and x.cov.dtype == y.cov.dtype == np.float64
        assert np.array_equal(x.cov, y.cov)  # bit for bit, not close


@pytest.fixture(scope="module")
def detector() -> LearnedDetector:
    model = load_model(LearnedDetectionConfig())
    return LearnedDetector(make_camera(presets.get("default")), model, model.spec.threshold)


@pytest.mark.unit
def test_vectorised_to_detections_is_the_per_box_loop_bit_for_bit(detector):
    rng = np.random.default_rng(23)
    size = detector.spec.size
    for n in (0, 1, 2, 7, 60, 300):
        b = random_boxes(rng, n, size)
        same(detector.to_detections(b), reference(detector, b))
    # beyond the scored range (dropped unless the range is wide) and beyond the grid
    wide = LearnedDetector(detector.cam, load_model(LearnedDetectionConfig()),
                           detector.threshold, range_m=1e9)
    b = random_boxes(rng, 400, size, spread=6.0)
    kept = detector.to_detections(b)
    same(kept, reference(detector, b))
    every = wide.to_detections(b)
    same(every, reference(wide, b))
    assert 0 < len(kept) < len(every) == 400
