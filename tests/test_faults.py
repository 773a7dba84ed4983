"""Faults against the real daemon (``rspu run`` subprocesses, real Zenoh sessions), each with the
recovery time it measured. Figures are printed (``-s``) and, with RSPU_RELIABILITY_JSON=path,
stored for the reliability table of docs/results.md (tools/reliability.py)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from tests.helpers.daemon import (
    REPO,
    Watcher,
    scrape,
    shm_segments,
    start_daemon,
    stop_daemon,
    write_config,
)
from tests.helpers.net import free_port, wait_for
from tests.helpers.reliability import write_reliability
from tests.helpers.video import make_video
from tests.helpers.zenoh_conf import zconf

FIGURES: dict[str, float] = {}


def record(key: str, value: float) -> None:
    FIGURES[key] = round(value, 3)
    print(f"\nRELIABILITY {key} = {value:.3f}")
    write_reliability("faults", {key: round(value, 3)})


def _log(tmp: Path) -> str:
    return (tmp / "daemon.log").read_text(errors="replace")


class Unit:
    """A daemon in peer mode on a looped clip, with a subscriber session."""

    def __init__(self, tmp: Path, size: int = 320, site: str = "f", worker: dict | None = None,
                 extra: dict | None = None, source: dict | None = None, env: dict | None = None):
        self.tmp = tmp
        self.ep = f"tcp/127.0.0.1:{free_port()}"
        self.mport = free_port()
        video = make_video(tmp / "v.mp4", size, 3.0)
        ex = {"background": {"bootstrap_frames": 5}}
        ex.update(extra or {})
        self.cfg = write_config(tmp, video, size, metrics=f"127.0.0.1:{self.mport}", site=site,
                                source={"loop": True, **(source or {})}, worker=worker or {},
                                zenoh_sec={"mode": "peer", "listen": [self.ep], "connect": []},
                                extra=ex)
        self.site = site
        self.proc = None
        self.sess = None
        self.w = None

    def start(self, *args: str) -> "Unit":
        self.proc = start_daemon(self.cfg, self.tmp / "daemon.log", *args)
        self.sess = zenoh.open(zconf("peer", connect=[self.ep]))
        self.w = Watcher(self.sess, self.site)
        assert wait_for(lambda: len(self.w.samples) >= 10, 40), _log(self.tmp)
        return self

    def worker(self) -> dict:
        return (self.w.status() or {}).get("worker", {})

    def close(self) -> None:
        if self.sess is not None:
            self.sess.close()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _first_batch_after(w: Watcher, t_ns: int, timeout: float) -> float | None:
    """Seconds from t_ns to the first batch captured after t_ns (i.e. from a live worker)."""
    def fresh():
        return [t for t, b in w.batches() if b.capture_ns >= t_ns]
    if not wait_for(lambda: fresh(), timeout, 0.01):
        return None
    return (min(fresh()) - t_ns) / 1e9


def test_worker_sigkill_is_replaced_within_2s(tmp_path):
    u = Unit(tmp_path, site="kill")
    try:
        u.start()
        times = []
        for _ in range(2):
            pid = u.worker()["pid"]
            t = time.time_ns()
            os.kill(pid, signal.SIGKILL)
            dt = _first_batch_after(u.w, t, 20)
            assert dt is not None, _log(tmp_path)
            times.append(dt)
            assert u.worker()["pid"] != pid
            time.sleep(1.0)
        record("worker_sigkill_to_publishing_s", max(times))
        assert max(times) <= 2.0, times
        assert u.proc.poll() is None
        m = scrape(u.mport)
        assert m["rspu_worker_restarts_total"] == 2 and m["rspu_worker_healthy"] == 1
        assert stop_daemon(u.proc) < 3.0 and u.proc.returncode == 0
        assert shm_segments(u.proc.pid) == []
    finally:
        u.close()


def test_worker_hang_shows_within_1s_and_is_replaced_within_2s(tmp_path):
    u = Unit(tmp_path, site="hang")
    try:
        u.start()
        pid = u.worker()["pid"]
        t = time.time_ns()
        os.kill(pid, signal.SIGSTOP)

        def unhealthy():
            try:
                return scrape(u.mport)["rspu_worker_healthy"] == 0
            except OSError:
                return False

        assert wait_for(unhealthy, 10, 0.02), _log(tmp_path)
        t_seen = time.time_ns()
        shown = (t_seen - t) / 1e9
        dt = _first_batch_after(u.w, t_seen, 20)
        try:
            os.kill(pid, signal.SIGCONT)
        except ProcessLookupError:
            pass  # already killed by the daemon
        assert dt is not None, _log(tmp_path)
        record("worker_hang_visible_in_health_s", shown)
        record("worker_hang_declared_to_publishing_s", dt)
        assert shown <= 1.0, shown
        assert dt <= 2.0, dt
        assert u.proc.poll() is None
        st = u.w.status()
        assert st["worker"]["restarts"] == 1 and st["worker"]["pid"] != pid
        assert stop_daemon(u.proc) < 3.0 and u.proc.returncode == 0
    finally:
        u.close()


def _zenoh_shm_files() -> set[str]:
    return {n for n in os.listdir("/dev/shm") if n.endswith(".zenoh")}


def _holders(names: set[str]) -> dict[str, set[int]]:
    """Which live processes map or hold each file (other programs on this machine use Zenoh
    too: a file is ours only if our process holds it, a leftover only if nobody does)."""
    out: dict[str, set[int]] = {n: set() for n in names}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            text = open(f"/proc/{pid}/maps").read()
        except OSError:
            continue
        for n in names:
            if n in text:
                out[n].add(int(pid))
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                try:
                    t = os.readlink(f"/proc/{pid}/fd/{fd}")
                except OSError:
                    continue
                if t.startswith("/dev/shm/") and t[9:] in out:
                    out[t[9:]].add(int(pid))
        except OSError:
            pass
    return out


def _created_by(pid: int, before: set[str]) -> set[str]:
    return {n for n, h in _holders(_zenoh_shm_files() - before).items() if pid in h}


def test_daemon_sigkill_then_restart_leaves_nothing_in_dev_shm(tmp_path):
    before = _zenoh_shm_files()
    u = Unit(tmp_path, site="dk")
    try:
        u.start()
        pid = u.proc.pid
        wpid = u.worker()["pid"]
        assert shm_segments(pid)
        # Zenoh's shared-memory transport would leave a /dev/shm/<n>.zenoh per session, never
        # removed after a SIGKILL: the daemon turns it off, so it creates none
        assert not _created_by(pid, before), "the daemon's Zenoh session created a .zenoh file"
        u.proc.kill()
        u.proc.wait()
        # the orphaned worker notices and exits by itself
        assert wait_for(lambda: not os.path.exists(f"/proc/{wpid}") or
                        open(f"/proc/{wpid}/stat").read().split()[2] == "Z", 5), "worker orphaned"
        u.sess.close()
        u.sess = None
        t0 = time.monotonic()
        u.start()  # the same unit again (same config, same ports)
        record("daemon_sigkill_restart_to_publishing_s", time.monotonic() - t0)
        assert shm_segments(pid) == [], "the killed daemon's ring is still in /dev/shm"
        new = u.proc.pid
        assert stop_daemon(u.proc) < 3.0 and u.proc.returncode == 0
        assert shm_segments(new) == []
        u.sess.close()
        u.sess = None
        # `rspu echo` (a subscriber process) leaves no Zenoh files behind either
        u2 = Unit(tmp_path / "e", site="echo") if (tmp_path / "e").mkdir() is None else None
        u2.start()
        echo = subprocess.Popen([sys.executable, "-m", "rspu", "echo", "echo", "-e", u2.ep, "-n",
                                 "20", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, cwd=REPO)
        time.sleep(1.0)
        assert not _created_by(echo.pid, before), "rspu echo created a .zenoh file"
        out, err = echo.communicate(timeout=60)
        assert echo.returncode == 0, err
        assert stop_daemon(u2.proc) < 3.0
        u2.close()
        time.sleep(0.5)
        left = {n for n, h in _holders(_zenoh_shm_files() - before).items() if not h}
        assert not left, f"Zenoh shared-memory files left in /dev/shm: {left}"
    finally:
        u.close()


def test_zenoh_port_in_use_at_start_exits_2_with_a_clear_message(tmp_path):
    video = make_video(tmp_path / "v.mp4", 64, 0.5)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        cfg = write_config(tmp_path, video, 64, metrics="",
                           zenoh_sec={"mode": "peer", "listen": [f"tcp/127.0.0.1:{port}"]})
        r = subprocess.run([sys.executable, "-m", "rspu", "run", "--config", str(cfg)],
                           capture_output=True, text=True, timeout=30, cwd=REPO)
    assert r.returncode == 2, r.stderr
    assert f"127.0.0.1:{port}" in r.stderr and "in use" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


# ------------------------------------------------------------------ camera faults
from tests.helpers.rtsp import RtspServer, requires_rtsp  # noqa: E402

pytestmark = pytest.mark.service


def _live_unit(tmp: Path, url: str, site: str, size: int = 320) -> tuple:
    mport = free_port()
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = write_config(tmp, Path("unused.mp4"), size, metrics=f"127.0.0.1:{mport}", site=site,
                       source={"url": url, "reconnect_min_s": 0.2, "reconnect_max_s": 0.5,
                               "stall_timeout_s": 1.0, "open_timeout_s": 1.0},
                       zenoh_sec={"mode": "peer", "listen": [ep], "connect": []},
                       extra={"background": {"bootstrap_frames": 5}})
    return cfg, ep, mport


@requires_rtsp
def test_camera_restarting_at_another_resolution_and_rate(tmp_path):
    """The camera comes back at 480x360 / 5 FPS: frames rejected (counted, skipped), the source
    is reported down with the reason, the daemon stays up; back at 320x320: publishing again."""
    port = free_port()
    good = RtspServer(port, width=320, height=320, fps=10)
    other = RtspServer(port, width=480, height=360, fps=5)
    cfg, ep, mport = _live_unit(tmp_path, good.url, "res")
    proc = None
    try:
        good.start()
        proc = start_daemon(cfg, tmp_path / "daemon.log")
        with zenoh.open(zconf("peer", connect=[ep])) as sess:
            w = Watcher(sess, "res")
            assert wait_for(lambda: len(w.samples) >= 10, 40), _log(tmp_path)
            good.kill()
            other.start()
            assert wait_for(lambda: scrape(mport).get('rspu_frames_total{outcome="rejected"}', 0) >= 5,
                            20), _log(tmp_path)
            st = w.status()
            assert st["source"]["state"] == "bad_input" and not st["healthy"], st
            assert "480x360" in st["source"]["problem"] and "320x320" in st["source"]["problem"]
            assert scrape(mport)["rspu_source_up"] == 0
            assert proc.poll() is None
            other.kill()
            t = time.time_ns()
            good.start()
            dt = _first_batch_after(w, t, 30)
            assert dt is not None, _log(tmp_path)
            record("camera_back_at_configured_size_to_publishing_s", dt)
            assert wait_for(lambda: (w.status() or {}).get("healthy") is True, 10), w.status()
            log = _log(tmp_path)
            assert log.count("camera frames rejected") == 1  # one WARNING for the episode
            assert "usable again" in log
            assert stop_daemon(proc) < 3.0 and proc.returncode == 0
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        good.kill()
        other.kill()


def test_camera_down_logs_once_not_every_attempt(tmp_path):
    url = f"rtsp://127.0.0.1:{free_port()}/cam"  # nothing listens there
    cfg, ep, mport = _live_unit(tmp_path, url, "down")
    proc = start_daemon(cfg, tmp_path / "daemon.log")
    try:
        assert wait_for(lambda: "refused the connection" in _log(tmp_path), 30), _log(tmp_path)
        t0 = len(_log(tmp_path).splitlines())
        time.sleep(5.0)  # ~10 reconnect attempts at 0.2-0.5 s backoff
        new = _log(tmp_path).splitlines()[t0:]
        source_lines = [ln for ln in new if "source" in ln or "camera" in ln]
        assert len(source_lines) <= 1, source_lines
        assert _log(tmp_path).count("refused the connection") == 1
        assert scrape(mport)["rspu_source_reconnects_total"] >= 5  # it kept trying
        assert stop_daemon(proc) < 3.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ------------------------------------------------------------------ bad files: one policy
def _truncated(src: Path, dst: Path, keep: float) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * keep)])
    return dst


def _corrupted(src: Path, dst: Path) -> Path:
    """Every ~4 KB of the stream's middle half overwritten with garbage (damaged frames)."""
    data = bytearray(src.read_bytes())
    import random

    rng = random.Random(3)
    for off in range(len(data) // 4, 3 * len(data) // 4, 4096):
        for k in range(64):
            data[off + k] = rng.randrange(256)
    dst.write_bytes(bytes(data))
    return dst


def _h264(src: Path, dst: Path) -> Path:
    """What cameras record: H.264, index first (faststart), so a cut file still opens."""
    import shutil

    if shutil.which("ffmpeg") is None:
        pytest.skip("ffmpeg not installed (Debian package ffmpeg)")
    subprocess.run(["ffmpeg", "-loglevel", "error", "-y", "-i", str(src), "-c:v", "libx264",
                    "-preset", "ultrafast", "-g", "10", "-pix_fmt", "yuv420p", "-movflags",
                    "+faststart", str(dst)], check=True, timeout=120)
    return dst


def test_corrupt_and_truncated_video_run_survives_and_replay_agrees(tmp_path):
    clip = _h264(make_video(tmp_path / "raw.mp4", 160, 4.0), tmp_path / "clip.mp4")
    bad = _corrupted(clip, tmp_path / "corrupt.mp4")
    cut = _truncated(clip, tmp_path / "cut.mp4", 0.6)
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(os.urandom(20000))
    cfg = write_config(tmp_path, bad, 160, metrics="", zenoh_sec={})
    rep = lambda v: subprocess.run(  # noqa: E731
        [sys.executable, "-m", "rspu", "replay", str(v), "--config", str(cfg), "--out",
         str(tmp_path / "t.jsonl"), "--quiet"], capture_output=True, text=True, timeout=120,
        cwd=REPO)
    for v in (bad, cut):
        r = rep(v)
        assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
        assert sum(1 for _ in open(tmp_path / "t.jsonl")) > 5
    r = rep(junk)
    assert r.returncode == 2 and "cannot open video" in r.stderr and "Traceback" not in r.stderr
    # the live service on the same inputs: corrupt/truncated files loop and publish; the junk
    # file is "source down, retrying" (not end of file), the daemon stays up
    published = {}
    for name, v in (("corrupt", bad), ("cut", cut), ("junk", junk)):
        d = tmp_path / name
        d.mkdir()
        mport = free_port()
        ep = f"tcp/127.0.0.1:{free_port()}"
        c = write_config(d, v, 160, metrics=f"127.0.0.1:{mport}", site=name, source={"loop": True},
                         zenoh_sec={"mode": "peer", "listen": [ep], "connect": []},
                         extra={"background": {"bootstrap_frames": 3}})
        proc = start_daemon(c, d / "daemon.log")
        try:
            with zenoh.open(zconf("peer", connect=[ep])) as sess:
                w = Watcher(sess, name)
                if name == "junk":
                    assert wait_for(lambda: "cannot open" in _log(d), 30), _log(d)
                    time.sleep(2.0)
                    st = w.status()
                    assert st["source"]["state"] == "down" and not st["healthy"], st
                    assert st["source"]["reconnects"] >= 1
                    assert _log(d).count("cannot open") == 1
                else:
                    assert wait_for(lambda: len(w.samples) >= 45, 40), _log(d)  # > one pass
                    published[name] = len(w.samples)
                assert proc.poll() is None
                assert stop_daemon(proc) < 3.0 and proc.returncode == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    record("corrupt_file_batches_published", published["corrupt"])


def test_replay_bad_inputs_exit_2_with_the_reason(tmp_path):
    clip = make_video(tmp_path / "clip.mp4", 160, 1.0)
    cfg = write_config(tmp_path, clip, 200, metrics="", zenoh_sec={})  # config says 200x200
    empty = tmp_path / "empty"
    empty.mkdir()
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    import cv2
    import numpy as np

    for i in range(1, 6):
        cv2.imwrite(str(mixed / f"in{i:06d}.png"), np.full((200, 200, 3), 90, np.uint8))
    (mixed / "in000003.png").write_bytes(b"not a png")
    cases = {"wrong size": (clip, 2, "160x160"), "empty folder": (empty, 2, "no readable frame"),
             "folder with a non-image": (mixed, 0, "skipped")}
    for what, (inp, code, text) in cases.items():
        r = subprocess.run([sys.executable, "-m", "rspu", "replay", str(inp), "--config", str(cfg),
                            "--out", str(tmp_path / "t.jsonl"), "--quiet"], capture_output=True,
                           text=True, timeout=120, cwd=REPO)
        assert r.returncode == code and text in r.stderr and "Traceback" not in r.stderr, \
            (what, r.returncode, r.stderr)


# ------------------------------------------------------------------ wall clock
FAKETIME_LIB = "/usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1"


def test_wall_clock_jump_forward_and_back(tmp_path):
    """The unit's wall clock jumps +1 h, then -2 h (NTP after a dead RTC battery, an operator's
    `date -s`): publishing goes on, the status latency stays sane. The jump is made with
    libfaketime (Debian package faketime) for the daemon and its worker only, not for the box."""
    if not os.path.exists(FAKETIME_LIB):
        pytest.skip("libfaketime not installed (Debian package faketime)")
    clock = tmp_path / "clock"
    clock.write_text("+0\n")
    env = dict(os.environ, LD_PRELOAD=FAKETIME_LIB, FAKETIME_TIMESTAMP_FILE=str(clock),
               FAKETIME_CACHE_DURATION="1", FAKETIME_DONT_FAKE_MONOTONIC="1",
               FAKETIME_DISABLE_SHM="1", PYTHONUNBUFFERED="1")
    shm_before = set(os.listdir("/dev/shm"))
    u = Unit(tmp_path, site="clk")
    log = open(tmp_path / "daemon.log", "wb")
    u.proc = subprocess.Popen([sys.executable, "-m", "rspu", "run", "--config", str(u.cfg)],
                              stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO)
    try:
        u.sess = zenoh.open(zconf("peer", connect=[u.ep]))
        u.w = Watcher(u.sess, "clk")
        assert wait_for(lambda: len(u.w.samples) >= 10, 40), _log(tmp_path)
        gaps = []
        for offset in ("+3600", "-3600"):
            n0 = len(u.w.samples)
            t_jump = time.time_ns()
            clock.write_text(offset + "\n")
            assert wait_for(lambda: len(u.w.samples) >= n0 + 30, 20), (offset, _log(tmp_path))
            recv = sorted(t for t, _ in u.w.samples[n0 - 1:])
            gaps.append(max(b - a for a, b in zip(recv, recv[1:])) / 1e9)
            # the unit's own clock did jump (its capture stamps moved by about the offset)
            cap = u.w.batches()[-1][1].capture_ns
            assert abs((cap - time.time_ns()) / 1e9 - int(offset)) < 60, (offset, cap)
            st = u.w.status()
            assert st["healthy"] and st["latency_ms"]["p99"] < 2000, st
            assert u.proc.poll() is None
            del t_jump
        record("wall_clock_jump_publishing_gap_s", max(gaps))
        assert max(gaps) < 2.0, gaps  # no stall (10 FPS: 0.1 s apart; a loaded box adds jitter)
        assert stop_daemon(u.proc) < 3.0 and u.proc.returncode == 0
    finally:
        u.close()
        for n in set(os.listdir("/dev/shm")) - shm_before:  # libfaketime's own, if any
            if "faketime" in n:
                try:
                    os.unlink(f"/dev/shm/{n}")
                except OSError:
                    pass


def test_save_path_whose_parent_is_a_file_exits_2_and_missing_dir_is_created(tmp_path):
    video = make_video(tmp_path / "v.mp4", 64, 0.5)
    (tmp_path / "afile").write_text("x")
    for save, code in ((tmp_path / "afile" / "bg.png", 2), (tmp_path / "new" / "dir" / "bg.png", None)):
        cfg = write_config(tmp_path, video, 64, metrics="",
                           zenoh_sec={"mode": "peer", "listen": [f"tcp/127.0.0.1:{free_port()}"]},
                           extra={"background": {"save_path": str(save)}})
        if code == 2:
            r = subprocess.run([sys.executable, "-m", "rspu", "run", "--config", str(cfg)],
                               capture_output=True, text=True, timeout=30, cwd=REPO)
            assert r.returncode == 2 and "background.save_path" in r.stderr and "is a file" in r.stderr
            assert "Traceback" not in r.stderr
        else:
            proc = start_daemon(cfg, tmp_path / "daemon.log")
            try:
                assert wait_for(lambda: "created" in _log(tmp_path), 20), _log(tmp_path)
                assert save.parent.is_dir()
                assert stop_daemon(proc) < 3.0
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
