"""Frame ingest: files, folders, newest-frame semantics, redaction, and a real RTSP server.

The RTSP tests inject the faults the issue judges on (server killed and restarted on the same
port, server frozen with SIGSTOP) against tests/helpers/rtsp_server.py and print the measured times.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from rspu import config
from rspu.service.redact import redact, redact_text
from rspu.service.source import Frame, open_source
from tests.helpers.net import free_port
from tests.helpers.rtsp import RtspServer, requires_rtsp, rtsp_server

FFMPEG = shutil.which("ffmpeg")
# Fault-injection tests run at 320x240 by default; RSPU_TEST_RTSP_SIZE=960x960 measures at the
# product's resolution.
_W, _H = (int(x) for x in os.environ.get("RSPU_TEST_RTSP_SIZE", "320x240").split("x"))


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def _frame_img(i: int, w: int = 320, h: int = 240) -> np.ndarray:
    """A frame whose index can be read back after lossy coding (mean grey level)."""
    return np.full((h, w, 3), (i * 8) % 256, np.uint8)


def _index_of(img: np.ndarray) -> int:
    return int(round(float(img.mean()) / 8.0))


def make_clip(path: Path, n: int, fps: float, w: int = 320, h: int = 240) -> Path:
    """An mp4v clip with n frames whose grey level encodes the frame index (0..31)."""
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    assert vw.isOpened()
    for i in range(n):
        vw.write(_frame_img(i, w, h))
    vw.release()
    return path


def make_h264_clip(path: Path, seconds: float, fps: int, w: int = 320, h: int = 240) -> Path:
    """An H.264 clip like a real camera sends (Debian ffmpeg, libx264, short GOP)."""
    subprocess.run(
        [FFMPEG, "-loglevel", "error", "-y", "-f", "lavfi", "-i",
         f"testsrc=size={w}x{h}:rate={fps}", "-t", str(seconds), "-c:v", "libx264", "-g",
         str(fps), "-pix_fmt", "yuv420p", "-preset", "ultrafast", str(path)],
        check=True, timeout=60,
    )
    return path


def drain(src, n: int, timeout: float = 5.0) -> list[Frame]:
    out: list[Frame] = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        f = src.latest(0.2)
        if f is not None:
            out.append(f)
        elif src.finished:
            break
    return out


@pytest.fixture(scope="module")
def clip10(tmp_path_factory) -> Path:
    return make_clip(tmp_path_factory.mktemp("clips") / "c10.mp4", 30, 10.0)


# ---------------------------------------------------------------------------------------------
# files and folders
# ---------------------------------------------------------------------------------------------
@pytest.mark.unit
def test_file_realtime_pacing(clip10: Path) -> None:
    events: list[str] = []
    src = open_source(config.SourceConfig(url=str(clip10), realtime=True),
                      on_event=lambda k, i: events.append(k))
    src.start()
    try:
        frames = drain(src, 20, timeout=5.0)
    finally:
        src.stop()
    assert len(frames) == 20
    span = (frames[-1].capture_ns - frames[0].capture_ns) / 1e9  # 19 periods
    dts = np.diff([f.capture_ns for f in frames]) / 1e6
    print(f"20 frames at 10 fps: span {span:.3f} s (expect 1.9), dt median {np.median(dts):.1f} ms")
    assert 1.8 < span < 2.1
    assert abs(float(np.median(dts)) - 100.0) < 10.0
    assert [f.seq for f in frames] == list(range(20))
    assert frames[0].image.shape == (240, 320, 3) and frames[0].image.dtype == np.uint8
    assert "connected" in events


@pytest.mark.unit
def test_file_not_realtime_every_frame_in_order(clip10: Path) -> None:
    src = open_source(config.SourceConfig(url=f"file://{clip10}", realtime=False))
    src.start()
    frames: list[Frame] = []
    try:
        while True:
            f = src.latest(2.0)
            if f is None:
                break
            frames.append(f)
            if len(frames) % 7 == 0:
                time.sleep(0.05)  # a slow consumer must not lose frames in this mode
    finally:
        src.stop()
    assert [f.seq for f in frames] == list(range(30))
    assert [_index_of(f.image) for f in frames] == list(range(30))
    st = src.stats
    assert st.frames_dropped == 0 and st.frames_read == 30
    assert st.state == "eof" and src.finished


@pytest.mark.unit
def test_file_loop_seq_keeps_increasing(tmp_path: Path) -> None:
    clip = make_clip(tmp_path / "short.mp4", 5, 10.0)
    src = open_source(config.SourceConfig(url=str(clip), realtime=False, loop=True))
    src.start()
    try:
        frames = drain(src, 13)
    finally:
        src.stop()
    assert [f.seq for f in frames] == list(range(13))
    assert [_index_of(f.image) for f in frames] == [i % 5 for i in range(13)]
    assert not src.finished


@pytest.mark.unit
def test_file_realtime_loop_no_drift(tmp_path: Path) -> None:
    clip = make_clip(tmp_path / "short.mp4", 5, 20.0)
    src = open_source(config.SourceConfig(url=str(clip), realtime=True, loop=True))
    src.start()
    try:
        frames = drain(src, 21)
    finally:
        src.stop()
    span = (frames[-1].capture_ns - frames[0].capture_ns) / 1e9
    print(f"21 frames at 20 fps over 4 loops: span {span:.3f} s (expect 1.0)")
    assert len(frames) == 21 and 0.93 < span < 1.1


@pytest.mark.unit
def test_folder_source(tmp_path: Path) -> None:
    d = tmp_path / "input"
    d.mkdir()
    for i in range(12):
        cv2.imwrite(str(d / f"in{i + 1:06d}.png"), _frame_img(i, 64, 48)[:, :, 0])  # grey -> BGR
    (d / "notes.txt").write_text("ignored")
    src = open_source(config.SourceConfig(url=str(d), realtime=False))
    src.start()
    try:
        frames = drain(src, 100)
    finally:
        src.stop()
    assert [_index_of(f.image) for f in frames] == list(range(12))
    assert frames[0].image.shape == (48, 64, 3)
    assert src.finished and src.stats.state == "eof"

    # realtime: paced by cfg.fps
    src = open_source(config.SourceConfig(url=str(d / "in%06d.png"), realtime=True, fps=20.0))
    src.start()
    try:
        frames = drain(src, 12)
    finally:
        src.stop()
    span = (frames[-1].capture_ns - frames[0].capture_ns) / 1e9
    assert len(frames) == 12 and 0.5 < span < 0.65  # 11 periods of 50 ms


@pytest.mark.unit
def test_newest_frame_semantics_slow_consumer(tmp_path: Path) -> None:
    """Consumer at ~4 Hz, source at 50 fps: frames are dropped and counted, latency stays low."""
    clip = make_clip(tmp_path / "fast.mp4", 32, 50.0)
    src = open_source(config.SourceConfig(url=str(clip), realtime=True, loop=True))
    src.start()
    lat_ms, seqs = [], []
    try:
        for _ in range(8):
            time.sleep(0.25)  # "processing"
            f = src.latest(1.0)
            assert f is not None
            lat_ms.append((time.time_ns() - f.capture_ns) / 1e6)
            seqs.append(f.seq)
        st = src.stats
    finally:
        src.stop()
    print(f"latency ms {[round(x, 1) for x in lat_ms]}, dropped {st.frames_dropped}")
    assert max(lat_ms) < 60.0  # about one 20 ms period old (+ scheduling noise), never growing
    assert st.frames_dropped > 40
    assert st.frames_read - st.frames_dropped - len(seqs) in (0, 1)  # one may still wait
    assert all(b - a > 5 for a, b in zip(seqs, seqs[1:]))  # jumps to the newest
    assert 35 < st.fps < 65


@pytest.mark.unit
def test_missing_file_raises_config_error() -> None:
    with pytest.raises(FileNotFoundError):
        open_source(config.SourceConfig(url="/nonexistent/video.mp4"))
    with pytest.raises(ValueError):
        open_source(config.SourceConfig(url=""))


@pytest.mark.unit
def test_stop_is_prompt(clip10: Path) -> None:
    src = open_source(config.SourceConfig(url=str(clip10), realtime=False))
    src.start()
    time.sleep(0.2)  # producer now blocked on the full queue
    t = time.monotonic()
    src.stop()
    assert time.monotonic() - t < 1.0
    assert not any(t.is_alive() for t in threading.enumerate() if t.name == "rspu-source")


# ---------------------------------------------------------------------------------------------
# redaction
# ---------------------------------------------------------------------------------------------
@pytest.mark.unit
@pytest.mark.parametrize(
    "url,expected",
    [
        ("rtsp://admin:s3cr3t@10.0.0.5:554/stream1", "rtsp://***@10.0.0.5:554/stream1"),
        ("rtsp://admin@cam.local/live", "rtsp://***@cam.local/live"),
        ("rtsp://u:p%40ss@host/x?channel=1&token=abc", "rtsp://***@host/x?channel=1&token=***"),
        ("http://host/video.mjpg?user=bob&password=hunter2&x=1",
         "http://host/video.mjpg?user=***&password=***&x=1"),
        ("rtsp://host/path?pass=zz", "rtsp://host/path?pass=***"),
        ("rtsp://10.0.0.5/stream", "rtsp://10.0.0.5/stream"),
        ("/data/video.mp4", "/data/video.mp4"),
    ],
)
def test_redact(url: str, expected: str) -> None:
    assert redact(url) == expected


@pytest.mark.unit
def test_redact_odd_inputs() -> None:
    out = redact("rtsp://us:er:p@ss/word@host:554/p")
    assert "p@ss" not in out and "word" not in out and "er:p" not in out
    assert redact("") == ""
    msg = redact_text("open failed for rtsp://admin:topsecret@1.2.3.4/x (timeout)")
    assert "topsecret" not in msg and "admin" not in msg and "1.2.3.4/x" in msg


# ---------------------------------------------------------------------------------------------
# RTSP (real server)
# ---------------------------------------------------------------------------------------------
class Recorder:
    """Collects (monotonic_s, kind, info) events from the reader thread."""

    def __init__(self) -> None:
        self.events: list[tuple[float, str, dict]] = []
        self.lock = threading.Lock()

    def __call__(self, kind: str, info: dict) -> None:
        with self.lock:
            self.events.append((time.monotonic(), kind, dict(info)))

    def kinds(self) -> list[str]:
        with self.lock:
            return [k for _, k, _ in self.events]

    def first(self, kind: str, after: float = 0.0) -> float | None:
        with self.lock:
            return next((t for t, k, _ in self.events if k == kind and t >= after), None)


def _pump_until(src, pred, timeout: float) -> float | None:
    """Consume frames until pred(frame_or_None) is true; returns the monotonic time or None."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        f = src.latest(0.05)
        if pred(f):
            return time.monotonic()
    return None


