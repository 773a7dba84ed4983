"""``rspu latency``: measure the live service end to end, as a vehicle sees it.

Starts ``rspu run`` as a child process on a video played in real time (looped), with an
independent subscriber written against the plain Zenoh API (not rspu's echo), and reports the
capture -> receive latency percentiles, frames lost or skipped, the worker's per-stage means
and whether the exporter's latency histogram agrees with what the subscriber saw. Without a
video it uses the simulated scene ``rspu bench`` caches (a 960x960 intersection at 10 FPS).
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import msgspec
import numpy as np

from .. import config as config_mod
from ..sim import cache
from ..io.argtypes import clip_seconds, non_negative_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("video", nargs="?", help="video file (default: a cached simulated scene)")
    p.add_argument("--config", help="site config (default: the scene's site.toml)")
    from ..sim.presets import CHOICES

    p.add_argument("--preset", default="default", choices=CHOICES,
                   help="simulated scene when no video is given")
    p.add_argument("--seconds", type=clip_seconds, default=30.0, help="how long to measure")
    p.add_argument("--skip", type=non_negative_int, default=0,
                   help="ignore batches with seq below this (default: bootstrap + 10 frames)")
    p.add_argument("--detector", choices=("contour", "learned"), default=None,
                   help="override [detection] method (contour: background model + silhouettes; "
                        "learned: the footprint network)")
    p.add_argument("--viewers", type=non_negative_int, default=0, metavar="N",
                   help="N live-view page clients (MJPEG stream + batches WebSocket + health) "
                        "watch the daemon while it is measured")
    p.add_argument("--json", metavar="FILE", help="write the numbers here")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _zconf(listen: list[str]):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("peer"))
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", "false")  # no /dev/shm/*.zenoh left
    return c


def _scrape(port: int) -> dict[str, float]:
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=3).read().decode()
    out: dict[str, float] = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            k, _, v = line.rpartition(" ")
            out[k] = float(v)
    return out


def measure(video: Path, cfg: config_mod.Config, seconds: float, skip: int, workdir: Path,
            viewers: int = 0) -> dict:
    """Run the daemon on ``video`` for ``seconds`` and return the subscriber's numbers."""
    import zenoh

    from ..io.progress import Progress
    from ..messages import TrackBatch

    from ..service.view.load import Viewers

    zp, sp, mp, vp = _free_port(), _free_port(), _free_port(), _free_port()
    run = config_mod.with_overrides(cfg, {
        "source": {"url": str(video), "realtime": True, "loop": True},
        # the subscriber listens, the daemon connects to it: nothing is published before the
        # subscriber's interest is known
        "zenoh": {"mode": "peer", "listen": [f"tcp/127.0.0.1:{zp}"],
                  "connect": [f"tcp/127.0.0.1:{sp}"], "multicast_scouting": False,
                  "config_file": ""},
        "metrics": {"listen": f"127.0.0.1:{mp}"},
        "view": {"enabled": True, "listen": f"127.0.0.1:{vp}", "token": "",
                 "tls_certificate": "", "tls_private_key": "", "tls_client_ca": ""},
        "background": {"save_path": ""},
        "output": {"preview_path": ""},
    })
    run_cfg = workdir / "latency-site.toml"
    run_cfg.write_text(config_mod.to_toml(run))
    got: list[tuple[int, bytes]] = []
    dec = msgspec.msgpack.Decoder(TrackBatch)
    log_path = workdir / "latency-daemon.log"
    with zenoh.open(_zconf([f"tcp/127.0.0.1:{sp}"])) as s:
        s.declare_subscriber(f"rspu/{cfg.site.id}/tracks",
                             lambda x: got.append((time.time_ns(), x.payload.to_bytes())))
        with open(log_path, "wb") as log:
            proc = subprocess.Popen([sys.executable, "-m", "rspu", "run", "--config", str(run_cfg)],
                                    stdout=log, stderr=subprocess.STDOUT)
        try:
            t_end = time.monotonic() + 60.0
            while not got and time.monotonic() < t_end and proc.poll() is None:
                time.sleep(0.1)
            if not got:
                raise SystemExit(f"rspu latency: no batch arrived; daemon log: {log_path}")
            watchers = Viewers(f"http://127.0.0.1:{vp}", viewers).start()
            prog = Progress(int(seconds * cfg.source.fps), "latency")
            t0, n0 = time.monotonic(), len(got)
            while time.monotonic() - t0 < seconds and proc.poll() is None:
                time.sleep(0.5)
                prog.update(len(got) - n0 - prog.n)
            prog.close()
            metrics = _scrape(mp)
            watchers.stop()
            scraped_ns = time.time_ns()
            time.sleep(0.5)  # batches published before the scrape are still on their way
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
    batches = [(t, dec.decode(p)) for t, p in list(got)]
    # batches published before the scrape returned; the exporter counts a batch just after
    # handing it to Zenoh, so one caught in between is received but not yet counted (not lost)
    n_recv = sum(1 for _, b in batches if b.publish_ns <= scraped_ns)
    seqs = [b.seq for _, b in batches]
    steady = [(t, b) for t, b in batches if b.seq >= skip]
    if not steady:
        raise SystemExit("rspu latency: no batch after the bootstrap; measure longer")
    lat = np.array([(t - b.capture_ns) / 1e6 for t, b in steady])
    n_pub = metrics.get("rspu_frame_latency_seconds_count", 0.0)
    stages = {k.split('"')[1]: metrics[k] / max(metrics[k.replace("_sum", "_count")], 1) * 1e3
              for k in metrics if k.startswith("rspu_stage_seconds_sum")}
    return {
        "video": str(video), "width": cfg.camera.width, "height": cfg.camera.height,
        "fps": cfg.source.fps, "batches": len(batches), "steady_batches": len(steady),
        "seq_gaps": sum(1 for a, b in zip(seqs, seqs[1:]) if b != a + 1),
        "published": n_pub, "lost": max(0.0, n_pub - n_recv),
        "dropped": metrics.get('rspu_frames_total{outcome="dropped"}', 0.0),
        "latency_ms": {"p50": float(np.percentile(lat, 50)), "p90": float(np.percentile(lat, 90)),
                       "p99": float(np.percentile(lat, 99)), "max": float(lat.max()),
                       "mean": float(lat.mean())},
        "exporter_mean_ms": metrics.get("rspu_frame_latency_seconds_sum", 0.0) / max(n_pub, 1) * 1e3,
        "subscriber_mean_all_ms": float(np.mean([(t - b.capture_ns) / 1e6 for t, b in batches])),
        "stage_mean_ms": stages,
        # side outputs published from their own threads (0 when off)
        "side_messages": {"cpm": metrics.get("rspu_cpm_messages_total", 0.0),
                          "ros2": metrics.get("rspu_ros2_messages_total", 0.0)},
        "viewers": viewers, "viewer_frames": watchers.frames, "viewer_batches": watchers.batches,
        "viewer_errors": watchers.errors[:5],
        "view_frames_encoded": metrics.get("rspu_view_frames_encoded_total", 0.0),
        "view_encode_mean_ms": metrics.get("rspu_view_encode_seconds_sum", 0.0)
        / max(metrics.get("rspu_view_encode_seconds_count", 0.0), 1) * 1e3,
    }


