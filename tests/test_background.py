"""Behaviour of the background model on small synthetic scenes (real OpenCV, no mocks).

A 320x320 textured road with sensor noise; scenarios: a vehicle that drives in and waits
600 frames (60 s at 10 FPS) through a -40 % brightness ramp and then leaves; a cast shadow
sweeping across the road; a dark car; a flickering (vegetation) patch. Plus API checks.
"""

from __future__ import annotations

import cv2
import msgspec
import numpy as np
import pytest

from rspu.cmd.bench import bench_background
from rspu.config import BackgroundConfig
from rspu.io.images import read_image
from rspu.vision.background import make_background

S = 320


def _road(seed: int = 0) -> np.ndarray:
    """Grey asphalt with fine texture, lane marks and green verges (float32 BGR)."""
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.normal(0, 14, (S, S)).astype(np.float32), (0, 0), 1.2)
    img = np.empty((S, S, 3), np.float32)
    img[:] = (112, 110, 108)
    img += tex[..., None]
    img[:, :40] = (60, 120, 70) + tex[:, :40, None]
    img[:, -40:] = (60, 120, 70) + tex[:, -40:, None]
    for y in range(0, S, 40):
        img[y:y + 20, 158:162] = (220, 220, 220)
    return img


def _car(h: int, w: int, colour: tuple[float, float, float], seed: int = 1) -> np.ndarray:
    """A car seen from above: body colour, darker windscreen/rear window, light roof edge."""
    rng = np.random.default_rng(seed)
    car = np.empty((h, w, 3), np.float32)
    car[:] = colour
    car += rng.normal(0, 2, (h, w, 1)).astype(np.float32)
    car[int(h * 0.2):int(h * 0.35), 3:w - 3] = np.array(colour) * 0.45 + 10
    car[int(h * 0.7):int(h * 0.8), 3:w - 3] = np.array(colour) * 0.45 + 10
    cv2.rectangle(car, (0, 0), (w - 1, h - 1), tuple(float(c) * 0.6 for c in colour), 1)
    return car


