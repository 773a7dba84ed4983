"""Worker supervision: one vision worker process at a time, restarted under a budget.

A worker that died or gave no result within ``worker.hang_timeout_s`` is killed and restarted
from the last saved background. ``worker.restart_budget`` restarts per
``worker.restart_window_s``; past that the service stays up, reports unhealthy and retries every
``worker.slow_retry_s``. It never gives up on its own. The background is saved every
``worker.background_save_s`` (only once it has seen the scene) so a restart does not bootstrap.
"""

from __future__ import annotations

import asyncio
import logging
import os
import shutil
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import msgspec

from ..config import Config
from ..io.start import start_background_path
from .aio import bounded, in_daemon_thread, sleep_or_stop
from .health import Health, WorkerView
from .metrics import Metrics
from .source import Frame
from .shm import start_resource_tracker, sweep_stale_rings
from .ring import FrameRing
from .wire import Fatal, FromWorker, LearnedState, Masked, Ready, Result, Saved
from .worker_process import WorkerProcess, warm_up

log = logging.getLogger("rspu.daemon")

FIRST_BACKOFF_S = 0.2  # restart delays (after an immediate first one) double from this...
MAX_BACKOFF_S = 5.0  # ...up to this, while the budget lasts
SAVE_FIRST_S = 5.0  # the first periodic background save comes this soon (or sooner)
START_STEP_WAIT_S = 1.5  # a stop during a worker's start waits this long for it to exist


@dataclass
class InFlight:
    """The frame the worker is processing."""

    slot: int
    seq: int
    capture_ns: int
    t_mono: float  # when it was handed to the worker
    t_ns: int  # the same, wall clock (for the ipc stage)


