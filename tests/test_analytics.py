"""Analytics (rspu.analytics): presence calls, queues and turning-movement counts against
hand-made tracks with known answers, the config errors, `rspu counts` and `rspu zones suggest`."""

from __future__ import annotations

import csv
import io
import json
import tomllib

import numpy as np
import pytest

from rspu import config
from rspu.analytics.counts import MovementCounter
from rspu.analytics.engine import Analytics
from rspu.analytics.geometry import overlap_area, footprint, turn
from rspu.analytics.layout import Layout
from rspu.analytics.vehicles import Vehicle, Vehicles
from rspu.cli import run
from rspu.messages import to_json

from .helpers.simtracks import sim_batches

pytestmark = pytest.mark.unit

# a camera 9.5 m above the origin looking straight down (the contract example's)
SITE = {
    "site": {"id": "t"},
    "camera": {"width": 960, "height": 960,
               "K": [[310.0, 0.0, 479.5], [0.0, 310.0, 479.5], [0.0, 0.0, 1.0]],
               "D": [0.0, 0.0, 0.0, 0.0], "rvec": [3.14159265, 0.0, 0.0], "tvec": [0.0, 0.0, 9.5]},
}


def box(x0, x1, y0, y1):
    return [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]


# a plus-shaped intersection around the origin, right-hand traffic, one lane each way:
# approach S: inbound lane x in [0, 4] south of y = -10 heading north; outbound x in [-4, 0]
APPROACHES = [
    {"name": "S", "entry": box(0, 4, -40, -10), "exit": box(-4, 0, -40, -10)},
    {"name": "N", "entry": box(-4, 0, 10, 40), "exit": box(0, 4, 10, 40)},
    {"name": "E", "entry": box(10, 40, 0, 4), "exit": box(10, 40, -4, 0)},
    {"name": "W", "entry": box(-40, -10, -4, 0), "exit": box(-40, -10, 0, 4)},
]
ZONES = [{"name": "S1-stop", "kind": "stopbar", "polygon": box(0.5, 3.5, -16, -10),
          "approach": "S", "lane": 1},
         {"name": "S1-adv", "polygon": box(0.5, 3.5, -38, -35), "approach": "S", "lane": 1}]


def cfg_with(**analytics) -> config.Config:
    return config.from_dict(SITE | {"approaches": APPROACHES, "zones": ZONES,
                                    "analytics": analytics})


def car(vid, x, y, heading=0.0, speed=0.0, length=4.5, width=1.8, cls=""):
    return Vehicle(vid, x, y, heading, length, width, speed, cls)


# ------------------------------------------------------------------------------ geometry
def test_footprint_overlap_is_exact():
    fp = footprint(0.0, 0.0, 0.0, 4.0, 2.0)  # x in [-1, 1], y in [-2, 2]
    assert overlap_area([[0, 0], [5, 0], [5, 5], [0, 5]], fp) == pytest.approx(2.0)
    # a concave zone (an L) against a footprint across its notch
    ell = [[-3, -3], [3, -3], [3, -1], [-1, -1], [-1, 3], [-3, 3]]
    assert overlap_area(ell, footprint(0, 0, 90.0, 6.0, 1.0)) == pytest.approx(2.0 * 1.0 + 0.0)
    assert turn(0.0, 0.0) == "through" and turn(0.0, 90.0) == "right"
    assert turn(0.0, 270.0) == "left" and turn(0.0, 180.0) == "uturn"


def test_layout_turns_from_bearings():
    lay = Layout.from_config(cfg_with())
    assert lay.movement("S", "N") == "through"
    assert lay.movement("S", "E") == "right"
    assert lay.movement("S", "W") == "left"
    assert lay.movement("S", "S") == "uturn"
    assert lay.movement("E", "S") == "left" and lay.movement("W", "S") == "right"


# ------------------------------------------------------------------------------ presence
def run_presence(cfg, frames):
    """frames: list of (t, [Vehicle]); returns [(t, zone, state, ids)] of every change."""
    an = Analytics.from_config(cfg)
    out = []
    for t, vs in frames:
        for ch in an.update(t, vs).changes:
            out.append((round(ch.since, 3), ch.zone, ch.state, ch.vehicle_ids))
    return an, out


