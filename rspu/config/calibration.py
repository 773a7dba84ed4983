"""``[calibration]``: the running unit's check that its camera has not moved
(rspu.service.calib_drift; the estimate is rspu.calib.refine)."""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta

from .base import Section, doc


class CalibrationConfig(Section):
    """The live calibration check: the camera's tilt and height estimated from the unit's own
    published tracks and the road's markings, window after window, compared with the first
    window after the start (rspu_calibration_drift; one log line when it moves beyond its
    uncertainty). It only watches: the published tracks are never changed."""

    drift_check: Annotated[bool, doc("estimate the camera from the live tracks and report a "
                                     "drift")] = True
    window_s: Annotated[float, Meta(ge=5.0, le=3600.0),
                        doc("stream seconds of tracks per estimate (frames / [source] fps)")] = 300.0
    frames: Annotated[int, Meta(ge=3, le=60),
                      doc("frames per window kept (grey) for the road's markings")] = 12
    drift_sigma: Annotated[float, Meta(ge=1.0, le=10.0),
                           doc("a change beyond this many sigma (and 0.3 deg / 2 % of the "
                               "height) is a move")] = 3.0
