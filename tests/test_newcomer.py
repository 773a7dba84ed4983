"""Frictions found by trying rspu as a new user would, each now a test."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.unit
def test_eval_plot_without_matplotlib_exits_2_with_the_install_hint(monkeypatch, capsys, tmp_path):
    from rspu.cmd import eval as evaluate

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as after a plain `pip install .`
    called = []
    monkeypatch.setattr(evaluate, "run_eval", lambda a: called.append(a))
    args = argparse.Namespace(plot=str(tmp_path / "x.png"))
    assert evaluate.main(args) == 2
    err = capsys.readouterr().err
    assert "rspu[eval]" in err and "matplotlib" in err
    assert not called  # said before the scoring, not after it


@pytest.mark.service
def test_demo_help_documents_every_option_with_defaults():
    r = subprocess.run([sys.executable, "-m", "rspu", "demo", "--help"], capture_output=True,
                       text=True, timeout=60, cwd=ROOT)
    out = " ".join(r.stdout.split())
    for opt, words in (("--seed", "random seed"), ("--zenoh-listen", "endpoint"),
                       ("--cache", "reused")):
        assert opt in out and words in out, (opt, out)
    assert "(default: 7)" in out and "(default: tcp/127.0.0.1:7447)" in out


@pytest.mark.unit
def test_preview_labels_drawn_once_and_a_legend():
    from rspu.geometry.camera import FisheyeCamera
    from rspu.messages import TrackBatch
    from rspu.service.preview import annotate

    K = np.array([[100.0, 0, 159.5], [0, 100.0, 159.5], [0, 0, 1]])
    cam = FisheyeCamera(K, np.zeros(4), np.diag([1.0, -1.0, -1.0]), np.array([0, 0, 9.5]), 320,
                        320)
    frame = np.full((320, 320, 3), 128, np.uint8)
    b = TrackBatch(site="t", seq=1, capture_ns=1, publish_ns=2, objects=[])
    img = annotate(frame, b, cam)
    legend = img[320 - 60:, :160]
    assert (legend == (0, 0, 255)).all(axis=2).any()  # the "stopped" swatch
    assert (legend == (0, 255, 255)).all(axis=2).any()  # the "moving" swatch


# ---------------------------------------------------------------------- help, status, router
def _help(*cmd: str) -> str:
    r = subprocess.run([sys.executable, "-m", "rspu", *cmd, "--help"], capture_output=True,
                       text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return r.stdout


def _commands() -> list[tuple[str, ...]]:
    from rspu.cli import COMMANDS

    out = [(c,) for c in COMMANDS if c not in ("calibrate", "zones")]
    return out + [("calibrate", "pose"), ("calibrate", "intrinsics"), ("calibrate", "check"),
                  ("zones", "suggest")]


@pytest.mark.service
def test_every_option_of_every_command_is_explained_and_shows_its_default_once():
    """The class behind "bench --seed has no help", "(default tcp/...) (default: None)",
    "calibrate check has no description": every option of every command has a help text, a
    default appears at most once and never as None, and the command has a description."""
    import argparse
    import importlib

    from rspu.cli import COMMANDS, HelpFormatter

    for cmd in _commands():
        mod = importlib.import_module(COMMANDS[cmd[0]][0])
        p = argparse.ArgumentParser(prog=f"rspu {cmd[0]}", formatter_class=HelpFormatter)
        mod.add_arguments(p)
        if len(cmd) > 1:
            sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
            p = sub.choices[cmd[1]]
            assert p.description, f"rspu {' '.join(cmd)} has no description"
        for a in p._actions:
            if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            assert a.help and len(a.help) > 8, f"rspu {' '.join(cmd)} {a.option_strings}: no help"
        text = " ".join(_help(*cmd).split())
        assert "(default: None)" not in text, (cmd, text)
        for opt in re.findall(r"(--[\w-]+) [^-]*?\(default[: ][^)]*\)[^-]*?\(default", text):
            raise AssertionError(f"rspu {' '.join(cmd)} {opt}: two defaults in: {text}")


@pytest.mark.service
def test_version_and_the_demo_banner_name_real_commands():
    r = subprocess.run([sys.executable, "-m", "rspu", "--version"], capture_output=True,
                       text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0 and re.fullmatch(r"\d+\.\d+\.\d+\s*", r.stdout)
    demo = (ROOT / "rspu" / "cmd" / "demo.py").read_text()
    assert "Zenoh get" not in demo and "rspu status {site}" in demo
    assert "READY=1 sent: %s" not in (ROOT / "rspu" / "service" / "daemon.py").read_text()
    readme = (ROOT / "README.md").read_text()
    assert "| grep rspu_`" not in readme  # the quick start picks the lines that matter


def _unit(tmp: Path, zenoh_sec: dict):
    from tests.helpers.daemon import start_daemon, write_config
    from tests.helpers.net import free_port
    from tests.helpers.video import make_video

    video = make_video(tmp / "v.mp4", 160, 3.0)
    cfg = write_config(tmp, video, 160, metrics=f"127.0.0.1:{free_port()}", site="nc",
                       source={"loop": True}, zenoh_sec=zenoh_sec,
                       extra={"background": {"bootstrap_frames": 5}})
    return start_daemon(cfg, tmp / "daemon.log")


@pytest.mark.service
def test_status_asks_a_running_unit(tmp_path):
    import json as _json

    from tests.helpers.daemon import stop_daemon
    from tests.helpers.net import free_port, wait_for

    ep = f"tcp/127.0.0.1:{free_port()}"
    proc = _unit(tmp_path, {"mode": "peer", "listen": [ep], "connect": []})
    try:
        log = tmp_path / "daemon.log"
        assert wait_for(lambda: "first batch published" in log.read_text(), 60), log.read_text()
        assert "READY=1" not in log.read_text()  # not under systemd: nothing to say about it
        r = subprocess.run([sys.executable, "-m", "rspu", "status", "nc", "--connect", ep,
                            "--timeout", "5"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        st = _json.loads(r.stdout)
        assert st["site"] == "nc" and st["source"]["state"] in ("up", "eof") and "worker" in st
        stop_daemon(proc)
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.service
def test_client_unit_says_once_that_its_router_is_gone_and_when_it_is_back(tmp_path):
    from tests.helpers.daemon import stop_daemon
    from tests.helpers.net import free_port, wait_for

    ep = f"tcp/127.0.0.1:{free_port()}"

    def router() -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-m", "rspu", "router", "--listen", ep],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    r = router()
    proc = _unit(tmp_path, {"mode": "client", "listen": [], "connect": [ep]})
    log = tmp_path / "daemon.log"
    try:
        assert wait_for(lambda: "first batch published" in log.read_text(), 60), log.read_text()
        r.terminate()
        r.wait(10)
        assert wait_for(lambda: "no router connected" in log.read_text(), 10), log.read_text()
        time.sleep(3.0)  # several checks later: still one line
        assert log.read_text().count("no router connected") == 1, log.read_text()
        r = router()
        assert wait_for(lambda: "router connected again" in log.read_text(), 15), log.read_text()
        stop_daemon(proc)
        assert proc.returncode == 0
    finally:
        for p in (proc, r):
            if p.poll() is None:
                p.kill()
                p.wait()