def test_presence_on_off_delays():
    cfg = cfg_with(on_delay_s=0.5, off_delay_s=1.0, max_presence_s=0.0)
    frames = []
    for k in range(0, 61):  # 0..6 s at 10 Hz; the car stands on the stop bar 1.0 <= t < 3.0
        t = k / 10
        frames.append((t, [car(7, 2.0, -13.0)] if 1.0 <= t < 3.0 - 1e-9 else []))
    _, ch = run_presence(cfg, frames)
    assert ch == [(1.5, "S1-stop", "occupied", [7]), (4.0, "S1-stop", "free", [])]


def test_presence_max_presence_failsafe_and_test_call():
    cfg = cfg_with(max_presence_s=5.0, test_call_s=2.0)
    an = Analytics.from_config(cfg)
    states = []
    for k in range(0, 101):  # a car parked on the stop bar for 8 s, then gone
        t = k / 10
        ev = an.update(t, [car(3, 2.0, -13.0)] if t < 8.0 - 1e-9 else [])
        states += [(round(c.since, 2), c.zone, c.state, c.reason) for c in ev.changes]
    assert states == [(0.0, "S1-stop", "occupied", ""),
                      (5.1, "S1-stop", "failsafe", "max_presence"),
                      (8.0, "S1-stop", "free", "")]
    zc = an.presence.calls["S1-stop"]
    assert zc.calls == 1  # one call (occupied -> failsafe is the same call)
    ch = an.test_call("S1-adv", 10.0)
    assert (ch.zone, ch.state, ch.reason) == ("S1-adv", "test", "operator")
    assert an.update(11.9, []).changes == []
    assert [(c.zone, c.state) for c in an.update(12.0, []).changes] == [("S1-adv", "free")]


def test_presence_no_data_failsafe():
    an = Analytics.from_config(cfg_with(failsafe_after_s=2.0))
    an.update(0.0, [])
    assert an.tick(1.5).changes == []
    ev = an.tick(2.5)
    assert sorted((c.zone, c.state, c.reason) for c in ev.changes) == [
        ("S1-adv", "failsafe", "no_data"), ("S1-stop", "failsafe", "no_data")]
    assert sorted(c.state for c in an.update(2.6, []).changes) == ["free", "free"]


def test_presence_grazing_neighbour_is_no_call():
    # a car in the next lane whose footprint edge is 0.3 m from the zone: no overlap, no call
    an = Analytics.from_config(cfg_with())
    assert an.update(0.0, [car(1, 0.5 - 0.9 - 0.3, -13.0)]).changes == []


# ------------------------------------------------------------------------------ queues
def test_queue_contiguous_stopped_vehicles():
    acfg = cfg_with(queue_gap_m=8.0, queue_speed_mps=2.0).analytics
    an = Analytics(Layout.from_config(cfg_with()), acfg)
    # stop line at y = -10 (the stop-bar zone's downstream edge); heading north
    vs = [car(1, 2.0, -12.5),              # front at -10.25: first in the queue
          car(2, 2.0, -19.5),              # gap 2.5 m
          car(3, 2.0, -27.0, length=8.0),  # a truck, gap 2.75 m; rear at -31
          car(4, 2.0, -45.0),              # 11.75 m behind the truck: not queued
          car(5, 2.0, -24.0, speed=9.0),   # moving past: not queued (and no obstacle)
          car(6, -2.0, -15.0)]             # the outbound lane: not this lane
    ev = an.update(0.0, vs)
    (q,) = ev.queues
    assert (q.approach, q.lane, q.vehicles, q.ids) == ("S", 1, 3, [1, 2, 3])
    assert q.length_m == pytest.approx(21.0)
    # reported once a second: not again at 0.5 s, again at 1.0 s
    assert an.update(0.5, vs).queues is None and an.update(1.0, vs).queues is not None


