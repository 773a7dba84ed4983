"""The process boundary: the vision core runs in a spawned worker fed through shared memory.

The supervisor creates a ring of ``slots`` HxWx3 uint8 frames in one shared-memory segment up front,
copies a frame into a free slot and sends only ``(slot, seq, capture_ns)`` over a Pipe. The worker
runs ``Pipeline.process`` on the slot in place and sends the TrackBatch + timings back, msgpack
encoded with msgspec (no pickle, no frame copies across the boundary).

``WorkerProcess`` is one worker process plus a reader thread that turns the pipe into callbacks.
Supervision policy (when to restart, budget) lives in supervisor.py; this module only provides the
mechanisms: start, submit, save background, stop, kill.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import secrets
import signal
import sys
import threading
import time
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Callable, Union

import cv2
import msgspec
import numpy as np

from ..io.images import write_image_atomic
from ..io.start import load_start_background
from ..io.state import decode_value, encode_value
from ..messages import TrackBatch
from .preview import write_preview

if TYPE_CHECKING:
    from ..pipeline import FrameResult, Pipeline

log = logging.getLogger("rspu.worker")


# --------------------------------------------------------------------------- wire messages
class Job(msgspec.Struct, tag="job", array_like=True):
    slot: int
    seq: int
    capture_ns: int
    want_mask: bool = False  # the live view wants this frame's mask (written after the reply)


class Save(msgspec.Struct, tag="save", array_like=True):
    path: str


class Stop(msgspec.Struct, tag="stop", array_like=True):
    save_path: str = ""


class Ready(msgspec.Struct, tag="ready", array_like=True):
    pid: int
    startup_s: float
    background_loaded: bool  # a saved background was restored into the detector
    keeps_background: bool = True  # the detector learns one (False: nothing is ever saved)


class Result(msgspec.Struct, tag="result", array_like=True):
    slot: int
    seq: int
    capture_ns: int
    batch: TrackBatch | None  # None when the frame failed
    timings: dict[str, float]
    n_detections: int
    start_ns: int  # worker clock (time.time_ns) when processing started
    end_ns: int
    error: str = ""


class Saved(msgspec.Struct, tag="saved", array_like=True):
    path: str
    ok: bool
    error: str = ""
    written: bool = True  # False: the detector has no background, nothing was written (ok)


class Fatal(msgspec.Struct, tag="fatal", array_like=True):
    error: str


class Masked(msgspec.Struct, tag="masked", array_like=True):
    """The frame's labels (vehicle 255, shadow 128) are in the mask ring's ``slot`` (the live
    view asked for them with ``Job.want_mask``); sent after the frame's Result."""

    slot: int
    seq: int


ToWorker = Union[Job, Save, Stop]


class Beat(msgspec.Struct, tag="beat", array_like=True):
    """Sent every HEARTBEAT_S by a thread of the worker: a stopped (SIGSTOP), deadlocked or
    swapped-out worker stops beating at once, long before any frame timeout."""


HEARTBEAT_S = 0.2


class LearnedState(msgspec.Struct, tag="learned", array_like=True):
    """What the pipeline learned beyond the background (``Pipeline.state()``: the interpreter's
    lane field and sun direction), encoded by rspu.io.state (numpy arrays kept). Sent with every
    periodic save; the daemon keeps it in the state directory and hands it to the next worker
    (``Pipeline.load_state(dict)``)."""

    data: bytes


FromWorker = Union[Ready, Result, Saved, Fatal, Beat, LearnedState, Masked]


