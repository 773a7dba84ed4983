"""The daemon's side of the process boundary: one spawned vision worker (rspu.service.worker)
and the thread that turns its pipe into callbacks.

Supervision policy (when to restart, budget) lives in supervisor.py; this module only provides
the mechanisms: start, submit, save background, stop, kill.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import threading
import time
from typing import Callable

import msgspec

from .ring import FrameRing
from .wire import ENCODER, FROM_WORKER, Beat, FromWorker, Job, Save, Stop
from .worker import worker_main

log = logging.getLogger("rspu.daemon")

# Workers are forked from a forkserver that has already imported the vision stack: a replacement
# worker is ready in ~0.1 s instead of the ~1 s that importing numpy/OpenCV/scipy takes in a fresh
# interpreter (a SIGKILLed worker is then replaced well within 2 s, even on a loaded box).
PRELOAD = ["rspu.service.worker", "rspu.pipeline"]


def _context():
    """The multiprocessing context every process of the unit is started from (the worker, the
    view's encoder): one forkserver that already imported the vision stack."""
    try:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        return ctx
    except ValueError:  # no forkserver on this platform
        return mp.get_context("spawn")


CONTEXT = _context()


def warm_up() -> None:
    """Start the forkserver (and its imports) now, off the critical path of the first restart."""
    try:
        from multiprocessing import forkserver

        from .shm import group_signals_blocked

        if CONTEXT.get_start_method() == "forkserver":
            with group_signals_blocked():  # it outlives a group signal (rspu.service.shm)
                forkserver.ensure_running()
    except Exception as e:  # noqa: BLE001 - a cold start is slower, not broken
        log.debug("forkserver warm-up failed: %s", e)


class WorkerProcess:
    """One spawned worker and the thread that reads its replies.

    ``on_message(msg)`` is called on the reader thread for every message (Ready, Result, Saved,
    Fatal); ``on_exit(exitcode)`` once when the pipe closes (the process ended or was killed).
    Both must be thread-safe (the daemon hands them to its loop with call_soon_threadsafe).
    """

    def __init__(self, cfg_bytes: bytes, ring: FrameRing, background_path: str,
                 on_message: Callable[[FromWorker], None],
                 on_exit: Callable[[int | None], None], learned: bytes = b"",
                 masks: FrameRing | None = None) -> None:
        self._parent, child = CONTEXT.Pipe(duplex=True)
        self.proc = CONTEXT.Process(
            target=worker_main, name="rspu-worker", daemon=True,
            args=(cfg_bytes, ring.name, ring.slots, ring.shape, background_path, child, learned,
                  masks.name if masks is not None else ""))
        self._child = child
        self._on_message, self._on_exit = on_message, on_exit
        self._send_lock = threading.Lock()
        self._plock = threading.Lock()
        self._reader: threading.Thread | None = None
        self.started_at = 0.0
        self.last_beat = 0.0  # monotonic time of the worker's last message (any kind)

    @property
    def pid(self) -> int | None:
        return self.proc.pid

    def start(self) -> None:
        """Spawn the process (blocking ~10-50 ms: call it off the event loop)."""
        self.started_at = time.monotonic()
        self.proc.start()
        self._child.close()  # our copy; EOF on the parent end then means the worker is gone
        self._reader = threading.Thread(target=self._read_loop, name="rspu-worker-reader", daemon=True)
        self._reader.start()

    def _read_loop(self) -> None:
        while True:
            try:
                data = self._parent.recv_bytes()
            except (EOFError, OSError):
                break
            try:
                msg = FROM_WORKER.decode(data)
            except msgspec.DecodeError as e:
                log.error("undecodable message from worker: %s", e)
                continue
            self.last_beat = time.monotonic()
            if not isinstance(msg, Beat):
                self._on_message(msg)
        code = self._reap(2.0)
        self._close_pipe()
        self._on_exit(code)

    def _send(self, msg: msgspec.Struct) -> bool:
        try:
            with self._send_lock:
                self._parent.send_bytes(ENCODER.encode(msg))
            return True
        except (OSError, ValueError, BrokenPipeError):
            return False

    def submit(self, slot: int, seq: int, capture_ns: int, want_mask: bool = False) -> bool:
        return self._send(Job(slot, seq, capture_ns, want_mask))

    def save(self, path: str) -> bool:
        return self._send(Save(path))

    def stop(self, save_path: str = "") -> bool:
        return self._send(Stop(save_path))

    # multiprocessing's Popen is not thread-safe: two threads in waitpid() can make one of them
    # see "no exit code" for a dead child. Every reap goes through one lock.
    def _reap(self, timeout: float) -> int | None:
        with self._plock:
            if self.proc.pid is None:
                return None
            self.proc.join(timeout)
            return self.proc.exitcode

    def alive(self) -> bool:
        """Non-blocking: while another thread is reaping, report alive (its exit is on the way)."""
        if not self._plock.acquire(blocking=False):
            return True
        try:
            return self.proc.pid is not None and self.proc.is_alive()
        finally:
            self._plock.release()

    @property
    def exitcode(self) -> int | None:
        return self._reap(0.0)

    def kill(self) -> None:
        """SIGKILL and reap (blocking up to ~1 s: call it off the event loop)."""
        if self.proc.pid is None:
            return
        try:
            self.proc.kill()  # harmless if it already exited (not yet reaped: still our child)
        except (OSError, AttributeError, ValueError):
            pass
        self._reap(1.0)

    def join(self, timeout: float) -> bool:
        return self._reap(timeout) is not None

    def _close_pipe(self) -> None:
        try:
            self._parent.close()
        except OSError:
            pass