def test_queue_first_vehicle_far_from_stop_line_is_no_queue():
    an = Analytics.from_config(cfg_with())
    (q,) = an.update(0.0, [car(1, 2.0, -22.0)]).queues  # front 9.75 m from the line
    assert q.vehicles == 0 and q.length_m == 0.0


# ------------------------------------------------------------------------------ counts
def drive(an, vid, pts, t0, dt=0.1, length=4.5, heading=0.0):
    """A vehicle along straight segments through ``pts`` at 10 m/s, one batch per dt."""
    out = []
    import numpy as np

    p = np.asarray(pts, float)
    seg = np.hypot(*np.diff(p, axis=0).T)
    s_tot = seg.sum()
    s = 0.0
    t = t0
    while s <= s_tot:
        k = min(int(np.searchsorted(np.cumsum(seg), s, side="right")), len(seg) - 1)
        f = (s - seg[:k].sum()) / seg[k]
        xy = p[k] + (p[k + 1] - p[k]) * f
        out.append((t, car(vid, float(xy[0]), float(xy[1]), heading, 10.0, length)))
        s += 10.0 * dt
        t += dt
    return out


def merge(*paths):
    by_t: dict[float, list] = {}
    for path in paths:
        for t, v in path:
            by_t.setdefault(round(t, 3), []).append(v)
    return sorted(by_t.items())


def test_counts_movements_classes_and_bins():
    cfg = cfg_with(bin_s=60, track_end_s=2.0)
    an = Analytics.from_config(cfg)
    paths = [drive(an, 1, [[2, -38], [2, 38]], 10.0),                     # S -> N through
             drive(an, 2, [[2, -38], [2, 0], [38, -2]], 20.0, length=9.0),  # S -> E right, heavy
             drive(an, 3, [[-38, -2], [-2, -2], [-2, -38]], 50.0),        # W -> S right
             drive(an, 4, [[2, -38], [2, -20]], 30.0),                    # turns around unseen
             drive(an, 5, [[30, 2], [-30, 2]], 70.0)]                      # E -> ... no exit
    closed = []
    for t, vs in merge(*paths):
        closed += an.update(t, vs).bins
    closed += an.finish()
    assert [(b.start_s, b.end_s) for b in closed][:2] == [(0.0, 60.0), (60.0, 120.0)]
    b0 = closed[0]
    assert b0.movements == {"S->N": {"light": 1}, "S->E": {"heavy": 1}, "W->S": {"light": 1}}
    assert b0.incomplete == 1  # vehicle 4: an entry, no exit
    # vehicle 5 enters E and leaves by W's *entry* (x < -10, y = 2 is W's exit? no: W's exit is
    # y in [0, 4]): it is a movement E -> W
    assert closed[1].movements == {"E->W": {"light": 1}}
    assert an.layout.movement("W", "S") == "right"


def test_counts_bin_closes_only_after_track_end():
    cfg = cfg_with(bin_s=60, track_end_s=3.0)
    an = Analytics.from_config(cfg)
    closed = []
    # a car last seen at 59.0 s: finished at 62.0 s, so bin [0, 60) closes at 63 s (end + 3)
    for t, vs in merge(drive(an, 1, [[2, -38], [2, 38]], 51.5)):
        closed += an.update(t, vs).bins
    assert closed == []
    assert an.tick(62.9).bins == []
    (b,) = an.tick(63.0).bins
    assert b.movements == {"S->N": {"light": 1}}


def test_counts_state_survives_a_restart():
    cfg = cfg_with(bin_s=60)
    an = Analytics.from_config(cfg)
    path = drive(an, 1, [[2, -38], [2, 38]], 5.0)
    half = len(path) // 2
    done = drive(an, 2, [[-38, -2], [38, -2]], 1.0)
    for t, vs in merge(done, path[:half]):
        an.update(t, vs)
    an.update(12.0, [])
    st = json.loads(json.dumps(an.counter.state()))  # through a serialiser, as the store does
    an2 = Analytics.from_config(cfg)
    assert an2.counter.load_state(st)
    # the vehicle that was running (id 1, seen in S's entry, not yet in an exit) is counted as
    # incomplete at load: its tracker is gone; vehicle 2 (W -> E, finished) is kept
    bins = an2.finish()
    assert bins[0].movements == {"W->E": {"light": 1}} and bins[0].incomplete == 1
    # another bin size: the state is not mixed in
    assert not MovementCounter(an.layout, cfg_with(bin_s=900).analytics).load_state(st)


