"""A bounded queue with a thread of its own: how the live service's side outputs (CPMs, ROS 2)
take each batch without the event loop ever waiting for them.

``submit`` only appends (microseconds); when the thread falls behind, the oldest waiting item
is dropped and counted (the next batch restates every object, and a keep-last subscriber would
drop it too). The thread calls ``handle`` for each item in order; an exception there is logged
and counted, never raised into the loop. ``close`` finishes what is queued, bounded.
"""

from __future__ import annotations

import collections
import logging
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")


class Outbox(Generic[T]):
    def __init__(self, name: str, handle: Callable[[T], None], *, backlog: int = 4,
                 on_dropped: Callable[[int], None] | None = None,
                 log: logging.Logger | None = None, what: Callable[[T], str] = str,
                 before: Callable[[], bool] | None = None) -> None:
        """``name`` is the thread's; ``handle(item)`` runs on the thread; ``before()`` runs there
        once first (set-up that may be slow, e.g. loading ASN.1) and returning False ends the
        thread; ``what(item)`` is the log line of a failed item ("CPM for batch seq 3")."""
        self.name = name
        self._handle, self._before, self._what = handle, before, what
        self._on_dropped = on_dropped
        self._log = log or logging.getLogger("rspu")
        self._q: collections.deque[T] = collections.deque()
        self._backlog = backlog
        self._cv = threading.Condition()
        self._stop = False
        self._thread: threading.Thread | None = None
        self.dropped = 0
        self.errors = 0

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    # -- event loop side: never blocks -------------------------------------------------------
    def submit(self, item: T) -> None:
        with self._cv:
            if self._stop:
                return
            self._q.append(item)
            drop = len(self._q) - self._backlog
            for _ in range(max(drop, 0)):
                self._q.popleft()
            self._cv.notify()
        if drop > 0:
            self.dropped += drop
            if self._on_dropped:
                self._on_dropped(drop)

    # -- the thread ------------------------------------------------------------------------------
    def _run(self) -> None:
        if self._before is not None and not self._before():
            return
        while True:
            with self._cv:
                while not self._q and not self._stop:
                    self._cv.wait()
                if not self._q and self._stop:
                    return
                item = self._q.popleft()
            try:
                self._handle(item)
            except Exception:  # noqa: BLE001 - a side output must not take the tracks down
                self.errors += 1
                self._log.exception("%s failed", self._what(item))

    def close(self, timeout: float = 1.0) -> None:
        """Finish what is queued (bounded by ``timeout``) and stop the thread."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(timeout)
