"""State directory: atomic writes, header with the camera fingerprint, corrupt/mismatched files set
aside (never fatal), a full disk survived (real ENOSPC on a tiny tmpfs when mounting is allowed)."""

from __future__ import annotations

import logging
import os
import subprocess
import uuid
from pathlib import Path

import numpy as np
import pytest

from rspu import config
from rspu.io.state import StateStore, atomic_write, camera_fingerprint, decode, encode


def _fp(**cam) -> str:
    raw = {"camera": cam} if cam else {}
    return camera_fingerprint(config.from_dict(raw))


@pytest.mark.unit
def test_roundtrip_arrays_and_dicts(tmp_path):
    s = StateStore(tmp_path, _fp())
    bg = np.random.default_rng(1).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    gain = np.linspace(0.5, 1.5, 12, dtype=np.float32).reshape(3, 4)
    assert s.put("background", bg)
    assert s.put("interp", {"lane_field": {"dirs": gain, "n": 3}, "sun": [0.1, -0.2, 0.97],
                            "frames": 1234})
    s2 = StateStore(tmp_path, _fp())  # a new process reads it at start
    got = s2.get("background")
    assert got.dtype == np.uint8 and np.array_equal(got, bg)
    d = s2.get("interp")
    assert np.array_equal(d["lane_field"]["dirs"], gain) and d["sun"] == [0.1, -0.2, 0.97]
    assert s2.names() == ["background", "interp"]
    assert s2.get("missing", "dflt") == "dflt"
    assert not [p for p in os.listdir(tmp_path) if ".tmp-" in p]  # nothing half-written left


@pytest.mark.unit
def test_camera_fingerprint_follows_the_camera():
    assert _fp() == _fp()
    assert _fp() != _fp(width=800, height=800)
    assert _fp() != _fp(tvec=[0.0, 0.0, 9.0])


