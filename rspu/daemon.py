"""``rspu run``: the live service. One frame's path: source -> ring -> worker -> Zenoh.

The asyncio loop (uvloop) only does bookkeeping: it never waits on vision work or on a blocking
read. A thread pulls the newest frame from the source and hands it to the loop; the loop copies it
into a free shared-memory slot and gives it to the worker only when the worker is idle, so a newer
frame replaces an older unsent one (counted as ``dropped``: *pipeline behind*) and latency never
grows. The worker's reply comes back on a reader thread; the loop stamps ``publish_ns`` and puts.

Supervision: a worker that died or gave no result within ``worker.hang_timeout_s`` is killed and
restarted from the last saved background. ``worker.restart_budget`` restarts per
``worker.restart_window_s``; past that the service stays up, reports unhealthy and retries every
``worker.slow_retry_s``. It never exits on its own.

Shutdown (SIGTERM/SIGINT): stop ingest -> drain the in-flight frame (bounded) -> undeclare the
liveliness token and close Zenoh -> save the background and stop the worker -> unlink shared
memory. Bounded to well under 3 s.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from . import __version__
from .config import Config
from .logs import RateLimit, redact
from .metrics import BUDGET_S, Metrics, MetricsError
from .publish import PublishError, TrackPublisher
from .worker import Fatal, FrameRing, Ready, Result, Saved, WorkerProcess

log = logging.getLogger("rspu.daemon")

STALE_PENDING_S = 1.0  # a waiting frame older than this is dropped rather than processed late
LATENCY_WINDOW = 300  # frames in the status p50/p99


@dataclass
class _InFlight:
    slot: int
    seq: int
    capture_ns: int
    t_mono: float  # when it was handed to the worker
    t_ns: int  # the same, wall clock (for the ipc stage)


def _pct(vals: list[float], q: float) -> float | None:
    return float(np.percentile(vals, q)) if vals else None


class Daemon:
    def __init__(self, cfg: Config, *, status_line: bool = False,
                 external_stop: threading.Event | None = None) -> None:
        self.cfg = cfg
        self._external_stop = external_stop
        self.status_line = status_line
        self.metrics = Metrics()
        self.t0 = time.monotonic()
        self.loop: asyncio.AbstractEventLoop | None = None
        self.stopping = False
        self._stop_event: asyncio.Event | None = None
        # vision worker
        self.ring: FrameRing | None = None
        self.worker: WorkerProcess | None = None
        self.worker_state = "starting"  # starting | ready | restarting | unhealthy | stopped
        self.worker_error = ""
        self._cfg_bytes = msgspec.msgpack.encode(cfg)
        self._restart_times: deque[float] = deque()
        self._restarting = False
        self._ready_fut: asyncio.Future | None = None
        self._saved_fut: asyncio.Future | None = None
        self._drain_fut: asyncio.Future | None = None
        self.in_flight: _InFlight | None = None
        self.pending: tuple[Any, int] | None = None  # (Frame, arrive_ns)
        self._last_slot: int | None = None
        # background persistence for restarts
        self._tmpdir = ""
        if cfg.background.save_path:
            self.bg_path = cfg.background.save_path
        else:
            self._tmpdir = tempfile.mkdtemp(prefix="rspu-bg-")
            self.bg_path = os.path.join(self._tmpdir, "background.png")
        self._bg_saved = False
        self._worker_frames = 0  # frames the current worker processed
        self._worker_bg_loaded = False
        # source
        self.src: Any = None
        self._ingest_stop = threading.Event()
        # realtime=false (ordered file/folder): back-pressure instead of drops, so every frame is
        # processed; the ingest thread takes the next frame only when no frame is waiting
        self._ordered = not cfg.source.realtime
        self._want_frame = threading.Event()
        self._want_frame.set()
        self._awaiting = True  # loop side: a frame was asked for and has not arrived yet
        self._ingest_thread: threading.Thread | None = None
        self._src_dropped_seen = 0
        self._src_reconnects_seen = 0
        self._eof_logged = False
        # counters mirrored for status (the Prometheus objects are the source of truth for scrapes)
        self.n = {"processed": 0, "dropped": 0, "failed": 0, "restarts": 0, "stalls": 0,
                  "overruns": 0}
        self.latencies: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._pub_times: deque[float] = deque(maxlen=200)
        self._tracks_active = 0
        self._consecutive_failed = 0
        self._snapshot: dict = {}
        self._behind_rl = RateLimit(10.0)
        self._failed_rl = RateLimit(10.0)
        self.publisher = TrackPublisher(cfg.zenoh, cfg.site.id, self.status)

    # ================================================================ status
    def status(self) -> dict:
        """Health JSON for the status queryable and the status line (thread-safe: reads only)."""
        snap = dict(self._snapshot)
        st = getattr(self.src, "stats", None)
        snap.update({
            "site": self.cfg.site.id,
            "version": __version__,
            "uptime_s": round(time.monotonic() - self.t0, 3),
            "frames": {k: self.n[k] for k in ("processed", "dropped", "failed")},
            "budget_overruns": self.n["overruns"],
            "worker": {"state": self.worker_state, "restarts": self.n["restarts"],
                       "pid": self.worker.pid if self.worker else None,
                       "error": self.worker_error},
            "tracks_active": self._tracks_active,
        })
        if st is not None:
            snap["source"] = {
                "state": getattr(st, "state", "?"), "fps": round(float(getattr(st, "fps", 0.0)), 2),
                "url": redact(str(getattr(st, "url", ""))),
                "frames_read": int(getattr(st, "frames_read", 0)),
                "frames_dropped": int(getattr(st, "frames_dropped", 0)),
                "reconnects": int(getattr(st, "reconnects", 0)), "stalls": self.n["stalls"],
            }
        else:
            snap["source"] = {"state": "connecting", "url": redact(self.cfg.source.url)}
        problems = []
        if self.worker_state != "ready":
            problems.append(f"worker {self.worker_state}")
        if snap["source"]["state"] != "up":
            problems.append(f"source {snap['source']['state']}")
        if self._consecutive_failed >= 10:
            problems.append(f"last {self._consecutive_failed} frames failed")
        snap["healthy"] = not problems
        snap["problems"] = problems
        return snap

    def _refresh(self) -> None:
        """Once a second on the loop: percentiles, fps, source counters -> snapshot + metrics."""
        lat = list(self.latencies)
        now = time.monotonic()
        recent = [t for t in self._pub_times if now - t <= 5.0]
        fps = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) >= 2 and recent[-1] > recent[0] else 0.0
        self._snapshot = {
            "fps": round(fps, 2),
            "latency_ms": {"p50": None if not lat else round(_pct(lat, 50) * 1e3, 2),
                           "p99": None if not lat else round(_pct(lat, 99) * 1e3, 2),
                           "n": len(lat)},
        }
        st = getattr(self.src, "stats", None)
        if st is not None:
            d = int(getattr(st, "frames_dropped", 0))
            if d > self._src_dropped_seen:  # frames the source skipped because we were slow to take them
                self._count_dropped(d - self._src_dropped_seen)
                self._src_dropped_seen = d
            r = int(getattr(st, "reconnects", 0))
            if r > self._src_reconnects_seen:
                self.metrics.source_reconnects.inc(r - self._src_reconnects_seen)
                self._src_reconnects_seen = r
            state = getattr(st, "state", "")
            self.metrics.source_up.set(1 if state == "up" else 0)
            if state == "eof" and not self._eof_logged:
                self._eof_logged = True
                log.info("source reached end of file; serving status until stopped")
        if self.status_line:
            s = self.status()
            p50, p99 = s["latency_ms"]["p50"], s["latency_ms"]["p99"]
            print(f"[rspu {s['site']}] fps {s['fps']:5.1f} | latency p50 "
                  f"{'-' if p50 is None else f'{p50:.1f}'} ms p99 {'-' if p99 is None else f'{p99:.1f}'} ms"
                  f" | tracks {s['tracks_active']:3d} | processed {s['frames']['processed']} dropped "
                  f"{s['frames']['dropped']} failed {s['frames']['failed']} | source "
                  f"{s['source'].get('state')} | worker {s['worker']['state']}",
                  file=sys.stderr, flush=True)

    # ================================================================ source side
    def _on_source_event(self, kind: str, info: dict) -> None:
        """Called on the source's thread: metrics and logs are thread-safe."""
        info_s = redact(", ".join(f"{k}={v}" for k, v in (info or {}).items()))
        if kind == "connected":
            self.metrics.source_up.set(1)
            log.info("camera connected %s", info_s)
        elif kind == "stalled":
            self.n["stalls"] += 1
            self.metrics.source_stalls.inc()
            self.metrics.source_up.set(0)
            log.warning("camera stalled (no frames from the source; not a pipeline problem) %s", info_s)
        elif kind == "disconnected":
            self.metrics.source_up.set(0)
            log.warning("camera disconnected %s", info_s)
        elif kind == "reconnecting":
            self.metrics.source_up.set(0)
            log.debug("camera reconnecting %s", info_s)  # the source logs each attempt itself
        elif kind == "eof":
            self.metrics.source_up.set(0)
            log.info("source end of stream %s", info_s)
        else:
            log.info("source event %s %s", kind, info_s)

    def _ingest(self) -> None:
        """Dedicated thread: blocking ``latest()`` calls, frames handed to the loop."""
        loop = self.loop
        assert loop is not None
        while not self._ingest_stop.is_set():
            if self._ordered:
                if not self._want_frame.wait(0.1):
                    continue
                self._want_frame.clear()
            t0 = time.monotonic()
            try:
                f = self.src.latest(0.1)
            except Exception as e:  # noqa: BLE001 - keep ingesting; the source reconnects
                log.error("source read failed: %s", redact(str(e)))
                self._ingest_stop.wait(0.1)
                continue
            if f is None:  # timeout, or at once at end of file: never spin
                if self._ordered:
                    self._want_frame.set()
                left = 0.1 - (time.monotonic() - t0)
                if left > 0:
                    self._ingest_stop.wait(left)
                continue
            arrive = time.time_ns()
            try:
                loop.call_soon_threadsafe(self._on_frame, f, arrive)
            except RuntimeError:  # loop closed
                return

    def _count_dropped(self, k: int = 1) -> None:
        self.n["dropped"] += k
        self.metrics.frames.labels(outcome="dropped").inc(k)
        n = self._behind_rl.hit(k)
        if n is not None:
            if self.worker_state == "ready":
                log.warning("pipeline behind: %d frame(s) dropped since last report because the "
                            "worker was busy (camera is fine; processing slower than frame rate)", n)
            else:
                log.warning("%d frame(s) dropped since last report: worker %s", n, self.worker_state)

    def _count_failed(self, why: str) -> None:
        self.n["failed"] += 1
        self.metrics.frames.labels(outcome="failed").inc()
        n = self._failed_rl.hit()
        if n is not None:
            log.error("frame failed (%d since last report): %s", n, why)

    def _on_frame(self, frame: Any, arrive_ns: int) -> None:
        self._awaiting = False
        try:
            self._take_frame(frame, arrive_ns)
        finally:
            self._maybe_want()

    def _take_frame(self, frame: Any, arrive_ns: int) -> None:
        if self.stopping:
            return
        self.metrics.stage.labels(stage="read").observe(max(arrive_ns - frame.capture_ns, 0) / 1e9)
        if self.ring is not None and frame.image.shape != self.ring.shape:
            self._count_failed(f"frame is {frame.image.shape}, camera config says {self.ring.shape}")
            return
        if self.worker_state == "ready" and self.in_flight is None:
            self._dispatch(frame, arrive_ns)
            return
        if self.pending is not None:
            self._count_dropped()
        self.pending = (frame, arrive_ns)

    def _dispatch(self, frame: Any, arrive_ns: int) -> None:
        assert self.ring is not None and self.worker is not None
        now_ns = time.time_ns()
        if now_ns - arrive_ns > STALE_PENDING_S * 1e9 and not self._ordered:
            self._count_dropped()
            return
        busy = {self._last_slot} if self._last_slot is not None else set()
        slot = self.ring.write(frame.image, busy)
        self.metrics.stage.labels(stage="queue").observe((time.time_ns() - arrive_ns) / 1e9)
        if not self.worker.submit(slot, frame.seq, frame.capture_ns):
            self._count_failed("worker pipe closed")
            return
        self.in_flight = _InFlight(slot, frame.seq, frame.capture_ns, time.monotonic(), time.time_ns())

    def _maybe_want(self) -> None:
        """Ordered mode: ask the ingest thread for one more frame when there is room for it
        (nothing waiting and nothing already asked for); it is decoded while the worker runs."""
        if self._ordered and self.pending is None and not self._awaiting and not self.stopping:
            self._awaiting = True
            self._want_frame.set()

    def _dispatch_pending(self) -> None:
        if self.pending is not None and self.worker_state == "ready" and self.in_flight is None \
                and not self.stopping:
            f, arrive = self.pending
            self.pending = None
            self._dispatch(f, arrive)

    # ================================================================ worker side
    def _worker_cb(self, holder: dict):
        """Callbacks for the worker's reader thread; ``holder['wp']`` tags messages by worker."""
        loop = self.loop
        assert loop is not None

        def on_message(msg: object) -> None:
            try:
                loop.call_soon_threadsafe(self._on_worker_msg, holder.get("wp"), msg)
            except RuntimeError:
                pass

        def on_exit(code: int | None) -> None:
            try:
                loop.call_soon_threadsafe(self._on_worker_exit, holder.get("wp"), code)
            except RuntimeError:
                pass

        return on_message, on_exit

    def _on_worker_msg(self, wp: WorkerProcess, msg: object) -> None:
        if wp is not self.worker:
            return  # a message from a worker we already replaced
        if isinstance(msg, Result):
            self._on_result(msg)
        elif isinstance(msg, Ready):
            log.info("worker ready (pid %d, start %.2f s, background %s)", msg.pid, msg.startup_s,
                     "restored" if msg.background_loaded else "bootstrapping")
            self.worker_state = "ready"
            self.worker_error = ""
            self._worker_frames = 0
            self._worker_bg_loaded = msg.background_loaded
            self.metrics.worker_healthy.set(1)
            if self._ready_fut is not None and not self._ready_fut.done():
                self._ready_fut.set_result(True)
            self._dispatch_pending()
            self._maybe_want()
        elif isinstance(msg, Saved):
            if msg.ok:
                self._bg_saved = True
                log.debug("background saved to %s", msg.path)
            else:
                log.warning("background save to %s failed: %s", msg.path, msg.error)
            if self._saved_fut is not None and not self._saved_fut.done():
                self._saved_fut.set_result(msg.ok)
        elif isinstance(msg, Fatal):
            self.worker_error = msg.error
            log.error("worker cannot start: %s", msg.error)
            if self._ready_fut is not None and not self._ready_fut.done():
                self._ready_fut.set_result(False)

    def _on_result(self, r: Result) -> None:
        inf = self.in_flight
        self.in_flight = None
        self._last_slot = r.slot
        if inf is not None and r.start_ns:  # pipe + msgpack both ways (same host clock)
            ipc = max(r.start_ns - inf.t_ns, 0) + max(time.time_ns() - r.end_ns, 0)
            self.metrics.stage.labels(stage="ipc").observe(ipc / 1e9)
        if inf is None or inf.seq != r.seq:
            log.debug("unexpected result seq %s (in flight %s)", r.seq, inf and inf.seq)
        if r.batch is None or r.error:
            self._consecutive_failed += 1
            self._count_failed(r.error or "no batch")
        else:
            self._consecutive_failed = 0
            m = self.metrics
            for stage, secs in r.timings.items():
                m.stage.labels(stage=stage).observe(secs)
            if self.stopping and self.publisher.session is None:
                pass  # Zenoh already closed (drain timed out earlier): nothing to publish to
            else:
                publish_ns, enc_s, put_s = self.publisher.publish(r.batch)
                lat = (publish_ns - r.capture_ns) / 1e9
                m.frame_latency.observe(lat)
                m.stage.labels(stage="encode").observe(enc_s)
                m.stage.labels(stage="publish").observe(put_s)
                if lat > BUDGET_S:
                    self.n["overruns"] += 1
                    m.budget_overruns.inc()
                self.latencies.append(lat)
                self._pub_times.append(time.monotonic())
                self._tracks_active = len(r.batch.objects)
                m.tracks_active.set(self._tracks_active)
                self.n["processed"] += 1
                m.frames.labels(outcome="processed").inc()
            self._worker_frames += 1
        if self._drain_fut is not None and not self._drain_fut.done():
            self._drain_fut.set_result(True)
        self._dispatch_pending()
        self._maybe_want()

    def _on_worker_exit(self, wp: WorkerProcess, code: int | None) -> None:
        if wp is not self.worker or self.stopping:
            return
        why = f"worker process exited (code {code})"
        if self._ready_fut is not None and not self._ready_fut.done():  # died while starting
            self.worker_error = self.worker_error or why
            self._ready_fut.set_result(False)
            return
        self._worker_failed(why)

    def _worker_failed(self, why: str) -> None:
        """Crash, hang or failed start: fail the in-flight frame, kill, restart under the budget."""
        if self._restarting or self.stopping:
            return
        self._restarting = True
        log.error("%s; restarting the worker", why)
        self.worker_error = why
        self.worker_state = "restarting"
        self.metrics.worker_healthy.set(0)
        if self.in_flight is not None:
            self.in_flight = None
            self._count_failed(why)
        self._last_slot = None
        self._maybe_want()
        assert self.loop is not None
        self.loop.create_task(self._restart())

    async def _restart(self) -> None:
        assert self.loop is not None
        ok = False
        try:
            old = self.worker
            if old is not None:
                await self.loop.run_in_executor(None, old.kill)
            w = self.cfg.worker
            now = time.monotonic()
            while self._restart_times and now - self._restart_times[0] > w.restart_window_s:
                self._restart_times.popleft()
            if len(self._restart_times) >= w.restart_budget:
                self.worker_state = "unhealthy"
                log.error("worker restart budget spent (%d in %.0f s): service unhealthy, retrying "
                          "every %.0f s", len(self._restart_times), w.restart_window_s, w.slow_retry_s)
                delay = w.slow_retry_s
            else:
                delay = min(0.2 * 2 ** len(self._restart_times), 5.0)
            if await self._sleep_or_stop(delay):
                return
            self._restart_times.append(time.monotonic())
            self.n["restarts"] += 1
            self.metrics.worker_restarts.inc()
            ok = await self._spawn_worker()
        finally:
            self._restarting = False
        if not ok and not self.stopping:
            self._worker_failed(self.worker_error or "worker did not become ready")

    async def _spawn_worker(self) -> bool:
        """Start a worker and wait (bounded) for Ready. True when it is ready."""
        assert self.loop is not None and self.ring is not None
        bg = self.bg_path if os.path.exists(self.bg_path) else (self.cfg.background.image or "")
        holder: dict = {}
        wp = WorkerProcess(self._cfg_bytes, self.ring, bg, *self._worker_cb(holder))
        holder["wp"] = wp
        self.worker = wp
        self.worker_state = "starting" if self.worker_state != "unhealthy" else "unhealthy"
        self._ready_fut = self.loop.create_future()
        try:
            await self.loop.run_in_executor(None, wp.start)
        except Exception as e:  # noqa: BLE001
            self.worker_error = f"cannot spawn worker: {e}"
            return False
        try:
            ok = await asyncio.wait_for(asyncio.shield(self._ready_fut),
                                        timeout=self.cfg.worker.startup_timeout_s)
        except asyncio.TimeoutError:
            self.worker_error = f"worker not ready after {self.cfg.worker.startup_timeout_s} s"
            return False
        return bool(ok)

    async def _sleep_or_stop(self, delay: float) -> bool:
        """Sleep ``delay`` s; True if a stop was requested meanwhile."""
        assert self._stop_event is not None
        try:
            await asyncio.wait_for(self._stop_event.wait(), timeout=delay)
            return True
        except asyncio.TimeoutError:
            return False

    async def _watchdog(self) -> None:
        """Hang detection, periodic background save, status refresh."""
        next_save = time.monotonic() + min(5.0, self.cfg.worker.background_save_s)
        next_refresh = 0.0
        while not self.stopping:
            await asyncio.sleep(0.1)
            now = time.monotonic()
            inf = self.in_flight
            if inf is not None and now - inf.t_mono > self.cfg.worker.hang_timeout_s \
                    and self.worker_state == "ready":
                self._worker_failed(f"worker hung (no result for seq {inf.seq} in "
                                    f"{self.cfg.worker.hang_timeout_s} s)")
            if self.worker_state == "ready" and self.worker is not None and not self.worker.alive() \
                    and not self._restarting:
                self._worker_failed(f"worker process died (code {self.worker.exitcode})")
            if now >= next_save and self.worker_state == "ready" and self.worker is not None \
                    and self._can_save():
                self.worker.save(self.bg_path)
                next_save = now + self.cfg.worker.background_save_s
            if now >= next_refresh:
                self._refresh()
                next_refresh = now + 1.0

    def _can_save(self) -> bool:
        """Only a background that has seen the scene is worth restoring (not a blank bootstrap)."""
        return self._worker_bg_loaded or self._worker_frames >= max(self.cfg.background.bootstrap_frames, 1)

    # ================================================================ lifecycle
    def request_stop(self) -> None:
        if self._stop_event is not None and not self._stop_event.is_set():
            log.info("stop requested")
            self._stop_event.set()

    async def run(self) -> int:
        self.loop = asyncio.get_running_loop()
        self._stop_event = asyncio.Event()
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self.loop.add_signal_handler(sig, self.request_stop)
        if self._external_stop is not None:
            ext, loop = self._external_stop, self.loop

            def watch() -> None:
                ext.wait()
                try:
                    loop.call_soon_threadsafe(self.request_stop)
                except RuntimeError:  # loop already closed
                    pass

            threading.Thread(target=watch, name="rspu-stop-watch", daemon=True).start()
        cfg = self.cfg
        # 0. build (not start) the source: a missing file is a config error, an unreachable
        #    camera is not (the source retries it)
        from .source import open_source

        try:
            src = open_source(cfg.source, on_event=self._on_source_event)
        except (ValueError, FileNotFoundError) as e:
            log.error("source.url: %s", redact(str(e)))
            self._cleanup_files()
            return 2
        # 1. metrics endpoint first: a port clash is a startup error (exit 2) before anything else
        try:
            addr = self.metrics.serve(cfg.metrics.listen)
        except MetricsError as e:
            log.error("%s", e)
            self._cleanup_files()
            return 2
        if addr:
            log.info("metrics on http://%s:%d/metrics", addr[0], addr[1])
        # 2. Zenoh (client mode: a router not up yet is retried, not fatal)
        if not await self._open_zenoh():
            self.metrics.close()
            self._cleanup_files()
            return 0 if self._stop_event.is_set() else 2
        # 3. shared-memory ring and the first worker (frames wait until it is ready)
        self.ring = FrameRing.create(cfg.worker.ring_slots, (cfg.camera.height, cfg.camera.width, 3))
        watchdog = None
        try:
            ok = await self._spawn_first_worker()
            if not self.stopping and not self._stop_event.is_set():
                # 4. the camera: unreachable at start is not fatal, the source retries
                self.src = src
                self.src.start()
                log.info("source %s started (realtime=%s)", redact(cfg.source.url), cfg.source.realtime)
                self._ingest_thread = threading.Thread(target=self._ingest, name="rspu-ingest",
                                                       daemon=True)
                self._ingest_thread.start()
                watchdog = self.loop.create_task(self._watchdog())
                if not ok:
                    self._worker_failed(self.worker_error or "worker did not start")
                await self._stop_event.wait()
        finally:
            t_stop = time.monotonic()
            await self._shutdown(watchdog)
            log.info("stopped in %.2f s (processed %d, dropped %d, failed %d, worker restarts %d)",
                     time.monotonic() - t_stop, self.n["processed"], self.n["dropped"],
                     self.n["failed"], self.n["restarts"])
        return 0

    async def _open_zenoh(self) -> bool:
        assert self.loop is not None and self._stop_event is not None
        delay = 0.5
        while True:
            try:
                await self.loop.run_in_executor(None, self.publisher.open)
                return True
            except PublishError as e:
                if "Unable to connect" not in str(e):
                    log.error("%s", e)
                    return False
                log.warning("%s; retrying in %.1f s", e, delay)
            if await self._sleep_or_stop(delay):
                return False
            delay = min(delay * 2, 5.0)

    async def _spawn_first_worker(self) -> bool:
        task = self.loop.create_task(self._spawn_worker())  # type: ignore[union-attr]
        stop = self.loop.create_task(self._stop_event.wait())  # type: ignore[union-attr]
        done, _ = await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        if task in done:
            stop.cancel()
            return task.result()
        task.cancel()
        return False

    async def _bounded(self, fn, timeout: float) -> None:
        """Run a blocking shutdown step on a *daemon* thread, wait at most ``timeout``.

        Not the default executor: its threads are joined at exit, so one stuck call (a capture
        hung in FFmpeg, a Zenoh close on a dead link) would defeat the bound."""
        loop = self.loop
        assert loop is not None
        fut = loop.create_future()

        def run() -> None:
            try:
                fn()
                err = None
            except Exception as e:  # noqa: BLE001 - shutdown goes on regardless
                err = e
            try:
                loop.call_soon_threadsafe(lambda: fut.done() or fut.set_result(err))
            except RuntimeError:
                pass

        threading.Thread(target=run, name="rspu-shutdown-step", daemon=True).start()
        name = getattr(fn, "__qualname__", str(fn))
        try:
            err = await asyncio.wait_for(fut, timeout)
            if err is not None:
                log.warning("%s failed: %s", name, err)
        except asyncio.TimeoutError:
            log.warning("%s did not finish within %.1f s; going on", name, timeout)

    async def _shutdown(self, watchdog: asyncio.Task | None) -> None:
        assert self.loop is not None
        # stop ingest
        self._ingest_stop.set()
        if self.src is not None:
            await self._bounded(self.src.stop, 0.5)
        self.pending = None
        # drain the in-flight frame (bounded)
        if self.in_flight is not None and self.worker_state == "ready":
            self._drain_fut = self.loop.create_future()
            try:
                await asyncio.wait_for(self._drain_fut, 0.5)
            except asyncio.TimeoutError:
                log.warning("in-flight frame not finished within 0.5 s; dropping it")
        self.stopping = True
        if watchdog is not None:
            watchdog.cancel()
        # liveliness token, then Zenoh
        self.publisher.undeclare_token()
        await self._bounded(self.publisher.close, 0.5)
        # the worker: save the background first, then stop
        wp = self.worker
        self.worker_state = "stopped"
        if wp is not None:
            if wp.alive():
                self._saved_fut = self.loop.create_future()
                save = self.bg_path if self.cfg.background.save_path and self._can_save() else ""
                if wp.stop(save) and save:
                    try:
                        await asyncio.wait_for(self._saved_fut, 0.6)
                    except asyncio.TimeoutError:
                        log.warning("background save on shutdown did not finish within 0.6 s")
                    else:
                        log.info("background saved to %s", save)
                await self._bounded(lambda: wp.join(0.3), 0.4)
            await self._bounded(wp.kill, 0.5)
        self.metrics.close()
        if self.ring is not None:
            self.ring.close(unlink=True)
            self.ring = None
        self._cleanup_files()

    def _cleanup_files(self) -> None:
        if self._tmpdir:
            shutil.rmtree(self._tmpdir, ignore_errors=True)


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
    d = Daemon(cfg, status_line=status_line, external_stop=stop)
    with asyncio.Runner(loop_factory=_loop_factory()) as runner:
        return runner.run(d.run())


# ==================================================================== CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", "-c", required=True, help="site TOML config")
    p.add_argument("--status-line", action="store_true",
                   help="print a one-line status (fps, latency, tracks, drops) every second to stderr")
    p.add_argument("--log-format", choices=("text", "json"), help="override [log] format")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"),
                   help="override [log] level")


def main(args: argparse.Namespace) -> int:
    from . import config, logs

    cfg = config.load(args.config)
    logs.setup(args.log_format or cfg.log.format, args.log_level or cfg.log.level)
    if not cfg.source.url:
        raise config.ConfigError("source.url", "required for `rspu run`", args.config)
    return serve(cfg, status_line=args.status_line)
