"""Pose-from-GCP accuracy on random held-out-like cameras (``rspu calib-bench`` runs it).

Each case draws a camera (960x960, 8-11 m, any yaw, tilt 0-4 deg, Kannala-Brandt), 8-12 GCPs on
an intersection layout with 1 px pixel noise, optionally corrupts one or two of them, solves the
pose and measures the ground error of the recovered pose against the true one over the road
within 60 m (synth.ground_error), plus whether the corrupted GCPs were named as outliers.
"""

from __future__ import annotations

import time

import numpy as np

from . import pose, synth

MODES = ("clean", "px30", "m5", "two")  # clean, one GCP 30 px off, one 5 m off, two 5 m off


def run(cases: int, mode: str, quiet: bool = False) -> dict:
    means, detected, false_alarms = [], 0, 0
    t0 = time.time()
    for seed in range(cases):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(8, 13))
        cam, P, uv = synth.make_gcp_case(rng, n)
        bad: list[int] = []
        if mode == "px30":
            i = int(rng.integers(n))
            a = rng.uniform(0, 2 * np.pi)
            uv[i] += 30 * np.array([np.cos(a), np.sin(a)])
            bad = [i]
        elif mode in ("m5", "two"):
            for i in rng.choice(n, 1 if mode == "m5" else 2, replace=False):
                a = rng.uniform(0, 2 * np.pi)
                P[i, :2] += 5 * np.array([np.cos(a), np.sin(a)])
                bad.append(int(i))
        r = pose.solve_pose(cam.K, cam.D, P, uv, 960, 960)
        m, p95 = synth.ground_error(cam, r.camera, np.random.default_rng(1000 + seed))
        means.append(m)
        out = set(np.flatnonzero(~r.inlier).tolist())
        detected += set(bad) <= out
        false_alarms += len(out - set(bad))
        if not quiet:
            print(f"case {seed:3d}: {n} GCPs, ground error mean {m:.3f} m p95 {p95:.3f} m, "
                  f"rms {r.rms_px:.2f} px, corrupted {bad} flagged {sorted(out)}")
    a = np.asarray(means)
    res = {"mode": mode, "cases": cases, "mean_ground_error_m": float(a.mean()),
           "max_ground_error_m": float(a.max()), "cases_under_0.1m": int((a < 0.1).sum()),
           "outliers_named": detected, "false_alarms": false_alarms, "seconds": time.time() - t0}
    print(f"{mode}: {cases} cameras, mean ground error {res['mean_ground_error_m']:.3f} m "
          f"(max {res['max_ground_error_m']:.3f}), under 0.1 m in {res['cases_under_0.1m']}, "
          f"corrupted GCPs named in {detected}/{cases}, false alarms {false_alarms}")
    return res
