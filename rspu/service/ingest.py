"""Ingest: the thread that pulls frames from the source, and the drop policy.

Live (and ``realtime``) sources: the newest frame wins. A frame that waits while the worker is
busy is replaced by a newer one (the older is counted as *dropped*: pipeline behind), and a
waiting frame older than ``STALE_PENDING_S`` is dropped rather than processed late, so latency
never grows. ``realtime = false`` files and folders: back-pressure instead of drops: the thread
takes the next frame only when nothing is waiting, so every frame is processed in order.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable

from ..config import SourceConfig
from .redact import redact
from .source import Frame, Source, SourceStats

log = logging.getLogger("rspu.daemon")

STALE_PENDING_S = 1.0  # a waiting frame older than this is dropped rather than processed late
POLL_S = 0.1  # the thread's longest wait for a frame (it never spins at end of file)

FrameHandler = Callable[[Frame, int], None]  # (frame, arrive_ns), called on the loop


class Ingest:
    def __init__(self, cfg: SourceConfig) -> None:
        self.ordered = not cfg.realtime
        self.src: Source | None = None
        self.pending: tuple[Frame, int] | None = None  # (frame, arrive_ns): waits for the worker
        self._stop = threading.Event()
        self._want = threading.Event()  # ordered mode: the loop asks for one more frame
        self._want.set()
        self._awaiting = True  # loop side: a frame was asked for and has not arrived yet
        self._thread: threading.Thread | None = None

    def start(self, src: Source, loop: asyncio.AbstractEventLoop, on_frame: FrameHandler) -> None:
        self.src = src
        src.start()
        self._thread = threading.Thread(target=self._run, args=(src, loop, on_frame),
                                        name="rspu-ingest", daemon=True)
        self._thread.start()

    def stats(self) -> SourceStats | None:
        return None if self.src is None else self.src.stats

    def _run(self, src: Source, loop: asyncio.AbstractEventLoop, on_frame: FrameHandler) -> None:
        """Dedicated thread: blocking ``latest()`` calls, frames handed to the loop."""
        while not self._stop.is_set():
            if self.ordered:
                if not self._want.wait(POLL_S):
                    continue
                self._want.clear()
            t0 = time.monotonic()
            try:
                f = src.latest(POLL_S)
            except Exception as e:  # noqa: BLE001 - keep ingesting; the source reconnects
                log.error("source read failed: %s", redact(str(e)))
                self._stop.wait(POLL_S)
                continue
            if f is None:  # timeout, or at once at end of file: never spin
                if self.ordered:
                    self._want.set()
                left = POLL_S - (time.monotonic() - t0)
                if left > 0:
                    self._stop.wait(left)
                continue
            arrive = time.time_ns()
            try:
                loop.call_soon_threadsafe(on_frame, f, arrive)
            except RuntimeError:  # loop closed
                return

    # ------------------------------------------------------------------ loop side
    def arrived(self) -> None:
        self._awaiting = False

    def hold(self, frame: Frame, arrive_ns: int) -> bool:
        """Keep ``frame`` until the worker is free; True if it replaced a waiting one (dropped)."""
        replaced = self.pending is not None
        self.pending = (frame, arrive_ns)
        return replaced

    def take(self) -> tuple[Frame, int] | None:
        p, self.pending = self.pending, None
        return p

    def stale(self, arrive_ns: int) -> bool:
        """Too old to be worth processing (never in ordered mode)."""
        return not self.ordered and time.time_ns() - arrive_ns > STALE_PENDING_S * 1e9

    def want_more(self) -> None:
        """Ordered mode: ask the thread for one more frame when there is room for it (nothing
        waiting and nothing already asked for); it is decoded while the worker runs."""
        if self.ordered and self.pending is None and not self._awaiting:
            self._awaiting = True
            self._want.set()

    def stop(self) -> None:
        """Stop taking frames (the source itself is stopped by the caller, bounded)."""
        self._stop.set()
        self.pending = None
