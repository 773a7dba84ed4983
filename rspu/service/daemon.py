"""``rspu run``: the live service. One frame's path: source -> ring -> worker -> Zenoh.

This module is wiring only; each unit has one job:

* :class:`~rspu.service.ingest.Ingest`: the source's reader thread and the drop policy,
* :class:`~rspu.service.supervisor.Supervisor`: the vision worker, its restarts and saves,
* :class:`~rspu.service.health.Health`: counters, the health JSON and the status line,
* :class:`~rspu.service.publish.TrackPublisher`: Zenoh.
* :class:`~rspu.v2x.publisher.CpmPublisher`: ETSI CPMs on ``rspu/<site>/cpm`` (``[v2x] cpm``),
  on a thread of its own, fed each batch after the tracks batch was put.

The asyncio loop (uvloop) only does bookkeeping: it never waits on vision work or on a blocking
read. A frame arrives from the ingest thread, goes to the worker when it is idle (else it waits,
replaced by any newer one); the worker's result comes back through the supervisor and is stamped
with ``publish_ns`` and put on Zenoh here.

Shutdown (SIGTERM/SIGINT): stop ingest -> drain the in-flight frame (bounded) -> undeclare the
liveliness token and close Zenoh -> save the background and stop the worker -> unlink shared
memory. Bounded to well under 3 s.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import threading
import time

from ..config import Config
from .aio import bounded, sleep_or_stop
from .health import Health
from .ingest import Ingest
from .logs import redact
from .metrics import Metrics, MetricsError
from .publish import PublishError, TrackPublisher
from .source import Frame, open_source
from .supervisor import Supervisor
from .worker import Result

log = logging.getLogger("rspu.daemon")

WATCHDOG_S = 0.1  # supervisor checks (hang, death, periodic save)
REFRESH_S = 1.0  # status snapshot, source counters, status line
DRAIN_S = 0.5  # longest wait for the in-flight frame at shutdown
ZENOH_RETRY_MAX_S = 5.0  # client mode: a router not up yet is retried with backoff up to this


class Daemon:
    def __init__(self, cfg: Config, *, status_line: bool = False,
                 external_stop: threading.Event | None = None) -> None:
        self.cfg = cfg
        self._external_stop = external_stop
        self.metrics = Metrics()
        self.stopping = False
        self._stop = asyncio.Event()
        self.health = Health(cfg.site.id, cfg.source.url, self.metrics, status_line)
        self.ingest = Ingest(cfg.source)
        self.supervisor = Supervisor(cfg, self.metrics, self.health, self._stop,
                                     on_result=self._on_result, on_idle=self._on_idle)
        self.publisher = TrackPublisher(cfg.zenoh, cfg.site.id, self.status)
        self.cpm = _cpm_publisher(cfg, self.metrics) if cfg.v2x.cpm else None

    def status(self) -> dict:
        """Health JSON (the status queryable calls this on a Zenoh thread: reads only)."""
        return self.health.status(self.ingest.stats(), self.supervisor.view())

    # ================================================================ frames
    def _on_frame(self, frame: Frame, arrive_ns: int) -> None:
        """On the loop, for every frame the ingest thread took."""
        self.ingest.arrived()
        try:
            self._take_frame(frame, arrive_ns)
        finally:
            self._want_more()

    def _take_frame(self, frame: Frame, arrive_ns: int) -> None:
        if self.stopping:
            return
        self.metrics.stage.labels(stage="read").observe(max(arrive_ns - frame.capture_ns, 0) / 1e9)
        ring = self.supervisor.ring
        if ring is not None and frame.image.shape != ring.shape:
            self.health.failed(f"frame is {frame.image.shape}, camera config says {ring.shape}")
            return
        if self.supervisor.idle:
            self._dispatch(frame, arrive_ns)
        elif self.ingest.hold(frame, arrive_ns):
            self.health.dropped(self.supervisor.state)

    def _dispatch(self, frame: Frame, arrive_ns: int) -> None:
        if self.ingest.stale(arrive_ns):
            self.health.dropped(self.supervisor.state)
            return
        ok = self.supervisor.submit(frame)
        self.metrics.stage.labels(stage="queue").observe((time.time_ns() - arrive_ns) / 1e9)
        if not ok:
            self.health.failed("worker pipe closed")

    def _want_more(self) -> None:
        if not self.stopping:
            self.ingest.want_more()

    def _on_idle(self) -> None:
        """The worker can take a frame: the waiting one, if any; then ask for the next."""
        if self.supervisor.idle and not self.stopping:
            p = self.ingest.take()
            if p is not None:
                self._dispatch(*p)
        self._want_more()

    def _on_result(self, r: Result) -> None:
        if r.batch is None or r.error:
            self.health.result_failed(r.error or "no batch")
            return
        m = self.metrics
        for stage, secs in r.timings.items():
            m.stage.labels(stage=stage).observe(secs)
        if self.stopping and self.publisher.session is None:
            return  # Zenoh already closed (the drain timed out earlier): nothing to publish to
        publish_ns, enc_s, put_s = self.publisher.publish(r.batch)
        m.stage.labels(stage="encode").observe(enc_s)
        m.stage.labels(stage="publish").observe(put_s)
        self.health.published((publish_ns - r.capture_ns) / 1e9, len(r.batch.objects))
        if self.cpm is not None:
            self.cpm.submit(r.batch)  # after the put; a deque append, the CPM thread does the rest

    # ================================================================ lifecycle
    def request_stop(self) -> None:
        if not self._stop.is_set():
            log.info("stop requested")
            self._stop.set()

    def _watch_external_stop(self, loop: asyncio.AbstractEventLoop) -> None:
        ext = self._external_stop
        if ext is None:
            return

        def watch() -> None:
            ext.wait()
            try:
                loop.call_soon_threadsafe(self.request_stop)
            except RuntimeError:  # loop already closed
                pass

        threading.Thread(target=watch, name="rspu-stop-watch", daemon=True).start()

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.add_signal_handler(sig, self.request_stop)
        self._watch_external_stop(loop)
        cfg = self.cfg
        # 0. build (not start) the source: a missing file is a config error, an unreachable
        #    camera is not (the source retries it)
        try:
            src = open_source(cfg.source, on_event=self.health.on_source_event)
        except (ValueError, FileNotFoundError) as e:
            log.error("source.url: %s", redact(str(e)))
            self.supervisor.cleanup()
            return 2
        # 1. metrics endpoint first: a port clash is a startup error (exit 2) before anything else
        try:
            addr = self.metrics.serve(cfg.metrics.listen)
        except MetricsError as e:
            log.error("%s", e)
            self.supervisor.cleanup()
            return 2
        if addr:
            log.info("metrics on http://%s:%d/metrics", addr[0], addr[1])
        # 2. Zenoh (client mode: a router not up yet is retried, not fatal)
        if not await self._open_zenoh():
            self.metrics.close()
            self.supervisor.cleanup()
            return 0 if self._stop.is_set() else 2
        # 3. shared-memory ring and the first worker (frames wait until it is ready)
        watchdog = None
        try:
            ok = await self.supervisor.start()
            if not self._stop.is_set():
                # 4. the camera: unreachable at start is not fatal, the source retries
                self.ingest.start(src, loop, self._on_frame)
                log.info("source %s started (realtime=%s)", redact(cfg.source.url),
                         cfg.source.realtime)
                watchdog = loop.create_task(self._watchdog())
                if not ok:
                    self.supervisor.failed(self.supervisor.error or "worker did not start")
                await self._stop.wait()
        finally:
            t_stop = time.monotonic()
            await self._shutdown(watchdog)
            n = self.health.n
            log.info("stopped in %.2f s (processed %d, dropped %d, failed %d, worker restarts %d)",
                     time.monotonic() - t_stop, n.processed, n.dropped, n.failed,
                     self.supervisor.restarts)
        return 0

    async def _watchdog(self) -> None:
        next_refresh = 0.0
        while not self.stopping:
            await asyncio.sleep(WATCHDOG_S)
            now = time.monotonic()
            self.supervisor.check(now)
            if now >= next_refresh:
                self.health.refresh(self.ingest.stats(), self.supervisor.view())
                next_refresh = now + REFRESH_S

    async def _open_zenoh(self) -> bool:
        loop = asyncio.get_running_loop()
        delay = 0.5
        while True:
            try:
                await loop.run_in_executor(None, self.publisher.open)
                if self.cpm is not None:
                    try:
                        await loop.run_in_executor(None, self.cpm.start, self.publisher.session)
                    except Exception as e:  # noqa: BLE001 - CPMs are optional; tracks go on
                        log.error("v2x: cannot publish CPMs: %s", e)
                        self.cpm = None
                return True
            except PublishError as e:
                if "Unable to connect" not in str(e):
                    log.error("%s", e)
                    return False
                log.warning("%s; retrying in %.1f s", e, delay)
            if await sleep_or_stop(self._stop, delay):
                return False
            delay = min(delay * 2, ZENOH_RETRY_MAX_S)

    async def _shutdown(self, watchdog: asyncio.Task | None) -> None:
        self.ingest.stop()
        if self.ingest.src is not None:
            await bounded(self.ingest.src.stop, 0.5)
        await self.supervisor.drain(DRAIN_S)
        self.stopping = True
        self.supervisor.stopping = True
        if watchdog is not None:
            watchdog.cancel()
        self.publisher.undeclare_token()  # liveliness first: watchers see us go at once
        if self.cpm is not None:
            await bounded(self.cpm.close, 0.5)
        await bounded(self.publisher.close, 0.5)
        await self.supervisor.stop()
        self.metrics.close()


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


def _loop_factory():
    try:
        import uvloop

        return uvloop.new_event_loop
    except ImportError:  # pragma: no cover - uvloop is a dependency; fall back for odd platforms
        return None


def serve(cfg: Config, *, status_line: bool = False, stop: threading.Event | None = None) -> int:
    """Run the live service until SIGTERM/SIGINT (or ``stop`` is set, for callers that run it in
    a thread, where signal handlers cannot be installed). Returns the exit code (0, or 2 for a
    startup error such as the metrics port in use)."""
    import prometheus_client

    from . import logs

    if not logging.getLogger("rspu").handlers:  # a caller (the demo) that did not set up logging
        logs.setup(cfg.log.format, cfg.log.level)
    prometheus_client.disable_created_metrics()

    async def main() -> int:
        return await Daemon(cfg, status_line=status_line, external_stop=stop).run()

    with asyncio.Runner(loop_factory=_loop_factory()) as runner:
        return runner.run(main())
