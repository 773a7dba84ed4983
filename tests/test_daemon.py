"""End-to-end tests of ``rspu run``: a real daemon subprocess on a generated video, real Zenoh
sessions on loopback (explicit tcp endpoints, multicast off), metrics scraped over HTTP."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import zenoh

from rspu import config
from rspu.messages import from_msgpack
from tests.helpers.daemon import (
    REPO,
    Watcher,
    latency_summary,
    scrape,
    shm_segments,
    start_daemon,
    stop_daemon,
    write_config,
)
from tests.helpers.net import free_port, wait_for
from tests.helpers.rtsp import RtspServer, requires_rtsp
from tests.helpers.video import make_video
from tests.helpers.zenoh_conf import zconf

pytestmark = pytest.mark.service


# ----------------------------------------------------------------------------- tests
def test_client_mode_end_to_end(tmp_path: Path) -> None:
    """Daemon and subscriber as Zenoh clients of a router in this process: every frame arrives,
    get/status answer, liveliness comes and goes, metrics agree, SIGTERM exits 0 within 3 s."""
    zport, mport = free_port(), free_port()
    router_ep = f"tcp/127.0.0.1:{zport}"
    video = make_video(tmp_path / "v.mp4", 320, 5.0)
    cfg = write_config(tmp_path, video, 320, metrics=f"127.0.0.1:{mport}",
                       zenoh_sec={"mode": "client", "listen": [], "connect": [router_ep]},
                       extra={"output": {"preview_path": str(tmp_path / "preview.jpg")}})
    proc = start_daemon(cfg, tmp_path / "daemon.log", "--status-line")
    try:
        # the router is not up yet: the client-mode daemon keeps retrying instead of exiting
        assert wait_for(lambda: "retrying" in (tmp_path / "daemon.log").read_text(), 15)
        assert proc.poll() is None
        with zenoh.open(zconf("router", listen=[router_ep])) as router, \
                zenoh.open(zconf("client", connect=[router_ep])) as sub:
            w = Watcher(sub, "t1")
            assert wait_for(lambda: w.alive[-1:] == [True], 20), "liveliness token never appeared"
            # 5 s of video at 10 fps = 50 frames, then the daemon idles (end of file)
            def accounted() -> float:
                m = scrape(mport)
                return m['rspu_frames_total{outcome="processed"}'] + m['rspu_frames_total{outcome="dropped"}']
            assert wait_for(lambda: accounted() >= 50, 30), f"only {len(w.samples)} batches"
            time.sleep(0.3)
            batches = w.batches()
            seqs = [b.seq for _, b in batches]
            dropped = scrape(mport)['rspu_frames_total{outcome="dropped"}']
            # every frame is accounted for: published (and every published batch arrives) or
            # dropped by the live policy (the newest frame wins while the worker is busy) and
            # counted. How many a busy machine drops is a speed question (`rspu latency`,
            # benchmarks), not this test's: it flaked here on a loaded box (5 of 50 dropped).
            assert len(seqs) + dropped == 50, (seqs, dropped)
            assert seqs == sorted(set(seqs)) and seqs[-1] == 49, seqs
            if dropped == 0:
                assert seqs == list(range(50)), f"seq not contiguous: {seqs}"
            assert all(b.site == "t1" and b.publish_ns >= b.capture_ns > 0 for _, b in batches)
            p50, p99, n = latency_summary(batches)
            print(f"\nclient mode 320x320: capture->receive latency p50 {p50:.1f} ms p99 {p99:.1f} ms (n={n})")

            latest = w.get("tracks")
            assert latest is not None and from_msgpack(latest).seq == 49
            st = w.status()
            assert st is not None
            assert st["frames"]["processed"] == len(batches) and st["frames"]["failed"] == 0
            assert st["source"]["state"] == "eof" and st["worker"]["restarts"] == 0
            assert st["version"] and st["latency_ms"]["p50"] is not None
            assert st["healthy"] is False and st["problems"] == ["source eof"]

            m = scrape(mport)
            n = len(batches)
            assert m['rspu_frames_total{outcome="processed"}'] == n
            assert m["rspu_frame_latency_seconds_count"] == n
            assert m['rspu_frame_latency_seconds_bucket{le="0.09"}'] <= n
            assert m['rspu_stage_seconds_count{stage="background"}'] == n
            assert m['rspu_stage_seconds_count{stage="publish"}'] == n
            assert m['rspu_stage_seconds_count{stage="read"}'] == 50
            assert m["rspu_worker_restarts_total"] == 0
            assert m['rspu_build_info{version="0.1.0"}'] == 1
            assert "rspu_budget_overruns_total" in m and "rspu_tracks_active" in m
            assert "rspu_source_up" in m and "rspu_source_stalls_total" in m

            dt = stop_daemon(proc)
            assert proc.returncode == 0, (tmp_path / "daemon.log").read_text()
            assert dt < 3.0, f"shutdown took {dt:.2f} s"
            print(f"shutdown {dt:.2f} s")
            assert wait_for(lambda: w.alive[-1:] == [False], 3), "liveliness token not withdrawn"
            assert shm_segments(proc.pid) == []
            assert (tmp_path / "bg.png").exists()  # saved on shutdown
            assert cv2.imread(str(tmp_path / "preview.jpg")).shape == (320, 320, 3)
            log = (tmp_path / "daemon.log").read_text()
            assert re.search(r"^\[rspu t1\] fps +[\d.]+ \| latency p50 [\d.]+ ms p99 [\d.]+ ms \| tracks",
                             log, re.M), log
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_peer_mode_960_latency_and_echo(tmp_path: Path, detector: str) -> None:
    """960x960 at 10 FPS in real time, an independent subscriber in peer mode on the daemon's
    listen endpoint measures capture->receive latency. `rspu echo` runs alongside: --count exits
    0 after N batches; a free-running --json echo sees the publisher go and exits 0 on SIGTERM."""
    zport, mport = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    secs = float(os.environ.get("RSPU_LATENCY_SECS", "5"))  # longer runs for a report
    n_frames = int(secs * 10)
    video = make_video(tmp_path / "v.mp4", 960, secs)
    sub_ep = f"tcp/127.0.0.1:{free_port()}"
    # the subscriber listens first and the daemon connects to it: its interest is known when the
    # daemon's first batch goes out (a late joiner would miss what was published before it)
    cfg = write_config(tmp_path, video, 960, metrics=f"127.0.0.1:{mport}", site="big",
                       zenoh_sec={"mode": "peer", "listen": [ep], "connect": [sub_ep]},
                       extra={"background": {"bootstrap_frames": 5},
                              "detection": {"method": detector}})
    echo_out, echo_err = tmp_path / "echo.out", tmp_path / "echo.err"
    free_echo = None
    proc = None
    try:
        with zenoh.open(zconf("peer", listen=[sub_ep])) as sub:
            w = Watcher(sub, "big")
            proc = start_daemon(cfg, tmp_path / "daemon.log")
            assert wait_for(lambda: w.alive[-1:] == [True], 20), (tmp_path / "daemon.log").read_text()
            free_echo = subprocess.Popen(
                [sys.executable, "-m", "rspu", "echo", "big", "--connect", ep, "--json"],
                stdout=open(echo_out, "w"), stderr=open(echo_err, "w"), cwd=REPO)
            echo = subprocess.run(
                [sys.executable, "-m", "rspu", "echo", "big", "--connect", ep, "--count", "5"],
                capture_output=True, text=True, timeout=20, cwd=REPO)
            assert echo.returncode == 0, echo.stderr
            assert len(re.findall(r"^seq +\d+ +objects +\d+ +latency +[\d.]+ ms", echo.stdout, re.M)) == 5
            assert "publisher alive" in echo.stderr

            def settled() -> bool:
                m = scrape(mport)
                return sum(m.get(f'rspu_frames_total{{outcome="{o}"}}', 0)
                           for o in ("processed", "dropped", "failed")) >= n_frames
            assert wait_for(settled, secs + 25)
            time.sleep(0.3)
            batches = w.batches()
            m = scrape(mport)
            # every processed frame's batch arrives (allowing for a batch or two that can race
            # the peer handshake on a loaded machine)
            assert 0 <= m['rspu_frames_total{outcome="processed"}'] - len(batches) <= 2
            seqs = [b.seq for _, b in batches]
            assert seqs == sorted(set(seqs))  # newest-first policy: gaps allowed, never reordered
            p50, p99, n = latency_summary(batches)
            steady = [(t, b) for t, b in batches if b.seq >= 8]  # after the 5-frame bootstrap
            s50, s99, sn = latency_summary(steady)
            dropped = m['rspu_frames_total{outcome="dropped"}']
            print(f"\npeer mode 960x960 10 FPS: capture->receive latency p50 {p50:.1f} ms "
                  f"p99 {p99:.1f} ms (n={n}, dropped {dropped:.0f}); after bootstrap p50 {s50:.1f} "
                  f"ms p99 {s99:.1f} ms (n={sn})")
            stages = {k.split('"')[1]: m[k] / max(m[k.replace("_sum", "_count")], 1) * 1e3
                      for k in m if k.startswith("rspu_stage_seconds_sum")}
            print("mean ms per stage: " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
            assert n >= n_frames // 2 and p50 < 500.0  # sanity only: 2 shared cores make timing noisy
            # the exporter's latency histogram agrees with what the subscriber saw: same batches,
            # and capture->publish is capture->receive minus a loopback hop
            assert m["rspu_frame_latency_seconds_count"] == m['rspu_frames_total{outcome="processed"}']
            pub_mean = m["rspu_frame_latency_seconds_sum"] / m["rspu_frame_latency_seconds_count"] * 1e3
            sub_mean = float(np.mean([(t - b.capture_ns) / 1e6 for t, b in batches]))
            print(f"mean latency: exporter (capture->publish) {pub_mean:.1f} ms, subscriber "
                  f"(capture->receive) {sub_mean:.1f} ms")
            assert -0.5 <= sub_mean - pub_mean < 10.0
            json_lines = [json.loads(x) for x in echo_out.read_text().splitlines() if x.strip()]
            assert json_lines and {"seq", "objects", "capture_ns", "latency_ms"} <= set(json_lines[0])

            dt = stop_daemon(proc)
            assert proc.returncode == 0 and dt < 3.0
            assert wait_for(lambda: w.alive[-1:] == [False], 3)
            assert wait_for(lambda: "publisher gone" in echo_err.read_text(), 5), echo_err.read_text()
            free_echo.send_signal(signal.SIGTERM)
            assert free_echo.wait(5) == 0
    finally:
        for p in (proc, free_echo):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()


def test_worker_crash_and_hang_are_restarted(tmp_path: Path) -> None:
    """SIGKILL the worker: restarted, publishing resumes, restarts_total == 1. Then SIGSTOP the new
    one: detected as hung, the budget (1) is spent -> unhealthy but alive, slow retry recovers."""
    zport, mport = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    video = make_video(tmp_path / "v.mp4", 320, 3.0)
    cfg = write_config(tmp_path, video, 320, metrics=f"127.0.0.1:{mport}", site="crash",
                       source={"loop": True},
                       worker={"hang_timeout_s": 1.0, "restart_budget": 1, "slow_retry_s": 2.0,
                               "background_save_s": 1.0},
                       zenoh_sec={"mode": "peer", "listen": [ep], "connect": []},
                       extra={"background": {"bootstrap_frames": 5}})
    proc = start_daemon(cfg, tmp_path / "daemon.log")

    def worker() -> dict:
        return (w.status() or {}).get("worker", {})

    try:
        with zenoh.open(zconf("peer", connect=[ep])) as sub:
            w = Watcher(sub, "crash")
            assert wait_for(lambda: len(w.samples) >= 10, 25), (tmp_path / "daemon.log").read_text()
            pid = worker()["pid"]
            assert pid and pid != proc.pid
            # a slow worker (paused 0.5 s, under the hang timeout): pipeline behind, frames dropped
            os.kill(pid, signal.SIGSTOP)
            time.sleep(0.5)
            os.kill(pid, signal.SIGCONT)
            assert wait_for(lambda: scrape(mport)['rspu_frames_total{outcome="dropped"}'] >= 2, 5)
            assert scrape(mport)["rspu_source_stalls_total"] == 0  # the camera was fine
            assert wait_for(lambda: "pipeline behind" in (tmp_path / "daemon.log").read_text(), 5)
            os.kill(pid, signal.SIGKILL)
            n_at_kill = len(w.samples)
            assert wait_for(lambda: worker().get("state") == "ready" and worker()["pid"] != pid, 25)
            assert wait_for(lambda: len(w.samples) >= n_at_kill + 10, 10)
            m = scrape(mport)
            assert m["rspu_worker_restarts_total"] == 1
            assert m['rspu_frames_total{outcome="processed"}'] >= n_at_kill + 10
            assert m["rspu_worker_healthy"] == 1

            pid2 = worker()["pid"]
            assert wait_for(lambda: (tmp_path / "bg.png").exists(), 5)  # periodic save
            os.kill(pid2, signal.SIGSTOP)  # hung, not dead
            assert wait_for(lambda: worker().get("state") == "unhealthy", 10), worker()
            assert scrape(mport)["rspu_worker_healthy"] == 0
            assert proc.poll() is None
            assert wait_for(lambda: worker().get("state") == "ready" and worker()["pid"] != pid2, 25)
            n = len(w.samples)
            assert wait_for(lambda: len(w.samples) >= n + 5, 10)
            assert scrape(mport)["rspu_worker_restarts_total"] == 2
            log = (tmp_path / "daemon.log").read_text()
            assert "restarting the worker" in log and "hung" in log and "budget spent" in log
            assert "background restored" in log  # the third worker started from the saved image
            dt = stop_daemon(proc)
            assert proc.returncode == 0 and dt < 3.0
            assert shm_segments(proc.pid) == []
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_metrics_port_in_use_exits_2(tmp_path: Path) -> None:
    video = make_video(tmp_path / "v.mp4", 64, 0.5)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        cfg = write_config(tmp_path, video, 64, metrics=f"127.0.0.1:{port}",
                           zenoh_sec={"listen": [f"tcp/127.0.0.1:{free_port()}"]})
        r = subprocess.run([sys.executable, "-m", "rspu", "run", "--config", str(cfg)],
                           capture_output=True, text=True, timeout=20, cwd=REPO)
    assert r.returncode == 2, r.stderr
    assert f"127.0.0.1:{port}" in r.stderr and "cannot bind" in r.stderr


def test_bad_config_exits_2(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text('[worker]\nring_slots = 1\n[source]\nurl = "x.mp4"\n')
    r = subprocess.run([sys.executable, "-m", "rspu", "run", "--config", str(p)],
                       capture_output=True, text=True, timeout=20, cwd=REPO)
    assert r.returncode == 2
    assert "worker.ring_slots" in r.stderr
    p.write_text('[zenoh]\nmdoe = "peer"\n')
    r = subprocess.run([sys.executable, "-m", "rspu", "run", "--config", str(p)],
                       capture_output=True, text=True, timeout=20, cwd=REPO)
    assert r.returncode == 2 and "zenoh.mdoe" in r.stderr


def test_missing_video_exits_2(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, tmp_path / "nope.mp4", 64, metrics="",
                       zenoh_sec={"listen": [f"tcp/127.0.0.1:{free_port()}"]})
    r = subprocess.run([sys.executable, "-m", "rspu", "run", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=20, cwd=REPO)
    assert r.returncode == 2 and "source.url" in r.stderr


def test_unreachable_camera_is_retried_and_credentials_never_logged(tmp_path: Path) -> None:
    """An RTSP camera that is not there at start: the service comes up, says so in status, keeps
    retrying, and neither logs nor status ever show the password. JSON logs parse."""
    zport = free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    url = f"rtsp://admin:s3cretPW@127.0.0.1:{free_port()}/cam?token=t0ken"
    cfg = write_config(tmp_path, Path("unused.mp4"), 64, metrics="", site="cam",
                       source={"url": url, "reconnect_min_s": 0.2, "reconnect_max_s": 0.5,
                               "open_timeout_s": 0.5},
                       zenoh_sec={"mode": "peer", "listen": [ep], "connect": []},
                       extra={"log": {"format": "json"}})
    proc = start_daemon(cfg, tmp_path / "daemon.log")
    try:
        with zenoh.open(zconf("peer", connect=[ep])) as sub:
            w = Watcher(sub, "cam")
            assert wait_for(lambda: (w.status() or {}).get("worker", {}).get("state") == "ready", 25), \
                (tmp_path / "daemon.log").read_text()
            time.sleep(1.5)  # a few reconnect attempts
            st = w.status()
            assert st["source"]["state"] != "up" and not st["healthy"]
            assert "refused the connection" in st["source"]["problem"], st
            assert "s3cretPW" not in json.dumps(st) and "t0ken" not in json.dumps(st)
            assert "127.0.0.1" in st["source"]["url"]
            assert proc.poll() is None
            dt = stop_daemon(proc)
            assert proc.returncode == 0 and dt < 3.0, dt
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    log = (tmp_path / "daemon.log").read_text()
    assert "s3cretPW" not in log and "t0ken" not in log
    recs = [json.loads(ln) for ln in log.splitlines() if ln.startswith("{")]
    assert recs and all({"ts", "level", "logger", "msg"} <= set(r) for r in recs)
    assert any(r["logger"] == "rspu.daemon" and "stopped in" in r["msg"] for r in recs)
    # a camera that is down: one WARNING naming the reason (attempts are DEBUG, summary every 60 s)
    assert sum(r["logger"] == "rspu.source" and "refused the connection" in r["msg"]
               for r in recs) == 1
    assert not (tmp_path / "bg.png").exists()  # nothing seen: no background worth saving


def test_source_events_feed_metrics() -> None:
    """Camera-side events (stall, reconnect) land in the source metrics, not in frame drops."""
    from rspu.service.daemon import Daemon

    d = Daemon(config.Config())
    d.health.on_source_event("connected", {"fps": 10.0})
    assert d.metrics.source_up._value.get() == 1
    d.health.on_source_event("stalled", {"age_s": 1.6, "url": "rtsp://u:pw@cam/x"})
    d.health.on_source_event("reconnecting", {"attempt": 1})
    assert d.metrics.source_stalls._value.get() == 1
    assert d.metrics.source_up._value.get() == 0
    assert d.metrics.frames.labels(outcome="dropped")._value.get() == 0
    d.supervisor.cleanup()


@requires_rtsp
def test_rtsp_camera_late_then_stalled_then_back(tmp_path: Path) -> None:
    """A real RTSP camera (GStreamer): not up when the service starts (retried, not fatal), then
    streaming, then frozen (SIGSTOP: *camera stalled*, counted in rspu_source_stalls_total, not
    as dropped frames), then back (publishing resumes). The password never shows."""
    zport, mport, cport = free_port(), free_port(), free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    srv = RtspServer(cport, width=320, height=320, fps=10, user="op", password="pw5ecret")
    cfg = write_config(tmp_path, Path("unused.mp4"), 320, metrics=f"127.0.0.1:{mport}", site="rtsp",
                       source={"url": srv.url, "reconnect_min_s": 0.2, "reconnect_max_s": 1.0,
                               "stall_timeout_s": 1.0, "open_timeout_s": 2.0},
                       zenoh_sec={"mode": "peer", "listen": [ep], "connect": []})
    proc = start_daemon(cfg, tmp_path / "daemon.log")
    log = lambda: (tmp_path / "daemon.log").read_text()  # noqa: E731
    try:
        with zenoh.open(zconf("peer", connect=[ep])) as sub:
            w = Watcher(sub, "rtsp")
            assert wait_for(lambda: "refused the connection" in log(), 25), log()  # not up yet
            srv.start()
            assert wait_for(lambda: len(w.samples) >= 10, 20), log()
            m0 = scrape(mport)
            assert m0["rspu_source_up"] == 1
            srv.freeze()
            assert wait_for(lambda: scrape(mport)["rspu_source_stalls_total"] >= 1, 5), log()
            m = scrape(mport)
            assert m["rspu_source_up"] == 0
            # the camera stalled, not us: no frames dropped for "pipeline behind" meanwhile
            assert m['rspu_frames_total{outcome="dropped"}'] <= m0['rspu_frames_total{outcome="dropped"}'] + 1
            assert "camera stalled" in log()
            n = len(w.samples)
            srv.thaw()
            assert wait_for(lambda: len(w.samples) >= n + 10, 20), log()
            st = w.status()
            assert st["source"]["state"] == "up" and st["healthy"] is True, st
            dt = stop_daemon(proc)
            assert proc.returncode == 0 and dt < 3.0, dt
            print(f"\nRTSP daemon: shutdown {dt:.2f} s, reconnects "
                  f"{m['rspu_source_reconnects_total']:.0f}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        srv.kill()
    assert "pw5ecret" not in log()


def test_realtime_false_processes_every_frame(tmp_path: Path) -> None:
    """source.realtime=false: back-pressure instead of drops, every frame published in order."""
    zport = free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    video = make_video(tmp_path / "v.mp4", 160, 6.0)
    sub_ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = write_config(tmp_path, video, 160, metrics="", site="ord", source={"realtime": False},
                       zenoh_sec={"mode": "peer", "listen": [ep], "connect": [sub_ep]})
    proc = None
    try:
        with zenoh.open(zconf("peer", listen=[sub_ep])) as sub:
            w = Watcher(sub, "ord")
            proc = start_daemon(cfg, tmp_path / "daemon.log")
            assert wait_for(lambda: w.alive[-1:] == [True], 20)
            # batches published before this subscriber's routes existed are not delivered
            # (Zenoh has no history here): check order and completeness from the first one seen
            assert wait_for(lambda: w.batches() and w.batches()[-1][1].seq == 59, 30), \
                (tmp_path / "daemon.log").read_text()
            time.sleep(0.3)
            seqs = [b.seq for _, b in w.batches()]
            # in order; completeness from the daemon's own count: the tracks are put with
            # congestion control DROP, so a subscriber of a burst this fast (every frame as soon
            # as the worker is free) may miss some on a loaded box by design (not the ingest's
            # doing: it flaked here with 5-12 missing, processed 60, dropped 0)
            assert seqs == sorted(set(seqs)) and seqs[0] < 30 and seqs[-1] == 59, seqs
            st = w.status()
            assert st["frames"] == {"processed": 60, "dropped": 0, "failed": 0, "rejected": 0}
            dt = stop_daemon(proc)
            assert proc.returncode == 0 and dt < 3.0
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()


def test_latency_command_measures_a_real_run(tmp_path: Path) -> None:
    """`rspu latency` starts `rspu run` with its own subscriber and reports what it received."""
    video = make_video(tmp_path / "v.mp4", 320, 8.0)
    cfg = write_config(tmp_path, video, 320, metrics=f"127.0.0.1:{free_port()}", site="lat",
                       zenoh_sec={"mode": "peer", "listen": [], "connect": []},
                       extra={"background": {"bootstrap_frames": 3}})
    out_json = tmp_path / "lat.json"
    r = subprocess.run([sys.executable, "-m", "rspu", "latency", str(video), "--config", str(cfg),
                        "--seconds", "3", "--skip", "5", "--json", str(out_json)],
                       capture_output=True, text=True, timeout=90, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert re.search(r"capture->receive p50 [\d.]+ ms, p90 [\d.]+ ms, p99 [\d.]+ ms", r.stdout)
    res = json.loads(out_json.read_text())
    # nothing lost between the put and the subscriber; a gap is a frame the newest-frame policy
    # skipped (a loaded box), each counted (how many is a speed figure: `rspu latency` prints it)
    assert res["steady_batches"] >= 15 and res["lost"] == 0 and res["seq_gaps"] <= res["dropped"]
    assert 0 < res["latency_ms"]["p50"] < 500
    assert abs(res["subscriber_mean_all_ms"] - res["exporter_mean_ms"]) < 10
    assert {"background", "detection", "publish"} <= set(res["stage_mean_ms"])
