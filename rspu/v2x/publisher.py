"""CPMs beside the tracks: ``rspu/<site>/cpm``, raw UPER bytes, off the tracks path.

The daemon hands each batch to :meth:`CpmPublisher.submit` *after* the tracks batch was put. That
call only appends to a bounded queue (microseconds); a thread of its own runs the generation
rules, encodes and puts the message(s). If it falls behind, the oldest waiting batch is dropped
and counted (the next batch restates every object that is due), so the event loop never waits
for the encoder. The first message pays the ASN.1 load (~0.1-1 s); ``start`` does it up front on
the thread, before any batch arrives.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Callable

from ..messages import TrackBatch
from .cpm import CpmMessage
from .stream import CpmStream

log = logging.getLogger("rspu.v2x")

ENCODING_NAME = "application/x-etsi-cpm+uper"  # Zenoh encoding: ETSI CPM, UPER
ENCODING_SCHEMA = "ts103324-v2.1.1"


def cpm_key(site_id: str) -> str:
    return f"rspu/{site_id}/cpm"


def zenoh_encoding():
    import zenoh

    return zenoh.Encoding(ENCODING_NAME).with_schema(ENCODING_SCHEMA)


class CpmPublisher:
    """Owns the CPM thread and the Zenoh publisher declared on the service's session."""

    def __init__(self, make_stream: Callable[[], CpmStream], site_id: str, *,
                 on_sent: Callable[[list[CpmMessage], float], None] | None = None,
                 on_dropped: Callable[[int], None] | None = None, backlog: int = 4) -> None:
        self._make_stream = make_stream
        self.key = cpm_key(site_id)
        self._on_sent, self._on_dropped = on_sent, on_dropped
        self._q: collections.deque = collections.deque()
        self._backlog = backlog
        self._cv = threading.Condition()
        self._stop = False
        self._thread: threading.Thread | None = None
        self._pub = None
        self.stream: CpmStream | None = None
        self.dropped = 0
        self.errors = 0
        self.ready = threading.Event()

    def start(self, session) -> None:
        """Declare the publisher on ``session`` (a zenoh.Session, or None for tests) and start."""
        if session is not None:
            import zenoh

            self._pub = session.declare_publisher(
                self.key, encoding=zenoh_encoding(),
                congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.DATA)
        self._thread = threading.Thread(target=self._run, name="cpm", daemon=True)
        self._thread.start()

    # -- event loop side: never blocks -------------------------------------------------------
    def submit(self, batch: TrackBatch) -> None:
        with self._cv:
            if self._stop:
                return
            self._q.append(batch)
            drop = len(self._q) - self._backlog
            for _ in range(max(drop, 0)):
                self._q.popleft()
            self._cv.notify()
        if drop > 0:
            self.dropped += drop
            if self._on_dropped:
                self._on_dropped(drop)

    # -- CPM thread ----------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self.stream = self._make_stream()  # loads/compiles the ASN.1 once, here
        except Exception:  # noqa: BLE001 - a broken CPM setup must not take the tracks down
            log.exception("CPM encoder could not be set up; no CPMs will be published")
            self.ready.set()
            return
        self.ready.set()
        while True:
            with self._cv:
                while not self._q and not self._stop:
                    self._cv.wait()
                if not self._q and self._stop:
                    return
                batch = self._q.popleft()
            try:
                t0 = time.perf_counter()
                msgs = self.stream.feed(batch)
                enc_s = time.perf_counter() - t0
                for m in msgs:
                    if self._pub is not None:
                        self._pub.put(m.data)
                if msgs and self._on_sent:
                    self._on_sent(msgs, enc_s)
            except Exception:  # noqa: BLE001
                self.errors += 1
                log.exception("CPM for batch seq %s failed", getattr(batch, "seq", "?"))

    def close(self, timeout: float = 1.0) -> None:
        """Finish what is queued (bounded by ``timeout``), stop the thread, undeclare."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(timeout)
        if self._pub is not None:
            try:
                self._pub.undeclare()
            except Exception:  # noqa: BLE001 - Zenoh error while shutting down is moot
                pass
            self._pub = None