class Scene:
    """Composes frames: road x illumination, optional car, shadow polygon, flicker patch."""

    def __init__(self, seed: int = 0) -> None:
        self.road = _road(seed)
        self.rng = np.random.default_rng(seed + 100)
        blobs = cv2.GaussianBlur(self.rng.normal(0, 1, (S, S)).astype(np.float32), (0, 0), 3)
        self.leaves = np.where(blobs > 0, 25.0, -15.0).astype(np.float32)

    def frame(self, gain: float = 1.0, car: np.ndarray | None = None, car_xy=(0, 0),
              shadow: np.ndarray | None = None, shadow_ratio: float = 0.6,
              flicker: tuple[int, int, int, int] | None = None,
              cloud: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        img = self.road.copy()
        if flicker is not None:  # leaves in wind: a blob pattern of lit/shaded leaves that
            x0, y0, x1, y1 = flicker  # moves by a few pixels every frame
            dx, dy = self.rng.integers(-5, 6, 2)
            leaves = np.roll(self.leaves, (dy, dx), (0, 1))[y0:y1, x0:x1]
            img[y0:y1, x0:x1] = np.array([50, 110, 60], np.float32) + leaves[..., None]
        if shadow is not None:
            img[shadow > 0] *= shadow_ratio
        gt = np.zeros((S, S), np.uint8)
        if car is not None:
            x, y = car_xy
            h, w = car.shape[:2]
            xa, ya, xb, yb = max(x, 0), max(y, 0), min(x + w, S), min(y + h, S)
            if xb > xa and yb > ya:
                img[ya:yb, xa:xb] = car[ya - y:yb - y, xa - x:xb - x]
                gt[ya:yb, xa:xb] = 255
        if cloud is not None:  # soft cloud shadow (H, W) gain map over everything
            img *= cloud[..., None]
        img = img * gain + self.rng.normal(0, 2.5, img.shape).astype(np.float32)
        return np.clip(img, 0, 255).astype(np.uint8), gt


def _cfg(**kw) -> BackgroundConfig:
    return msgspec.structs.replace(BackgroundConfig(), **kw)


def _fill(mask: np.ndarray) -> np.ndarray:
    """Hole filling as the detector does it (outer contours filled)."""
    cs, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = np.zeros_like(mask)
    cv2.drawContours(out, cs, -1, 255, -1)
    return out


def _run_stopped(hold_from_gt: bool, method: str = "cascade") -> dict:
    """Car drives in (frames 30-60), waits 600 frames while the light ramps -40 %, leaves."""
    sc = Scene(0)
    car = _car(44, 24, (40, 40, 170))
    m = make_background(_cfg(method=method), (S, S))
    res = {"recall": [], "fpr_road": [], "fp_after": []}
    gain = 1.0
    prev_gt = None
    for t in range(800):
        if 200 <= t < 500:
            gain = 1.0 - 0.4 * (t - 200) / 300
        if t < 30:
            xy = None
        elif t < 60:
            xy = (180, -44 + (t - 30) * 5)  # drives down the lane, stops at y = 106
        elif t < 660:
            xy = (180, 106)
        elif t < 700:
            xy = (180, 106 + (t - 660) * 8)
        else:
            xy = None
        f, gt = sc.frame(gain, car if xy else None, xy or (0, 0))
        hold = prev_gt if hold_from_gt and prev_gt is not None and 60 <= t < 660 else None
        mask = m.apply(f, hold)
        prev_gt = gt
        if t == 30:
            assert m.ready
        road = cv2.dilate(gt, np.ones((9, 9), np.uint8)) == 0
        if 100 <= t < 660:
            res["recall"].append(float((mask[gt > 0] > 0).mean()))
            res["fpr_road"].append(float((mask[road] > 0).mean()))
        if t >= 720:  # car gone for 20+ frames: the road under it must be background again
            res["fp_after"].append(float((mask[100:156, 175:210] > 0).mean()))
            res["fpr_road"].append(float((mask > 0).mean()))
    return {"recall_end": res["recall"][-1], "recall_min": min(res["recall"]),
            "fpr_road_max": max(res["fpr_road"]), "fp_after_max": max(res["fp_after"])}


@pytest.mark.slow
def test_stopped_vehicle_through_dusk_ramp_without_hold():
    r = _run_stopped(hold_from_gt=False)
    print(r)
    assert r["recall_end"] > 0.9  # still foreground after 600 frames
    assert r["recall_min"] > 0.85
    assert r["fpr_road_max"] < 0.01  # the ramping road does not become foreground
    assert r["fp_after_max"] < 0.05  # road under the car is background again after it left


@pytest.mark.slow
def test_stopped_vehicle_with_hold():
    r = _run_stopped(hold_from_gt=True)
    print(r)
    assert r["recall_end"] > 0.9
    assert r["fpr_road_max"] < 0.01
    assert r["fp_after_max"] < 0.05


@pytest.mark.slow
def test_stock_mog2_loses_stopped_vehicle():
    """The reason for the cascade: stock MOG2 learns the waiting car into its background."""
    r = _run_stopped(hold_from_gt=False, method="mog2")
    print(r)
    assert r["recall_end"] < 0.5


@pytest.mark.slow
def test_cloud_shadow_over_stopped_vehicle():
    """A soft cloud shadow (-45 %) drifts over the road and a waiting car, then away."""
    sc = Scene(8)
    car = _car(44, 24, (150, 90, 40))
    m = make_background(_cfg(), (S, S))
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32)
    rec, fpr = [], []
    for t in range(330):
        cx = -200 + 3.0 * (t - 60)  # cloud centre crosses the image between t = 60 and 330
        d = np.hypot(xx - cx, (yy - 160) * 0.8)
        cloud = 1.0 - 0.45 * np.clip((170 - d) / 80.0, 0, 1) if t >= 60 else None
        xy = (180, 106) if t >= 40 else None
        f, gt = sc.frame(1.0, car if xy else None, xy or (0, 0), cloud=cloud)
        mask = m.apply(f)
        if t >= 45:
            road = cv2.dilate(gt, np.ones((9, 9), np.uint8)) == 0
            rec.append(float((mask[gt > 0] > 0).mean()))
            fpr.append(float((mask[road] > 0).mean()))
    print("cloud: car recall min", min(rec), "road FPR max/mean", max(fpr), np.mean(fpr))
    assert min(rec) > 0.9
    assert max(fpr) < 0.01


