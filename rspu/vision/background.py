"""The background model: what the pipeline asks of one, and the factory for the configured one.

Two implementations of :class:`BackgroundModel`:

* ``cascade`` (default, :mod:`rspu.vision.cascade`): the thesis' Algorithm 1 (AFD -> GMM g1 ->
  GMM g2 on raw frames -> AFD -> GMM g3, eq. 3.1-3.4) at a reduced scale, plus what the thesis
  lacks: a low-frequency illumination gain field (cloud shadows, dusk), a per-pixel blink rate
  that raises the threshold on swaying vegetation, and cast-shadow removal
  (:mod:`rspu.vision.shadow`).
* ``mog2`` / ``knn`` (:mod:`rspu.vision.stock`): OpenCV's subtractors with the same
  post-processing, for side-by-side comparison.

Masks are uint8 0/255 at full resolution; the detector does contour-level morphology and hole
filling afterwards.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from ..config import BackgroundConfig
from ..io.images import fit_image
from .cascade import CascadeBackground
from .stock import StockBackground

__all__ = ["BackgroundModel", "make_background"]


class BackgroundModel(Protocol):
    """A per-pixel background model, split in two so a live worker can publish in between:
    ``classify`` (the latency path) then ``learn`` (this frame's model update)."""

    @property
    def ready(self) -> bool:
        """False while the model is still bootstrapping (its masks are empty)."""
        ...

    @property
    def detect_mask(self) -> np.ndarray | None:
        """The last classified frame's mask for detection when it differs from the output mask
        (the cascade removes shadows more aggressively for footprints); None = the output mask."""
        ...

    @property
    def shadow_mask(self) -> np.ndarray | None:
        """The last classified frame's shadow-like pixels at the model's scale (the scene
        interpreter's shadow label); None when the model does not test for shadows."""
        ...

    def classify(self, frame_bgr: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray:
        """The frame's foreground mask. ``hold``: pixels (0/255) the update must not learn."""
        ...

    def learn(self) -> None:
        """The model update for the last classified frame (a no-op if it already ran)."""
        ...

    def apply(self, frame_bgr: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray:
        """``classify`` then ``learn``."""
        ...

    def background(self) -> np.ndarray:
        """The current background image, BGR uint8, full resolution."""
        ...

    def save(self, path: str | Path) -> None:
        """Write :meth:`background` as an image file."""
        ...


def make_background(cfg: BackgroundConfig, shape: tuple[int, int],
                    roi: np.ndarray | None = None,
                    initial: np.ndarray | None = None) -> BackgroundModel:
    """Build the configured model for frames of ``shape`` (H, W).

    ``roi``: 0/255 mask, output is 0 outside it. ``initial``: a saved background (BGR) to start
    from, which skips the bootstrap.
    """
    shape = (int(shape[0]), int(shape[1]))
    if initial is not None and initial.shape[:2] != shape:
        initial = fit_image(initial, shape)
    if cfg.method == "cascade":
        return CascadeBackground(cfg, shape, roi=roi, initial=initial)
    return StockBackground(cfg, shape, roi=roi, initial=initial)
