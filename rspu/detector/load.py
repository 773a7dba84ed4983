"""The model loaded and checked once per process: its description read, the network loaded by the
configured backend and run once on a blank input, the output's shape compared with what the
description says. Every way this fails is a :class:`~rspu.detector.model.ModelError` (a config
error of ``detection.learned.model``, exit 2) before the first frame, never an error per frame.
``check-config``, ``run``/``replay`` at start and the pipeline all come here; a second call for
the same file and backend in one process returns the model already loaded."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np

from ..config import LearnedDetectionConfig
from .backend import Backend, make_backend
from .layout import IN_CH
from .model import ModelError, ModelSpec, load_spec, resolve


@dataclass(frozen=True)
class Model:
    spec: ModelSpec
    backend: Backend


_loaded: dict[tuple, Model] = {}
_lock = threading.Lock()


def load_model(cfg: LearnedDetectionConfig) -> Model:
    """The checked model of ``[detection.learned]`` (cached per file version and backend)."""
    p = resolve(cfg.model or None)
    try:
        st = p.stat()
        key = (str(p.resolve()), cfg.backend, st.st_mtime_ns, st.st_size)
    except OSError:
        key = None  # load_spec names the problem
    with _lock:
        if key is not None and key in _loaded:
            return _loaded[key]
        spec = load_spec(cfg.model or None)
        backend = make_backend(cfg.backend, spec.path)
        _run_once(spec, backend)
        m = Model(spec, backend)
        if key is not None:
            _loaded[key] = m
        return m


def _run_once(spec: ModelSpec, backend: Backend) -> None:
    """One forward pass on a blank input of the described shape: a model that loads but cannot
    run, or gives another output than described, fails here."""
    try:
        out = backend.infer(np.zeros((1, IN_CH, spec.size, spec.size), np.float32))
    except (cv2.error, Exception) as e:  # noqa: BLE001 - any backend's error is the file's
        msg = str(e).strip()[-200:] or type(e).__name__
        raise ModelError(f"{spec.path}: the model does not run on its described input "
                         f"(1, {IN_CH}, {spec.size}, {spec.size}): {msg}") from None
    got = tuple(int(v) for v in np.shape(out))
    if got != spec.output_shape:
        raise ModelError(f"{spec.path}: the model's output is {got}, its description "
                         f"({spec.path.with_suffix('.json').name}) says {spec.output_shape}: "
                         "not the described model")
    if not np.isfinite(out).all():
        raise ModelError(f"{spec.path}: the model's output on a blank input is not finite")
