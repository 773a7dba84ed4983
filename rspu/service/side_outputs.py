"""The live service's outputs beside the tracks: each its own part, built from the config into
one list the daemon starts, feeds and stops in order (``[v2x] cpm``, ``[ros2] enabled``,
``[[zones]]``/``[[approaches]]``, ``[calibration] drift_check``, ``[view] enabled``; a new output
is one more class here and one more line in :func:`build`).

Each is an aid, not the product: one that cannot start is logged and left off, the tracks go on.
An output that puts on the service's Zenoh session (CPM, ROS 2) starts once the session is open
and stops before it closes; one that does not (the live view) starts before Zenoh and stops
after it closed, before the frame ring is freed. ``on_batch`` runs on the loop after the tracks
batch was put and must not block (a deque append, a reference kept).
"""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING, Callable, Protocol

from ..config import Config
from ..messages import TrackBatch
from .aio import bounded
from .metrics import Metrics

if TYPE_CHECKING:
    from .view.server import FrameSource, View

log = logging.getLogger("rspu.daemon")

SESSION_OUTPUTS = ("cpm", "ros2")  # named in the health JSON's "publishers", on or off


class SideOutput(Protocol):
    name: str
    needs_session: bool  # puts on the Zenoh session: started after it opens

    async def start(self, session) -> bool:
        """Start (``session``: the zenoh.Session, or None before it exists); False: it is off
        (the reason logged)."""

    def on_batch(self, batch: TrackBatch, slot: int) -> None:
        """A published batch; its frame is in ring ``slot``. On the loop: never blocks."""

    async def stop(self) -> None:
        """Bounded."""


class ThreadedOutput:
    """A publisher with a thread of its own (rspu.io.outbox.Outbox): CPM, ROS 2."""

    needs_session = True

    def __init__(self, name: str, publisher, cannot: str) -> None:
        self.name, self.publisher, self._cannot = name, publisher, cannot

    async def start(self, session) -> bool:
        try:
            await asyncio.get_running_loop().run_in_executor(None, self.publisher.start, session)
            return True
        except Exception as e:  # noqa: BLE001 - optional; tracks go on
            log.error("%s: %s", self._cannot, e)
            return False

    def on_batch(self, batch: TrackBatch, slot: int) -> None:
        self.publisher.submit(batch)  # a deque append, the thread does the rest

    async def stop(self) -> None:
        await bounded(self.publisher.close, 0.5)


class AnalyticsOutput:
    """Presence calls, queues and turning-movement counts (rspu.service.analytics) on
    ``rspu/<site>/zones|queues|counts``: zone changes go out at once, after the tracks; the
    counts are stored in the state directory at each bin and at the stop."""

    name = "analytics"
    needs_session = True

    def __init__(self, analytics) -> None:
        self.analytics = analytics

    async def start(self, session) -> bool:
        try:
            await asyncio.get_running_loop().run_in_executor(None, self.analytics.start, session)
            return True
        except Exception as e:  # noqa: BLE001 - optional; tracks go on
            log.error("analytics: cannot publish zone calls, queues and counts: %s", e)
            return False

    def on_batch(self, batch: TrackBatch, slot: int) -> None:
        self.analytics.on_batch(batch)

    async def stop(self) -> None:
        await bounded(self.analytics.close, 1.0)  # the counts are stored


class ViewOutput:
    """The live view page (rspu.service.view): handed each batch and the slot of its frame; its
    encoder process draws only while someone watches."""

    name = "view"
    needs_session = False

    def __init__(self, view: View) -> None:
        self.view = view

    async def start(self, session) -> bool:
        from .view.server import ViewError

        try:
            host, port = await self.view.start()
        except ViewError as e:
            log.warning("%s; the live view is off, tracks are published as usual", e)
            await self.view.stop()
            return False
        scheme = "https" if self.view.vc.tls_certificate else "http"
        log.info("live view on %s://%s:%d/", scheme, host, port)
        return True

    def on_batch(self, batch: TrackBatch, slot: int) -> None:
        self.view.on_batch(batch, slot)  # no drawing here

    async def stop(self) -> None:
        await self.view.stop()  # before the ring is freed: no slot is pinned after this


def build(cfg: Config, metrics: Metrics, status: Callable[[], dict],
          frames: FrameSource, state_dir: str = "") -> list[SideOutput]:
    """The outputs this config asks for, in the order they are fed."""
    from .analytics import live_analytics

    out: list[SideOutput] = []
    if cfg.v2x.cpm:
        out.append(ThreadedOutput("cpm", _cpm_publisher(cfg, metrics), "v2x: cannot publish CPMs"))
    if cfg.ros2.enabled:
        out.append(ThreadedOutput("ros2", _ros2_publisher(cfg, metrics),
                                  "ros2: cannot publish TrackedObjects"))
    analytics = live_analytics(cfg, metrics, state_dir)  # None without zones and approaches
    if analytics is not None:
        out.append(AnalyticsOutput(analytics))
    from .calib_drift import live_check

    check = live_check(cfg, metrics, frames)  # None with [calibration] drift_check = false
    if check is not None:
        out.append(check)  # a SideOutput itself: a thread and a process of its own
    if cfg.view.enabled:
        from .view.server import View

        view = View(cfg, metrics, status, frames)
        view.analytics = analytics  # zones tinted, queue bars, the bin's counts, the test call
        out.append(ViewOutput(view))
    return out


def _cpm_publisher(cfg: Config, metrics: Metrics):
    from ..v2x.publisher import CpmPublisher
    from ..v2x.stream import CpmStream

    def make_stream() -> CpmStream:
        return CpmStream.from_config(cfg.site, cfg.v2x)

    def on_sent(msgs, encode_s: float) -> None:  # CPM thread; prometheus_client is thread-safe
        metrics.cpm_messages.inc(len(msgs))
        metrics.cpm_objects.inc(sum(m.objects for m in msgs))
        metrics.cpm_bytes.inc(sum(len(m.data) for m in msgs))
        metrics.cpm_encode.observe(encode_s)

    return CpmPublisher(make_stream, cfg.site.id, on_sent=on_sent,
                        on_dropped=metrics.cpm_dropped.inc)


def _ros2_publisher(cfg: Config, metrics: Metrics):
    from ..ros2.publisher import Ros2Publisher

    def on_sent(nbytes: int, encode_s: float) -> None:  # ROS 2 thread
        metrics.ros2_messages.inc()
        metrics.ros2_bytes.inc(nbytes)
        metrics.ros2_encode.observe(encode_s)

    return Ros2Publisher(cfg.ros2, cfg.site.id, localisation=cfg.localisation, on_sent=on_sent,
                         on_dropped=metrics.ros2_dropped.inc)
