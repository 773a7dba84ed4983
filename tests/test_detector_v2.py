"""The detector's second design: input channels, dense-vote targets and their decode, and the
background estimate that must never absorb a vehicle the detector holds."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rspu.detector import channels
from rspu.detector.background import GridBackground, box_cells_mask
from rspu.detector.decode import decode, decode_votes
from rspu.detector.grid import RoadGrid
from rspu.detector.layout import N_OUT_VOTES, OUT_BODY, OUT_HEAT, OUT_OFF, OUT_VOTE, STRIDE
from rspu.detector.votes import refine, vote_points
from rspu.sim import presets
from rspu.sim.render import make_camera
from rspu.train.targets import make_targets
from rspu.train.votes import owner, vote_targets


# ------------------------------------------------------------------------------ channels
@pytest.mark.unit
def test_geometry_channels_give_range_and_bearing_from_the_pole_foot():
    g = channels.geometry(8, 1.0, hc=10.0)  # pole foot at (4, 4) cells
    # cell (col 7, row 4): centre 3.5 m east of the pole, 0.5 m south
    e, n = 3.5, -0.5
    assert g[0, 4, 7] == pytest.approx(e / 10)
    assert g[1, 4, 7] == pytest.approx(n / 10)
    assert g[2, 4, 7] == pytest.approx(math.hypot(e, n) / 10)
    assert g[3, 4, 7] == pytest.approx(e / math.hypot(e, n))
    assert g[4, 4, 7] == pytest.approx(n / math.hypot(e, n))
    assert not channels.geometry(8, 1.0, hc=0.0).any()  # a top-down photo: no lean


@pytest.mark.unit
def test_v2_input_layout_background_known_and_unknown():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (16, 16, 3), dtype=np.uint8)
    bg = rng.integers(0, 256, (16, 16, 3), dtype=np.uint8)
    valid = np.ones((16, 16), np.uint8)
    valid[0] = 0
    known = np.ones((16, 16), np.uint8)
    known[:, :4] = 0
    geom = channels.geometry(16, 0.5, 9.0)
    x = channels.build(img, valid, geom, channels.V2_CH, bg, known)
    assert x.shape == (13, 16, 16)
    assert np.allclose(x[0:3, 5, 5], img[5, 5] / 255.0 - 0.5)
    assert np.allclose(x[9:12, 5, 5], bg[5, 5] / 255.0 - 0.5)
    assert not x[9:12, :, :4].any() and not x[12, :, :4].any()  # unknown there
    assert not x[12, 0].any() and x[12, 5, 5] == 1.0  # invalid cells are unknown too
    nob = channels.build(img, valid, geom, channels.V2_CH)
    assert not nob[9:].any()
    v1 = channels.build(img, valid, geom, channels.V1_CH)
    assert np.array_equal(v1, x[:6])


@pytest.mark.unit
def test_channels_match_the_v1_grid_blob():
    """The shipped model's input is unchanged by the shared builder."""
    grid = RoadGrid(64, 0.5, make_camera(presets.get("tall")))
    img = np.random.default_rng(1).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    ref = grid.blob(img)[0]
    got = channels.build(img, grid.valid, channels.geometry(64, 0.5, grid.Hc), channels.V1_CH)
    assert np.allclose(ref, got, atol=1e-6)


# ------------------------------------------------------------------------------ votes
def _scene(n=48):
    """Two vehicles drawn as id patches leaning away from a pole foot at the grid centre."""
    ids = np.zeros((n, n), np.uint16)
    ids[8:14, 30:42] = 1  # vehicle 0: a body east of the pole
    ids[30:44, 6:12] = 2  # vehicle 1: south-west
    centres = np.array([[31.0, 11.0], [9.0, 32.0]])  # footprint centres (col, row)
    return ids, centres


@pytest.mark.unit
def test_owner_takes_the_vehicle_covering_most_of_a_cell():
    ids = np.zeros((8, 8), np.uint16)
    ids[0:4, 0:3] = 5  # 12 of 16 cells of output cell (0, 0)
    ids[0:4, 3] = 6  # 4 of 16
    ids[4:5, 4:5] = 7  # 1 of 16: below the cover threshold
    own, cover = owner(ids, 4)
    assert own[0, 0] == 5 and cover[0, 0] == pytest.approx(0.75)
    assert own[1, 1] == 0 and own[0, 1] == 0