def test_counts_match_the_simulators_routes():
    raw, batches, routes = sim_batches("default", 1, 60.0)
    raw["analytics"] = {"bin_s": 60}
    cfg = config.from_dict(raw)
    an = Analytics.from_config(cfg)
    an.counter.log = []
    from rspu.analytics.vehicles import from_batch

    for b in batches:
        an.update(b.capture_ns / 1e9, from_batch(b))
    an.finish()
    move = {"straight": "through", "left": "left", "right": "right"}
    counted = [(f.id, f.movement) for f in an.counter.log if f.movement]
    assert len(counted) >= 15
    for tid, m in counted:
        frm, to = m.split("->")
        assert (frm, an.layout.movement(frm, to)) == (routes[tid][0], move[routes[tid][1]]), tid


# ------------------------------------------------------------------------------ config
def check(tmp_path, extra: dict) -> tuple[int, str]:
    p = tmp_path / "site.toml"
    p.write_text(config.dumps_toml(SITE | extra))
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "rspu", "check-config", str(p)],
                       capture_output=True, text=True)
    return r.returncode, r.stderr + r.stdout


@pytest.mark.parametrize("extra,key", [
    ({"analytics": {"bin_s": 700}}, "analytics.bin_s"),
    ({"approaches": [{"name": "S", "entry": box(0, 4, -40, -10)}]}, "approaches[0].exit"),
    ({"approaches": APPROACHES[:1] + APPROACHES[:1]}, "approaches[1].name"),
    ({"zones": [ZONES[1], ZONES[1]], "approaches": APPROACHES}, "zones[1].name"),
    ({"zones": [{"name": "far", "polygon": box(0, 3, 90, 95)}]}, "zones[0].polygon[0]"),
    ({"zones": [{"name": "px", "polygon_px": [[0, 0], [1200, 0], [10, 10]]}]},
     "zones[0].polygon_px[1]"),
    ({"zones": [{"name": "z", "polygon": box(0, 3, 0, 3), "approach": "Q"}]},
     "zones[0].approach"),
    ({"zones": [{"name": "z", "kind": "stopbar", "polygon": box(0, 3, 0, 3)}]},
     "zones[0].approach"),
    ({"zones": [{"name": "z"}]}, "zones[0].polygon"),
    ({"zones": [{"name": "bad name!", "polygon": box(0, 3, 0, 3)}]}, "zones[0].name"),
])
def test_config_errors_name_the_key(tmp_path, extra, key):
    rc, err = check(tmp_path, extra)
    assert rc == 2, err
    assert key in err and "Traceback" not in err, err


def test_pixel_zone_that_misses_the_road_names_the_key():
    cfg = config.from_dict(SITE | {"zones": [{"name": "sky", "polygon_px": [
        [1, 1], [40, 1], [40, 40]]}]})  # the corner outside the fisheye circle
    with pytest.raises(config.ConfigError) as e:
        Layout.from_config(cfg)
    assert e.value.path.startswith("zones[0].polygon_px[")


def test_zones_round_trip_as_toml():
    text = config.dumps_toml(SITE | {"approaches": APPROACHES, "zones": ZONES})
    assert text.count("[[approaches]]") == 4 and text.count("[[zones]]") == 2
    cfg = config.from_dict(tomllib.loads(text))
    assert [a.name for a in cfg.approaches] == ["S", "N", "E", "W"]
    assert cfg.zones[0].kind == "stopbar" and cfg.zones[1].kind == "presence"


