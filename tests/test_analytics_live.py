"""The live unit's analytics: a real ``rspu run`` on a generated clip, a real Zenoh subscriber
receiving zone calls and count bins, `rspu counts` on the recorded tracks giving the unit's
counts, the counts surviving a SIGKILL mid-bin, the view's test call behind its token."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
import zenoh

from rspu import config
from rspu.geometry.camera import FisheyeCamera
from rspu.io.state import decode
from rspu.messages import counts_from_msgpack, from_msgpack, to_json, zone_from_msgpack
from tests.helpers.daemon import REPO, scrape, start_daemon, stop_daemon, write_config
from tests.helpers.net import free_port, wait_for
from tests.helpers.zenoh_conf import zconf

pytestmark = pytest.mark.service

SIZE, FPS = 320, 10
PERIOD = 20  # a new vehicle every 2 s
TRIP = 30  # frames from the west edge of the disc to the east


def make_traffic(path: Path, secs: float) -> Path:
    """A grey fisheye disc; from frame 10 on a dark-red box drives west to east across the
    centre every PERIOD frames (one at a time)."""
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (SIZE, SIZE))
    base = np.full((SIZE, SIZE, 3), 70, np.uint8)
    cv2.circle(base, (SIZE // 2, SIZE // 2), int(SIZE * 0.45), (120, 125, 120), -1)
    for i in range(int(secs * FPS)):
        f = base.copy()
        k = i - 10
        if k >= 0 and k % PERIOD < TRIP and k % PERIOD <= PERIOD:
            x = int(SIZE * 0.15 + (k % PERIOD) * SIZE * 0.7 / TRIP)
            cv2.rectangle(f, (x, SIZE // 2 - SIZE // 24), (x + SIZE // 12, SIZE // 2 + SIZE // 24),
                          (40, 40, 200), -1)
        w.write(f)
    w.release()
    return path


def ground_box(cam: FisheyeCamera, u0, u1, v0, v1) -> list[list[float]]:
    """An image rectangle (fractions of the size) as a road-plane polygon (its outline sampled,
    so the fisheye's curved edges are followed)."""
    us = np.linspace(u0, u1, 6) * SIZE
    vs = np.linspace(v0, v1, 6) * SIZE
    px = ([(u, vs[0]) for u in us] + [(us[-1], v) for v in vs[1:]] +
          [(u, vs[-1]) for u in us[::-1][1:]] + [(us[0], v) for v in vs[::-1][1:-1]])
    g = cam.pixel_to_ground(np.array(px, float))[:, :2]
    return [[round(float(x), 3), round(float(y), 3)] for x, y in g]


def site(tmp_path: Path, video: Path, zport: int, mport: int, bin_s: int, view_port: int = 0,
         source: dict | None = None, token: str = "") -> Path:
    p = write_config(tmp_path, video, SIZE, metrics=f"127.0.0.1:{mport}",
                     zenoh_sec={"mode": "peer", "listen": [f"tcp/127.0.0.1:{zport}"],
                                "connect": []}, source=source)
    raw = config.read_toml(p)
    cam = FisheyeCamera.from_config(config.load(p).camera)
    raw["approaches"] = [
        {"name": "W", "entry": ground_box(cam, 0.17, 0.38, 0.4, 0.6),
         "exit": ground_box(cam, 0.2, 0.38, 0.62, 0.72)},
        {"name": "E", "entry": ground_box(cam, 0.62, 0.8, 0.28, 0.38),
         "exit": ground_box(cam, 0.62, 0.85, 0.4, 0.6)},
    ]
    raw["zones"] = [{"name": "mid", "polygon": ground_box(cam, 0.45, 0.55, 0.42, 0.58),
                     "approach": "W", "lane": 1}]
    raw["analytics"] = {"bin_s": bin_s, "track_end_s": 1.0, "failsafe_after_s": 0.0}
    raw["view"] = ({"enabled": True, "listen": f"127.0.0.1:{view_port}", "token": token}
                   if view_port else {"enabled": False})
    p.write_text(config.dumps_toml(raw))
    config.load(p)
    return p


class Recorder:
    """A plain Zenoh subscriber on the unit's tracks, zones and counts."""

    def __init__(self, s: zenoh.Session, site_id: str = "t1") -> None:
        self.tracks: list = []
        self.zones: list = []
        self.bins: list = []
        self.subs = [
            s.declare_subscriber(f"rspu/{site_id}/tracks",
                                 lambda x: self.tracks.append(from_msgpack(x.payload.to_bytes()))),
            s.declare_subscriber(f"rspu/{site_id}/zones",
                                 lambda x: self.zones.append(zone_from_msgpack(x.payload.to_bytes()))),
            s.declare_subscriber(f"rspu/{site_id}/counts",
                                 lambda x: self.bins.append(counts_from_msgpack(x.payload.to_bytes()))),
        ]


def test_zone_calls_and_counts_live_equal_rspu_counts(tmp_path: Path) -> None:
    """A subscriber sees every zone change at once and each closed bin; `rspu counts` on the
    tracks it recorded gives the unit's own bins (the same engine)."""
    zport, mport = free_port(), free_port()
    video = make_traffic(tmp_path / "v.mp4", 14.0)
    cfg = site(tmp_path, video, zport, mport, bin_s=5)
    proc = start_daemon(cfg, tmp_path / "d.log")
    try:
        with zenoh.open(zconf("peer", connect=[f"tcp/127.0.0.1:{zport}"])) as s:
            rec = Recorder(s)
            # the clip lasts 14 s; a bin closes 1 s (track_end_s) after its end
            assert wait_for(lambda: len(rec.tracks) >= 100 and len(rec.bins) >= 2, 60), \
                (tmp_path / "d.log").read_text()[-3000:]
            last = len(rec.tracks)
            assert wait_for(lambda: len(rec.tracks) == last, 10)  # the clip ended
            time.sleep(8.0)  # every bin with a track closes
            states = [(z.zone, z.state) for z in rec.zones]
            assert ("mid", "occupied") in states and ("mid", "free") in states, states
            occ = [z for z in rec.zones if z.state == "occupied"]
            assert all(z.vehicle_ids and z.call and z.since_ns > 0 for z in occ)
            # a late joiner asks for the current states
            got = [zone_from_msgpack(r.ok.payload.to_bytes())
                   for r in s.get("rspu/t1/zones", timeout=2.0) if r.ok is not None]
            assert [g.zone for g in got] == ["mid"]
            m = scrape(mport)
            assert m['rspu_zone_calls_total{zone="mid"}'] == len(occ) >= 3
            live_bins = list(rec.bins)
        (tmp_path / "rec.jsonl").write_bytes(b"".join(to_json(b) + b"\n" for b in rec.tracks))
    finally:
        stop_daemon(proc)
    live = {b.start_ns / 1e9: b.movements for b in live_bins}
    assert sum(n for mv in live.values() for by in mv.values() for n in by.values()) >= 3, live
    assert all(set(mv) <= {"W->E"} for mv in live.values()), live
    r = subprocess.run([sys.executable, "-m", "rspu", "counts", "--config", str(cfg), "--tracks",
                        str(tmp_path / "rec.jsonl"), "--json", str(tmp_path / "c.json")],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    off = {b["start_s"]: b["movements"] for b in json.loads((tmp_path / "c.json").read_text())["bins"]}
    # the unit also publishes the empty bins from its own start, before the recorder's first batch;
    # an empty bin and a bin not written count the same (no vehicle): every counted bin must agree
    for start, mv in live.items():
        assert off.get(start, {}) == mv, (start, mv, off.get(start))


def _stored_counts(state_dir: Path) -> int:
    p = state_dir / "analytics.state"
    if not p.exists():
        return 0
    _, st = decode(p.read_bytes())
    n = sum(x for b in st.get("open", []) + st.get("closed", []) for by in b["movements"].values()
            for x in by.values())
    return n + sum(1 for t in st.get("tracks", []) if t[4] and t[6])  # under way, both ends seen


def test_counts_survive_a_kill_mid_bin(tmp_path: Path) -> None:
    zport, mport, vport = free_port(), free_port(), free_port()
    video = make_traffic(tmp_path / "v.mp4", 20.0)
    cfg = site(tmp_path, video, zport, mport, bin_s=3600, view_port=vport,
               source={"loop": True}, token="s3cret-token-0123456789")
    state = tmp_path / "state"
    proc = start_daemon(cfg, tmp_path / "d1.log", "--state", str(state))
    try:
        assert wait_for(lambda: _stored_counts(state) >= 3, 90), \
            (tmp_path / "d1.log").read_text()[-3000:]
        before = _stored_counts(state)
        proc.send_signal(signal.SIGKILL)  # no shutdown, no last save
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    proc = start_daemon(cfg, tmp_path / "d2.log", "--state", str(state))
    base = f"http://127.0.0.1:{vport}"
    auth = {"Authorization": "Bearer s3cret-token-0123456789"}

    def get(path, method="GET", headers=None):
        req = urllib.request.Request(base + path, method=method, headers=headers or {})
        try:
            with urllib.request.urlopen(req, timeout=3) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.read()
        except OSError:
            return 0, b""

    try:
        assert wait_for(lambda: get("/analytics", headers=auth)[0] == 200, 60), \
            (tmp_path / "d2.log").read_text()[-3000:]
        st, body = get("/analytics", headers=auth)
        bin_now = json.loads(body)["bin"]
        restored = sum(n for by in bin_now["movements"].values() for n in by.values())
        assert restored >= before - 0, (restored, before)
        assert "counts restored" in (tmp_path / "d2.log").read_text()
        # the test call: only with the token and the page's header
        assert get("/zones/mid/test", "POST")[0] == 401
        assert get("/zones/mid/test", "POST", auth)[0] == 403
        hdr = auth | {"X-Rspu-Action": "test-call"}
        assert get("/zones/nope/test", "POST", hdr)[0] == 404
        st, body = get("/zones/mid/test", "POST", hdr)
        assert st == 200 and json.loads(body)["state"] == "test"
        assert get("/", "POST", auth)[0] == 405
        zs = json.loads(get("/analytics", headers=auth)[1])["zones"]
        assert zs[0]["name"] == "mid" and zs[0]["state"] == "test"
    finally:
        stop_daemon(proc)
    # after a clean stop `rspu counts --state` exports them
    r = subprocess.run([sys.executable, "-m", "rspu", "counts", "--config", str(cfg), "--state",
                        str(state), "--csv", str(tmp_path / "c.csv")], capture_output=True,
                       text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    rows = (tmp_path / "c.csv").read_text().splitlines()
    assert rows[0].startswith("Interval Start,W Left light")
    assert sum(int(x) for x in rows[1].split(",")[1:]) >= before


def test_live_unit_publishes_a_joined_movement_once(tmp_path: Path) -> None:
    """The live unit's analytics (rspu.service.analytics, what `rspu run` feeds each batch) on a
    vehicle whose track broke in the box: a real Zenoh subscriber receives one S->N count, in
    the bin of its exit, and `rspu counts` on the same batches gives the same bin."""
    from rspu.messages import TrackBatch, TrackObject
    from rspu.service.analytics import LiveAnalytics
    from rspu.service.metrics import Metrics
    from tests.test_analytics import APPROACHES, SITE, ZONES, _path, merge

    raw = SITE | {"approaches": APPROACHES, "zones": ZONES,
                  "analytics": {"bin_s": 60, "track_end_s": 2.0, "stitch_s": 4.0,
                                "failsafe_after_s": 0.0}}
    cfg = config.from_dict(raw)
    t0 = 1_800_000_000.0  # UTC s, a multiple of 60: the bin [t0, t0 + 60)
    head = _path(1, 2.0, -38.0, 0.0, 10.0, t0 + 5.0, t0 + 7.6)   # S entry .. y = -12, lost
    tail = _path(2, 2.0, 14.0, 0.0, 10.0, t0 + 10.2, t0 + 12.6)  # N exit, a new id
    batches = []
    for k, (t, vs) in enumerate(merge(head, tail)):
        objs = [TrackObject(track_id=v.id, lat=0.0, lon=0.0, x_m=v.x, y_m=v.y,
                            speed_mps=v.speed_mps, heading_deg=v.heading_deg, length_m=4.5,
                            width_m=1.8, stopped=False, age_s=0.0, pos_sigma_m=0.3,
                            bbox_px=[0, 0, 1, 1]) for v in vs]
        batches.append(TrackBatch(site="t", seq=k, capture_ns=int(round(t * 1e9)),
                                  publish_ns=int(round(t * 1e9)), objects=objs))
    port = free_port()
    with zenoh.open(zconf("peer", listen=[f"tcp/127.0.0.1:{port}"])) as pub_s, \
            zenoh.open(zconf("peer", connect=[f"tcp/127.0.0.1:{port}"])) as sub_s:
        rec = Recorder(sub_s, "t")
        live = LiveAnalytics(cfg, Metrics(), str(tmp_path / "state"))
        live.start(pub_s)
        time.sleep(0.5)  # the subscriber's declaration reaches the publisher
        for b in batches:
            live.on_batch(b)
        # counted as soon as the tail ended (track_end_s later), before its bin closes
        live.tick(t0 + 12.6 + 2.1)
        assert live.engine.counter.current().movements == {"S->N": {"light": 1}}
        for now in (t0 + 30.0, t0 + 63.0, t0 + 125.0):
            live.tick(now)
        assert wait_for(lambda: len(rec.bins) >= 2, 10), rec.bins
        live.close()
    first = [b for b in rec.bins if b.start_ns == int(t0 * 1e9)]
    assert len(first) == 1 and first[0].movements == {"S->N": {"light": 1}}, rec.bins
    assert all(not b.movements for b in rec.bins if b.start_ns != int(t0 * 1e9)), rec.bins
    # the recorded batches through `rspu counts` (the same engine): the same bin
    (tmp_path / "rec.jsonl").write_bytes(b"".join(to_json(b) + b"\n" for b in batches))
    (tmp_path / "site.toml").write_text(config.dumps_toml(raw))
    r = subprocess.run([sys.executable, "-m", "rspu", "counts", "--config",
                        str(tmp_path / "site.toml"), "--tracks", str(tmp_path / "rec.jsonl"),
                        "--json", str(tmp_path / "c.json")], capture_output=True, text=True,
                       cwd=REPO)
    assert r.returncode == 0, r.stderr
    off = json.loads((tmp_path / "c.json").read_text())["bins"]
    assert [b["movements"] for b in off if b["movements"]] == [{"S->N": {"light": 1}}], off