def main(args: argparse.Namespace) -> int:
    if args.video:
        video = Path(args.video)
        if not args.config:
            print("rspu latency: --config is required with a video", file=sys.stderr)
            return 2
        cfg_path = Path(args.config)
    else:
        scene = cache.scene(args.preset, 60.0, 1)
        video, cfg_path = scene / "video.mp4", Path(args.config or scene / "site.toml")
    if not video.exists():
        print(f"rspu latency: {video}: no such file", file=sys.stderr)
        return 2
    cfg = config_mod.load(cfg_path)
    if args.detector:
        cfg = config_mod.with_overrides(cfg, {"detection": {"method": args.detector}})
    from ..io.outputs import OutputPlan

    OutputPlan().read(video, "VIDEO").read(cfg_path, "--config").write(args.json, "--json").check()
    skip = args.skip or (cfg.background.bootstrap_frames + 10)
    with tempfile.TemporaryDirectory(prefix="rspu-latency-") as tmp:
        r = measure(video, cfg, args.seconds, skip, Path(tmp), args.viewers)
    L = r["latency_ms"]
    print(f"{r['width']}x{r['height']} at {r['fps']:g} FPS, {r['steady_batches']} batches after "
          f"frame {skip}: capture->receive p50 {L['p50']:.1f} ms, p90 {L['p90']:.1f} ms, "
          f"p99 {L['p99']:.1f} ms, max {L['max']:.1f} ms")
    print(f"published {r['published']:.0f} (at the scrape), received {r['published'] - r['lost']:.0f} of them (lost {r['lost']:.0f}), "
          f"skipped by the newest-frame policy {r['dropped']:.0f}, seq gaps {r['seq_gaps']}")
    print(f"mean latency all batches: exporter (capture->publish) {r['exporter_mean_ms']:.1f} ms, "
          f"subscriber (capture->receive) {r['subscriber_mean_all_ms']:.1f} ms")
    print("worker/daemon stage means (ms): " + ", ".join(f"{k} {v:.2f}" for k, v in
                                                          r["stage_mean_ms"].items()))
    side = {k: v for k, v in r["side_messages"].items() if v}
    if side:
        print("also published: " + ", ".join(f"{k} {v:.0f} messages" for k, v in side.items()))
    if args.viewers:
        print(f"{args.viewers} live-view viewers: video frames received {r['viewer_frames']}, "
              f"batches {r['viewer_batches']}; frames encoded {r['view_frames_encoded']:.0f} "
              f"(mean {r['view_encode_mean_ms']:.1f} ms each, on the view's thread)"
              + (f"; errors: {r['viewer_errors']}" if r["viewer_errors"] else ""))
    if args.json:
        from ..io.images import write_text_atomic

        write_text_atomic(args.json, json.dumps(r, indent=2))
    return 0