def _shadow_poly(t: int) -> np.ndarray:
    m = np.zeros((S, S), np.uint8)
    x = -120 + 3 * t
    pts = np.array([[x, 60], [x + 90, 40], [x + 120, 150], [x + 20, 190]], np.int32)
    cv2.fillPoly(m, [pts], 255)
    return m


@pytest.mark.slow
def test_cast_shadow_is_not_foreground():
    sc = Scene(1)
    m = make_background(_cfg(), (S, S))
    fracs = []
    for t in range(130):
        sh = _shadow_poly(t) if t >= 30 else None
        f, _ = sc.frame(1.0, shadow=sh, shadow_ratio=0.6)
        mask = m.apply(f)
        if t >= 60 and sh is not None and sh.any():
            fracs.append(float((mask[sh > 0] > 0).mean()))
    print("shadow fg fraction mean/max", np.mean(fracs), np.max(fracs))
    assert np.mean(fracs) < 0.10
    assert np.max(fracs) < 0.15


@pytest.mark.slow
def test_shadow_suppression_keeps_cars():
    """Coloured and dark-grey cars on the road stay foreground with shadow removal on."""
    out = {}
    for name, colour in [("red", (40, 40, 170)), ("dark_grey", (50, 50, 52)),
                         ("black", (22, 22, 24))]:
        sc = Scene(2)
        car = _car(44, 24, colour)
        m = make_background(_cfg(), (S, S))
        rec, rec_f = [], []
        for t in range(90):
            xy = (180, -44 + (t - 30) * 3) if t >= 30 else None
            f, gt = sc.frame(1.0, car if xy else None, xy or (0, 0))
            mask = m.apply(f)
            if t >= 50:
                rec.append(float((mask[gt > 0] > 0).mean()))
                rec_f.append(float((_fill(mask)[gt > 0] > 0).mean()))
        out[name] = (float(np.mean(rec)), float(np.mean(rec_f)))
    print("car recall raw / hole-filled", out)
    for name, (raw, filled) in out.items():
        assert filled > 0.9, name
        # dark grey: its smooth interior passes the shadow test; the outline does not
        assert raw > (0.5 if name == "dark_grey" else 0.9), name


@pytest.mark.slow
def test_flickering_vegetation_fades():
    sc = Scene(3)
    m = make_background(_cfg(), (S, S))
    patch = (0, 100, 40, 220)
    early, late = [], []
    for t in range(400):
        f, _ = sc.frame(1.0, flicker=patch)
        mask = m.apply(f)
        x0, y0, x1, y1 = patch
        fr = float((mask[y0:y1, x0:x1] > 0).mean())
        (early if 30 <= t < 60 else late if t >= 300 else []).append(fr)
    print("flicker fg early/late", np.mean(early), np.mean(late))
    assert np.mean(late) < 0.05
    assert np.mean(late) < np.mean(early) or np.mean(early) < 0.05