@pytest.mark.unit
@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "empty", "directory"])
def test_corrupt_file_is_set_aside_not_fatal(tmp_path, damage, caplog):
    s = StateStore(tmp_path, _fp())
    s.put("gain", {"g": np.ones((4, 4), np.float32)})
    p = s.path("gain")
    data = p.read_bytes()
    if damage == "truncate":
        p.write_bytes(data[: len(data) // 2])
    elif damage == "flip":
        p.write_bytes(data[:-3] + bytes([data[-3] ^ 0xFF]) + data[-2:])
    elif damage == "garbage":
        p.write_bytes(os.urandom(300))
    elif damage == "empty":
        p.write_bytes(b"")
    else:
        p.unlink()
        p.mkdir()
    with caplog.at_level(logging.WARNING, "rspu.state"):
        s2 = StateStore(tmp_path, _fp())
        assert s2.get("gain") is None
    assert len(s2.set_aside) == 1 and ".state.bad-" in s2.set_aside[0].name
    assert not p.exists()
    assert sum("set aside" in r.getMessage() for r in caplog.records) == 1
    # and the store works again afterwards
    assert s2.put("gain", {"g": 1}) and StateStore(tmp_path, _fp()).get("gain") == {"g": 1}


@pytest.mark.unit
def test_mismatched_camera_is_set_aside(tmp_path, caplog):
    StateStore(tmp_path, _fp()).put("background", np.zeros((8, 8, 3), np.uint8))
    with caplog.at_level(logging.WARNING, "rspu.state"):
        s = StateStore(tmp_path, _fp(width=800, height=800))
        assert s.get("background") is None
    assert "another camera config" in caplog.text
    assert len(list(tmp_path.glob("background.state.bad-*"))) == 1


@pytest.mark.unit
def test_set_aside_files_are_bounded(tmp_path):
    for i in range(6):
        (tmp_path / "x.state").write_bytes(b"junk")
        s = StateStore(tmp_path, "fp")
        assert s.get("x") is None
    assert len(list(tmp_path.glob("x.state.bad-*"))) == 3


@pytest.mark.unit
def test_leftover_temporaries_are_cleaned(tmp_path):
    (tmp_path / ".bg.state.tmp-123").write_bytes(b"half")
    StateStore(tmp_path, "fp")
    assert not list(tmp_path.glob(".*tmp-*"))


@pytest.mark.unit
def test_crash_between_write_and_rename_keeps_old_value(tmp_path, monkeypatch):
    s = StateStore(tmp_path, "fp")
    s.put("a", {"v": 1})

    def boom(*a, **k):
        raise KeyboardInterrupt  # the process dies between fsync and rename

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        atomic_write(s.path("a"), encode("a", "fp", {"v": 2}))
    monkeypatch.undo()
    assert decode(s.path("a").read_bytes())[1] == {"v": 1}
    assert not list(tmp_path.glob(".*tmp-*"))


@pytest.fixture
def tiny_fs(tmp_path):
    """A 256 KiB tmpfs: a real ENOSPC. Skips where mounting is not allowed (not root)."""
    d = tmp_path / f"tiny-{uuid.uuid4().hex[:6]}"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(d)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs for a real ENOSPC: {r.stderr.strip()}")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], check=False)


@pytest.mark.unit
def test_disk_full_is_survived_and_retried(tiny_fs, caplog):
    s = StateStore(tiny_fs / "state", "fp", retry_s=0.0)
    small = np.zeros((16, 16), np.uint8)
    assert s.put("small", small)
    filler = tiny_fs / "filler"
    with open(filler, "wb", buffering=0) as f:  # another process fills the disk
        try:
            while True:
                f.write(b"\0" * 4096)
                f.flush()
        except OSError:
            pass
    big = np.ones((200, 200, 3), np.uint8)
    with caplog.at_level(logging.WARNING, "rspu.state"):
        assert not s.put("background", big)  # no exception
        assert not s.put("background", big)
    assert s.pending == ["background"] and s.write_errors >= 2
    assert sum("disk full" in r.getMessage() for r in caplog.records) == 1  # warned once
    assert np.array_equal(s.get("background"), big)  # newest value still served from memory
    assert np.array_equal(StateStore(tiny_fs / "state", "fp").get("small"), small)  # old intact
    assert not [p for p in os.listdir(tiny_fs / "state") if ".tmp-" in p]
    filler.unlink()  # space comes back: the next flush writes it
    assert s.flush()
    assert np.array_equal(StateStore(tiny_fs / "state", "fp").get("background"), big)


# ------------------------------------------------------------------ `rspu run --state DIR`
@pytest.mark.service
def test_run_with_state_dir_restores_and_sets_aside(tmp_path, detector):
    import signal
    import sys
    import time

    import msgspec

    from tests.helpers.daemon import REPO, write_config
    from tests.helpers.net import free_port, wait_for
    from tests.helpers.video import make_video

    state = tmp_path / "state"
    video = make_video(tmp_path / "v.mp4", 160, 3.0)

    def cfg_for(fx_scale: float = 1.0):
        p = write_config(tmp_path, video, 160, metrics="", site="st", source={"loop": True},
                         worker={"background_save_s": 1.0},
                         zenoh_sec={"mode": "peer", "listen": [f"tcp/127.0.0.1:{free_port()}"]},
                         extra={"background": {"bootstrap_frames": 3},
                                "detection": {"method": detector}})
        if fx_scale != 1.0:
            raw = msgspec.to_builtins(config.load(p))
            raw["camera"]["K"][0][0] *= fx_scale
            p.write_text(config.to_toml(config.from_dict(raw)))
        return p

    def run_once(cfg, until, timeout=40.0) -> str:
        log = tmp_path / f"run-{time.monotonic_ns()}.log"
        proc = subprocess.Popen([sys.executable, "-m", "rspu", "run", "--config", str(cfg),
                                 "--state", str(state)], stdout=open(log, "wb"),
                                stderr=subprocess.STDOUT, cwd=REPO)
        try:
            assert wait_for(lambda: until(log.read_text()), timeout), log.read_text()
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=10) == 0, log.read_text()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        return log.read_text()

    cfg = cfg_for()
    if detector == "learned":  # no background model: nothing is saved or restored, none said
        def ready_for(secs: float):
            since: list[float] = []

            def until(t: str) -> bool:
                if "worker ready" in t and not since:
                    since.append(time.monotonic())
                return bool(since) and time.monotonic() - since[0] >= secs
            return until

        for _ in range(2):
            out = run_once(cfg, ready_for(2.5))  # periodic saves (every 1 s) ran meanwhile
            assert "no background model" in out, out
            assert "background saved" not in out and "background restored" not in out, out
            assert not (state / "background.png").exists(), out
            assert not (state / "background.state").exists(), out
        return
    run_once(cfg, lambda _: (state / "background.png").exists() and (state / "background.state").exists())
    # restart: the saved background is used, no bootstrap
    out = run_once(cfg, lambda t: "worker ready" in t)
    assert "background restored" in out, out
    # the camera changed (recalibrated): the old background is set aside, never fatal
    out = run_once(cfg_for(1.1), lambda t: "worker ready" in t)
    assert "another camera config" in out and "background bootstrapping" in out, out
    assert list(state.glob("background.state.bad-*")) and list(state.glob("background.png.bad-*"))
    # a truncated image (power cut on a non-journalled card): set aside too
    run_once(cfg, lambda _: (state / "background.png").exists())
    data = (state / "background.png").read_bytes()
    (state / "background.png").write_bytes(data[: len(data) // 3])
    out = run_once(cfg, lambda t: "worker ready" in t)
    assert "unreadable" in out and "background bootstrapping" in out, out
    # a state "directory" that is a file: clear message, exit 2
    bad = tmp_path / "afile"
    bad.write_text("x")
    r = subprocess.run([sys.executable, "-m", "rspu", "run", "--config", str(cfg), "--state",
                        str(bad)], capture_output=True, text=True, timeout=30, cwd=REPO)
    assert r.returncode == 2 and "--state" in r.stderr and "Traceback" not in r.stderr, r.stderr


@pytest.mark.service
def test_replay_with_state_dir(tmp_path, detector):
    import sys

    from tests.helpers.daemon import REPO, write_config
    from tests.helpers.video import make_video

    video = make_video(tmp_path / "v.mp4", 160, 1.5)
    cfg = write_config(tmp_path, video, 160, metrics="", zenoh_sec={},
                       extra={"detection": {"method": detector}})
    state = tmp_path / "state"
    for _ in range(2):
        r = subprocess.run([sys.executable, "-m", "rspu", "replay", str(video), "--config", str(cfg),
                            "--out", str(tmp_path / "t.jsonl"), "--state", str(state), "--quiet"],
                           capture_output=True, text=True, timeout=120, cwd=REPO)
        assert r.returncode == 0, r.stderr
    if detector == "learned":  # no background model: nothing written, and it says so
        assert "no background saved" in r.stderr, r.stderr
        assert not (state / "background.png").exists()
        assert not (state / "background.state").exists()
        return
    assert (state / "background.png").exists() and (state / "background.state").exists()
    assert StateStore(state, _fp(width=160, height=160, K=config.load(cfg).camera.K)).get(
        "background")["width"] == 160


@pytest.mark.service
def test_run_keeps_the_learned_state_across_a_restart(tmp_path):
    """`rspu run --state DIR` with the interpreter on, the real Pipeline.state()/load_state():
    the first run learns the lane field from a vehicle driving across and saves it; the second
    run, on a video with no vehicle at all, restores it (says so) and saves it back, the votes
    only decayed. Without the restore the second run's lane field would be empty."""
    import signal
    import sys

    from tests.helpers.daemon import REPO, write_config
    from tests.helpers.net import free_port, wait_for
    from tests.helpers.video import make_video

    state = tmp_path / "state"
    moving = make_video(tmp_path / "moving.mp4", 320, 6.0)
    still = make_video(tmp_path / "still.mp4", 320, 6.0, vehicle=False)

    def cfg_for(video: Path, name: str) -> Path:
        d = tmp_path / name
        d.mkdir()
        return write_config(d, video, 320, metrics="", site="ls", source={"loop": True},
                            worker={"background_save_s": 1.0},
                            zenoh_sec={"mode": "peer", "listen": [f"tcp/127.0.0.1:{free_port()}"]},
                            extra={"background": {"bootstrap_frames": 3},
                                   "interpret": {"enabled": True}})

    def learned() -> dict | None:
        cfg = config.load(tmp_path / "a" / "site.toml")
        return StateStore(state, camera_fingerprint(cfg)).get("pipeline")

    def lane_votes(st: dict | None) -> np.ndarray:
        if not st:
            return np.zeros(0, np.float32)
        lanes = st["interpret"]["lanes"]
        return np.frombuffer(bytes.fromhex(lanes["hist"]), np.float32)

    def run(cfg: Path, log: Path, until) -> None:
        proc = subprocess.Popen([sys.executable, "-m", "rspu", "run", "--config", str(cfg),
                                 "--state", str(state)], stdout=open(log, "wb"),
                                stderr=subprocess.STDOUT, cwd=REPO)
        try:
            assert wait_for(until, 60), log.read_text()
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=20) == 0, log.read_text()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()

    run(cfg_for(moving, "a"), tmp_path / "a.log", lambda: lane_votes(learned()).sum() > 5.0)
    first = lane_votes(learned())
    assert "learned state restored" not in (tmp_path / "a.log").read_text()
    # until the second run has saved what it holds after some frames: the votes decayed
    run(cfg_for(still, "b"), tmp_path / "b.log",
        lambda: 0 < lane_votes(learned()).sum() < first.sum())
    assert "rspu worker: learned state restored" in (tmp_path / "b.log").read_text()
    second = lane_votes(learned())
    voted = first > 0
    assert voted.sum() > 0 and np.all(second[voted] > 0) and np.all(second[~voted] == 0)
    ratio = second[voted] / first[voted]
    assert np.all(ratio <= 1.0) and np.allclose(ratio, ratio[0], rtol=1e-3), ratio  # decay only


@pytest.mark.service
def test_run_survives_a_full_state_disk(tiny_fs, tmp_path):
    """`rspu run --state` on a 256 KiB tmpfs that fills up: the background saves fail with one
    warning, publishing goes on, and once space is back the save succeeds again."""
    import signal
    import sys
    import time

    import zenoh

    from tests.helpers.daemon import REPO, Watcher, write_config
    from tests.helpers.net import free_port, wait_for
    from tests.helpers.video import make_video
    from tests.helpers.zenoh_conf import zconf

    state = tiny_fs / "state"
    ep = f"tcp/127.0.0.1:{free_port()}"
    video = make_video(tmp_path / "v.mp4", 160, 3.0)
    cfg = write_config(tmp_path, video, 160, metrics="", site="full", source={"loop": True},
                       worker={"background_save_s": 1.0},
                       zenoh_sec={"mode": "peer", "listen": [ep], "connect": []},
                       extra={"background": {"bootstrap_frames": 3}})
    log = tmp_path / "daemon.log"
    proc = subprocess.Popen([sys.executable, "-m", "rspu", "run", "--config", str(cfg), "--state",
                             str(state)], stdout=open(log, "wb"), stderr=subprocess.STDOUT, cwd=REPO)
    filler = tiny_fs / "filler"
    try:
        with zenoh.open(zconf("peer", connect=[ep])) as sess:
            w = Watcher(sess, "full")
            assert wait_for(lambda: (state / "background.png").exists(), 40), log.read_text()
            # the old file goes first: unlinked after the fill it would free room for a save
            (state / "background.png").unlink()
            with open(filler, "wb", buffering=0) as f:  # the disk fills up
                try:
                    while True:
                        f.write(b"\0" * 4096)
                except OSError:
                    pass
            assert wait_for(lambda: "background save" in log.read_text() and
                            "failed" in log.read_text(), 15), log.read_text()
            n = len(w.samples)
            time.sleep(3.0)  # three more save periods, all failing
            assert len(w.samples) >= n + 15 and proc.poll() is None  # still publishing
            assert log.read_text().count("failed") == 1, log.read_text()  # one warning
            filler.unlink()  # space is back
            assert wait_for(lambda: "again" in log.read_text(), 10), log.read_text()
            assert (state / "background.png").exists() and "libpng" not in log.read_text()
            assert not list(state.glob("*.tmp*"))  # no partial temporaries left on the disk
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