# ------------------------------------------------------------------------------ commands
@pytest.fixture(scope="module")
def sim_site(tmp_path_factory):
    d = tmp_path_factory.mktemp("simsite")
    raw, batches, routes = sim_batches("default", 2, 60.0)
    raw["analytics"] = {"bin_s": 30}
    (d / "site.toml").write_text(config.dumps_toml(raw))
    with open(d / "tracks.jsonl", "wb") as f:
        for b in batches:
            f.write(to_json(b) + b"\n")
    return d, raw


def test_counts_command_csv_and_json(sim_site, tmp_path):
    d, raw = sim_site
    assert run(["counts", "--config", str(d / "site.toml"), "--tracks", str(d / "tracks.jsonl"),
                "--csv", str(tmp_path / "c.csv"), "--json", str(tmp_path / "c.json")]) == 0
    js = json.loads((tmp_path / "c.json").read_text())
    assert len(js["bins"]) == 2
    for b in js["bins"]:
        assert b["end_s"] - b["start_s"] == 30 and b["start_s"] % 30 == 0
        for mv, by in b["movements"].items():
            assert "->" in mv and set(by) <= {"light", "heavy"}
    rows = list(csv.reader(io.StringIO((tmp_path / "c.csv").read_text())))
    head = rows[0]
    assert head[0] == "Interval Start" and "S Left light" in head and "E U-Turn heavy" in head
    assert len(head) == 1 + 4 * 4 * 2 and len(rows) == 3
    assert rows[1][0] == "2026-01-01T00:00:00Z"
    # the CSV holds the JSON's numbers
    cfg = config.from_dict(raw)
    lay = Layout.from_config(cfg)
    total_json = sum(n for b in js["bins"] for by in b["movements"].values() for n in by.values())
    assert sum(int(x) for r in rows[1:] for x in r[1:]) == total_json > 5
    s_thru = sum(n for mv, by in js["bins"][0]["movements"].items()
                 if mv.startswith("S->") and lay.movement(*mv.split("->")) == "through"
                 for n in by.values())
    assert sum(int(rows[1][i]) for i, h in enumerate(head) if h.startswith("S Thru")) == s_thru
    # --from/--to select whole bins
    assert run(["counts", "--config", str(d / "site.toml"), "--tracks", str(d / "tracks.jsonl"),
                "--from", "2026-01-01T00:00:30Z", "--json", str(tmp_path / "d.json")]) == 0
    assert [b["start_s"] for b in json.loads((tmp_path / "d.json").read_text())["bins"]] == \
        [js["bins"][1]["start_s"]]


def test_counts_command_bad_input(sim_site, tmp_path):
    d, raw = sim_site
    (tmp_path / "bad.jsonl").write_text('{"nope": 1}\n')
    assert run(["counts", "--config", str(d / "site.toml"), "--tracks",
                str(tmp_path / "bad.jsonl")]) == 2
    assert run(["counts", "--config", str(d / "site.toml"), "--state", str(tmp_path)]) == 2
    no_ap = {k: v for k, v in raw.items() if k not in ("approaches", "zones")}
    (tmp_path / "n.toml").write_text(config.dumps_toml(no_ap))
    assert run(["counts", "--config", str(tmp_path / "n.toml"), "--tracks",
                str(d / "tracks.jsonl")]) == 2
    # an output that is an input is refused before any work
    assert run(["counts", "--config", str(d / "site.toml"), "--tracks", str(d / "tracks.jsonl"),
                "--csv", str(d / "tracks.jsonl")]) == 2