@pytest.mark.unit
@pytest.mark.parametrize("hc,origin", [(9.0, (24.0, 24.0)), (0.0, None)])
def test_vote_targets_invert_to_the_footprint_centres(hc, origin):
    ids, centres = _scene()
    t = vote_targets(ids, centres, np.array([1.5, 3.0]), np.array([True, True]), STRIDE, 0.375,
                     hc, origin)
    vc, vr = vote_points(t["votes"], STRIDE, 0.375, hc, origin)
    own, _ = owner(ids, STRIDE)
    cells = np.nonzero(t["vote_w"])
    assert len(cells[0]) > 6
    for r, c in zip(*cells):
        k = own[r, c] - 1
        assert vc[r, c] == pytest.approx(centres[k, 0], abs=1e-4)
        assert vr[r, c] == pytest.approx(centres[k, 1], abs=1e-4)
        assert t["height"][r, c] == [1.5, 3.0][k]
    assert t["body"].sum() == len(cells[0])


@pytest.mark.unit
def test_radial_votes_are_scaled_by_range():
    """The same lean (body beyond its foot by r z / Hc) gives the same radial target near and
    far; a tangential displacement is not scaled."""
    hc, cell = 10.0, 0.5
    n = 200
    origin = (n / 2.0, n / 2.0)
    out = []
    for r_m in (10.0, 40.0):
        ids = np.zeros((n, n), np.uint16)
        col = int(origin[0] + r_m / cell)
        ids[96:104, col:col + 4] = 1  # one output cell east of the pole at range r_m
        lean = r_m * 1.5 / hc  # its foot lies this far back towards the pole
        centres = np.array([[col + 2 - lean / cell, 100.0]])
        t = vote_targets(ids, centres, np.array([1.5]), np.array([True]), 4, cell, hc, origin)
        rr, cc = np.nonzero(t["vote_w"])
        out.append(t["votes"][0, rr[0], cc[0]] * (1 + (cc[0] * 4 + 2 - origin[0]) * cell / hc)
                   / ((cc[0] * 4 + 2 - origin[0]) * cell))
    assert out[0] == pytest.approx(out[1], rel=0.05)  # radial / range: the same -h / Hc


@pytest.mark.unit
def test_decode_with_true_votes_finds_the_footprint_the_peak_missed():
    """A peak a cell and a half off the footprint (on the leaning body) is pulled to the
    footprint centre by the body's true votes; without vote heads decode is the peak's."""
    ids, centres = _scene()
    hc, cell, origin = 9.0, 0.375, (24.0, 24.0)
    objs = np.array([[c, r, 4.5, 1.8, 90.0, 0] for c, r in centres])
    t = make_targets(objs, np.zeros((0, 4)), 48, cell)
    v = vote_targets(ids, centres, np.array([1.5, 1.5]), np.array([True, True]), STRIDE, cell,
                     hc, origin)
    out = np.zeros((N_OUT_VOTES, 12, 12), np.float32)
    h = np.clip(t["heat"], 1e-4, 1 - 1e-4)
    out[OUT_HEAT] = np.log(h / (1 - h))
    # shift the heatmap by one output cell outward (a peak on the body, not the footprint)
    out[OUT_HEAT] = np.roll(out[OUT_HEAT], 1, axis=1)
    out[OUT_BODY] = np.where(v["body"] > 0, 6.0, -6.0)
    out[OUT_VOTE] = v["votes"]
    peak = decode(out, 0.5)
    voted = decode_votes(out, 0.5, cell, hc, origin)
    assert len(peak) == len(voted) == 2
    for b in (peak, voted):
        order = np.argsort(b.col)
        b.col, b.row = b.col[order], b.row[order]
    cen = centres[np.argsort(centres[:, 0])]
    assert np.max(np.abs(peak.col - cen[:, 0])) > 3.0  # the peak: ~4 input cells off
    assert np.allclose(voted.col, cen[:, 0], atol=0.3)
    assert np.allclose(voted.row, cen[:, 1], atol=0.3)


