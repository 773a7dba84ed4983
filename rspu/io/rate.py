"""The frame rate a file or camera reports against ``[source] fps``, the tracker's clock.

Why: the tracker's time is ``seq / [source] fps``. ``fps = 2`` on a 10 FPS file published
speeds a fifth of the truth (and ``age_s`` ran 75 s in a 20 s clip); ``fps = 240`` published
44 m/s while the status said healthy. A source whose reported rate disagrees with the config by
more than ``TOLERANCE`` is a warning at start and a status problem until a source with the
right rate is connected.

The configured rate stays the clock, for files too: one rule for cameras and files (``rspu
replay`` of a recording gives the tracks the live unit gave), and reported rates are often not
the truth (RTSP cameras report 90 kHz time bases, re-encoded files a container default of 25).
The warning names both numbers and the key to change.
"""

from __future__ import annotations

import math

TOLERANCE = 0.10  # relative: 10 FPS reported against 10.9 configured is fine, 11.2 is not
PLAUSIBLE = (0.5, 240.0)  # a reported rate outside this is "not reported" (time bases, 0, NaN)


def usable_rate(fps: float | None) -> float | None:
    """``fps`` if it is a rate a camera or file could mean, else None."""
    if fps is None or not math.isfinite(fps) or not PLAUSIBLE[0] <= fps <= PLAUSIBLE[1]:
        return None
    return float(fps)


def rate_problem(reported: float | None, configured: float, what: str = "the source") -> str:
    """A sentence when ``reported`` and ``configured`` disagree by more than TOLERANCE ("" when
    they agree or nothing usable was reported)."""
    r = usable_rate(reported)
    if r is None or abs(r - configured) <= TOLERANCE * r:
        return ""
    return (f"{what} reports {r:.3g} fps but [source] fps = {configured:g}: published speeds "
            f"would be {configured / r:.2g}x the truth and track ages {r / configured:.2g}x "
            f"(set [source] fps = {r:.3g})")


def file_fps(path: str) -> float | None:
    """The rate a video file's container states (None for folders, unreadable files or a rate
    no camera has)."""
    import os

    if not os.path.isfile(path):
        return None
    import cv2

    cap = cv2.VideoCapture(path)
    try:
        return usable_rate(float(cap.get(cv2.CAP_PROP_FPS) or 0.0)) if cap.isOpened() else None
    finally:
        cap.release()
