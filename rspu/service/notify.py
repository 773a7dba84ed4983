"""systemd readiness/watchdog notification (``sd_notify``) without a dependency.

systemd passes ``NOTIFY_SOCKET`` (a filesystem path, or ``@name`` for an abstract-namespace
socket) to a ``Type=notify`` service and ``WATCHDOG_USEC`` (+ ``WATCHDOG_PID``) when
``WatchdogSec=`` is set. A notification is one datagram of newline-separated ``KEY=VALUE``
assignments: ``READY=1``, ``WATCHDOG=1``, ``STOPPING=1``, ``STATUS=...``.

Outside systemd (no ``NOTIFY_SOCKET``) every call is a cheap no-op, so the daemon calls it
unconditionally. Errors sending are swallowed (logged once): notification must never take the
service down.
"""

from __future__ import annotations

import logging
import os
import socket
import threading

log = logging.getLogger("rspu.notify")


def _address(raw: str) -> str | bytes | None:
    if not raw:
        return None
    if raw.startswith("@"):  # abstract namespace: leading NUL byte instead of '@'
        return b"\0" + raw[1:].encode()
    if raw.startswith("/"):
        return raw
    return None  # vsock:... and other forms are not supported


def watchdog_interval(env: dict | None = None) -> float | None:
    """Seconds between WATCHDOG=1 pings (half of WATCHDOG_USEC), or None if no watchdog.

    Honors WATCHDOG_PID: if it names another process the watchdog is not ours.
    """
    env = os.environ if env is None else env
    usec = env.get("WATCHDOG_USEC", "")
    try:
        v = int(usec)
    except ValueError:
        return None
    if v <= 0:
        return None
    pid = env.get("WATCHDOG_PID", "")
    if pid:
        try:
            if int(pid) != os.getpid():
                return None
        except ValueError:
            return None
    return v / 2e6


class Notifier:
    """Sends sd_notify datagrams to ``NOTIFY_SOCKET`` (read once at construction)."""

    def __init__(self, socket_path: str | None = None, env: dict | None = None) -> None:
        env = os.environ if env is None else env
        raw = env.get("NOTIFY_SOCKET", "") if socket_path is None else socket_path
        self.address = _address(raw)
        self.watchdog_s = watchdog_interval(env)
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self._warned = False
        self.ready_sent = False
        self.stopping_sent = False

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def send(self, **fields: object) -> bool:
        """notify(READY=1, STATUS="...") -> one datagram. Returns True if it was sent."""
        if self.address is None or not fields:
            return False
        msg = "\n".join(f"{k}={_clean(v)}" for k, v in fields.items()).encode()
        with self._lock:
            try:
                if self._sock is None:
                    self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.sendto(msg, self.address)
                return True
            except OSError as e:
                if not self._warned:
                    self._warned = True
                    log.warning("sd_notify to %r failed: %s", self.address, e)
                return False

    def ready(self, status: str | None = None) -> bool:
        if self.ready_sent:
            return False
        self.ready_sent = True
        return self.send(READY=1, **({"STATUS": status} if status else {}))

    def watchdog(self) -> bool:
        return self.send(WATCHDOG=1)

    def status(self, text: str) -> bool:
        return self.send(STATUS=text)

    def stopping(self, status: str = "stopping") -> bool:
        if self.stopping_sent:
            return False
        self.stopping_sent = True
        return self.send(STOPPING=1, STATUS=status)

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None


def _clean(v: object) -> str:
    return str(v).replace("\n", " ")


def notify(**fields: object) -> bool:
    """One-shot: ``notify(READY=1)``."""
    n = Notifier()
    try:
        return n.send(**fields)
    finally:
        n.close()
