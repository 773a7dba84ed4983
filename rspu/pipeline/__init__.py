"""The per-frame core and its stages: ``Pipeline`` (core.py) runs a footprint detector (the
interface in stage.py; ``contour`` in contour.py, ``learned`` in learned.py, built by
registry.py), the scene interpreter and the tracker the same way for every detector."""

from __future__ import annotations

from .core import FrameResult, Pipeline, build_pipeline
from .registry import DETECTORS, build_detector, check_detector, site_geometry
from .stage import FootprintDetector, Footprints, SceneLabels

__all__ = ["DETECTORS", "FootprintDetector", "Footprints", "FrameResult", "Pipeline",
           "SceneLabels", "build_detector", "build_pipeline", "check_detector", "site_geometry"]
