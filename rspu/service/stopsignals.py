"""SIGTERM, SIGINT and SIGHUP mean "stop cleanly and keep what was learned", from the first
moment of the process on.

Why: the asyncio loop installs its own handlers only once the service is built (config loaded,
OpenCV imported: a second or more); a signal before that used to kill the process with the
default action (exit 143 / 129) and a leaked shared-memory warning, and SIGHUP (a closed
terminal, ``kill -HUP``) was never handled. ``install()`` is called by the CLI before the command
module is even imported. Until the service starts building anything (``defer()``, called by
``serve``) nothing has been learned or allocated, so a signal exits at once, with 0 and one
line; importing OpenCV and Zenoh can take seconds on a busy box and a stop must not wait for
it. From ``defer()`` on a signal only sets the event, which the daemon watches (and then its loop
handlers take over).
"""

from __future__ import annotations

import os
import signal
import threading

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)

_event: threading.Event | None = None
_received: list[str] = []
_exit_now = False  # before defer(): nothing to save or free yet


def install(exit_at_once: bool = False) -> threading.Event:
    """Handlers that set (and return) the process-wide stop event instead of dying; with
    ``exit_at_once`` a signal before ``defer()`` exits 0 right away. Only in the main thread
    (elsewhere signal handlers cannot be set: the event is returned unset)."""
    global _event, _exit_now
    if _event is None:
        _event = threading.Event()
    _exit_now = exit_at_once
    if threading.current_thread() is threading.main_thread():
        for sig in STOP_SIGNALS:
            signal.signal(sig, _handler)
    return _event


def defer() -> None:
    """From now on a signal sets the event: the service has state to save and things to free."""
    global _exit_now
    _exit_now = False


def _handler(signum: int, _frame: object) -> None:
    name = signal.Signals(signum).name
    _received.append(name)
    if _exit_now:
        os.write(2, f"rspu: stopped ({name}) before the service started\n".encode())
        os._exit(0)
    assert _event is not None
    _event.set()


def event() -> threading.Event | None:
    """The stop event if ``install()`` ran in this process, else None."""
    return _event


def received() -> str:
    """Name of the first stop signal received ("" if none)."""
    return _received[0] if _received else ""
