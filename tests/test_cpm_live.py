"""ETSI CPMs from a live ``rspu run``: a real daemon subprocess, an independent Zenoh subscriber
on loopback decoding ``rspu/<site>/cpm`` with pycrate's own compile of the ASN.1 (asn1tools where
pycrate is not installed), compared with the tracks batches of the same capture time."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest
import zenoh

from rspu.geometry.geo import LocalFrame
from rspu.messages import from_msgpack
from rspu.v2x.cpm import timestamp_its
from rspu.v2x.decode import decode
from rspu.v2x.publisher import ENCODING_NAME
from tests.helpers.daemon import REPO, scrape, start_daemon, stop_daemon, write_config
from tests.helpers.net import free_port, wait_for
from tests.helpers.video import make_video
from tests.helpers.zenoh_conf import zconf

SITE = "cpm1"


def _independent_decoder():
    """pycrate (own compile, see pycrate_cpm.py) -> plain dicts; asn1tools if it is missing."""
    try:
        from tests.helpers import pycrate_cpm

        pdu = pycrate_cpm.load().CPM_PDU_Descriptions.CollectivePerceptionMessage
    except ImportError:
        return "asn1tools", None

    def dec(data: bytes) -> dict:
        pdu.from_uper(data)
        v = pdu.get_val()
        assert pdu.to_uper() == data
        mc = v["payload"]["managementContainer"]
        objs = []
        for c in v["payload"]["cpmContainers"]:
            if c["containerData"][0] == "PerceivedObjectContainer":
                objs = c["containerData"][1]["perceivedObjects"]
        rp = mc["referencePosition"]
        return {"time": mc["referenceTime"], "lat": rp["latitude"] / 1e7,
                "lon": rp["longitude"] / 1e7, "station": v["header"]["stationId"],
                "objects": [(o["objectId"], o["position"]["xCoordinate"]["value"] / 100.0,
                             o["position"]["yCoordinate"]["value"] / 100.0) for o in objs]}
    return "pycrate", dec


@pytest.mark.service
def test_live_cpm_agrees_with_tracks(tmp_path: Path) -> None:
    zport, mport, sport = free_port(), free_port(), free_port()
    ep, sub_ep = f"tcp/127.0.0.1:{zport}", f"tcp/127.0.0.1:{sport}"
    secs = 8.0
    video = make_video(tmp_path / "v.mp4", 320, secs, stopping=True)
    cfg = write_config(tmp_path, video, 320, metrics=f"127.0.0.1:{mport}", site=SITE,
                       zenoh_sec={"mode": "peer", "listen": [ep], "connect": [sub_ep]},
                       extra={"background": {"bootstrap_frames": 5},
                              "v2x": {"cpm": True, "station_id": 77}})
    which, dec = _independent_decoder()
    tracks: list[tuple[int, bytes]] = []
    cpms: list[tuple[int, str, bytes]] = []
    proc = echo = None
    try:
        with zenoh.open(zconf("peer", listen=[sub_ep])) as sub:
            s1 = sub.declare_subscriber(f"rspu/{SITE}/tracks", lambda s: tracks.append(
                (time.time_ns(), s.payload.to_bytes())))
            s2 = sub.declare_subscriber(f"rspu/{SITE}/cpm", lambda s: cpms.append(
                (time.time_ns(), str(s.encoding), s.payload.to_bytes())))
            proc = start_daemon(cfg, tmp_path / "daemon.log")
            assert wait_for(lambda: len(tracks) > 0, 30), (tmp_path / "daemon.log").read_text()
            echo = subprocess.run(
                [sys.executable, "-m", "rspu", "echo", SITE, "--connect", ep, "--cpm", "--count",
                 "3"], capture_output=True, text=True, timeout=30, cwd=REPO)

            def accounted() -> float:
                m = scrape(mport)
                return sum(m.get(f'rspu_frames_total{{outcome="{o}"}}', 0)
                           for o in ("processed", "dropped", "failed"))
            assert wait_for(lambda: accounted() >= secs * 10, secs + 30)
            time.sleep(0.5)
            m = scrape(mport)
            assert stop_daemon(proc) < 3.0 and proc.returncode == 0
            s1.undeclare()
            s2.undeclare()
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()

    assert echo.returncode == 0, echo.stderr
    lines = [x for x in echo.stdout.splitlines() if x.startswith("cpm station 77")]
    assert len(lines) == 3, echo.stdout

    batches = [from_msgpack(p) for _, p in tracks]
    by_time = {timestamp_its(b.capture_ns): b for b in batches}
    assert cpms, "no CPM received"
    assert all(enc.startswith(ENCODING_NAME) for _, enc, _ in cpms)
    # every message decodes (asn1tools and the independent decoder), positions agree with the
    # tracks batch of the same capture time within 1 cm (offsets and WGS84 alike)
    frame = LocalFrame(33.97562, -117.32797, 300.0)
    worst_xy = worst_geo = 0.0
    seen: dict[int, list[float]] = defaultdict(list)
    n_obj = 0
    for _, _, data in cpms:
        d = decode(data, wgs84=True)
        assert d.station_id == 77
        ind = dec(data) if dec else {"time": d.reference_time, "objects": [
            (o.object_id, o.x_m, o.y_m) for o in d.objects]}
        assert ind["time"] == d.reference_time
        assert ind["objects"] == [(o.object_id, o.x_m, o.y_m) for o in d.objects]
        b = by_time.get(d.reference_time)
        assert b is not None, f"no tracks batch at referenceTime {d.reference_time}"
        tr = {t.track_id % 65536: t for t in b.objects}
        for o in d.objects:
            t = tr[o.object_id]
            worst_xy = max(worst_xy, abs(o.x_m - t.x_m), abs(o.y_m - t.y_m))
            e1, n1, _ = frame.to_enu(o.lat, o.lon)
            e2, n2, _ = frame.to_enu(t.lat, t.lon)
            worst_geo = max(worst_geo, math.hypot(e1 - e2, n1 - n2))
            seen[t.track_id].append(b.capture_ns / 1e9)
            n_obj += 1
    assert n_obj > 0 and worst_xy <= 0.01 and worst_geo <= 0.01, (worst_xy, worst_geo)

    # every vehicle tracked without a break is in a CPM at least once a second (frames the daemon
    # did not publish are excused: a gap may exceed 1 s by at most the tracks' own gap beyond 0.1 s)
    present: dict[int, list[float]] = defaultdict(list)
    for b in batches:
        for t in b.objects:
            present[t.track_id].append(b.capture_ns / 1e9)
    worst_gap, checked = 0.0, 0
    for tid, inc in seen.items():
        times = present[tid]
        for a, c in zip(inc, inc[1:]):
            span = [x for x in times if a <= x <= c]
            if len(span) < 2:
                continue
            hole = max(y - x for x, y in zip(span, span[1:]))
            worst_gap = max(worst_gap, c - a - max(hole - 0.1, 0.0))
            checked += 1
        # and nothing left out at the end: the last inclusion is within 1 s of its last batch
        last = max(times)
        assert last - inc[-1] <= 1.0 + 0.15, (tid, last, inc[-1])
    stopped = {t.track_id for b in batches for t in b.objects if t.stopped or t.speed_mps < 0.5}
    assert checked > 0 and worst_gap <= 1.0 + 0.02, worst_gap
    print(f"\nlive CPM: {len(cpms)} messages, {n_obj} objects, decoder {which}: worst offset "
          f"error {100 * worst_xy:.2f} cm, WGS84 {100 * worst_geo:.2f} cm; worst inclusion gap "
          f"{worst_gap:.2f} s over {checked} gaps ({len(stopped)} slow/stopped tracks)")
    assert m["rspu_cpm_messages_total"] == len(cpms)
    assert m["rspu_cpm_objects_total"] == n_obj
    assert m["rspu_cpm_bytes_total"] == sum(len(p) for _, _, p in cpms)
    assert m["rspu_cpm_dropped_total"] == 0


@pytest.mark.unit
def test_replay_writes_the_cpms_as_hex_lines(tmp_path: Path) -> None:
    from rspu import config
    from rspu.offline.replay import run_replay

    video = make_video(tmp_path / "v.mp4", 320, 4.0, stopping=True)
    cfg_path = write_config(tmp_path, video, 320, metrics="", zenoh_sec={"mode": "peer"},
                            extra={"background": {"bootstrap_frames": 5},
                                   "v2x": {"station_id": 9}})
    cfg = config.load(cfg_path)
    summary, _ = run_replay(cfg, str(video), str(tmp_path / "t.jsonl"), quiet=True,
                            cpm=str(tmp_path / "cpm.hex"))
    lines = (tmp_path / "cpm.hex").read_text().split()
    assert len(lines) == summary["cpm"]["messages"] > 0
    msgs = [decode(bytes.fromhex(x)) for x in lines]
    assert all(m.station_id == 9 for m in msgs)
    times = [m.reference_time for m in msgs]
    # the video's clock: events on the 100 ms frame grid, at least 100 ms apart, sensor info 1 Hz
    assert all((b - a) % 100 == 0 and b - a >= 100 for a, b in zip(times, times[1:]))
    sic = [m.reference_time for m in msgs if m.sensors]
    assert all(b - a >= 900 for a, b in zip(sic, sic[1:]))  # 1 s, or 0.9 s riding along
    assert sum(len(m.objects) for m in msgs) == summary["cpm"]["objects"] > 0