def _enc_hook(obj: object) -> object:
    """numpy scalars/arrays that slip into a batch become plain Python values on the wire."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


_enc = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
_dec_to = msgspec.msgpack.Decoder(ToWorker)
_dec_from = msgspec.msgpack.Decoder(FromWorker)


# --------------------------------------------------------------------------- frame ring
class FrameRing:
    """``slots`` frames of ``shape`` uint8 in one named shared-memory segment.

    The creator owns the segment and must ``close(unlink=True)`` it; the multiprocessing resource
    tracker also unlinks it if the creating process dies without doing so. Workers ``attach``
    without registering with the tracker, so a worker exit never removes the daemon's segment.
    """

    def __init__(self, shm: shared_memory.SharedMemory, slots: int, shape: tuple[int, int, int],
                 owner: bool) -> None:
        self.shm, self.slots, self.shape, self.owner = shm, slots, tuple(shape), owner
        self.frames = np.ndarray((slots, *shape), np.uint8, buffer=shm.buf)
        self._next = 0

    @classmethod
    def create(cls, slots: int, shape: tuple[int, int, int]) -> "FrameRing":
        size = int(slots * np.prod(shape))
        name = f"rspu-{os.getpid()}-{secrets.token_hex(4)}"
        return cls(shared_memory.SharedMemory(name=name, create=True, size=size), slots, shape, True)

    @classmethod
    def attach(cls, name: str, slots: int, shape: tuple[int, int, int]) -> "FrameRing":
        from multiprocessing import resource_tracker

        orig = resource_tracker.register
        resource_tracker.register = lambda *a, **k: None  # type: ignore[assignment]
        try:  # Python 3.11 has no track=False: keep the worker out of the tracker
            shm = shared_memory.SharedMemory(name=name)
        finally:
            resource_tracker.register = orig  # type: ignore[assignment]
        return cls(shm, slots, shape, False)

    @property
    def name(self) -> str:
        return self.shm.name

    def write(self, image: np.ndarray, busy: set[int] | frozenset[int] = frozenset()) -> int:
        """Copy ``image`` into the next slot not in ``busy``; return the slot index."""
        for _ in range(self.slots):
            slot = self._next
            self._next = (self._next + 1) % self.slots
            if slot not in busy:
                np.copyto(self.frames[slot], image, casting="no")
                return slot
        raise RuntimeError("no free slot in the frame ring")

    def view(self, slot: int) -> np.ndarray:
        return self.frames[slot]

    def close(self, unlink: bool | None = None) -> None:
        unlink = self.owner if unlink is None else unlink
        self.frames = None  # type: ignore[assignment]  # drop the exported buffer before close
        try:
            self.shm.close()
        except BufferError:
            pass
        if unlink:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass


# --------------------------------------------------------------------------- worker side
def _save_background(img: np.ndarray, path: str) -> None:
    """PNG, lightly compressed (it is written every few seconds), replaced atomically."""
    write_image_atomic(path, img, [cv2.IMWRITE_PNG_COMPRESSION, 1], durable=True)


def write_labels(dst: np.ndarray, vehicle: np.ndarray, shadow: np.ndarray | None) -> None:
    """One uint8 plane for the live view: vehicle 255, shadow-like 128 (the shadow mask is at the
    model's scale: nearest-neighbour up), else 0. cv2 primitives, about 1 ms at 960x960."""
    h, w = dst.shape[:2]
    out = dst.reshape(h, w)
    if shadow is None:
        np.copyto(out, vehicle.reshape(h, w))
        return
    sh = shadow if shadow.shape[:2] == (h, w) else cv2.resize(shadow, (w, h),
                                                                interpolation=cv2.INTER_NEAREST)
    cv2.max(vehicle.reshape(h, w), cv2.bitwise_and(sh, 128), dst=out)


def restore_learned(pipe: Pipeline, learned: bytes) -> bool:
    """Hand the pipeline what an earlier worker (or run) learned; never fatal: a state that no
    longer fits is simply learned again. Says which it was on stderr (the service log)."""
    try:
        ok = pipe.load_state(decode_value(learned))
    except Exception as e:  # noqa: BLE001
        print(f"rspu worker: learned state not restored: {type(e).__name__}: {e}",
              file=sys.stderr)
        return False
    print("rspu worker: learned state restored" if ok else
          "rspu worker: learned state not restored: it does not fit this pipeline (interpreter "
          "off, or another camera or raster)", file=sys.stderr, flush=True)
    return ok


class Channel:
    """The worker's end of the pipe: results (main thread), heartbeats and Saved (threads) are
    sent whole, one at a time."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self.lock = threading.Lock()

    def send(self, m: msgspec.Struct) -> None:
        self.send_bytes(_enc.encode(m))

    def send_bytes(self, data: bytes) -> None:
        with self.lock:
            self.conn.send_bytes(data)


def start_heartbeat(chan: Channel) -> None:
    """A Beat every HEARTBEAT_S from a thread of its own, until the pipe is gone."""

    def beat() -> None:
        try:
            while True:
                time.sleep(HEARTBEAT_S)
                chan.send(Beat())
        except (OSError, ValueError):  # the pipe is gone: the daemon stopped or died
            return

    threading.Thread(target=beat, name="rspu-heartbeat", daemon=True).start()


class WorkerLoop:
    """The worker's service: jobs (frame -> result, then the background update and the
    preview, both after the reply), periodic saves (off the frame path) and the final stop."""

    def __init__(self, pipe: Pipeline, ring: FrameRing, chan: Channel, preview_path: str,
                 preview_every_s: float, masks: FrameRing | None = None) -> None:
        self.pipe, self.ring, self.chan, self.masks = pipe, ring, chan, masks
        self.preview, self.preview_every_s, self.next_preview = preview_path, preview_every_s, 0.0
        self.learn_s: float | None = None  # the previous frame's background update
        self.saver: threading.Thread | None = None

    def serve(self) -> None:
        """Until Stop, or until the daemon goes away."""
        while True:
            try:
                msg = _dec_to.decode(self.chan.conn.recv_bytes())
            except (EOFError, OSError):  # the daemon went away: nothing left to do
                break
            if isinstance(msg, Job):
                self.job(msg)
            elif isinstance(msg, Save):
                self.save(msg)
            elif isinstance(msg, Stop):
                self.stop(msg)
                break

    # ------------------------------------------------------------------ jobs
    def job(self, msg: Job) -> None:
        out, res = self.process(msg)
        if msg.want_mask and res is not None:
            self.write_mask(msg, res)
        self.learn()  # the background update is not needed for this frame's tracks
        # after the reply, so it never adds latency; the daemon keeps this slot untouched
        if (self.preview and out is not None and out.batch is not None
                and time.monotonic() >= self.next_preview):
            self.next_preview = time.monotonic() + self.preview_every_s
            self.write_preview(msg, out, res)

    def process(self, msg: Job) -> tuple[Result | None, FrameResult | None]:
        """Run the frame and reply: a Result, or one carrying the error (one bad frame must not
        kill the worker)."""
        start = time.time_ns()
        out: Result | None = None
        res = None
        try:
            res = self.pipe.process(self.ring.view(msg.slot), msg.seq, msg.capture_ns,
                                    defer_learning=True)
            tm = {k: float(v) for k, v in res.timings.items()}
            if self.learn_s is not None:
                tm["learn"] = self.learn_s
            out = Result(msg.slot, msg.seq, msg.capture_ns, res.batch, tm,
                         int(res.n_detections), start, time.time_ns())
            data = _enc.encode(out)
        except Exception as e:  # noqa: BLE001
            out = None
            data = _enc.encode(Result(msg.slot, msg.seq, msg.capture_ns, None, {}, 0, start,
                                      time.time_ns(), f"{type(e).__name__}: {e}"))
        self.chan.send_bytes(data)
        return out, res

    def learn(self) -> None:
        t_learn = time.perf_counter()
        try:
            self.pipe.learn()
            self.learn_s = time.perf_counter() - t_learn
        except Exception as e:  # noqa: BLE001 - logged; the next frame classifies anyway
            self.learn_s = None
            print(f"rspu worker: background update failed: {type(e).__name__}: {e}",
                  file=sys.stderr)

    def write_mask(self, msg: Job, res: FrameResult) -> None:
        """The live view's labels: after the reply (never on the latency path), before the
        update replaces what classify saw; only for the frames the view asked for."""
        if self.masks is None:
            return
        try:
            write_labels(self.masks.view(msg.slot), res.mask, res.shadow)
            self.chan.send(Masked(msg.slot, msg.seq))
        except Exception as e:  # noqa: BLE001 - the view goes without this mask
            print(f"rspu worker: view mask failed: {type(e).__name__}: {e}", file=sys.stderr)

    def write_preview(self, msg: Job, out: Result, res: FrameResult | None) -> None:
        try:
            write_preview(self.preview, self.ring.view(msg.slot), out.batch, self.pipe.cam,
                          None if res is None else res.mask)
        except Exception as e:  # noqa: BLE001
            print(f"rspu worker: preview failed: {e}", file=sys.stderr)

    # ------------------------------------------------------------------ saves
    def save(self, msg: Save) -> None:
        learned_now = self.pipe.state()
        if learned_now:  # nothing learned (interpreter off): the stored state stays as is
            try:
                self.chan.send(LearnedState(encode_value(learned_now)))
            except Exception as e:  # noqa: BLE001
                print(f"rspu worker: learned state not saved: {type(e).__name__}: {e}",
                      file=sys.stderr)
        try:
            self.saver = self.save_async(msg.path)
        except Exception as e:  # noqa: BLE001
            self.chan.send(Saved(msg.path, False, f"{type(e).__name__}: {e}"))

    def save_async(self, path: str) -> threading.Thread | None:
        """Periodic save off the frame path: a PNG of 960x960 takes ~70 ms to encode; only the
        few-ms read-out happens between frames, the encode on a thread (cv2 drops the GIL)."""
        if self.saver is not None and self.saver.is_alive():
            return self.saver  # the previous one is still writing: skip this round
        bg = self.pipe.background_image()
        if bg is None:  # the detector learns no background: nothing to write (a blank image
            self.chan.send(Saved(path, True, written=False))  # would replace a real one)
            return None
        img = np.array(bg, copy=True)
        chan = self.chan

        def run() -> None:
            try:
                _save_background(img, path)
                chan.send(Saved(path, True))
            except Exception as e:  # noqa: BLE001
                chan.send(Saved(path, False, f"{type(e).__name__}: {e}"))

        t = threading.Thread(target=run, name="rspu-bg-save", daemon=True)
        t.start()
        return t

    def stop(self, msg: Stop) -> None:
        if self.saver is not None:
            self.saver.join(1.0)
        learned_now = self.pipe.state() if msg.save_path else None
        if learned_now:  # what was learned beyond the background, kept at a clean stop too
            try:
                self.chan.send(LearnedState(encode_value(learned_now)))
            except Exception as e:  # noqa: BLE001
                print(f"rspu worker: learned state not saved: {type(e).__name__}: {e}",
                      file=sys.stderr)
        bg = self.pipe.background_image() if msg.save_path else None
        if msg.save_path and bg is None:  # no background learned: nothing to write
            self.chan.send(Saved(msg.save_path, True, written=False))
        elif msg.save_path:
            try:
                _save_background(bg, msg.save_path)
                self.chan.send(Saved(msg.save_path, True))
            except Exception as e:  # noqa: BLE001
                self.chan.send(Saved(msg.save_path, False, str(e)))


STOP_GRACE_S = 3.0  # a SIGTERM/SIGHUP to the worker: the daemon has this long to stop it itself


def stop_with_the_daemon() -> None:
    """Ctrl-C and a SIGTERM/SIGHUP to the whole process group (a terminal, systemd) reach the
    worker too; the daemon stops it (with a final background save) within a second or two.
    Dying at once would lose that save and look like a crash. Alone (the daemon gone), the
    worker exits after STOP_GRACE_S."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def later(signum: int, _frame: object) -> None:
        t = threading.Timer(STOP_GRACE_S, os._exit, args=(128 + signum,))
        t.daemon = True
        t.start()

    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, later)
    # forked from a forkserver started with them blocked (rspu.service.shm): ours again
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM, signal.SIGHUP})