def test_zones_suggest_drafts_the_simulated_roads(sim_site, tmp_path):
    d, raw = sim_site
    no_ap = {k: v for k, v in raw.items() if k not in ("approaches", "zones")}
    (tmp_path / "bare.toml").write_text(config.dumps_toml(no_ap))
    out = tmp_path / "draft.toml"
    assert run(["zones", "suggest", str(d / "tracks.jsonl"), "--config",
                str(tmp_path / "bare.toml"), "--out", str(out)]) == 0
    draft = tomllib.loads(out.read_text())
    assert sorted(a["name"] for a in draft["approaches"]) == ["E", "N", "S", "W"]
    truth = {a["name"]: a["bearing_deg"] for a in raw["approaches"]}
    for a in draft["approaches"]:
        assert abs((a["bearing_deg"] - truth[a["name"]] + 180) % 360 - 180) < 5.0
    assert any(z["kind"] == "stopbar" for z in draft["zones"])
    # the draft counts what the simulator's own layout counts
    merged = tmp_path / "merged.toml"
    merged.write_text(config.dumps_toml(no_ap | {"analytics": {"bin_s": 30}}) + "\n"
                      + out.read_text())
    for cfg_path, name in ((d / "site.toml", "sim"), (merged, "draft")):
        assert run(["counts", "--config", str(cfg_path), "--tracks", str(d / "tracks.jsonl"),
                    "--json", str(tmp_path / f"{name}.json")]) == 0
    tot = {n: sum(x for b in json.loads((tmp_path / f"{n}.json").read_text())["bins"]
                  for by in b["movements"].values() for x in by.values()) for n in ("sim", "draft")}
    assert tot["draft"] >= 0.9 * tot["sim"] and tot["sim"] > 10


def test_counts_stitch_a_track_broken_in_the_box():
    cfg = cfg_with(bin_s=60, track_end_s=3.0, stitch_s=2.0)
    an = Analytics.from_config(cfg)
    path = drive(an, 1, [[2, -38], [2, 38]], 5.0)  # S -> N at 10 m/s
    lost = [(t, v) for t, v in path if v.y < -2.0]          # id 1 until the box
    found = [(t, car(2, v.x, v.y, 0.0, 10.0)) for t, v in path if v.y > 6.0]  # id 2, 0.8 s later
    other = drive(an, 3, [[-2, 38], [-2, -38]], 7.0)        # N -> S: never a continuation
    for t, vs in merge(lost, found, other):
        an.update(t, vs)
    bins = an.finish()
    assert bins[0].movements == {"S->N": {"light": 1}, "N->S": {"light": 1}}
    assert bins[0].incomplete == 0
    # without stitching the broken track is two incomplete ones
    an = Analytics.from_config(cfg_with(bin_s=60, stitch_s=0.0))
    for t, vs in merge(lost, found):
        an.update(t, vs)
    b = an.finish()[0]
    assert b.movements == {} and b.incomplete == 2


def test_counts_extrapolate_a_late_confirmed_track_into_its_entry():
    # first seen 3 m past S's entry (y = -7, entry ends at -10), heading north at 10 m/s: it came
    # from S. One first seen 15 m past it is not placed there (1 s of travel is 10 m).
    cfg = cfg_with(bin_s=60, extrapolate_s=1.0)
    an = Analytics.from_config(cfg)
    near = [(t, v) for t, v in drive(an, 1, [[2, -7], [2, 38]], 5.0)]
    far = [(t, v) for t, v in drive(an, 2, [[2, 5], [2, 38]], 20.0)]
    for t, vs in merge(near, far):
        an.update(t, vs)
    b = an.finish()[0]
    assert b.movements == {"S->N": {"light": 1}} and b.incomplete == 1


def test_counts_a_uturn_only_through_the_intersection():
    cfg = cfg_with(bin_s=60, extrapolate_s=0.0)
    an = Analytics.from_config(cfg)
    real = drive(an, 1, [[2, -38], [2, -3], [-2, -3], [-2, -38]], 5.0, heading=0.0)
    fake = drive(an, 2, [[2, -38], [2, -20], [-2, -20], [-2, -38]], 5.0)  # two cars, one id
    for t, vs in merge(real, fake):
        an.update(t, vs)
    b = an.finish()[0]
    assert b.movements == {"S->S": {"light": 1}} and b.incomplete == 1
    assert an.layout.movement("S", "S") == "uturn"


def _path(vid, x0, y0, vx, vy, t0, t1, dt=0.1):
    """A vehicle at constant velocity, one batch per dt in [t0, t1]."""
    import math

    hd = math.degrees(math.atan2(vx, vy)) % 360.0
    sp = math.hypot(vx, vy)
    n = int(round((t1 - t0) / dt))
    return [(t0 + k * dt, car(vid, x0 + vx * k * dt, y0 + vy * k * dt, hd, sp)) for k in range(n + 1)]


