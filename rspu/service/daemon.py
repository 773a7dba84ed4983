"""``rspu run``: the live service. One frame's path: source -> ring -> worker -> Zenoh.

This module is wiring only; each unit has one job:

* :class:`~rspu.service.ingest.Ingest`: the source's reader thread and the drop policy,
* :class:`~rspu.service.supervisor.Supervisor`: the vision worker, its restarts and saves,
* :class:`~rspu.service.health.Health`: counters, the health JSON and the status line,
* :class:`~rspu.service.publish.TrackPublisher`: Zenoh.
* :mod:`~rspu.service.side_outputs`: the outputs beside the tracks, one list started, fed
  each published batch and stopped in order: ETSI CPMs (``[v2x] cpm``) and ROS 2
  TrackedObjects (``[ros2] enabled``), each on a thread of its own, presence calls, queues and
  turning-movement counts (``[[zones]]``, ``[[approaches]]``; counts kept in the state directory),
  and the live view page (``[view]``), handed the batch and the ring slot of its frame.

The asyncio loop (uvloop) only does bookkeeping: it never waits on vision work or on a blocking
read. A frame arrives from the ingest thread, goes to the worker when it is idle (else it waits,
replaced by any newer one); the worker's result comes back through the supervisor and is stamped
with ``publish_ns`` and put on Zenoh here.

Shutdown (SIGTERM/SIGINT/SIGHUP, from the first moment of the process: rspu.service.stopsignals;
exit 0): stop ingest -> drain the in-flight frame (bounded) -> undeclare the
liveliness token and close Zenoh -> save the background and stop the worker -> unlink shared
memory. Bounded to well under 3 s.
"""

from __future__ import annotations

import asyncio
import logging

import numpy as np
import threading
import time

from pathlib import Path
from typing import TYPE_CHECKING

from ..config import Config, with_overrides
from .aio import bounded, sleep_or_stop
from .health import Health
from .ingest import Ingest
from .redact import redact_text as redact
from .metrics import Metrics, MetricsError
from .notify import FlowWatchdog, Notifier
from .publish import PublishError, TrackPublisher
from . import side_outputs
from .side_outputs import SESSION_OUTPUTS, AnalyticsOutput, SideOutput, ViewOutput
from . import stopsignals
from .source import Frame, open_source
from .stopsignals import STOP_SIGNALS
from .supervisor import Supervisor
from .wire import Result

if TYPE_CHECKING:
    from .view.server import View
    from .analytics import LiveAnalytics

log = logging.getLogger("rspu.daemon")

WATCHDOG_S = 0.1  # supervisor checks (hang, death, periodic save)
REFRESH_S = 1.0  # status snapshot, source counters, status line
DRAIN_S = 0.5  # longest wait for the in-flight frame at shutdown
ZENOH_RETRY_MAX_S = 5.0  # client mode: a router not up yet is retried with backoff up to this
READY_WITHOUT_CAMERA_S = 30.0  # READY=1 anyway after this long with the camera down (see below)
STALE_RESULT_S = 3.0  # frames arrive but no batch this long: the watchdog pings stop


