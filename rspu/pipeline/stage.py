"""What the pipeline asks of a footprint detector, and what one frame of it gives.

A detector turns a frame into vehicle footprints on the road (``Detection``s in ENU metres). It
owns everything it needs for that (a background model, a network) and says what it keeps across
restarts (``keeps_background``) and what its masks can show (``labels``). The pipeline calls,
per frame: ``learn`` (a deferred update of the last frame), ``detect`` (with the tracker's
confirmed predictions), and after tracking ``settle`` (what the tracker now holds, e.g. the
vehicles a background model must not learn). A third detector implements this and adds itself to
:data:`rspu.pipeline.registry.DETECTORS`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..objects import Detection, Track


@dataclass
class SceneLabels:
    """What the scene interpreter reads besides the footprints: the cleaned vehicle mask (full
    resolution, 0/255) and the shadow-like pixels (the background model's scale; None when the
    model does not test for shadows)."""

    silhouettes: np.ndarray
    shadow: np.ndarray | None


@dataclass
class Footprints:
    """One frame of a detector.

    ``detections``: the vehicles found (the tracker's input when the interpreter is off);
    ``candidates``: every footprint, also those too big for one vehicle (the interpreter's
    input); ``raw``: what the detector found before any use of the tracks (drawing, tools);
    ``labels``: for the interpreter (None: this detector has none);
    ``mask``: the frame's foreground mask given the final detections, built only when asked;
    ``shadow``: shadow-like pixels to draw (the live view), or None;
    ``views``: further pictures of the stage, built only when asked (``"heatmap"``, ``"grid"``).
    """

    detections: list[Detection]
    candidates: list[Detection]
    raw: list[Detection]
    mask: Callable[[list[Detection]], np.ndarray]
    labels: SceneLabels | None = None
    shadow: np.ndarray | None = None
    views: dict[str, Callable[[], np.ndarray]] = field(default_factory=dict)


class FootprintDetector(Protocol):
    name: str
    # True: it learns a background image that a restart restores (``background_image``);
    # False: nothing to save, nothing restored (no message may say otherwise)
    keeps_background: bool
    labels: tuple[str, ...]  # what its masks show: "vehicle", "shadow"

    def detect(self, frame: np.ndarray, pred: list[Track], t: float, timings: dict[str, float],
               defer_learning: bool = False) -> Footprints:
        """The frame's footprints. ``pred``: the confirmed tracks predicted to ``t``. Stage
        times go into ``timings`` (``background``, ``detection``). ``defer_learning``: leave
        what can wait (a background update) for :meth:`learn`."""
        ...

    def settle(self, tracks: list[Track], dets: list[Detection], timings: dict[str, float]
               ) -> None:
        """After tracking: the reported tracks and the detections they were updated with."""
        ...

    def learn(self) -> None:
        """The last frame's deferred work, if any (a no-op otherwise)."""
        ...

    def background_image(self) -> np.ndarray | None:
        """The background learned so far (BGR, full resolution), or None without one."""
        ...
