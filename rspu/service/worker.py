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
    from ..pipeline import Pipeline

log = logging.getLogger("rspu.worker")


# --------------------------------------------------------------------------- wire messages
class Job(msgspec.Struct, tag="job", array_like=True):
    slot: int
    seq: int
    capture_ns: int


class Save(msgspec.Struct, tag="save", array_like=True):
    path: str


class Stop(msgspec.Struct, tag="stop", array_like=True):
    save_path: str = ""


class Ready(msgspec.Struct, tag="ready", array_like=True):
    pid: int
    startup_s: float
    background_loaded: bool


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


class Fatal(msgspec.Struct, tag="fatal", array_like=True):
    error: str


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


FromWorker = Union[Ready, Result, Saved, Fatal, Beat, LearnedState]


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


def worker_main(cfg_bytes: bytes, ring_name: str, slots: int, shape: tuple[int, int, int],
                background_path: str, conn: Connection, learned: bytes = b"") -> None:
    """Entry point of the spawned worker: build the Pipeline, then serve jobs until Stop/EOF."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the daemon, which stops us
    t0 = time.perf_counter()
    send_lock = threading.Lock()  # results (main thread) and Saved (saver thread) share the pipe

    def send(m: msgspec.Struct) -> None:
        data = _enc.encode(m)
        with send_lock:
            conn.send_bytes(data)

    try:
        from ..config import Config
        from ..pipeline import Pipeline

        cfg = msgspec.msgpack.decode(cfg_bytes, type=Config)
        ring = FrameRing.attach(ring_name, slots, shape)
        bg = load_start_background(background_path, (shape[0], shape[1]))
        pipe = Pipeline(cfg, background=bg)
    except Exception as e:  # noqa: BLE001 - report why we cannot start, then exit
        send(Fatal(f"{type(e).__name__}: {e}"))
        return
    if learned:
        restore_learned(pipe, learned)
    send(Ready(os.getpid(), time.perf_counter() - t0, bg is not None))

    def beat() -> None:
        try:
            while True:
                time.sleep(HEARTBEAT_S)
                send(Beat())
        except (OSError, ValueError):  # the pipe is gone: the daemon stopped or died
            return

    threading.Thread(target=beat, name="rspu-heartbeat", daemon=True).start()
    preview, next_preview = cfg.output.preview_path, 0.0
    learn_s: float | None = None
    saver: threading.Thread | None = None

    def save_async(path: str) -> threading.Thread | None:
        """Periodic save off the frame path: a PNG of 960x960 takes ~70 ms to encode; only the
        few-ms read-out happens between frames, the encode on a thread (cv2 drops the GIL)."""
        if saver is not None and saver.is_alive():
            return saver  # the previous one is still writing: skip this round
        img = np.array(pipe.background_image(), copy=True)

        def run() -> None:
            try:
                _save_background(img, path)
                send(Saved(path, True))
            except Exception as e:  # noqa: BLE001
                send(Saved(path, False, f"{type(e).__name__}: {e}"))

        t = threading.Thread(target=run, name="rspu-bg-save", daemon=True)
        t.start()
        return t

    while True:
        try:
            msg = _dec_to.decode(conn.recv_bytes())
        except (EOFError, OSError):  # the daemon went away: nothing left to do
            break
        if isinstance(msg, Job):
            start = time.time_ns()
            out: Result | None = None
            res = None
            try:
                res = pipe.process(ring.view(msg.slot), msg.seq, msg.capture_ns,
                                   defer_learning=True)
                tm = {k: float(v) for k, v in res.timings.items()}
                if learn_s is not None:  # the previous frame's background update
                    tm["learn"] = learn_s
                out = Result(msg.slot, msg.seq, msg.capture_ns, res.batch, tm,
                             int(res.n_detections), start, time.time_ns())
                data = _enc.encode(out)
            except Exception as e:  # noqa: BLE001 - one bad frame must not kill the worker
                out = None
                data = _enc.encode(Result(msg.slot, msg.seq, msg.capture_ns, None, {}, 0, start,
                                          time.time_ns(), f"{type(e).__name__}: {e}"))
            with send_lock:
                conn.send_bytes(data)
            # the background update is not needed for this frame's tracks: after the reply
            t_learn = time.perf_counter()
            try:
                pipe.learn()
                learn_s = time.perf_counter() - t_learn
            except Exception as e:  # noqa: BLE001 - logged; the next frame classifies anyway
                learn_s = None
                print(f"rspu worker: background update failed: {type(e).__name__}: {e}",
                      file=sys.stderr)
            # after the reply, so it never adds latency; the daemon keeps this slot untouched
            if preview and out is not None and out.batch is not None and time.monotonic() >= next_preview:
                next_preview = time.monotonic() + cfg.output.preview_every_s
                try:
                    write_preview(preview, ring.view(msg.slot), out.batch, pipe.cam,
                                  None if res is None else res.mask)
                except Exception as e:  # noqa: BLE001
                    print(f"rspu worker: preview failed: {e}", file=sys.stderr)
        elif isinstance(msg, Save):
            learned_now = pipe.state()
            if learned_now:  # nothing learned (interpreter off): the stored state stays as is
                try:
                    send(LearnedState(encode_value(learned_now)))
                except Exception as e:  # noqa: BLE001
                    print(f"rspu worker: learned state not saved: {type(e).__name__}: {e}",
                          file=sys.stderr)
            try:
                saver = save_async(msg.path)
            except Exception as e:  # noqa: BLE001
                send(Saved(msg.path, False, f"{type(e).__name__}: {e}"))
        elif isinstance(msg, Stop):
            if saver is not None:
                saver.join(1.0)
            if msg.save_path:
                try:
                    _save_background(pipe.background_image(), msg.save_path)
                    send(Saved(msg.save_path, True))
                except Exception as e:  # noqa: BLE001
                    send(Saved(msg.save_path, False, str(e)))
            break
    ring.close(unlink=False)
    conn.close()


# --------------------------------------------------------------------------- daemon side
# Workers are forked from a forkserver that has already imported the vision stack: a replacement
# worker is ready in ~0.1 s instead of the ~1 s that importing numpy/OpenCV/scipy takes in a fresh
# interpreter (a SIGKILLed worker is then replaced well within 2 s, even on a loaded box).
PRELOAD = ["rspu.service.worker", "rspu.pipeline"]


def _context():
    try:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        return ctx
    except ValueError:  # no forkserver on this platform
        return mp.get_context("spawn")


def warm_up() -> None:
    """Start the forkserver (and its imports) now, off the critical path of the first restart."""
    try:
        from multiprocessing import forkserver

        if WorkerProcess._ctx.get_start_method() == "forkserver":
            forkserver.ensure_running()
    except Exception as e:  # noqa: BLE001 - a cold start is slower, not broken
        log.debug("forkserver warm-up failed: %s", e)


class WorkerProcess:
    """One spawned worker and the thread that reads its replies.

    ``on_message(msg)`` is called on the reader thread for every message (Ready, Result, Saved,
    Fatal); ``on_exit(exitcode)`` once when the pipe closes (the process ended or was killed).
    Both must be thread-safe (the daemon hands them to its loop with call_soon_threadsafe).
    """

    _ctx = _context()

    def __init__(self, cfg_bytes: bytes, ring: FrameRing, background_path: str,
                 on_message: Callable[[FromWorker], None],
                 on_exit: Callable[[int | None], None], learned: bytes = b"") -> None:
        self._parent, child = self._ctx.Pipe(duplex=True)
        self.proc = self._ctx.Process(
            target=worker_main, name="rspu-worker", daemon=True,
            args=(cfg_bytes, ring.name, ring.slots, ring.shape, background_path, child, learned))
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

    def submit(self, slot: int, seq: int, capture_ns: int) -> bool:
        return self._send(Job(slot, seq, capture_ns))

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