def test_counts_join_tracks_broken_across_the_box_one_to_one():
    # two vehicles lost as they reach the box (S at y = -12, W at x = -12) and picked up 2.6 s
    # later in the N and E exits under new ids: each counted once with its movement (the gap is
    # longer than a tracker coasts; the old rule joined only within 2 s)
    cfg = cfg_with(bin_s=60, track_end_s=2.0, stitch_s=4.0)
    an = Analytics.from_config(cfg)
    an.counter.log = []
    s_head = _path(1, 2.0, -38.0, 0.0, 10.0, 5.0, 7.6)       # S entry .. y = -12
    s_tail = _path(2, 2.0, 14.0, 0.0, 10.0, 10.2, 12.6)      # N exit from y = 14
    w_head = _path(3, -38.0, -2.0, 10.0, 0.0, 5.1, 7.7)      # W entry .. x = -12
    w_tail = _path(4, 14.0, -2.0, 10.0, 0.0, 10.3, 12.7)     # E exit from x = 14
    for t, vs in merge(s_head, s_tail, w_head, w_tail):
        an.update(t, vs)
    bins = an.finish()
    assert bins[0].movements == {"S->N": {"light": 1}, "W->E": {"light": 1}}
    assert bins[0].incomplete == 0
    assert sorted((h, t) for h, t, _ in an.counter.joins) == [(1, 2), (3, 4)]
    # without joining: four incomplete fragments
    an = Analytics.from_config(cfg_with(bin_s=60, track_end_s=2.0, stitch_s=0.0))
    for t, vs in merge(s_head, s_tail, w_head, w_tail):
        an.update(t, vs)
    b = an.finish()[0]
    assert b.movements == {} and b.incomplete == 4


def test_counts_do_not_join_unrelated_fragments():
    cfg = cfg_with(bin_s=60, track_end_s=2.0, stitch_s=4.0)
    an = Analytics.from_config(cfg)
    # a vehicle that stopped at S's stop bar and was lost there ...
    stopped = [(t, car(1, 2.0, -12.0, 0.0, 0.0)) for t in np.arange(5.0, 8.0, 0.1)]
    # ... is not the one first seen 1 s later 30 m away in N's exit at 12 m/s (it could not
    # have got there), nor one leaving by its own approach (S's exit, heading south)
    far = _path(2, 2.0, 18.0, 0.0, 12.0, 8.9, 10.5)
    back = _path(3, -2.0, -14.0, 0.0, -10.0, 8.5, 10.5)
    for t, vs in merge(stopped, far, back):
        an.update(t, vs)
    b = an.finish()[0]
    assert b.movements == {} and b.incomplete == 3
    assert an.counter.joins == []


def test_counts_a_queued_vehicle_picked_up_again_is_counted_once():
    # a vehicle waiting at S's stop bar loses its track (id 1) and is picked up on the spot by
    # id 2, which drives on to N: one count, the first fragment not left open for a tail
    cfg = cfg_with(bin_s=60, track_end_s=2.0, stitch_s=4.0)
    an = Analytics.from_config(cfg)
    wait1 = _path(1, 2.0, -30.0, 0.0, 10.0, 0.0, 1.6) + \
        [(t, car(1, 2.0, -14.0, 0.0, 0.0)) for t in np.arange(1.7, 5.0, 0.1)]
    wait2 = [(t, car(2, 2.0, -14.2, 0.0, 0.0)) for t in np.arange(6.0, 9.0, 0.1)] + \
        _path(2, 2.0, -14.2, 0.0, 10.0, 9.0, 14.0)
    # a false track in N's exit where id 1 could have got to by then: not its tail
    tail = _path(3, 2.0, 10.5, 0.0, 10.0, 8.8, 10.5)
    for t, vs in merge(wait1, wait2, tail):
        an.update(t, vs)
    b = an.finish()[0]
    assert b.movements == {"S->N": {"light": 1}}