@pytest.mark.unit
def test_refine_keeps_a_peak_without_votes():
    body = np.full((6, 6), -9.0, np.float32)
    c, r, w = refine(np.array([10.0]), np.array([10.0]), body, np.zeros((2, 6, 6), np.float32),
                     4, 0.375, 9.0, (12.0, 12.0))
    assert c[0] == 10.0 and r[0] == 10.0 and w[0] == 0.0


# ------------------------------------------------------------------------------ background
@pytest.mark.unit
def test_background_estimate_converges_to_the_empty_road_through_traffic():
    rng = np.random.default_rng(0)
    road = rng.integers(60, 120, (32, 32, 3), dtype=np.uint8)
    bgm = GridBackground(np.ones((32, 32), bool), warm_frames=10)
    first = np.full_like(road, 200)  # starts on a frame full of "vehicle"
    bgm.update(first)
    assert not bgm.known.any()
    for k in range(150):
        f = road.copy()
        x = (k * 3) % 32  # a vehicle passing: each cell covered a few frames
        f[:, x:x + 3] = 230
        bgm.update(f)
    assert bgm.known.all()
    assert np.abs(bgm.image.astype(int) - road).max() <= 3


@pytest.mark.slow  # renders a scene: ~4 s on a quiet machine
def test_standing_queue_is_never_absorbed_while_held():
    """Eight cars standing in two lanes (rendered) for 600 frames: with the detector holding
    their boxes the estimate stays the empty road under them; without, it absorbs them."""
    from rspu.sim import export as simx
    from rspu.sim.scene import CLASSES

    p = replace(presets.get("default"), warmup_s=0.0, trees=0, cloud_cover=0.0,
                arrivals_per_lane_h=1.0)
    sim = simx.Simulation(p, seed=5, seconds=1.0)
    geo = sim.traffic.geo
    xs, ys = [], []
    for lane in (0, 1):
        y = -geo.stop_line - 3.0
        for _ in range(4):
            xs.append(geo.lane_offset(lane))
            ys.append(y)
            y -= 5.8
    world = geo.to_world("W", np.c_[xs, ys])
    n = len(xs)
    snap = {"id": np.arange(1, n + 1), "cls": np.full(n, CLASSES.index("car")),
            "x": world[:, 0], "y": world[:, 1], "hdg": np.zeros(n), "L": np.full(n, 4.6),
            "Wd": np.full(n, 1.85), "H": np.full(n, 1.5), "v": np.zeros(n),
            "stopped": np.full(n, 60.0),
            "colour": np.array([[200, 200, 200], [30, 30, 30], [40, 40, 160], [150, 60, 20]] * 2,
                               np.uint8)}
    frame, ids, _, _ = sim.renderer.render(snap, 0.0)
    empty = {k: v[:0] for k, v in snap.items()}
    road, _, _, _ = sim.renderer.render(empty, 0.0)
    grid = RoadGrid(320, 0.375, sim.cam)
    g_frame, g_road = grid.resample(frame), grid.resample(road)
    g_ids = grid.resample_nearest(ids)
    on_car = (g_ids > 0) & grid.valid
    assert on_car.sum() > 200
    # the detector's boxes of the cars (compass yaw 90 = east), as it holds them
    boxes = [(float(world[i, 0]), float(world[i, 1]), 4.6, 1.85, 90.0, 1.5 * 1.15)
             for i in range(n)]
    mask = box_cells_mask(grid.valid.shape, boxes, grid.to_cell, grid.P, grid.Hc, grid.cell)
    assert mask[on_car].mean() > 0.98  # the held boxes cover the leaning bodies

    def run(hold: bool) -> np.ndarray:
        bgm = GridBackground(grid.valid)
        bgm.seed(g_road)  # a site that had seen its empty road before the queue formed
        for _ in range(600):
            if hold:
                bgm.hold_mask(mask)
            bgm.update(g_frame)
        return np.abs(bgm.image.astype(int) - g_road.astype(int)).max(2)

    held, free = run(True), run(False)
    assert held[on_car].max() == 0  # never absorbed
    moved = (np.abs(g_frame.astype(int) - g_road.astype(int)).max(2) > 25) & on_car
    assert free[moved].mean() > 20  # without the hold the queue becomes "road"
