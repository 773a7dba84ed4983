"""Two sites and one vehicle around a Zenoh router, each in its own network namespace.

    unit a (rspu run) --veth--+
    unit b (rspu run) --veth--+-- router (rspu router) --veth (tc netem)-- vehicle (rspu/**)

Real ``rspu run`` units on a tiny generated clip (160x160, looped at 10 FPS) in client mode,
a real ``rspu router``, a vehicle subscribing to ``rspu/**``. Checks: the vehicle receives both
sites by wildcard; 50 ms delay + 5 % loss on the vehicle link (each direction) leaves the units
unaffected and the vehicle's rate/latency are reported; a 10 s partition of the vehicle link
(netem loss 100 %) is survived and delivery resumes within 2 s of the link's return; a router
restart likewise. Skips only when namespaces cannot be created (not root / no iproute2).
Figures go to stdout (``-s``) and, with RSPU_RELIABILITY_JSON=path, into that file.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.helpers.daemon import write_config
from tests.helpers.net import wait_for
from tests.helpers.netns import Topology, can_create_namespaces
from tests.helpers.reliability import write_reliability
from tests.helpers.video import make_video

ROOT = Path(__file__).resolve().parent.parent
SIZE, FPS = 160, 10
ROUTER_DOWN_S = 6.0
RESULTS: dict[str, object] = {}

_reason = can_create_namespaces()
pytestmark = [pytest.mark.skipif(_reason is not None, reason=f"multi-host test: {_reason}"),
              pytest.mark.netns]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                PYTHONUNBUFFERED="1")


class Net:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.topo = Topology("router", ["a", "b", "veh"], impaired=("veh",))
        self.router_ip = {s: self.topo.addr[s][0] for s in ("a", "b", "veh")}
        self.router = None
        self.units = {}
        self.vehicle = None
        self.vfile = tmp / "vehicle.txt"

    def start_router(self) -> None:
        self.router = self.topo.popen(
            "router", [sys.executable, "-m", "rspu", "router", "--listen", "tcp/0.0.0.0:7447"],
            self.tmp / f"router-{time.monotonic_ns()}.log", env=_env(), cwd=str(ROOT))

    def start(self) -> None:
        self.start_router()
        video = make_video(self.tmp / "clip.mp4", SIZE, 4.0, FPS)
        for site in ("a", "b"):
            d = self.tmp / site
            d.mkdir()
            cfg = write_config(d, video, SIZE, site=f"site-{site}", metrics="127.0.0.1:9108",
                               zenoh_sec={"mode": "client", "listen": [],
                                          "connect": [f"tcp/{self.router_ip[site]}:7447"]},
                               source={"loop": True, "realtime": True})
            self.units[site] = self.topo.popen(
                site, [sys.executable, "-m", "rspu", "run", "--config", str(cfg)],
                d / "daemon.log", env=_env(), cwd=str(ROOT))
        self.vehicle = self.topo.popen(
            "veh", [sys.executable, str(ROOT / "tests" / "helpers" / "netns_vehicle.py"),
                    f"tcp/{self.router_ip['veh']}:7447", str(self.vfile)],
            self.tmp / "vehicle.log", env=_env(), cwd=str(ROOT))

    def received(self) -> list[tuple[int, str, int, int]]:
        if not self.vfile.exists():
            return []
        out = []
        for line in self.vfile.read_text().splitlines():
            p = line.split()
            if len(p) == 4:
                out.append((int(p[0]), p[1], int(p[2]), int(p[3])))
        return out

    def unit_metrics(self, site: str) -> dict[str, float]:
        r = self.topo.run(site, ["curl", "-s", "--max-time", "3", "http://127.0.0.1:9108/metrics"])
        out = {}
        for line in r.stdout.splitlines():
            if line and not line.startswith("#"):
                k, _, v = line.rpartition(" ")
                try:
                    out[k] = float(v)
                except ValueError:
                    pass
        return out

    def logs(self) -> str:
        parts = []
        for p in sorted(self.tmp.rglob("*.log")):
            parts.append(f"--- {p.name}\n" + p.read_text(errors="replace")[-3000:])
        return "\n".join(parts)


PROCESSED = 'rspu_frames_total{outcome="processed"}'


def _unit_sample(net: Net) -> dict[str, tuple[float, float, float, float]]:
    out = {}
    for s in ("a", "b"):
        m = net.unit_metrics(s)
        out[s] = (time.monotonic(), m.get(PROCESSED, 0.0), m.get("rspu_frame_latency_seconds_sum", 0.0),
                  m.get("rspu_frame_latency_seconds_count", 0.0))
    return out


def _unit_rates(s0, s1) -> dict[str, dict[str, float]]:
    out = {}
    for site in s0:
        t0, n0, l0, c0 = s0[site]
        t1, n1, l1, c1 = s1[site]
        out[site] = {"fps": (n1 - n0) / (t1 - t0),
                     "latency_ms": 1e3 * (l1 - l0) / (c1 - c0) if c1 > c0 else float("nan")}
    return out


def _vehicle_window(net: Net, t0_ns: int, t1_ns: int) -> dict[str, dict[str, float]]:
    rx = [r for r in net.received() if t0_ns <= r[0] < t1_ns]
    out = {}
    dur = (t1_ns - t0_ns) / 1e9
    for site in ("site-a", "site-b"):
        lat = np.array([(r[0] - r[3]) / 1e6 for r in rx if r[1] == site])
        out[site] = {"rate_hz": round(len(lat) / dur, 2),
                     "latency_p50_ms": round(float(np.percentile(lat, 50)), 1) if len(lat) else None,
                     "latency_p95_ms": round(float(np.percentile(lat, 95)), 1) if len(lat) else None,
                     "n": int(len(lat))}
    return out


def _first_fresh_after(net: Net, t_ns: int, site: str | None = None) -> float | None:
    """Seconds from t_ns to the first received batch captured after t_ns."""
    c = [r[0] for r in net.received() if r[3] >= t_ns and (site is None or r[1] == site)]
    return (min(c) - t_ns) / 1e9 if c else None


@pytest.fixture(scope="module")
def net(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("multihost")
    n = Net(tmp)
    try:
        n.start()
        ok = wait_for(lambda: {r[1] for r in n.received()} >= {"site-a", "site-b"}, 90, 0.25)
        assert ok, "vehicle never received both sites\n" + n.logs()
        yield n
    finally:
        n.topo.close()
        left = [ns for ns in n.topo.ns.values()
                if ns in os.popen("ip netns list").read()]
        print("\nmultihost figures:", json.dumps(RESULTS, indent=1))
        write_reliability("multihost", RESULTS, merge=False)
        assert not left, f"namespaces left behind: {left}"


def test_vehicle_receives_both_sites_by_wildcard(net):
    s0 = _unit_sample(net)
    t0 = time.time_ns()
    time.sleep(6.0)
    t1 = time.time_ns()
    s1 = _unit_sample(net)
    veh = _vehicle_window(net, t0, t1)
    units = _unit_rates(s0, s1)
    RESULTS["impairment"] = net.topo.impairment
    RESULTS["baseline"] = {"vehicle": veh, "units": units}
    for site in ("site-a", "site-b"):
        assert veh[site]["rate_hz"] >= 0.7 * FPS, (veh, units, net.logs())
    for u in units.values():
        assert u["fps"] >= 0.7 * FPS, (units, net.logs())


def test_impaired_vehicle_link_leaves_units_unaffected(net):
    base = RESULTS.get("baseline", {}).get("units")
    net.topo.netem("veh", "delay 50ms loss 5%")
    try:
        time.sleep(2.0)  # let the queue settle at the new delay
        s0 = _unit_sample(net)
        t0 = time.time_ns()
        time.sleep(10.0)
        t1 = time.time_ns()
        s1 = _unit_sample(net)
    finally:
        net.topo.netem("veh", None)
    veh = _vehicle_window(net, t0, t1)
    units = _unit_rates(s0, s1)
    RESULTS["impaired_50ms_5pct"] = {"vehicle": veh, "units": units}
    for site, u in units.items():
        assert u["fps"] >= 0.8 * FPS, units
        if base:
            assert u["fps"] >= 0.8 * base[site]["fps"], (units, base)
    for site in ("site-a", "site-b"):
        v = veh[site]
        # TCP under 5 % loss: reliable and in order, so the rate holds; latency is the delay plus
        # retransmissions (reported, bounded loosely)
        assert v["rate_hz"] >= 0.7 * FPS, veh
        assert 50 <= v["latency_p50_ms"] < 1000, veh


def test_vehicle_link_partition_10s_is_survived(net):
    net.topo.netem("veh", "loss 100%")
    t_cut = time.time_ns()
    s0 = _unit_sample(net)
    time.sleep(10.0)
    s1 = _unit_sample(net)
    net.topo.netem("veh", None)
    t_back = time.time_ns()
    ok = wait_for(lambda: all(_first_fresh_after(net, t_back, s) is not None
                                for s in ("site-a", "site-b")), 15, 0.05)
    units = _unit_rates(s0, s1)
    resume = {s: _first_fresh_after(net, t_back, s) for s in ("site-a", "site-b")}
    during = [r for r in net.received() if t_cut + 0.5e9 < r[0] < t_back - 0.2e9]
    RESULTS["partition_10s"] = {"resume_s": {k: None if v is None else round(v, 2)
                                             for k, v in resume.items()},
                                "units_during": units, "received_during_cut": len(during)}
    assert ok, (resume, net.logs())
    assert max(resume.values()) <= 2.0, resume
    for u in units.values():
        assert u["fps"] >= 0.8 * FPS, units  # the units did not notice
    for p in (*net.units.values(), net.router, net.vehicle):
        assert p.poll() is None


def test_router_restart_is_survived(net):
    Topology.stop(net.router, signal.SIGKILL)
    time.sleep(ROUTER_DOWN_S)  # longer than Zenoh's default 4 s reconnect backoff cap
    net.start_router()
    t_back = time.time_ns()
    ok = wait_for(lambda: all(_first_fresh_after(net, t_back, s) is not None
                                for s in ("site-a", "site-b")), 20, 0.05)
    resume = {s: _first_fresh_after(net, t_back, s) for s in ("site-a", "site-b")}
    RESULTS["router_restart"] = {"down_s": ROUTER_DOWN_S, "resume_s": {k: None if v is None else round(v, 2)
                                                             for k, v in resume.items()}}
    assert ok, (resume, net.logs())
    assert max(resume.values()) <= 2.0, resume
    for p in (*net.units.values(), net.vehicle):
        assert p.poll() is None  # units and vehicle rode it out
    s0 = _unit_sample(net)
    time.sleep(3.0)
    assert all(u["fps"] >= 0.7 * FPS for u in _unit_rates(s0, _unit_sample(net)).values())
