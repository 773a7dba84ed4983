"""Camera calibration library behind ``rspu calibrate``: GCP pose, fisheye intrinsics, overlays.

Kept separate from ``rspu.cmd.calibrate`` (the command) so tests and tools can call the solvers directly.
"""
