"""The worker side of the process boundary: the vision core runs in a spawned worker fed through
shared memory.

The supervisor creates a ring of frames in shared memory (rspu.service.ring), copies a frame into
a free slot and sends only ``Job(slot, seq, capture_ns)`` over a Pipe (rspu.service.wire). The
worker (``worker_main``, started by rspu.service.worker_process) runs ``Pipeline.process`` on the
slot in place and sends the TrackBatch + timings back (no pickle, no frame copies across the
boundary).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING

import cv2
import msgspec
import numpy as np

from ..io.images import write_image_atomic
from ..io.start import load_start_background
from ..io.state import decode_value, encode_value
from .preview import write_preview
from .ring import FrameRing
from .wire import (ENCODER, HEARTBEAT_S, TO_WORKER, Beat, Fatal, Job, LearnedState, Masked, Ready,
                   Result, Save, Saved, Stop)

if TYPE_CHECKING:
    from ..pipeline import FrameResult, Pipeline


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
        self.send_bytes(ENCODER.encode(m))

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
                msg = TO_WORKER.decode(self.chan.conn.recv_bytes())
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
            data = ENCODER.encode(out)
        except Exception as e:  # noqa: BLE001
            out = None
            data = ENCODER.encode(Result(msg.slot, msg.seq, msg.capture_ns, None, {}, 0, start,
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
