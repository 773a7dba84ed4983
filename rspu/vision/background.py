"""Background model and final foreground mask.

``make_background(cfg, shape, roi, initial)`` returns a model with ``apply(frame, hold) -> mask``
(= ``classify`` then ``learn``: a live worker publishes between the two), ``background()``,
``save(path)`` and ``ready``. Three methods:

* ``cascade`` (default): the thesis' Algorithm 1 (AFD -> GMM g1 -> GMM g2 on raw frames -> AFD
  -> GMM g3, eq. 3.1-3.4), built from OpenCV primitives at a reduced scale so that it costs about
  as much as one MOG2 apply (see :mod:`rspu.vision.cascade`), plus what the thesis lacks: a
  low-frequency illumination gain field (cloud shadows, dusk; also applied under stopped
  vehicles), a per-pixel blink rate that raises the threshold on swaying vegetation, and cast
  shadow removal (:mod:`rspu.vision.shadow`).
* ``mog2`` / ``knn``: stock OpenCV subtractors with the same post-processing (shadow label
  dropped, opening, ROI) for side-by-side comparison. They cannot honour ``hold``.

The output is uint8 0/255 at full resolution; the detector does contour-level morphology and
hole filling afterwards.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from ..config import Background as BackgroundConfig
from .cascade import CascadeBackground

__all__ = ["make_background", "CascadeBackground", "StockBackground", "bench_background"]


def _kernel(n: int) -> np.ndarray | None:
    return cv2.getStructuringElement(cv2.MORPH_RECT, (n, n)) if n > 1 else None


class StockBackground:
    """cv2 MOG2/KNN with the same post-processing as the cascade (for comparison).

    ``hold`` is ignored: OpenCV's models have no per-pixel learning mask, which is exactly why
    stopped vehicles fade into their background.
    """

    detect_mask = None  # detection uses the output mask (the cascade may offer a stricter one)

    def __init__(self, cfg: BackgroundConfig, shape: tuple[int, int],
                 roi: np.ndarray | None = None, initial: np.ndarray | None = None) -> None:
        self.cfg = cfg
        self.shape = (int(shape[0]), int(shape[1]))
        self.roi = None if roi is None else (roi > 0).astype(np.uint8) * 255
        shadows = bool(cfg.shadow_suppression)
        if cfg.method == "knn":
            self.sub = cv2.createBackgroundSubtractorKNN(
                history=cfg.history, dist2Threshold=cfg.dist2_threshold, detectShadows=shadows)
        else:
            self.sub = cv2.createBackgroundSubtractorMOG2(
                history=cfg.history, varThreshold=cfg.var_threshold, detectShadows=shadows)
        self.k_open = _kernel(cfg.open_px)
        self.n = 0
        self._warm = 0 if initial is not None else cfg.bootstrap_frames
        if initial is not None:  # seed the model: a few applies of the saved image at rate 1
            img = _fit(initial, self.shape)
            self.sub.apply(img, learningRate=1.0)

    @property
    def ready(self) -> bool:
        return self.n >= self._warm

    def apply(self, frame_bgr: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray:
        m = self.sub.apply(frame_bgr)
        self.n += 1
        if not self.ready:
            return np.zeros(self.shape, np.uint8)
        _, m = cv2.threshold(m, 200, 255, cv2.THRESH_BINARY)  # 127 = shadow label -> background
        if self.k_open is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self.k_open)
        if self.roi is not None:
            m = cv2.bitwise_and(m, self.roi)
        return m

    def classify(self, frame_bgr: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray:
        """OpenCV classifies and learns in one call: nothing is left for :meth:`learn`."""
        return self.apply(frame_bgr, hold)

    def learn(self) -> None:
        pass

    def background(self) -> np.ndarray:
        b = self.sub.getBackgroundImage()
        return np.zeros((*self.shape, 3), np.uint8) if b is None else b

    def save(self, path: str | Path) -> None:
        _save_png(path, self.background())


def _fit(img: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.shape[:2] != shape:
        img = cv2.resize(img, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img, dtype=np.uint8)


def _save_png(path: str | Path, img: np.ndarray) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(p), img):
        raise OSError(f"could not write background image {p}")


def make_background(cfg: BackgroundConfig, shape: tuple[int, int],
                    roi: np.ndarray | None = None, initial: np.ndarray | None = None):
    """Build the configured model for frames of ``shape`` (H, W).

    ``roi``: 0/255 mask, output is 0 outside it. ``initial``: a saved background (BGR) to start
    from, which skips the bootstrap.
    """
    if initial is not None and initial.shape[:2] != tuple(shape[:2]):
        initial = _fit(initial, (int(shape[0]), int(shape[1])))
    if cfg.method == "cascade":
        return CascadeBackground(cfg, shape, roi=roi, initial=initial)
    return StockBackground(cfg, shape, roi=roi, initial=initial)


def load_background_image(path: str | Path) -> np.ndarray:
    """Read a background PNG saved by ``model.save`` (BGR uint8)."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"cannot read background image {path}")
    return img


def _stats(ts: list[float]) -> tuple[float, float]:
    a = np.asarray(ts) * 1e3
    return float(np.median(a)), float(np.percentile(a, 95))


def bench_background(frames: list[np.ndarray], cfg: BackgroundConfig | None = None,
                     warmup: int = 5) -> dict:
    """Time one stock MOG2 apply vs one cascade apply on the same frames, interleaved.

    Both models start from the median of the first frames (no bootstrap in the timed part).
    Returns median/p95 milliseconds of each and their ratio (the requirement: cascade median at
    most 1.5x MOG2 median on 960x960).
    """
    if cfg is None:
        cfg = BackgroundConfig()
    frames = [np.ascontiguousarray(f) for f in frames]
    h, w = frames[0].shape[:2]
    init = np.median(np.stack(frames[: min(len(frames), 15)]), axis=0).astype(np.uint8)
    casc = make_background(_replace(cfg, method="cascade"), (h, w), initial=init)
    mog = cv2.createBackgroundSubtractorMOG2(history=cfg.history, varThreshold=cfg.var_threshold,
                                             detectShadows=True)
    mog.apply(init, learningRate=1.0)
    tm: list[float] = []
    tc: list[float] = []
    for i, f in enumerate(frames):
        t0 = time.perf_counter()
        mog.apply(f)
        t1 = time.perf_counter()
        casc.apply(f)
        t2 = time.perf_counter()
        if i >= warmup:
            tm.append(t1 - t0)
            tc.append(t2 - t1)
    if not tm:
        raise ValueError(f"bench_background needs more than {warmup} frames")
    mm, mp = _stats(tm)
    cm, cp = _stats(tc)
    return {"frames": len(tm), "width": w, "height": h, "threads": cv2.getNumThreads(),
            "mog2_median_ms": mm, "mog2_p95_ms": mp,
            "cascade_median_ms": cm, "cascade_p95_ms": cp,
            "ratio_median": cm / mm if mm > 0 else float("inf")}


def _replace(cfg: BackgroundConfig, **kw) -> BackgroundConfig:
    import msgspec

    return msgspec.structs.replace(cfg, **kw)
