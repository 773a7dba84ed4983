"""systemd integration: the sd_notify datagrams (systemd's side of NOTIFY_SOCKET played here) and
the unit files, checked by systemd's own ``systemd-analyze verify``."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

from rspu.service.notify import Notifier, notify, watchdog_interval

ROOT = Path(__file__).resolve().parent.parent
DEPLOY = ROOT / "deploy"


class FakeSystemd:
    """The receiving end of NOTIFY_SOCKET: a bound AF_UNIX datagram socket."""

    def __init__(self, path: str | None = None, abstract: str | None = None) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        if abstract:
            self.sock.bind(b"\0" + abstract.encode())
            self.env = "@" + abstract
        else:
            self.sock.bind(path)
            self.env = path
        self.sock.settimeout(2.0)

    def recv(self) -> dict[str, str]:
        data = self.sock.recv(4096).decode()
        return dict(line.split("=", 1) for line in data.split("\n") if line)

    def close(self) -> None:
        self.sock.close()


@pytest.mark.unit
def test_notify_path_socket(tmp_path):
    sd = FakeSystemd(path=str(tmp_path / "notify"))
    try:
        n = Notifier(env={"NOTIFY_SOCKET": sd.env})
        assert n.enabled
        assert n.ready("fps 10.0")
        assert sd.recv() == {"READY": "1", "STATUS": "fps 10.0"}
        assert not n.ready()  # READY is sent once
        assert n.watchdog() and sd.recv() == {"WATCHDOG": "1"}
        assert n.status("a\nb") and sd.recv() == {"STATUS": "a b"}  # one line
        assert n.stopping() and sd.recv() == {"STOPPING": "1", "STATUS": "stopping"}
        n.close()
    finally:
        sd.close()


@pytest.mark.unit
def test_notify_abstract_socket():
    name = f"rspu-test-{os.getpid()}"
    sd = FakeSystemd(abstract=name)
    try:
        n = Notifier(env={"NOTIFY_SOCKET": "@" + name})
        assert n.watchdog()
        assert sd.recv() == {"WATCHDOG": "1"}
    finally:
        sd.close()


@pytest.mark.unit
def test_notify_without_systemd_is_a_noop(tmp_path, monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    assert not notify(READY=1)
    n = Notifier(env={})
    assert not n.enabled and not n.watchdog()
    # a socket that vanished: no exception, returns False
    n = Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "gone")})
    assert not n.watchdog() and not n.watchdog()
    assert not Notifier(env={"NOTIFY_SOCKET": "vsock:2:1"}).enabled


@pytest.mark.unit
def test_watchdog_usec_parsing():
    pid = str(os.getpid())
    assert watchdog_interval({"WATCHDOG_USEC": "10000000"}) == 5.0
    assert watchdog_interval({"WATCHDOG_USEC": "10000000", "WATCHDOG_PID": pid}) == 5.0
    assert watchdog_interval({"WATCHDOG_USEC": "10000000", "WATCHDOG_PID": "1"}) is None
    for bad in ("", "0", "-5", "abc", "1.5"):
        assert watchdog_interval({"WATCHDOG_USEC": bad}) is None
    assert watchdog_interval({}) is None


def _verify(tmp_path: Path, unit: str, instance: str | None = None) -> subprocess.CompletedProcess:
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze not installed (Debian package systemd)")
    # verify checks that ExecStart= binaries exist: point them at a stand-in executable
    stub = tmp_path / "rspu"
    stub.write_text("#!/bin/sh\nexit 0\n")
    stub.chmod(0o755)
    text = (DEPLOY / unit).read_text().replace("/usr/local/bin/rspu", str(stub))
    (tmp_path / unit).write_text(text)
    target = tmp_path / (unit.replace("@.", f"@{instance}.") if instance else unit)
    return subprocess.run([tool, "verify", str(target)], capture_output=True, text=True,
                          timeout=60, cwd=tmp_path)


@pytest.mark.unit
@pytest.mark.parametrize("unit,instance", [("rspu@.service", "north"), ("rspu.service", None)])
def test_systemd_analyze_verify(tmp_path, unit, instance):
    r = _verify(tmp_path, unit, instance)
    out = (r.stdout + r.stderr).strip()
    # verify exits 0 even on ignored (mis-spelt) settings: any output is a finding
    assert r.returncode == 0 and not out, out


@pytest.mark.unit
def test_template_unit_contract():
    text = (DEPLOY / "rspu@.service").read_text()
    kv = {}
    for line in text.splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            k, _, v = line.partition("=")
            kv.setdefault(k.strip(), v.strip())
    assert kv["Type"] == "notify" and int(kv["WatchdogSec"]) > 0
    assert "/etc/rspu/%i.toml" in kv["ExecStart"] and "--state" in kv["ExecStart"]
    assert kv["StateDirectory"] == "rspu/%i"
    assert kv["RestartPreventExitStatus"] == "2"
    # the hardening of the single-camera unit is all there
    old = (DEPLOY / "rspu.service").read_text()
    for key in ("NoNewPrivileges", "ProtectSystem", "ProtectHome", "PrivateTmp", "User"):
        assert f"{key}=" in old and kv[key] == dict(
            ln.split("=", 1) for ln in old.splitlines() if ln.startswith(f"{key}="))[key]
    assert kv["ReadWritePaths"] == "/var/lib/rspu/%i"


@pytest.mark.unit
def test_systemd_analyze_catches_a_broken_unit(tmp_path):
    """The verify test above would notice a mistake (guards against a silently passing tool)."""
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze not installed (Debian package systemd)")
    bad = (DEPLOY / "rspu@.service").read_text().replace("Type=notify", "Type=notifyy")
    (tmp_path / "rspu@.service").write_text(bad.replace("/usr/local/bin/rspu", "/bin/true"))
    r = subprocess.run([tool, "verify", str(tmp_path / "rspu@x.service")], capture_output=True,
                       text=True, timeout=60)
    assert "Type" in (r.stdout + r.stderr) or "type" in (r.stdout + r.stderr)


@pytest.mark.unit
def test_flow_watchdog_policy(tmp_path):
    from rspu.service.notify import FlowWatchdog

    sd = FakeSystemd(path=str(tmp_path / "n"))
    try:
        wd = FlowWatchdog(Notifier(env={"NOTIFY_SOCKET": sd.env}), interval_s=0.5, stale_s=2.0)
        t = 100.0
        assert wd.tick(t, worker_ok=True, source_up=True, last_result_age=0.1)
        assert sd.recv() == {"WATCHDOG": "1"}
        assert not wd.tick(t + 0.2, worker_ok=True, source_up=True, last_result_age=0.1)  # rate
        # hung worker: no pings however long
        assert not any(wd.tick(t + 1 + i, worker_ok=False, source_up=True, last_result_age=0.1)
                       for i in range(5))
        # frames arrive but nothing is published (stuck pipeline): no pings
        assert not wd.tick(t + 10, worker_ok=True, source_up=True, last_result_age=5.0)
        # camera outage: reported elsewhere, pings go on
        assert wd.tick(t + 11, worker_ok=True, source_up=False, last_result_age=60.0)
        assert wd.pings == 2
    finally:
        sd.close()


@pytest.mark.unit
def test_sweep_stale_rings(tmp_path):
    import subprocess
    import sys

    from rspu.service.shm import sweep_stale_rings

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    (tmp_path / f"rspu-{dead}-deadbeef").write_bytes(b"x")
    (tmp_path / f"rspu-{os.getpid()}-0123abcd").write_bytes(b"x")  # ours: kept
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    (tmp_path / f"rspu-{live.pid}-00ff").write_bytes(b"x")  # a live python: kept
    (tmp_path / "other.zenoh").write_bytes(b"x")
    try:
        assert sweep_stale_rings(str(tmp_path)) == [f"rspu-{dead}-deadbeef"]
    finally:
        live.kill()
        live.wait()
    assert sorted(os.listdir(tmp_path)) == sorted([f"rspu-{os.getpid()}-0123abcd",
                                                   f"rspu-{live.pid}-00ff", "other.zenoh"])


# ------------------------------------------------------------------ the real daemon under a fake systemd
@pytest.mark.service
def test_daemon_notifies_ready_watchdog_status_stopping(tmp_path):
    """systemd's side of NOTIFY_SOCKET against a real ``rspu run``: READY=1 after the first batch,
    WATCHDOG=1 every WATCHDOG_USEC/2 while frames flow and also while the camera is gone (end of
    file here), none once the worker hangs (SIGSTOP, no restart budget), STOPPING=1 at SIGTERM."""
    import signal
    import sys
    import threading
    import time

    import zenoh

    from tests.helpers.daemon import REPO, Watcher, write_config
    from tests.helpers.net import free_port, wait_for
    from tests.helpers.video import make_video
    from tests.helpers.zenoh_conf import zconf

    sd = FakeSystemd(path=str(tmp_path / "notify.sock"))
    sd.sock.settimeout(0.2)
    got: list[tuple[float, dict]] = []
    done = threading.Event()

    def recv() -> None:
        while not done.is_set():
            try:
                got.append((time.monotonic(), sd.recv()))
            except (socket.timeout, OSError):
                continue

    threading.Thread(target=recv, daemon=True).start()
    ep = f"tcp/127.0.0.1:{free_port()}"
    video = make_video(tmp_path / "v.mp4", 160, 4.0)
    cfg = write_config(tmp_path, video, 160, metrics="", site="sd",
                       source={"loop": False}, worker={"restart_budget": 0},
                       zenoh_sec={"mode": "peer", "listen": [ep], "connect": []},
                       extra={"background": {"bootstrap_frames": 3}})
    env = dict(os.environ, NOTIFY_SOCKET=sd.env, WATCHDOG_USEC="1000000", PYTHONUNBUFFERED="1",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    log = open(tmp_path / "daemon.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "rspu", "run", "--config", str(cfg)],
                            stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO)

    def kinds(since: float = 0.0) -> list[str]:
        return [k for t, d in list(got) if t >= since for k in d]

    def pings(a: float, b: float) -> int:
        return sum(1 for t, d in list(got) if a <= t < b and "WATCHDOG" in d)

    try:
        with zenoh.open(zconf("peer", connect=[ep])) as sess:
            w = Watcher(sess, "sd")
            assert wait_for(lambda: "READY" in kinds(), 40), (tmp_path / "daemon.log").read_text()
            t_ready = next(t for t, d in got if "READY" in d)
            assert pings(0, t_ready) == 0  # no pings before READY
            assert wait_for(lambda: len(w.samples) >= 1, 2)
            # frames flowing: a ping every 0.5 s
            t0 = time.monotonic()
            time.sleep(2.0)
            assert pings(t0, t0 + 2.0) >= 3, got
            assert any("fps" in d.get("STATUS", "") for _, d in got)
            # the clip ends (the "camera" is gone): reported, and the pings go on
            assert wait_for(lambda: (w.status() or {}).get("source", {}).get("state") == "eof", 15)
            t1 = time.monotonic()
            time.sleep(2.0)
            assert pings(t1, t1 + 2.0) >= 3, "pings stopped during a camera outage"
            assert any("source eof" in d.get("STATUS", "") for t, d in got if t >= t1)
            # the worker hangs and cannot be replaced (budget 0): the pings stop
            wpid = w.status()["worker"]["pid"]
            os.kill(wpid, signal.SIGSTOP)
            t2 = time.monotonic()
            time.sleep(1.2)  # heartbeat timeout 0.7 s + a watchdog tick
            t3 = time.monotonic()
            time.sleep(3.0)
            assert pings(t3, t3 + 3.0) == 0, "a hung worker must stop the watchdog pings"
            assert proc.poll() is None  # the daemon itself stays up (systemd decides)
            print(f"\nsd_notify: READY {t_ready - t0 + 2.0:.1f} s before measurement, last ping "
                  f"{max(t for t, d in got if 'WATCHDOG' in d) - t2:.2f} s after SIGSTOP")
            try:
                os.kill(wpid, signal.SIGCONT)
            except ProcessLookupError:
                pass
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=10)
            assert wait_for(lambda: "STOPPING" in kinds(t3), 2)
            assert proc.returncode == 0
    finally:
        done.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        sd.close()
