"""The live view's drawing and encoding, in a process of its own.

Drawing is partly Python (one call per track) and so holds the GIL now and then: on the daemon's
threads it would make the event loop wait for it, and on a busy CPU a low-priority drawing thread
that holds the GIL stalls the loop for as long as it is not scheduled. In its own process (forked
from the workers' preloaded forkserver, at nice +10) it competes only for CPU, never for the
daemon's GIL. It attaches to the same shared-memory rings as the worker: a job is the slot, the
batch (msgpack, a few KB) and the overlay sets; the answer is the encoded images.
"""

from __future__ import annotations

import logging
import os
import signal
import time
from multiprocessing.connection import Connection

import msgspec

from ...config import Config
from ...messages import TrackBatch
from ..ring import FrameRing
from ..worker_process import CONTEXT

log = logging.getLogger("rspu.view")

JOB_TIMEOUT_S = 10.0  # an encoder that has not answered a job by then is killed and replaced
START_TIMEOUT_S = 60.0  # ... or has not said it is ready (a loaded box forks and imports slowly)


class EncodeJob(msgspec.Struct, array_like=True):
    slot: int
    masked: bool  # the mask ring's slot holds this frame's labels
    batch: TrackBatch
    layers: list[list[str]]  # one image per overlay set
    fmt: str  # jpeg | png
    learned: bytes = b""  # the worker's learned state, when it changed (the lane field)


class Encoded(msgspec.Struct, array_like=True):
    images: list[bytes]
    seconds: float  # drawing + encoding, per image
    error: str = ""


_enc = msgspec.msgpack.Encoder()
_dec_job = msgspec.msgpack.Decoder(EncodeJob)
_dec_out = msgspec.msgpack.Decoder(Encoded)


def encoder_main(cfg_bytes: bytes, overlay: bytes, ring_name: str, masks_name: str, slots: int,
                 shape: tuple[int, int, int], conn: Connection) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the daemon stops us
    try:
        os.nice(10)
    except OSError:
        pass
    from ...geometry.camera import FisheyeCamera
    from .draw import Overlay, Painter, encode, lanes_from_learned

    cfg = msgspec.msgpack.decode(cfg_bytes, type=Config)
    cam = FisheyeCamera.from_config(cfg.camera)
    # the overlay the daemon projected once (projecting it again costs a second or more)
    painter = Painter(cam, Overlay.from_pixels(msgspec.msgpack.decode(overlay)))
    ring = FrameRing.attach(ring_name, slots, shape)
    masks = FrameRing.attach(masks_name, slots, (shape[0], shape[1], 1)) if masks_name else None
    try:
        conn.send_bytes(b"ready")
    except (OSError, ValueError):
        return
    while True:
        try:
            job = _dec_job.decode(conn.recv_bytes())
        except (EOFError, OSError):
            break
        t0 = time.perf_counter()
        try:
            if job.learned:
                painter.set_learned_lanes(lanes_from_learned(job.learned, cfg, cam))
            labels = masks.view(job.slot) if masks is not None and job.masked else None
            frame = ring.view(job.slot)
            imgs = [encode(painter.annotate(frame, labels, job.batch, frozenset(k)), job.fmt,
                           cfg.view.jpeg_quality) for k in job.layers]
            out = Encoded(imgs, (time.perf_counter() - t0) / max(len(imgs), 1))
        except Exception as e:  # noqa: BLE001 - one bad frame: the view skips it
            out = Encoded([], 0.0, f"{type(e).__name__}: {e}")
        try:
            conn.send_bytes(_enc.encode(out))
        except (OSError, ValueError):
            break
    ring.close(unlink=False)
    if masks is not None:
        masks.close(unlink=False)


class EncoderProcess:
    """The encoder and its pipe; every call blocks (the view calls them on its own thread)."""

    def __init__(self, cfg_bytes: bytes, overlay: bytes, ring: FrameRing,
                 masks: FrameRing | None) -> None:
        ctx = CONTEXT
        self._conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=encoder_main, name="rspu-view-encoder", daemon=True,
                                args=(cfg_bytes, overlay, ring.name, masks.name if masks else "",
                                      ring.slots, ring.shape, child))
        self.proc.start()
        child.close()
        if not self._conn.poll(START_TIMEOUT_S) or self._conn.recv_bytes() != b"ready":
            self.stop()
            raise TimeoutError(f"view encoder not ready after {START_TIMEOUT_S} s")

    def encode(self, job: EncodeJob) -> Encoded:
        self._conn.send_bytes(_enc.encode(job))
        if not self._conn.poll(JOB_TIMEOUT_S):
            raise TimeoutError(f"view encoder gave no answer in {JOB_TIMEOUT_S} s")
        return _dec_out.decode(self._conn.recv_bytes())

    def alive(self) -> bool:
        return self.proc.is_alive()

    def stop(self) -> None:
        try:
            self._conn.close()  # EOF: the encoder leaves its loop
        except OSError:
            pass
        self.proc.join(0.5)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(1.0)
