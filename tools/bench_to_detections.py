"""python tools/bench_to_detections.py: LearnedDetector.to_detections before (the per-box loop, tests/test_detector_stage.reference) and after:
min of 9 repeats of 50 calls, CPU time (the box is shared), per call and per detection."""
import sys, time, timeit
import numpy as np
sys.path.insert(0, ".")
from tests.test_detector_stage import reference, random_boxes
from rspu.config import LearnedDetectionConfig
from rspu.detector.load import load_model
from rspu.detector.stage import LearnedDetector
from rspu.sim import presets
from rspu.sim.render import make_camera
m = load_model(LearnedDetectionConfig())
det = LearnedDetector(make_camera(presets.get("default")), m, m.spec.threshold)
rng = np.random.default_rng(1)
for n in (10, 30, 60):
    b = random_boxes(rng, n, det.spec.size, spread=0.6)
    k = len(det.to_detections(b))
    t_old = min(timeit.repeat(lambda: reference(det, b), number=50, repeat=9, timer=time.process_time)) / 50
    t_new = min(timeit.repeat(lambda: det.to_detections(b), number=50, repeat=9, timer=time.process_time)) / 50
    print(f"n={n:3d} ({k} in range): loop {t_old*1e3:.2f} ms ({t_old/k*1e6:.0f} us/det)  "
          f"vectorised {t_new*1e3:.2f} ms ({t_new/k*1e6:.1f} us/det)  x{t_old/t_new:.1f}")
