"""The one place a footprint detector is built from the config: ``DETECTORS[method].build(...)``
(and checked before the first frame: ``.check(cfg)``).

``run``, ``replay``, ``detect``, ``bench``, the oracles and the tools all come through here, so a
stage is never patched after it was built: an oracle passes its own background model
(``background=``) or is a detector of its own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..config import Config
from ..detector.load import load_model
from ..detector.stage import LearnedDetector
from ..detector.thresholds import Thresholds, thresholds
from ..geometry.camera import FisheyeCamera
from ..geometry.roi import build_roi
from ..vision.background import BackgroundModel, make_background
from ..vision.detect import BlobDetector
from .contour import ContourDetector
from .held import HeldBackground
from .learned import InterpreterLabels, LearnedFootprints
from .stage import FootprintDetector


Initial = np.ndarray | Callable[[], np.ndarray | None] | None


def _background(cfg: Config, roi: np.ndarray | None, background: BackgroundModel | None,
                initial: Initial) -> BackgroundModel:
    if background is not None:
        return background
    if callable(initial):  # read only now: a detector without a background never reads it
        initial = initial()
    return make_background(cfg.background, (cfg.camera.height, cfg.camera.width), roi=roi,
                           initial=initial)


def build_contour(cfg: Config, cam: FisheyeCamera, roi: np.ndarray | None,
                  background: BackgroundModel | None = None,
                  initial: Initial = None) -> ContourDetector:
    return ContourDetector(cfg, cam, roi, _background(cfg, roi, background, initial))


def _net(cfg: Config, cam: FisheyeCamera, tracking: bool) -> tuple[LearnedDetector, Thresholds]:
    lc = cfg.detection.learned
    model = load_model(lc)
    th = thresholds(model.spec.threshold, lc.score_threshold, lc.keep_threshold, tracking)
    return LearnedDetector(cam, model, th.report, range_m=cfg.roi.max_range_m), th


def learned_net(cfg: Config, cam: FisheyeCamera, tracking: bool = True) -> LearnedDetector:
    """The network stage of ``[detection.learned]`` (the model loaded and checked once per
    process), reporting down to the threshold the rule gives (rspu.detector.thresholds;
    ``tracking=False``: single images, ``rspu detect``)."""
    return _net(cfg, cam, tracking)[0]


def build_learned(cfg: Config, cam: FisheyeCamera, roi: np.ndarray | None,
                  background: BackgroundModel | None = None,
                  initial: Initial = None) -> LearnedFootprints:
    net, th = _net(cfg, cam, tracking=True)
    scene = None
    if cfg.interpret.enabled:  # the interpreter's labels come from a background model
        held = HeldBackground(_background(cfg, roi, background, initial), cfg.background.hold,
                              net.footprint_mask)
        scene = InterpreterLabels(held, BlobDetector(cfg.detection.contour, cam.pixel_area_map,
                                                     roi))
    return LearnedFootprints(cfg, net, th, scene)


def check_learned(cfg: Config) -> None:
    """The model loads, matches its description and runs (ModelError otherwise)."""
    load_model(cfg.detection.learned)


@dataclass(frozen=True)
class DetectorKind:
    build: Callable[..., FootprintDetector]
    # what can be checked before the first frame (``check-config`` and every command's start):
    # raises a ConfigError naming the key
    check: Callable[[Config], None]


def _nothing(cfg: Config) -> None:
    return None


DETECTORS: dict[str, DetectorKind] = {"contour": DetectorKind(build_contour, _nothing),
                                      "learned": DetectorKind(build_learned, check_learned)}


def check_detector(cfg: Config) -> None:
    """ConfigError if the configured detector cannot run (a model file that does not load, is
    not what its description says, or does not run): before the first frame, exit 2."""
    DETECTORS[cfg.detection.method].check(cfg)


def site_geometry(cfg: Config) -> tuple[FisheyeCamera, np.ndarray | None]:
    """The camera and the ROI mask every stage of one pipeline shares."""
    cam = FisheyeCamera.from_config(cfg.camera)
    return cam, build_roi(cfg.roi, cam)


def build_detector(cfg: Config, cam: FisheyeCamera | None = None,
                   roi: np.ndarray | None = None, *, background: BackgroundModel | None = None,
                   initial: Initial = None) -> FootprintDetector:
    """The detector ``[detection] method`` names. ``background``: a background model to use
    instead of the configured one (an oracle); ``initial``: a saved background image to start
    the configured one from, or a function that reads it (called only by a detector that keeps
    a background)."""
    if cam is None:
        cam, roi = site_geometry(cfg)
    return DETECTORS[cfg.detection.method].build(cfg, cam, roi, background=background,
                                                 initial=initial)
