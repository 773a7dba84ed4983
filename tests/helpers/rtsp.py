"""Reusable helpers to run the real RTSP test server (tests/helpers/rtsp_server.py) from tests.

    from tests.helpers.net import free_port
    from tests.helpers.rtsp import requires_rtsp, rtsp_available, rtsp_server

    @requires_rtsp
    def test_x():
        with rtsp_server(free_port(), pattern=True) as url:
            ...

``RtspServer`` gives finer control (kill / restart on the same port / SIGSTOP / SIGCONT) for
fault-injection tests. The server runs under Debian's /usr/bin/python3 (the only interpreter
with ``gi``); tests are skipped with a reason when it or gst-rtsp-server is missing.
"""

from __future__ import annotations

import contextlib
import functools
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Iterator

import pytest

SYSTEM_PYTHON = os.environ.get("RSPU_GI_PYTHON", "/usr/bin/python3")
SERVER = str(Path(__file__).with_name("rtsp_server.py"))


@functools.lru_cache(maxsize=1)
def rtsp_unavailable_reason() -> str:
    """'' when the RTSP server can run here, else why not."""
    if not os.path.exists(SYSTEM_PYTHON):
        return f"{SYSTEM_PYTHON} not found"
    code = (
        "import gi; gi.require_version('Gst','1.0'); gi.require_version('GstRtspServer','1.0');"
        "from gi.repository import Gst, GstRtspServer; Gst.init(None);"
        "assert Gst.ElementFactory.find('x264enc'), 'x264enc missing (gstreamer1.0-plugins-ugly)';"
        "assert Gst.ElementFactory.find('rtph264pay'), 'rtph264pay missing (plugins-good)'"
    )
    try:
        r = subprocess.run([SYSTEM_PYTHON, "-c", code], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"cannot run {SYSTEM_PYTHON}: {e}"
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["?"])[-1]
        return f"gst-rtsp-server not usable via {SYSTEM_PYTHON} ({last}); run .ci/install-system-deps.sh"
    return ""


def rtsp_available() -> bool:
    return not rtsp_unavailable_reason()


def rtsp_required() -> bool:
    """In CI (CI=true) or with RSPU_REQUIRE_RTSP=1 a missing server is a failure, not a skip."""
    flag = os.environ.get("RSPU_REQUIRE_RTSP", os.environ.get("CI", ""))
    return flag.strip().lower() in ("1", "true", "yes")


class _RequiresRtsp:
    """``@requires_rtsp``: the rtsp mark plus a skip (or, when required, a failure) with reason."""

    def __call__(self, fn):
        reason = rtsp_unavailable_reason()
        if reason and rtsp_required():
            @functools.wraps(fn)
            def failing(*_a, **_k):
                pytest.fail(f"RTSP tests are required here (CI / RSPU_REQUIRE_RTSP) but: {reason}")

            return pytest.mark.rtsp(failing)
        return pytest.mark.rtsp(pytest.mark.skipif(bool(reason), reason=reason or "ok")(fn))


requires_rtsp = _RequiresRtsp()


class RtspServer:
    """The server subprocess, with fault injection: kill(), start(), freeze(), thaw()."""

    def __init__(self, port: int, file: str | None = None, pattern: bool = True, mount: str = "/cam",
                 width: int = 320, height: int = 240, fps: int = 10, user: str = "",
                 password: str = "", extra: list[str] | None = None) -> None:
        self.port, self.mount = port, mount
        args = [SYSTEM_PYTHON, SERVER, "--port", str(port), "--mount", mount]
        if file:
            args += ["--file", str(file)]
        else:
            args += ["--pattern", "--width", str(width), "--height", str(height), "--fps", str(fps)]
        if user:
            args += ["--user", user, "--password", password]
        self.args = args + list(extra or [])
        self.proc: subprocess.Popen | None = None
        self._err = None
        cred = f"{user}:{password}@" if user else ""
        self.url = f"rtsp://{cred}127.0.0.1:{port}{mount}"

    def start(self, timeout: float = 15.0) -> str:
        """Start (or restart on the same port) and wait for READY. Returns the URL."""
        deadline = time.monotonic() + timeout
        while True:
            # stderr to a file, never a pipe: a full pipe would block (stall) the server.
            self._err = tempfile.TemporaryFile(mode="w+")
            self.proc = subprocess.Popen(self.args, stdout=subprocess.PIPE, stderr=self._err,
                                         text=True, bufsize=1)
            line = self._read_line(deadline)
            if line.startswith("READY"):
                return self.url
            self.proc.poll()
            self._err.seek(0)
            err = self._err.read()
            self.kill()
            if time.monotonic() > deadline or "cannot listen" not in err:
                raise RuntimeError(f"RTSP server did not start: {line!r} {err.strip()[-500:]}")
            time.sleep(0.1)  # port still in TIME_WAIT/bound by the dying process: retry

    def _read_line(self, deadline: float) -> str:
        assert self.proc is not None and self.proc.stdout is not None
        while time.monotonic() < deadline:
            r, _, _ = select.select([self.proc.stdout], [], [], 0.1)
            if r:
                return self.proc.stdout.readline().strip()
            if self.proc.poll() is not None:
                return ""
        return ""

    def kill(self) -> None:
        """SIGKILL (a crashed camera) and reap."""
        if self.proc is None:
            return
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGCONT)
                self.proc.kill()
        self.proc.wait(timeout=5)
        for f in (self.proc.stdout, self._err):
            if f is not None:
                f.close()
        self.proc = None

    def freeze(self) -> None:
        """SIGSTOP: the socket stays open but nothing is sent (a hung camera)."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGSTOP)

    def thaw(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGCONT)

    def __enter__(self) -> "RtspServer":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()


@contextlib.contextmanager
def rtsp_server(port: int, file: str | None = None, pattern: bool = True, **kw) -> Iterator[str]:
    """Run the RTSP server on ``port`` for the duration of the block; yields its URL."""
    srv = RtspServer(port, file=file, pattern=pattern, **kw)
    srv.start()
    try:
        yield srv.url
    finally:
        srv.kill()


if __name__ == "__main__":  # quick manual check
    print(rtsp_unavailable_reason() or "rtsp server available", file=sys.stderr)