class Supervisor:
    def __init__(self, cfg: Config, metrics: Metrics, health: Health, stop: asyncio.Event,
                 on_result: Callable[[Result], None], on_idle: Callable[[], None],
                 on_saved: Callable[[str, bool], None] | None = None,
                 on_learned: Callable[[bytes], None] | None = None,
                 on_masked: Callable[[int, int], None] | None = None,
                 learned: bytes = b"") -> None:
        """The callbacks run on the loop. ``on_result``: a frame's result; ``on_idle``: the
        worker can take a frame (it became ready, or finished one); ``on_saved(path,
        written)``: a background save ended; ``on_learned(data)``: the worker sent what the
        pipeline learned (LearnedState); ``on_masked(slot, seq)``: the live view's labels of
        that frame are in the mask ring. ``learned``: a state learned earlier, for the first
        worker."""
        self.cfg = cfg
        self.metrics, self.health, self._stop = metrics, health, stop
        self._on_result, self._on_idle, self._on_saved = on_result, on_idle, on_saved
        self._on_learned, self._on_masked = on_learned, on_masked
        self.learned = learned  # the pipeline's learned state (LearnedState), for the next worker
        self._cfg_bytes = msgspec.msgpack.encode(cfg)
        self.loop: asyncio.AbstractEventLoop | None = None
        self.ring: FrameRing | None = None
        # the live view's label planes, one per ring slot (only when [view] is enabled)
        self.masks: FrameRing | None = None
        self._pins: dict[int, int] = {}  # slot -> readers outside the worker (the live view)
        self.worker: WorkerProcess | None = None
        self.state = "starting"  # starting | ready | restarting | unhealthy | stopped
        self.error = ""
        self.fatal = False  # the worker reported it cannot start (its config): not a crash
        self.restarts = 0
        self.stopping = False
        self.in_flight: InFlight | None = None
        self._last_slot: int | None = None  # the slot of the last result: the worker may read it
        self._restart_times: deque[float] = deque()
        self._restarting = False
        self._ready_fut: asyncio.Future[bool] | None = None
        self._saved_fut: asyncio.Future[bool] | None = None
        self._drain_fut: asyncio.Future[bool] | None = None
        self._start_step: asyncio.Future | None = None  # forkserver warm-up or a worker fork
        self._frames = 0  # frames the current worker processed
        self._bg_loaded = False
        self._keeps_bg = True  # the worker's detector learns a background (Ready says)
        self._save_failing = False
        self._next_save: float | None = None  # set by the first check()
        # where the background is saved for restarts: the configured place or a temp file
        self._tmpdir = ""
        if cfg.background.save_path:
            self.bg_path = cfg.background.save_path
        else:
            self._tmpdir = tempfile.mkdtemp(prefix="rspu-bg-")
            self.bg_path = os.path.join(self._tmpdir, "background.png")

    # ------------------------------------------------------------------ state
    def view(self) -> WorkerView:
        return WorkerView(self.state, self.restarts, self.worker.pid if self.worker else None,
                          self.error)

    def beating(self, now: float) -> bool:
        """Ready and its heartbeat is fresh (the watchdog's "worker ok")."""
        wp = self.worker
        return (self.state == "ready" and wp is not None and not self._restarting
                and (not wp.last_beat or now - wp.last_beat <= self.cfg.worker.hang_timeout_s)
                and (not wp.last_beat or now - wp.last_beat <= self.cfg.worker.heartbeat_timeout_s
                     or _proc_state(wp.pid) not in ("T", "t", "Z", "X", "?"))
                and (self.in_flight is None
                     or now - self.in_flight.t_mono <= self.cfg.worker.hang_timeout_s))

    @property
    def idle(self) -> bool:
        """Ready and nothing in flight: a frame can be dispatched now."""
        return self.state == "ready" and self.in_flight is None and not self.stopping

    def can_save(self) -> bool:
        """Only a background that has seen the scene is worth restoring (not a blank bootstrap)."""
        return self._bg_loaded or self._frames >= max(self.cfg.background.bootstrap_frames, 1)

    # ------------------------------------------------------------------ frames
    def submit(self, frame: Frame, want_mask: bool = False) -> bool:
        """Copy the frame into a free ring slot and hand it to the worker (``want_mask``: the
        worker also writes the frame's labels to the mask ring after its reply)."""
        assert self.ring is not None and self.worker is not None
        busy = set(self._pins)
        if self._last_slot is not None:
            busy.add(self._last_slot)
        slot = self.ring.write(frame.image, busy)
        if not self.worker.submit(slot, frame.seq, frame.capture_ns,
                                  want_mask and self.masks is not None):
            return False
        self.in_flight = InFlight(slot, frame.seq, frame.capture_ns, time.monotonic(),
                                  time.time_ns())
        return True

    @property
    def last_slot(self) -> int | None:
        """The slot of the last result: it holds the frame that batch came from, untouched until
        the next result (a pin keeps it longer)."""
        return self._last_slot

    def pin(self, slot: int) -> bool:
        """Keep ``slot`` (and its mask plane) from being overwritten until :meth:`unpin`, so a
        reader on another thread can use it in place. False when the ring is too small to spare
        it (the last result's slot, the pin and the next frame need three slots)."""
        if self.ring is None or slot not in range(self.ring.slots):
            return False
        if slot not in self._pins and len(set(self._pins) | {slot}) + 2 > self.ring.slots:
            return False
        self._pins[slot] = self._pins.get(slot, 0) + 1
        return True

    def unpin(self, slot: int) -> None:
        n = self._pins.get(slot, 0) - 1
        if n > 0:
            self._pins[slot] = n
        else:
            self._pins.pop(slot, None)

    # ------------------------------------------------------------------ start
    async def start(self) -> bool:
        """Create the frame ring and the first worker; False if it did not become ready (or a
        stop came first)."""
        self.loop = asyncio.get_running_loop()
        cam = self.cfg.camera
        sweep_stale_rings()  # rings of a daemon that was SIGKILLed
        start_resource_tracker()  # before the ring registers with it: immune to SIGHUP
        self.ring = FrameRing.create(self.cfg.worker.ring_slots, (cam.height, cam.width, 3))
        if self.cfg.view.enabled:  # pages are committed only once a mask is written
            self.masks = FrameRing.create(self.cfg.worker.ring_slots, (cam.height, cam.width, 1))
        stop = self.loop.create_task(self._stop.wait())
        # the forkserver's imports take seconds on a busy box: a stop meanwhile must not wait
        # for them (a daemon thread, not the default executor, which the loop joins at exit)
        warm = self._start_step = self.loop.create_task(in_daemon_thread(warm_up))
        done, _ = await asyncio.wait({warm, stop}, return_when=asyncio.FIRST_COMPLETED)
        if stop in done:
            return False
        task = self.loop.create_task(self._spawn())
        done, _ = await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        if task in done:
            stop.cancel()
            return task.result()
        task.cancel()
        return False

    async def _spawn(self) -> bool:
        """Start a worker and wait (bounded) for Ready. True when it is ready."""
        assert self.loop is not None and self.ring is not None
        loop = self.loop
        bg = start_background_path(self.cfg.background, self.bg_path)
        wp: WorkerProcess | None = None

        def on_message(msg: FromWorker) -> None:  # reader thread
            try:
                loop.call_soon_threadsafe(self._on_message, wp, msg)
            except RuntimeError:
                pass

        def on_exit(code: int | None) -> None:  # reader thread
            try:
                loop.call_soon_threadsafe(self._on_exit, wp, code)
            except RuntimeError:
                pass

        wp = WorkerProcess(self._cfg_bytes, self.ring, bg, on_message, on_exit, self.learned,
                           self.masks)
        self.worker = wp
        self.state = "starting" if self.state != "unhealthy" else "unhealthy"
        self._ready_fut = loop.create_future()
        try:
            self._start_step = loop.create_task(in_daemon_thread(wp.start))
            await asyncio.shield(self._start_step)  # a stop cancels the wait, not the fork
        except Exception as e:  # noqa: BLE001
            self.error = f"cannot spawn worker: {e}"
            return False
        timeout = self.cfg.worker.startup_timeout_s
        try:
            ok = await asyncio.wait_for(asyncio.shield(self._ready_fut), timeout=timeout)
        except asyncio.TimeoutError:
            self.error = f"worker not ready after {timeout} s"
            return False
        return bool(ok)

    # ------------------------------------------------------------------ worker messages
    def _on_message(self, wp: WorkerProcess | None, msg: FromWorker) -> None:
        if wp is not self.worker:
            return  # a message from a worker we already replaced
        if isinstance(msg, Result):
            self._result(msg)
        elif isinstance(msg, Ready):
            log.info("worker ready (pid %d, start %.2f s, %s)", msg.pid, msg.startup_s,
                     "no background model" if not msg.keeps_background else
                     "background restored" if msg.background_loaded else
                     "background bootstrapping")
            self.state = "ready"
            self.error = ""
            self._frames = 0
            self._bg_loaded = msg.background_loaded
            self._keeps_bg = msg.keeps_background
            self.metrics.worker_healthy.set(1)
            _resolve(self._ready_fut, True)
            self._on_idle()
        elif isinstance(msg, Saved):
            if msg.ok and not msg.written:
                log.debug("background not saved: the detector learns none")
            elif msg.ok:
                log.debug("background saved to %s", msg.path)
                if self._save_failing:
                    self._save_failing = False
                    log.warning("background saved to %s again", msg.path)
                if self._on_saved is not None:
                    self._on_saved(msg.path, msg.written)
            elif not self._save_failing:  # one WARNING per episode (a full disk retries quietly)
                self._save_failing = True
                log.warning("background save to %s failed: %s; retrying every %.0f s", msg.path,
                            msg.error, self.cfg.worker.background_save_s)
            _resolve(self._saved_fut, msg.ok)
        elif isinstance(msg, Masked):
            if self._on_masked is not None:
                self._on_masked(msg.slot, msg.seq)
        elif isinstance(msg, LearnedState):
            self.learned = msg.data
            if self._on_learned is not None:
                self._on_learned(msg.data)
        elif isinstance(msg, Fatal):
            self.error = msg.error
            self.fatal = True
            log.error("worker cannot start: %s", msg.error)
            _resolve(self._ready_fut, False)

    def _result(self, r: Result) -> None:
        inf = self.in_flight
        self.in_flight = None
        self._last_slot = r.slot
        if inf is not None and r.start_ns:  # pipe + msgpack both ways (same host clock)
            ipc = max(r.start_ns - inf.t_ns, 0) + max(time.time_ns() - r.end_ns, 0)
            self.metrics.stage.labels(stage="ipc").observe(ipc / 1e9)
        if inf is None or inf.seq != r.seq:
            log.debug("unexpected result seq %s (in flight %s)", r.seq, inf and inf.seq)
        self._on_result(r)
        if r.batch is not None and not r.error:
            self._frames += 1
        _resolve(self._drain_fut, True)
        self._on_idle()

    def _on_exit(self, wp: WorkerProcess | None, code: int | None) -> None:
        if wp is not self.worker or self.stopping:
            return
        if self._stop.is_set():  # a group SIGTERM/SIGKILL while we stop: an exit, not a crash
            log.info("worker exited during shutdown (code %s)", code)
            self.state = "stopped"
            return
        why = f"worker process exited (code {code})"
        if self._ready_fut is not None and not self._ready_fut.done():  # died while starting
            self.error = self.error or why
            self._ready_fut.set_result(False)
            return
        self.failed(why)

    # ------------------------------------------------------------------ failure and restart
    def failed(self, why: str) -> None:
        """Crash, hang or failed start: fail the in-flight frame, kill, restart under the budget."""
        if self._restarting or self.stopping or self._stop.is_set():
            return
        self._restarting = True
        log.error("%s; restarting the worker", why)
        self.error = why
        self.state = "restarting"
        self.metrics.worker_healthy.set(0)
        if self.in_flight is not None:
            self.in_flight = None
            self.health.failed(why)
        self._last_slot = None
        self._on_idle()
        assert self.loop is not None
        self.loop.create_task(self._restart())

    def _restart_delay(self) -> float:
        """Backoff while the budget lasts; the slow retry once it is spent."""
        w = self.cfg.worker
        now = time.monotonic()
        while self._restart_times and now - self._restart_times[0] > w.restart_window_s:
            self._restart_times.popleft()
        if len(self._restart_times) >= w.restart_budget:
            self.state = "unhealthy"
            log.error("worker restart budget spent (%d in %.0f s): service unhealthy, retrying "
                      "every %.0f s", len(self._restart_times), w.restart_window_s, w.slow_retry_s)
            return w.slow_retry_s
        n = len(self._restart_times)
        # the first restart in the window is immediate (a replacement must publish within 2 s);
        # repeated failures back off
        return 0.0 if n == 0 else min(FIRST_BACKOFF_S * 2 ** (n - 1), MAX_BACKOFF_S)

    async def _restart(self) -> None:
        assert self.loop is not None
        ok = False
        try:
            old = self.worker
            if old is not None:
                await self.loop.run_in_executor(None, old.kill)
            if await sleep_or_stop(self._stop, self._restart_delay()):
                return
            self._restart_times.append(time.monotonic())
            self.restarts += 1
            self.metrics.worker_restarts.inc()
            ok = await self._spawn()
        finally:
            self._restarting = False
        if not ok and not self.stopping:
            self.failed(self.error or "worker did not become ready")

    # ------------------------------------------------------------------ watchdog
    def check(self, now: float) -> None:
        """Called every ~0.1 s: hang and death detection, periodic background save."""
        w = self.cfg.worker
        if self._next_save is None:
            self._next_save = now + min(SAVE_FIRST_S, w.background_save_s)
        inf = self.in_flight
        if inf is not None and now - inf.t_mono > w.hang_timeout_s and self.state == "ready":
            self.failed(f"worker hung (no result for seq {inf.seq} in {w.hang_timeout_s} s)")
        wp = self.worker
        if self.state == "ready" and wp is not None and wp.last_beat and not self._restarting:
            silent = now - wp.last_beat
            if silent > w.heartbeat_timeout_s:
                st = _proc_state(wp.pid)
                # stopped (SIGSTOP, a debugger), or gone: hung now. Running or sleeping but
                # silent (a starved CPU, a deadlock): only after hang_timeout_s, so a busy box
                # does not restart a worker that is merely slow
                if st in ("T", "t", "Z", "X", "?") or silent > w.hang_timeout_s:
                    self.failed(f"worker hung (no heartbeat for {silent:.1f} s, process state "
                                f"{st}: {'stopped' if st in ('T', 't') else 'not responding'})")
        if self.state == "ready" and self.worker is not None and not self.worker.alive() \
                and not self._restarting:
            self.failed(f"worker process died (code {self.worker.exitcode})")
        if now >= self._next_save and self.state == "ready" and self.worker is not None \
                and self.can_save():
            self.worker.save(self.bg_path)
            self._next_save = now + w.background_save_s

    # ------------------------------------------------------------------ shutdown
    async def drain(self, timeout: float) -> None:
        """Wait (bounded) for the in-flight frame's result."""
        if self.in_flight is None or self.state != "ready":
            return
        assert self.loop is not None
        self._drain_fut = self.loop.create_future()
        try:
            await asyncio.wait_for(self._drain_fut, timeout)
        except asyncio.TimeoutError:
            log.warning("in-flight frame not finished within %.1f s; dropping it", timeout)

    async def stop(self) -> None:
        """Save the background (if configured and worth it), stop the worker, free the ring."""
        self.stopping = True
        step = self._start_step
        if step is not None and not step.done():  # a fork in progress: let it land (bounded),
            await asyncio.wait({step}, timeout=START_STEP_WAIT_S)  # then stop what it started
        wp = self.worker
        self.state = "stopped"
        if wp is not None:
            if wp.alive():
                assert self.loop is not None
                self._saved_fut = self.loop.create_future()
                save = self.bg_path if self.cfg.background.save_path and self.can_save() else ""
                if wp.stop(save) and save:
                    try:
                        ok = await asyncio.wait_for(self._saved_fut, 0.6)
                    except asyncio.TimeoutError:
                        log.warning("background save on shutdown did not finish within 0.6 s")
                    else:
                        if ok and self._keeps_bg:  # a failure was logged when reported
                            log.info("background saved to %s", save)
                await bounded(lambda: wp.join(0.3), 0.4)
            await bounded(wp.kill, 0.5)
        if self.ring is not None:
            self.ring.close(unlink=True)
            self.ring = None
        if self.masks is not None:
            self.masks.close(unlink=True)
            self.masks = None
        self.cleanup()

    def cleanup(self) -> None:
        if self._tmpdir:
            shutil.rmtree(self._tmpdir, ignore_errors=True)


def _proc_state(pid: int | None) -> str:
    """One-letter state from /proc/<pid>/stat (R, S, D, T, t, Z, ...); "?" if unknown/gone."""
    if not pid:
        return "?"
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0].decode()
    except (OSError, IndexError):
        return "?"


def _resolve(fut: asyncio.Future[bool] | None, value: bool) -> None:
    if fut is not None and not fut.done():
        fut.set_result(value)