def worker_main(cfg_bytes: bytes, ring_name: str, slots: int, shape: tuple[int, int, int],
                background_path: str, conn: Connection, learned: bytes = b"",
                mask_ring_name: str = "") -> None:
    """Entry point of the spawned worker: build the Pipeline, say Ready, serve until Stop/EOF."""
    stop_with_the_daemon()
    t0 = time.perf_counter()
    chan = Channel(conn)
    try:
        from ..config import Config
        from ..pipeline import Pipeline, build_detector, site_geometry

        cfg = msgspec.msgpack.decode(cfg_bytes, type=Config)
        ring = FrameRing.attach(ring_name, slots, shape)
        masks = FrameRing.attach(mask_ring_name, slots, (shape[0], shape[1], 1)) \
            if mask_ring_name else None
        restored: list[bool] = []

        def saved_background() -> np.ndarray | None:  # read only by a detector that keeps one
            img = load_start_background(background_path, (shape[0], shape[1]))
            restored.append(img is not None)
            return img

        cam, roi = site_geometry(cfg)
        det = build_detector(cfg, cam, roi, initial=saved_background if background_path else None)
        pipe = Pipeline(cfg, detector=det, cam=cam)
    except Exception as e:  # noqa: BLE001 - report why we cannot start, then exit
        try:
            chan.send(Fatal(f"{type(e).__name__}: {e}"))
        except OSError:  # the daemon stopped while we started (its ring and pipe are gone)
            pass
        return
    if learned:
        restore_learned(pipe, learned)
    chan.send(Ready(os.getpid(), time.perf_counter() - t0, any(restored), pipe.keeps_background))
    start_heartbeat(chan)
    WorkerLoop(pipe, ring, chan, cfg.output.preview_path, cfg.output.preview_every_s,
               masks).serve()
    ring.close(unlink=False)
    if masks is not None:
        masks.close(unlink=False)
    conn.close()


# --------------------------------------------------------------------------- daemon side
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
                msg = _dec_from.decode(data)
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
                self._parent.send_bytes(_enc.encode(msg))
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