def _source_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name.startswith("rspu-source")]


def _live_cfg(url: str, **kw) -> config.SourceConfig:
    return config.SourceConfig(url=url, **kw)


@pytest.mark.service
@requires_rtsp
def test_rtsp_connect_read_and_redaction(caplog, capfd) -> None:
    caplog.set_level(logging.DEBUG, logger="rspu.source")
    rec = Recorder()
    with rtsp_server(free_port(), user="admin", password="s3cr3tpw") as url:
        assert "admin:s3cr3tpw@" in url
        src = open_source(_live_cfg(url), on_event=rec)
        src.start()
        try:
            frames = drain(src, 15, timeout=8.0)
            st = src.stats
        finally:
            src.stop()
    assert len(frames) == 15
    assert frames[0].image.shape == (240, 320, 3)
    assert all(b.seq > a.seq for a, b in zip(frames, frames[1:]))
    assert all(b.capture_ns > a.capture_ns for a, b in zip(frames, frames[1:]))
    assert st.state == "up" and st.frames_read >= 15 and 5 < st.fps < 20
    assert "connected" in rec.kinds()
    out, err = capfd.readouterr()  # OpenCV/FFmpeg write to fd 2 directly
    blob = caplog.text + repr(st) + repr(rec.events) + out + err
    assert "s3cr3tpw" not in blob and "admin" not in blob
    assert "rtsp://***@127.0.0.1:" in caplog.text
    assert st.url.startswith("rtsp://***@127.0.0.1:")


