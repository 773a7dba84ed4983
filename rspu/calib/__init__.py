"""Camera calibration library behind ``rspu calibrate``: GCP pose, fisheye intrinsics, overlays.

Kept separate from ``rspu.calibrate`` (the CLI) so tests and tools can call the solvers directly.
"""
