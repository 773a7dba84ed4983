"""The messages between the daemon and its vision worker (msgpack through msgspec: no pickle).

To the worker: ``Job`` (a frame is in ring slot N), ``Save``, ``Stop``. From it: ``Ready``,
``Result`` (the TrackBatch and the stage timings), ``Saved``, ``Fatal``, ``Masked`` (the live
view's labels are in the mask ring), ``Beat`` (heartbeat) and ``LearnedState``. Frames never
travel here: they are in the shared-memory ring (rspu.service.ring).
"""

from __future__ import annotations

from typing import Union

import msgspec
import numpy as np

from ..messages import TrackBatch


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


ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
TO_WORKER = msgspec.msgpack.Decoder(ToWorker)  # .decode(bytes) -> Job | Save | Stop
FROM_WORKER = msgspec.msgpack.Decoder(FromWorker)  # .decode(bytes) -> Ready | Result | ...