@pytest.mark.service
@requires_rtsp
def test_rtsp_kill_and_restart_resumes() -> None:
    rec = Recorder()
    port = free_port()
    srv = RtspServer(port, width=_W, height=_H)
    srv.start()
    src = open_source(_live_cfg(srv.url), on_event=rec)
    src.start()
    try:
        assert len(drain(src, 5, timeout=8.0)) == 5
        t_kill = time.monotonic()
        srv.kill()
        t_down = _pump_until(src, lambda f: src.stats.state in ("down", "connecting"), 5.0)
        assert t_down is not None, src.stats
        time.sleep(2.5)  # outage long enough for several backoff steps
        assert src.stats.state in ("down", "connecting")
        assert "disconnected" in rec.kinds() and "reconnecting" in rec.kinds()
        seen = src.stats.frames_read
        srv.start()
        t_back = time.monotonic()
        t_frame = _pump_until(src, lambda f: f is not None and src.stats.frames_read > seen, 6.0)
        assert t_frame is not None, f"no frames after restart: {src.stats} {rec.kinds()}"
        recovery = t_frame - t_back
        print(f"\nRTSP kill: down detected {t_down - t_kill:.2f} s after kill; "
              f"frames resumed {recovery:.2f} s after the server was back "
              f"(reconnects={src.stats.reconnects})")
        assert recovery < 3.0
        assert src.stats.state == "up"
        delays = [i["delay_s"] for _, k, i in rec.events if k == "reconnecting"]
        assert delays[0] < delays[-1] <= 1.1 * src.cfg.reconnect_max_s + 1e-6
    finally:
        src.stop()
        srv.kill()


