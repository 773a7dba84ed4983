"""A real ``rspu run`` subprocess for tests: its config, start and stop, the metrics scrape, and an
independent Zenoh subscriber (plain zenoh API) that watches what it publishes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import msgspec
import numpy as np
import zenoh

from rspu import config
from rspu.messages import from_msgpack

REPO = Path(__file__).resolve().parents[2]


def write_config(d: Path, video: Path, size: int, *, zenoh_sec: dict, metrics: str,
                 source: dict | None = None, worker: dict | None = None, site: str = "t1",
                 extra: dict | None = None) -> Path:
    """``d/site.toml``: a square camera of ``size`` px playing ``video``, the given Zenoh and
    metrics settings, ``extra`` sections merged in."""
    raw = msgspec.to_builtins(config.Config())
    s = size / 960
    raw["site"]["id"] = site
    raw["camera"].update(width=size, height=size,
                         K=[[310.0 * s, 0.0, (size - 1) / 2], [0.0, 310.0 * s, (size - 1) / 2],
                            [0.0, 0.0, 1.0]])
    raw["source"].update({"url": str(video), "realtime": True, **(source or {})})
    raw["zenoh"].update(multicast_scouting=False, **zenoh_sec)
    raw["metrics"]["listen"] = metrics
    raw["worker"].update(worker or {})
    raw["background"]["save_path"] = str(d / "bg.png")
    for sec, vals in (extra or {}).items():
        raw[sec].update(vals)
    cfg = config.from_dict(raw)
    p = d / "site.toml"
    p.write_text(config.to_toml(cfg))
    return p


def start_daemon(cfg_path: Path, log_path: Path, *extra: str) -> subprocess.Popen:
    """``rspu run --config cfg_path`` as a subprocess, stdout and stderr into ``log_path``."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "rspu", "run", "--config", str(cfg_path), *extra],
                            stdout=open(log_path, "wb"), stderr=subprocess.STDOUT, env=env, cwd=REPO)


def scrape(port: int) -> dict[str, float]:
    """The /metrics endpoint as {sample line name with labels: value}."""
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=2).read().decode()
    out = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            k, _, v = line.rpartition(" ")
            out[k] = float(v)
    return out


class Watcher:
    """An independent subscriber (plain zenoh API): batches, receive times, liveliness events."""

    def __init__(self, session: zenoh.Session, site: str) -> None:
        self.samples: list[tuple[int, bytes]] = []
        self.alive: list[bool] = []
        self.s = session
        self.site = site
        self.sub = session.declare_subscriber(f"rspu/{site}/tracks",
                                              lambda s: self.samples.append((time.time_ns(), s.payload.to_bytes())))
        self.live = session.liveliness().declare_subscriber(
            f"rspu/{site}/alive", lambda s: self.alive.append(s.kind == zenoh.SampleKind.PUT),
            history=True)

    def batches(self):
        return [(t, from_msgpack(p)) for t, p in list(self.samples)]

    def get(self, what: str) -> bytes | None:
        for r in self.s.get(f"rspu/{self.site}/{what}", timeout=2.0):
            if r.ok is not None:
                return r.ok.payload.to_bytes()
        return None

    def status(self) -> dict | None:
        b = self.get("status")
        return json.loads(b) if b else None


def stop_daemon(proc: subprocess.Popen, timeout: float = 5.0) -> float:
    """SIGTERM and wait; the seconds it took to exit."""
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=timeout)
    return time.monotonic() - t0


def shm_segments(pid: int) -> list[str]:
    """The frame-ring segments of daemon ``pid`` still in /dev/shm."""
    return [n for n in os.listdir("/dev/shm") if n.startswith(f"rspu-{pid}-")]


def latency_summary(batches) -> tuple[float, float, int]:
    """p50, p99 (ms) of receive - capture over ``Watcher.batches()``, and their number."""
    lat = np.array([(t - b.capture_ns) / 1e6 for t, b in batches])
    return float(np.percentile(lat, 50)), float(np.percentile(lat, 99)), len(lat)
