"""Cost and loss of the H.264 degradation, and the JPEG quality that loses as much.

    python tools/degrade_calibrate.py --preset random --seed 7 --frames 30

Renders a short clip, runs ``degrade.h264_roundtrip`` at several bit rates (timing it per
frame) and prints the mean PSNR against the clean frames, then the JPEG quality whose PSNR is
closest at each bit rate: the table ``degrade.JPEG_Q``.
"""

from __future__ import annotations

import argparse
import resource
import time

import cv2
import numpy as np

from rspu.sim import degrade, export, presets


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="random")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--frames", type=int, default=30)
    a = ap.parse_args()
    p = presets.resolve(a.preset, a.seed)
    sim = export.Simulation(p, a.seed, a.frames / p.fps)
    frames = [f for _, _, f, _, _ in sim.frames()]
    mask = sim.renderer.circle
    print(f"{len(frames)} frames {frames[0].shape[1]}x{frames[0].shape[0]}")
    for kbps in (250, 500, 1000, 2000, 4000):
        t0, r0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
        out = degrade.h264_roundtrip(frames, kbps, p.fps)
        ms = (time.perf_counter() - t0) * 1e3 / len(frames)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime) * 1e3 / len(frames)
        ps = np.mean([cv2.PSNR(np.where(mask[..., None], a_, 0).astype(np.uint8),
                               np.where(mask[..., None], b_, 0).astype(np.uint8))
                      for a_, b_ in zip(frames, out)])
        best = None
        for q in range(5, 96, 5):
            ok, buf = cv2.imencode(".jpg", frames[len(frames) // 2], [cv2.IMWRITE_JPEG_QUALITY, q])
            j = cv2.imdecode(buf, cv2.IMREAD_COLOR)
            pj = cv2.PSNR(np.where(mask[..., None], frames[len(frames) // 2], 0).astype(np.uint8),
                          np.where(mask[..., None], j, 0).astype(np.uint8))
            if best is None or abs(pj - ps) < abs(best[1] - ps):
                best = (q, pj)
        print(f"h264 {kbps:5d} kbit/s: {ms:5.1f} ms wall, {cpu:5.1f} ms CPU a frame (encode + "
              f"decode), PSNR {ps:5.2f} dB; "
              f"JPEG q{best[0]} gives {best[1]:5.2f} dB")


if __name__ == "__main__":
    main()