@pytest.mark.service
@requires_rtsp
def test_rtsp_sigstop_detected_as_stall_then_resumes() -> None:
    rec = Recorder()
    port = free_port()
    srv = RtspServer(port, width=_W, height=_H)
    srv.start()
    src = open_source(_live_cfg(srv.url), on_event=rec)
    src.start()
    try:
        assert len(drain(src, 5, timeout=8.0)) == 5
        srv.freeze()
        t_stop = time.monotonic()
        t_stall = _pump_until(src, lambda f: src.stats.state == "stalled", 4.0)
        assert t_stall is not None, src.stats
        t_event = rec.first("stalled")
        assert t_event is not None
        print(f"\nRTSP SIGSTOP: state stalled after {t_stall - t_stop:.2f} s, "
              f"event after {t_event - t_stop:.2f} s")
        assert t_stall - t_stop < 2.0 and t_event - t_stop < 2.0
        time.sleep(1.0)
        assert src.stats.state == "stalled"  # still frozen: stays stalled, keeps retrying
        seen = src.stats.frames_read
        srv.thaw()
        t_cont = time.monotonic()
        t_frame = _pump_until(src, lambda f: f is not None and src.stats.frames_read > seen, 8.0)
        assert t_frame is not None, f"no frames after SIGCONT: {src.stats} {rec.kinds()}"
        print(f"RTSP SIGCONT: frames resumed {t_frame - t_cont:.2f} s after")
        assert src.stats.state == "up"
        t = time.monotonic()
        src.stop()
        assert time.monotonic() - t < 1.2
        # The abandoned (stuck) reader must have exited once its read returned: no thread leak.
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and _source_threads():
            time.sleep(0.05)
        assert not _source_threads()
    finally:
        src.stop()
        srv.kill()


@pytest.mark.service
@requires_rtsp
def test_rtsp_unreachable_at_start_backs_off_never_raises() -> None:
    rec = Recorder()
    port = free_port()  # nothing listens here
    src = open_source(_live_cfg(f"rtsp://u:pw@127.0.0.1:{port}/cam", reconnect_min_s=0.2,
                                reconnect_max_s=0.8), on_event=rec)
    src.start()  # must not raise
    try:
        assert src.latest(2.5) is None
        st = src.stats
        delays = [i["delay_s"] for _, k, i in rec.events if k == "reconnecting"]
        attempts = [i["attempt"] for _, k, i in rec.events if k == "reconnecting"]
        print(f"\nunreachable: attempts {attempts}, delays {delays}")
        assert st.state in ("down", "connecting") and st.reconnects >= 3
        assert attempts[:3] == [1, 2, 3]
        assert 0.2 <= delays[0] < 0.23 and 0.4 <= delays[1] < 0.45
        assert all(d <= 0.8 * 1.1 for d in delays)
        assert "pw" not in repr(rec.events) and st.url == f"rtsp://***@127.0.0.1:{port}/cam"
        # ...and the camera appearing later is picked up.
        with rtsp_server(port) as _:
            assert _pump_until(src, lambda f: f is not None, 6.0) is not None
            assert src.stats.state == "up"
    finally:
        src.stop()


@pytest.mark.service
@requires_rtsp
def test_rtsp_udp_transport_and_wrong_password(caplog, capfd) -> None:
    """transport="udp" sets rtsp_transport;udp; a wrong password retries and never leaks."""
    rec = Recorder()
    port = free_port()
    with rtsp_server(port, user="cam", password="rightpw") as url:
        src = open_source(_live_cfg(url, transport="udp"))
        src.start()
        try:
            assert len(drain(src, 5, timeout=8.0)) == 5
            assert "rtsp_transport;udp" in src.ffmpeg_options()
        finally:
            src.stop()
        bad = url.replace("rightpw", "wrongpw")
        src = open_source(_live_cfg(bad, reconnect_min_s=0.1, reconnect_max_s=0.2), on_event=rec)
        src.start()
        try:
            assert src.latest(1.0) is None
            assert src.stats.reconnects >= 2 and src.stats.state in ("down", "connecting")
        finally:
            src.stop()
    out, err = capfd.readouterr()
    blob = caplog.text + repr(rec.events) + out + err
    assert "wrongpw" not in blob and "rightpw" not in blob


@pytest.mark.service
@requires_rtsp
@pytest.mark.skipif(FFMPEG is None, reason="ffmpeg not installed")
def test_rtsp_serves_h264_file(tmp_path: Path) -> None:
    clip = make_h264_clip(tmp_path / "cam.mp4", 4, 10)
    with rtsp_server(free_port(), file=str(clip)) as url:
        src = open_source(_live_cfg(url))
        src.start()
        try:
            frames = drain(src, 10, timeout=8.0)
        finally:
            src.stop()
    assert len(frames) == 10 and frames[0].image.shape == (240, 320, 3)
