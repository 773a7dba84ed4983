"""Inference backends: one small interface, OpenCV's DNN module by default.

Pre- and post-processing (grid, decode) live above the backends, so a backend only runs the
network on a ready blob. ``opencv`` needs nothing beyond the opencv wheel the unit already
uses; ``onnxruntime`` is used only if it is installed and asked for.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from .model import ModelError


class Backend(Protocol):
    name: str

    def infer(self, blob: np.ndarray) -> np.ndarray:
        """(1, C, S, S) float32 -> (N_OUT, S/4, S/4) float32."""
        ...


class OpenCvBackend:
    name = "opencv"

    def __init__(self, path: Path) -> None:
        try:
            self.net = cv2.dnn.readNetFromONNX(str(path))
        except cv2.error as e:
            msg = str(e).strip().splitlines()[-1] if str(e).strip() else "unreadable"
            raise ModelError(f"{path}: OpenCV cannot load the model ({msg})") from None

    def infer(self, blob: np.ndarray) -> np.ndarray:
        self.net.setInput(blob)
        return self.net.forward()[0]


class OnnxRuntimeBackend:
    """``threads`` 0: as many as OpenCV uses (``cv2.getNumThreads()``, what ``rspu bench
    --threads`` sets), so both backends run on the same cores. Its threads wait without
    spinning: on a unit shared with the capture and the event loop a spinning thread takes a
    core the others need (measured: two spinning threads cost twice the CPU of one on the
    loaded 2-core machine)."""

    name = "onnxruntime"

    def __init__(self, path: Path, threads: int = 0) -> None:
        try:
            import onnxruntime as ort
        except ImportError:
            raise ModelError("onnxruntime is not installed", "detection.learned.backend") from None
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads if threads > 0 else max(1, cv2.getNumThreads())
        so.inter_op_num_threads = 1
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self.sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        except Exception as e:
            raise ModelError(f"{path}: onnxruntime cannot load the model ({e})") from None
        self.input = self.sess.get_inputs()[0].name

    def infer(self, blob: np.ndarray) -> np.ndarray:
        return self.sess.run(None, {self.input: blob})[0][0]


def make_backend(name: str, path: Path) -> Backend:
    """The backend with the model loaded (not yet run: :func:`rspu.detector.load.load_model`
    checks it)."""
    if name == "opencv":
        return OpenCvBackend(path)
    if name == "onnxruntime":
        return OnnxRuntimeBackend(path)
    raise ModelError(f"unknown backend {name!r}", "detection.learned.backend")
