"""CPMs beside the tracks: ``rspu/<site>/cpm``, raw UPER bytes, off the tracks path.

The daemon hands each batch to :meth:`CpmPublisher.submit` *after* the tracks batch was put. That
call only appends to a bounded queue (microseconds, :class:`rspu.io.outbox.Outbox`); a thread of
its own runs the generation rules, encodes and puts the message(s). If it falls behind, the
oldest waiting batch is dropped and counted (the next batch restates every object that is
due), so the event loop never waits for the encoder. The first message pays the ASN.1 load (~0.1-1 s); ``start`` does it up front on
the thread, before any batch arrives.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

from ..io.outbox import Outbox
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
    """Owns the CPM thread (an :class:`~rspu.io.outbox.Outbox`) and the Zenoh publisher declared
    on the service's session."""

    def __init__(self, make_stream: Callable[[], CpmStream], site_id: str, *,
                 on_sent: Callable[[list[CpmMessage], float], None] | None = None,
                 on_dropped: Callable[[int], None] | None = None, backlog: int = 4) -> None:
        self._make_stream = make_stream
        self.key = cpm_key(site_id)
        self._on_sent = on_sent
        self._box: Outbox[TrackBatch] = Outbox(
            "cpm", self._send, backlog=backlog, on_dropped=on_dropped, log=log,
            what=lambda b: f"CPM for batch seq {getattr(b, 'seq', '?')}", before=self._set_up)
        self._pub = None
        self.stream: CpmStream | None = None
        self.ready = threading.Event()

    @property
    def dropped(self) -> int:
        return self._box.dropped

    @property
    def errors(self) -> int:
        return self._box.errors

    def start(self, session) -> None:
        """Declare the publisher on ``session`` (a zenoh.Session, or None for tests) and start."""
        if session is not None:
            import zenoh

            self._pub = session.declare_publisher(
                self.key, encoding=zenoh_encoding(),
                congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.DATA)
        self._box.start()

    def submit(self, batch: TrackBatch) -> None:
        """Event loop side: a deque append, never blocks."""
        self._box.submit(batch)

    # -- CPM thread ----------------------------------------------------------------------------
    def _set_up(self) -> bool:
        try:
            self.stream = self._make_stream()  # loads/compiles the ASN.1 once, here
        except Exception:  # noqa: BLE001 - a broken CPM setup must not take the tracks down
            log.exception("CPM encoder could not be set up; no CPMs will be published")
            return False
        finally:
            self.ready.set()
        return True

    def _send(self, batch: TrackBatch) -> None:
        t0 = time.perf_counter()
        msgs = self.stream.feed(batch)
        enc_s = time.perf_counter() - t0
        for m in msgs:
            if self._pub is not None:
                self._pub.put(m.data)
        if msgs and self._on_sent:
            self._on_sent(msgs, enc_s)

    def close(self, timeout: float = 1.0) -> None:
        """Finish what is queued (bounded by ``timeout``), stop the thread, undeclare."""
        self._box.close(timeout)
        if self._pub is not None:
            try:
                self._pub.undeclare()
            except Exception:  # noqa: BLE001 - Zenoh error while shutting down is moot
                pass
            self._pub = None
