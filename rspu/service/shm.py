"""Shared-memory housekeeping: frame rings left in /dev/shm by a daemon that was SIGKILLed.

A ring is named ``rspu-<pid>-<hex>`` after the daemon that created it. A clean shutdown unlinks
it, and multiprocessing's resource tracker usually does after a crash; when both are gone too
(the whole process group was killed, the box lost power under a tmpfs that survived), the next
start removes rings whose creator is no longer running."""

from __future__ import annotations

import contextlib
import logging
import os
import re
import signal

log = logging.getLogger("rspu.shm")

SHM_DIR = "/dev/shm"
RING_RE = re.compile(r"^rspu-(\d+)-[0-9a-f]+$")


GROUP_SIGNALS = {signal.SIGHUP, signal.SIGTERM, signal.SIGINT}


@contextlib.contextmanager
def group_signals_blocked():
    """Helper processes started inside keep SIGHUP, SIGTERM and SIGINT blocked for life, so a
    signal to the whole process group (a terminal's Ctrl-C or hangup, ``kill -TERM -PGID``) does
    not kill them under the daemon, which stops them itself: multiprocessing's resource tracker
    ignores SIGINT/SIGTERM but not SIGHUP (killed, the one relaunched at shutdown printed a
    KeyError traceback about our ring); a killed forkserver makes every worker it forked look
    dead (exit code 255), so the final background save was skipped. Workers unblock them again
    (rspu.service.worker). Per thread: a signal arriving meanwhile goes to another thread, or
    waits until the block ends."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, GROUP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def start_resource_tracker() -> None:
    from multiprocessing import resource_tracker

    with group_signals_blocked():
        resource_tracker.ensure_running()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    try:  # a recycled pid running something else does not own the ring
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmd = f.read()
        return b"rspu" in cmd or b"python" in cmd or not cmd
    except OSError:
        return True


def sweep_stale_rings(shm_dir: str = SHM_DIR) -> list[str]:
    """Remove ``rspu-<pid>-*`` segments whose daemon is gone; returns the names removed."""
    removed = []
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return removed
    for name in names:
        m = RING_RE.match(name)
        if not m or int(m.group(1)) == os.getpid() or _alive(int(m.group(1))):
            continue
        try:
            os.unlink(os.path.join(shm_dir, name))
            removed.append(name)
        except OSError:
            pass
    if removed:
        log.warning("removed %d frame ring(s) left in %s by a daemon that did not stop cleanly: %s",
                    len(removed), shm_dir, ", ".join(sorted(removed)))
    return removed