@pytest.mark.unit
def test_api_bootstrap_roi_save_load(tmp_path):
    sc = Scene(4)
    roi = np.zeros((S, S), np.uint8)
    roi[:, : S // 2] = 255
    m = make_background(_cfg(bootstrap_frames=10), (S, S), roi=roi)
    car = _car(44, 24, (170, 60, 40))
    for t in range(10):
        f, _ = sc.frame()
        assert not m.ready
        assert m.apply(f).max() == 0
    assert m.ready
    f, gt = sc.frame(car=car, car_xy=(100, 100))
    mask = m.apply(f)
    assert mask.dtype == np.uint8 and mask.shape == (S, S)
    assert set(np.unique(mask)) <= {0, 255}
    assert (mask[gt > 0] > 0).mean() > 0.9
    f, gt = sc.frame(car=car, car_xy=(250, 100))  # outside the ROI
    assert m.apply(f).max() == 0
    bg = m.background()
    assert bg.shape == (S, S, 3) and bg.dtype == np.uint8
    p = tmp_path / "bg.png"
    m.save(p)
    img = read_image(p)
    assert np.abs(img.astype(int) - sc.road.clip(0, 255).astype(int)).mean() < 4
    m2 = make_background(_cfg(), (S, S), initial=img)
    assert m2.ready
    f, gt = sc.frame(car=car, car_xy=(100, 100))
    assert (m2.apply(f)[gt > 0] > 0).mean() > 0.9


@pytest.mark.slow
def test_ghost_from_bootstrap_is_removed():
    """A car parked during the bootstrap leaves: its ghost must not stay foreground."""
    sc = Scene(5)
    car = _car(44, 24, (40, 140, 40))
    m = make_background(_cfg(), (S, S))
    for t in range(30):
        m.apply(sc.frame(car=car, car_xy=(180, 100))[0])
    fr = []
    for t in range(200):
        mask = m.apply(sc.frame()[0])
        fr.append(float((mask[100:144, 180:204] > 0).mean()))
    print("ghost fg fraction at 10/50/200 frames", fr[9], fr[49], fr[-1])
    assert fr[-1] < 0.05


@pytest.mark.unit
@pytest.mark.parametrize("method", ["mog2", "knn"])
def test_stock_methods(method):
    sc = Scene(6)
    m = make_background(_cfg(method=method, bootstrap_frames=5), (S, S))
    for _ in range(40):
        mask = m.apply(sc.frame()[0])
    assert m.ready and mask.shape == (S, S)
    assert m.background().shape == (S, S, 3)


@pytest.mark.unit
def test_bench_background_keys():
    sc = Scene(7)
    frames = [sc.frame()[0] for _ in range(12)]
    r = bench_background(frames, warmup=2)
    for k in ("mog2_median_ms", "mog2_p95_ms", "cascade_median_ms", "cascade_p95_ms",
              "ratio_median"):
        assert r[k] > 0


@pytest.mark.unit
def test_shadow_next_to_vehicle_window_rescue():
    """A shadow pixel fails the window texture test only because the casting car's outline is
    in its window; ``tex_win`` rescues it, while the car (red, strong outline) stays foreground."""
    from rspu.vision.shadow import shadow_mask

    sc = Scene(7)
    bg = sc.road.copy()
    sh = np.zeros((S, S), np.uint8)
    cv2.fillPoly(sh, [np.array([[150, 100], [200, 100], [230, 200], [180, 200]], np.int32)], 255)
    car = _car(44, 24, (40, 40, 170))
    f, gt = sc.frame(1.0, car, (176, 120), shadow=sh, shadow_ratio=0.55)
    f = f.astype(np.float32)
    cand = cv2.bitwise_or(sh, gt)
    shadow_only = (sh > 0) & (gt == 0)
    ring = shadow_only & (cv2.dilate(gt, np.ones((9, 9), np.uint8)) > 0)  # shadow next to car
    args = (0.35, 0.9, 0.08, 6.0, 1.6)
    old = shadow_mask(f, bg, cand, *args) > 0
    new = shadow_mask(f, bg, cand, *args, tex_win=5, tex_cap=1.3) > 0
    print("shadow next to car removed: old %.2f new %.2f; whole shadow old %.2f new %.2f; car "
          "removed %.3f" % (old[ring].mean(), new[ring].mean(), old[shadow_only].mean(),
                            new[shadow_only].mean(), new[gt > 0].mean()))
    assert new[ring].mean() > old[ring].mean() + 0.1
    assert new[shadow_only].mean() > old[shadow_only].mean()
    assert new[gt > 0].mean() < 0.05
