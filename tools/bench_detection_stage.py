"""python tools/bench_detection_stage.py [--scene DIR] [--frames 120] [--threads 1,2]
[--backends opencv,onnxruntime]: the learned detection stage by part, the path before issue 24
item 8's work (every pyramid level whole and copied, every input channel every frame; the
reference in tests/test_detector_fast_path.py) and the current one, interleaved frame by frame
in one process so a loaded machine shifts both alike. Wall and CPU (the process's, all
threads) median / p90 in ms per frame; first 5 frames left out.

The default scene is the cached ``default`` bench scene (60 s, seed 1; rendered if missing).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from rspu import config as config_mod  # noqa: E402
from rspu.config import LearnedDetectionConfig  # noqa: E402
from rspu.detector import channels  # noqa: E402
from rspu.detector.backend import make_backend  # noqa: E402
from rspu.detector.decode import decode  # noqa: E402
from rspu.detector.load import load_model  # noqa: E402
from rspu.detector.stage import PARTS, LearnedDetector  # noqa: E402
from rspu.io.frames import decode_all  # noqa: E402
from rspu.pipeline.registry import site_geometry  # noqa: E402
from rspu.sim import cache  # noqa: E402


def old_path(det: LearnedDetector, frame: np.ndarray, atlas: np.ndarray, blob: np.ndarray,
             lap) -> None:
    g = det.grid
    x, y, w, h = g._rects[0]
    atlas[y:y + h, x:x + w] = frame
    prev = frame
    for x, y, w, h in g._rects[1:]:
        prev = cv2.resize(prev, (w, h), interpolation=cv2.INTER_AREA)
        atlas[y:y + h, x:x + w] = prev
    lap("atlas")
    m1, m2 = g._maps
    img = cv2.remap(atlas, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=0)
    lap("remap")
    channels.fill(blob[0], img, g.valid, det._geom)
    lap("blob")
    out = det.backend.infer(blob)
    lap("network")
    b = decode(out, det.threshold)
    lap("decode")
    det.to_detections(b)
    lap("to_detections")


def table(rows: dict[str, dict[str, list[tuple[float, float]]]], skip: int) -> str:
    lines = [f"  {'part':<14} " + " ".join(f"{name:>31}" for name in rows),
             f"  {'':<14} " + " ".join(f"{'wall med/p90':>15} {'CPU med/p90':>15}" for _ in rows)]
    for part in list(PARTS) + ["total"]:
        cells = []
        for parts in rows.values():
            if part == "total":
                n = min(len(v) for v in parts.values())
                v = np.sum([np.asarray(p[:n]) for p in parts.values()], 0)
            elif part in parts:
                v = np.asarray(parts[part])
            else:
                v = None
            if v is None or len(v) <= skip:
                cells.append(f"{'-':>31}")
                continue
            w, c = v[skip:, 0] * 1e3, v[skip:, 1] * 1e3
            cells.append(f"{np.median(w):7.2f}/{np.percentile(w, 90):7.2f} "
                         f"{np.median(c):7.2f}/{np.percentile(c, 90):7.2f}")
        if any(c.strip() != "-" for c in cells):
            lines.append(f"  {part:<14} " + " ".join(cells))
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--backends", default="opencv")
    a = ap.parse_args()
    scene = Path(a.scene) if a.scene else cache.scene("default", 60.0, 1)
    cfg = config_mod.load(scene / "site.toml", site=False)
    cam, _ = site_geometry(cfg)
    frames, _ = decode_all(scene / "video.mp4", a.frames)
    model = load_model(LearnedDetectionConfig())
    print(f"{len(frames)} frames of {scene}, model {model.spec.path.name} "
          f"({model.spec.size}x{model.spec.size}); load average "
          + " ".join(f"{v:.1f}" for v in __import__('os').getloadavg()))
    for th in [int(t) for t in a.threads.split(",")]:
        cv2.setNumThreads(th)
        rows: dict[str, dict[str, list[tuple[float, float]]]] = {}
        dets = {}
        for be in a.backends.split(","):
            m = model if be == "opencv" else type(model)(model.spec, make_backend(be, model.spec.path))
            dets[be] = LearnedDetector(cam, m, m.spec.threshold)
            rows[f"before ({be})"] = {}
            rows[f"now ({be})"] = {}
        atlas = np.zeros_like(next(iter(dets.values())).grid._atlas)
        blob = np.zeros_like(next(iter(dets.values()))._blob)
        for f in frames:
            for be, det in dets.items():
                acc = rows[f"before ({be})"]
                t = [time.perf_counter(), time.process_time()]

                def lap(name: str, acc=acc, t=t) -> None:
                    w, c = time.perf_counter(), time.process_time()
                    acc.setdefault(name, []).append((w - t[0], c - t[1]))
                    t[0], t[1] = w, c

                old_path(det, f, atlas, blob, lap)
                det.detect(f)
                acc = rows[f"now ({be})"]
                for k, v in det.clock.parts.items():
                    acc.setdefault(k, []).append(v)
        print(f"\n{th} OpenCV thread(s){' (onnxruntime: as many)' if len(dets) > 1 else ''}: "
              "ms per frame")
        print(table(rows, 5))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
