"""python tools/quantize_int8.py OUT.onnx [--scene DIR]: an int8 copy of the shipped model
(onnxruntime static quantisation, QDQ, per-channel int8 weights, uint8 activations) with its
.json description, calibrated on every 12th frame's grid of a cached bench scene (default the
``cloudy`` scene, 60 s, seed 2, so the ``default`` scene stays unseen). An experiment of issue 24
item 8 (docs/detector.md, Speed), not shipped: run it with ``backend = "onnxruntime"`` and
``model = OUT.onnx`` under ``[detection.learned]``. Needs onnxruntime and onnx.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from rspu import config as config_mod  # noqa: E402
from rspu.config import LearnedDetectionConfig  # noqa: E402
from rspu.detector.load import load_model  # noqa: E402
from rspu.detector.stage import LearnedDetector  # noqa: E402
from rspu.io.frames import decode_all  # noqa: E402
from rspu.pipeline.registry import site_geometry  # noqa: E402
from rspu.sim import cache  # noqa: E402


def main() -> int:
    from onnxruntime.quantization import (CalibrationDataReader, QuantFormat, QuantType,
                                          quantize_static)

    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--scene")
    a = ap.parse_args()
    scene = Path(a.scene) if a.scene else cache.scene("cloudy", 60.0, 2)
    cam, _ = site_geometry(config_mod.load(scene / "site.toml", site=False))
    model = load_model(LearnedDetectionConfig())
    det = LearnedDetector(cam, model, model.spec.threshold)
    frames, _ = decode_all(scene / "video.mp4", 400)
    blobs = []
    for f in frames[::12]:
        det.detect(f)
        blobs.append(det._blob.copy())

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.it = iter(blobs)

        def get_next(self):
            b = next(self.it, None)
            return None if b is None else {"grid": b}

    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    quantize_static(str(model.spec.path), str(out), Reader(), quant_format=QuantFormat.QDQ,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    per_channel=True)
    d = json.loads(model.spec.path.with_suffix(".json").read_text())
    d.update(sha256=hashlib.sha256(out.read_bytes()).hexdigest(), bytes=out.stat().st_size,
             note=f"int8 static quantisation of {model.spec.path.name}, calibrated on "
                  f"{len(blobs)} grids of {scene.name} (tools/quantize_int8.py)")
    out.with_suffix(".json").write_text(json.dumps(d, indent=1) + "\n")
    print(f"wrote {out} ({out.stat().st_size} bytes) and {out.with_suffix('.json').name}, "
          f"calibrated on {len(blobs)} grids")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