class Daemon:
    def __init__(self, cfg: Config, *, status_line: bool = False,
                 external_stop: threading.Event | None = None, state_dir: str = "") -> None:
        self.state = None
        if state_dir:  # everything the unit learns lives there (systemd StateDirectory, a volume)
            from ..io.state import UnitState

            cfg = with_overrides(cfg, {"background": {"save_path": str(Path(state_dir) /
                                                                       "background.png")}})
            self.state = UnitState(state_dir, cfg)
            self.state.check_at_start()
        self.cfg = cfg
        self._external_stop = external_stop
        self.metrics = Metrics()
        self.stopping = False
        self.started = False  # the service is up (any exception before this is a start failure)
        self._stop = asyncio.Event()
        self.health = Health(cfg.site.id, cfg.source.url, self.metrics, status_line)
        self.ingest = Ingest(cfg.source)
        learned, on_learned = b"", None
        if self.state is not None:  # the pipeline's learned state survives restarts and reboots
            from ..io.state import encode_value

            stored = self.state.store.get("pipeline")
            learned = b"" if stored is None else encode_value(stored)
            on_learned = self._on_learned  # kept in the state directory as it comes
        self.supervisor = Supervisor(cfg, self.metrics, self.health, self._stop,
                                     on_result=self._on_result, on_idle=self._on_idle,
                                     on_saved=self._on_saved, on_masked=self._on_masked,
                                     on_learned=on_learned, learned=learned)
        self.publisher = TrackPublisher(cfg.zenoh, cfg.site.id, self.status)
        # systemd (Type=notify): READY=1 at the first published batch, WATCHDOG=1 while frames
        # flow, STATUS= every second, STOPPING=1 at shutdown; no-ops outside systemd
        self.notifier = Notifier()
        self.watchdog_pings = FlowWatchdog(self.notifier, stale_s=max(STALE_RESULT_S,
                                                                      3.0 / cfg.source.fps))
        self._last_publish = 0.0  # monotonic
        self._capture_mono: dict[int, float] = {}  # seq -> monotonic capture time (in flight)
        self._t_started = time.monotonic()
        self._links: tuple[int, bool] = (0, False)  # Zenoh peers, a tracks subscriber matches
        # CPM, ROS 2, the live view: each its own part, fed every published batch
        self.outputs: list[SideOutput] = side_outputs.build(cfg, self.metrics, self.status,
                                                            self.supervisor, state_dir)

    @property
    def view(self) -> View | None:
        """The live view, while it is on (it asks the worker for masks)."""
        return next((o.view for o in self.outputs if isinstance(o, ViewOutput)), None)

    @property
    def analytics(self) -> LiveAnalytics | None:
        """Zone calls, queues and counts, while they are on (ticked once a second)."""
        return next((o.analytics for o in self.outputs if isinstance(o, AnalyticsOutput)), None)

    def status(self) -> dict:
        """Health JSON (the status queryable calls this on a Zenoh thread: reads only)."""
        s = self.health.status(self.ingest.stats(), self.supervisor.view())
        s["zenoh"] = {"peers": self._links[0], "subscribers": self._links[1]}
        on = {o.name for o in self.outputs}
        s["publishers"] = {"tracks": self.publisher.session is not None,
                           **{name: name in on for name in SESSION_OUTPUTS}}
        return s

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
        img = frame.image
        if ring is not None and (img.shape != ring.shape or img.dtype != np.uint8):
            h, w = ring.shape[:2]
            got = "x".join(map(str, img.shape[1::-1])) + (f"x{img.shape[2]}" if img.ndim == 3 else "")
            self.health.rejected(f"frames are {got} {img.dtype}, [camera] says {w}x{h}x3 uint8 "
                                 "(camera reconfigured? recalibrate or fix width/height)")
            return
        self.health.accepted()
        if self.supervisor.idle:
            self._dispatch(frame, arrive_ns)
        elif self.ingest.hold(frame, arrive_ns):
            self.health.dropped(self.supervisor.state)

    def _dispatch(self, frame: Frame, arrive_ns: int) -> None:
        if self.ingest.stale(arrive_ns):
            self.health.dropped(self.supervisor.state)
            return
        ok = self.supervisor.submit(frame, self.view is not None and self.view.wants_mask())
        if ok and frame.capture_mono:
            self._capture_mono[frame.seq] = frame.capture_mono
            if len(self._capture_mono) > 64:  # results that never came (worker restarts)
                for k in sorted(self._capture_mono)[:-8]:
                    del self._capture_mono[k]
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

    def _on_learned(self, data: bytes) -> None:
        from ..io.state import decode_value

        try:
            self.state.store.put("pipeline", decode_value(data))  # atomic; ENOSPC survived
        except Exception as e:  # noqa: BLE001 - never fatal
            log.warning("learned state not stored: %s", e)

    def _on_masked(self, slot: int, seq: int) -> None:
        view = self.view
        if view is not None:
            view.on_masked(slot, seq)

    def _on_saved(self, path: str, written: bool = True) -> None:
        if self.state is not None and written and path == self.state.background_path:
            self.state.saved()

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
        cap = self._capture_mono.pop(r.seq, None)
        lat = time.monotonic() - cap if cap else (publish_ns - r.capture_ns) / 1e9
        self.health.published(max(lat, 0.0), len(r.batch.objects))
        for o in self.outputs:  # after the put; none of them blocks
            o.on_batch(r.batch, r.slot)
        self._last_publish = time.monotonic()
        if not self.notifier.ready_sent:
            self.notifier.ready(f"publishing on rspu/{self.cfg.site.id}/tracks")
            log.info("first batch published%s",  # systemd only matters under systemd
                     " (systemd READY=1 sent)" if self.notifier.enabled else "")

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
            for sig in STOP_SIGNALS:
                loop.add_signal_handler(sig, self.request_stop)
        self._watch_external_stop(loop)
        if self._external_stop is not None and self._external_stop.is_set():
            log.info("stop requested before the service started")
            self.supervisor.cleanup()
            return 0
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
        # 1b. the outputs that need no Zenoh session (the live view): an aid, not the product;
        #     one that cannot start (a port in use) is left off, tracks go on
        await self._start_outputs(None)
        # 2. Zenoh (client mode: a router not up yet is retried, not fatal)
        if not await self._open_zenoh():
            await self._stop_outputs(session=False)
            self.metrics.close()
            self.supervisor.cleanup()
            return 0 if self._stop.is_set() else 2
        # 3. shared-memory ring and the first worker (frames wait until it is ready)
        watchdog = None
        rc = 0
        try:
            ok = await self.supervisor.start()
            if not ok and self.supervisor.fatal and not self._stop.is_set():
                # the first worker cannot even build the pipeline: this config cannot run, and
                # restarting would fail the same way (exit 2: systemd does not restart-loop)
                log.error("cannot start the vision worker with this config: %s",
                          self.supervisor.error)
                rc = 2
            elif not self._stop.is_set():
                # 4. the camera: unreachable at start is not fatal, the source retries
                self.ingest.start(src, loop, self._on_frame)
                log.info("source %s started (realtime=%s)", redact(cfg.source.url),
                         cfg.source.realtime)
                watchdog = loop.create_task(self._watchdog())
                if not ok:
                    self.supervisor.failed(self.supervisor.error or "worker did not start")
                self.started = True
                await self._stop.wait()
        finally:
            t_stop = time.monotonic()
            await self._shutdown(watchdog)
            n = self.health.n
            log.info("stopped in %.2f s (processed %d, dropped %d, failed %d, worker restarts %d)",
                     time.monotonic() - t_stop, n.processed, n.dropped, n.failed,
                     self.supervisor.restarts)
        return rc

    async def _watchdog(self) -> None:
        next_refresh = 0.0
        while not self.stopping:
            await asyncio.sleep(WATCHDOG_S)
            now = time.monotonic()
            self.supervisor.check(now)
            st = self.ingest.stats()
            # frames the camera sends at the wrong size are a camera problem too (reported)
            source_up = st is not None and st.state == "up" and not self.health.bad_input
            self.watchdog_pings.tick(
                now, worker_ok=self.supervisor.beating(now), source_up=source_up,
                last_result_age=(now - self._last_publish) if self._last_publish else None)
            if now >= next_refresh:
                self._links = self.publisher.links()
                self.metrics.zenoh_peers.set(self._links[0])
                self.metrics.zenoh_subscribers.set(int(self._links[1]))
                self.publisher.check_router(now)
                self.health.refresh(st, self.supervisor.view())
                if self.analytics is not None:
                    self.analytics.tick()
                next_refresh = now + REFRESH_S
                self._notify_status(now, source_up)

    def _notify_status(self, now: float, source_up: bool) -> None:
        """STATUS= for `systemctl status`; READY=1 also when the camera is the only thing missing
        (a service waiting for its camera is up: without this systemd would kill it at
        TimeoutStartSec and start it again, forever, while the camera is unplugged)."""
        if not self.notifier.enabled:
            return
        if not self.notifier.ready_sent and not source_up and self.supervisor.state == "ready" \
                and now - self._t_started > READY_WITHOUT_CAMERA_S:
            self.notifier.ready("up, waiting for the camera")
        s = self.status()
        lat = s.get("latency_ms", {})
        text = (f"fps {s.get('fps', 0.0):.1f}, latency p50 {lat.get('p50') or '-'} ms p99 "
                f"{lat.get('p99') or '-'} ms, tracks {s['tracks_active']}, source "
                f"{s['source'].get('state')}, worker {s['worker']['state']}")
        if s.get("problems"):
            text += " | " + "; ".join(s["problems"])
        self.notifier.status(text)

    async def _open_zenoh(self) -> bool:
        loop = asyncio.get_running_loop()
        delay = 0.5
        while True:
            try:
                await loop.run_in_executor(None, self.publisher.open)
                await self._start_outputs(self.publisher.session)  # CPM, ROS 2: optional
                return True
            except PublishError as e:
                if "Unable to connect" not in str(e):
                    log.error("%s", e)
                    return False
                log.warning("%s; retrying in %.1f s", e, delay)
            if await sleep_or_stop(self._stop, delay):
                return False
            delay = min(delay * 2, ZENOH_RETRY_MAX_S)

    async def _start_outputs(self, session) -> None:
        """Start the outputs that need ``session`` (None: those that need none); one that
        cannot start is dropped from the list (it said why)."""
        want = session is not None
        for o in [o for o in self.outputs if o.needs_session == want]:
            if not await o.start(session):
                self.outputs.remove(o)

    async def _stop_outputs(self, *, session: bool) -> None:
        for o in [o for o in self.outputs if o.needs_session == session]:
            await o.stop()

    async def _shutdown(self, watchdog: asyncio.Task | None) -> None:
        self.notifier.stopping()
        self.ingest.stop()
        if self.ingest.src is not None:
            await bounded(self.ingest.src.stop, 0.5)
        await self.supervisor.drain(DRAIN_S)
        self.stopping = True
        self.supervisor.stopping = True
        if watchdog is not None:
            watchdog.cancel()
        self.publisher.undeclare_token()  # liveliness first: watchers see us go at once
        await self._stop_outputs(session=True)  # CPM, ROS 2: before the session closes
        await bounded(self.publisher.close, 0.5)
        await self._stop_outputs(session=False)  # the view: before the ring is freed
        await self.supervisor.stop()
        self.metrics.close()
        self.notifier.close()


