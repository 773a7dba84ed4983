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


class FlowWatchdog:
    """When to send WATCHDOG=1: only while the path that proves frames flow is alive.

    The daemon's loop calls ``tick(now, ...)`` every ~0.1 s (so a stuck loop stops the pings by
    itself). It pings every ``interval_s`` (half of WATCHDOG_USEC) if

    * the worker is ready and alive (heartbeat fresh, no frame in flight past the hang timeout),
    * and either a batch was published within ``stale_s``, or the source is not delivering
      frames (a camera outage is not ours to fix by a restart: it is reported in STATUS= and the
      metrics, and the pings go on).

    A hung worker, a worker that keeps failing to start, or a loop that no longer gets results
    stops the pings; after WatchdogSec systemd restarts the unit.
    """

    def __init__(self, notifier: Notifier, interval_s: float | None = None,
                 stale_s: float = 3.0) -> None:
        self.n = notifier
        self.interval_s = notifier.watchdog_s if interval_s is None else interval_s
        self.stale_s = stale_s
        self._last_ping = 0.0
        self.pings = 0
        self.withheld_since: float | None = None
        self.reason = ""

    @staticmethod
    def flowing(*, worker_ok: bool, source_up: bool, last_result_age: float | None,
                stale_s: float) -> tuple[bool, str]:
        if not worker_ok:
            return False, "worker not healthy"
        if not source_up:
            return True, "source down (reported, not a reason to restart)"
        if last_result_age is None or last_result_age > stale_s:
            return False, "frames arrive but no batch was published"
        return True, "frames flowing"

    def tick(self, now: float, *, worker_ok: bool, source_up: bool,
             last_result_age: float | None) -> bool:
        """True if a ping was sent now."""
        if not self.interval_s or not self.n.enabled:
            return False
        ok, self.reason = self.flowing(worker_ok=worker_ok, source_up=source_up,
                                       last_result_age=last_result_age, stale_s=self.stale_s)
        if not ok:
            if self.withheld_since is None:
                self.withheld_since = now
                log.warning("watchdog pings withheld: %s", self.reason)
            return False
        if self.withheld_since is not None:
            log.info("watchdog pings resumed after %.1f s", now - self.withheld_since)
            self.withheld_since = None
        if now - self._last_ping >= self.interval_s:
            self._last_ping = now
            if self.n.watchdog():
                self.pings += 1
                return True
        return False
