"""SIGTERM, SIGINT and SIGHUP mean "stop cleanly and keep what was learned", from the first
moment of the process on.

Why: the asyncio loop installs its own handlers only once the service is built (config loaded,
OpenCV imported: a second or more); a signal before that used to kill the process with the
default action (exit 143 / 129) and a leaked shared-memory warning, and SIGHUP (a closed
terminal, ``kill -HUP``) was never handled. ``install()`` is called by the CLI before the command
module is even imported; the daemon then takes over with its loop handlers and watches the same
event for signals that came earlier.
"""

from __future__ import annotations

import signal
import threading

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)

_event: threading.Event | None = None
_received: list[str] = []


def install() -> threading.Event:
    """Handlers that set (and return) the process-wide stop event instead of dying; only in the
    main thread (elsewhere signal handlers cannot be set: the event is returned unset)."""
    global _event
    if _event is None:
        _event = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in STOP_SIGNALS:
            signal.signal(sig, _handler)
    return _event


def _handler(signum: int, _frame: object) -> None:
    _received.append(signal.Signals(signum).name)
    assert _event is not None
    _event.set()


def event() -> threading.Event | None:
    """The stop event if ``install()`` ran in this process, else None."""
    return _event


def received() -> str:
    """Name of the first stop signal received ("" if none)."""
    return _received[0] if _received else ""