def _loop_factory():
    try:
        import uvloop

        return uvloop.new_event_loop
    except ImportError:  # pragma: no cover - uvloop is a dependency; fall back for odd platforms
        return None


def serve(cfg: Config, *, status_line: bool = False, stop: threading.Event | None = None,
          state_dir: str = "") -> int:
    """Run the live service until SIGTERM/SIGINT (or ``stop`` is set, for callers that run it in
    a thread, where signal handlers cannot be installed). Returns the exit code (0, or 2 for a
    startup error such as the metrics port in use)."""
    import prometheus_client

    from ..pipeline import check_detector
    from . import logs

    check_detector(cfg)  # a bad model file: ConfigError (exit 2) before the worker starts
    if not logging.getLogger("rspu").handlers:  # a caller (the demo) that did not set up logging
        logs.setup(cfg.log.format, cfg.log.level)
    prometheus_client.disable_created_metrics()

    if stop is None:  # the CLI's early handlers (signals before the loop existed)
        stop = stopsignals.event()
    stopsignals.defer()  # from here on there is something to save and to free

    daemon: list[Daemon] = []

    async def main() -> int:
        daemon.append(Daemon(cfg, status_line=status_line, external_stop=stop,
                             state_dir=state_dir))
        return await daemon[0].run()

    try:
        with asyncio.Runner(loop_factory=_loop_factory()) as runner:
            return runner.run(main())
    except Exception as e:  # noqa: BLE001
        if daemon and daemon[0].started:
            raise  # a fault of the running service: systemd restarts it (exit 1)
        # anything that escapes while starting is a problem of this config or host: one line,
        # exit 2 (RestartPreventExitStatus=2), never a traceback and a restart loop
        log.error("cannot start: %s: %s", type(e).__name__, redact(str(e)))
        return 2
    finally:
        if stopsignals.event() is not None:  # closing the loop restored the default actions
            stopsignals.install()
