"""OpenCV's MOG2/KNN subtractors behind the :class:`~rspu.vision.background.BackgroundModel`
protocol, with the cascade's post-processing (shadow label dropped, opening, ROI), for comparison.

``hold`` is ignored: OpenCV's models have no per-pixel learning mask, which is exactly why
stopped vehicles fade into their background.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..config import BackgroundConfig
from ..io.images import fit_image, write_image_atomic

FOREGROUND_LABEL_MIN = 200  # OpenCV labels foreground 255 and shadow 127: shadow is background


def _kernel(n: int) -> np.ndarray | None:
    return cv2.getStructuringElement(cv2.MORPH_RECT, (n, n)) if n > 1 else None


class StockBackground:
    def __init__(self, cfg: BackgroundConfig, shape: tuple[int, int],
                 roi: np.ndarray | None = None, initial: np.ndarray | None = None) -> None:
        self.cfg = cfg
        self.shape = (int(shape[0]), int(shape[1]))
        self.roi = None if roi is None else (roi > 0).astype(np.uint8) * 255
        st = cfg.stock
        shadows = bool(cfg.shadow.enabled)
        if cfg.method == "knn":
            self.sub = cv2.createBackgroundSubtractorKNN(
                history=st.history, dist2Threshold=st.dist2_threshold, detectShadows=shadows)
        else:
            self.sub = cv2.createBackgroundSubtractorMOG2(
                history=st.history, varThreshold=st.var_threshold, detectShadows=shadows)
        self.k_open = _kernel(cfg.open_px)
        self.n = 0
        self._warm = 0 if initial is not None else cfg.bootstrap_frames
        if initial is not None:  # seed the model with the saved image at learning rate 1
            self.sub.apply(fit_image(initial, self.shape), learningRate=1.0)

    @property
    def ready(self) -> bool:
        return self.n >= self._warm

    @property
    def detect_mask(self) -> None:
        """OpenCV's models give one mask: detection uses the output mask."""
        return None

    @property
    def shadow_mask(self) -> None:
        """OpenCV's shadow labels are not passed on: no shadow label for the interpreter."""
        return None

    def apply(self, frame_bgr: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray:
        m = self.sub.apply(frame_bgr)
        self.n += 1
        if not self.ready:
            return np.zeros(self.shape, np.uint8)
        _, m = cv2.threshold(m, FOREGROUND_LABEL_MIN, 255, cv2.THRESH_BINARY)
        if self.k_open is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self.k_open)
        if self.roi is not None:
            m = cv2.bitwise_and(m, self.roi)
        return m

    def classify(self, frame_bgr: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray:
        """OpenCV classifies and learns in one call: nothing is left for :meth:`learn`."""
        return self.apply(frame_bgr, hold)

    def learn(self) -> None:
        """Nothing to do: :meth:`classify` already updated the model."""

    def background(self) -> np.ndarray:
        b = self.sub.getBackgroundImage()
        return np.zeros((*self.shape, 3), np.uint8) if b is None else b

    def save(self, path: str | Path) -> None:
        write_image_atomic(path, self.background())
