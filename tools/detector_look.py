"""Look before tuning: the learned pipeline over a scene, drawn at chosen frames.

    python tools/detector_look.py --preset dense --seed 1 --frames 150,350 --out look/
    python tools/detector_look.py --scene DIR --frames 10 --model runs/x/footprint.onnx

Per chosen frame two PNGs: the fisheye frame and the network's road-plane grid, each with the
ground-truth footprints (green), the detections (red) and the confirmed tracks with ids
(blue); a third with the centre heatmap. The pipeline runs from frame 0 so the tracks are
what the tracker holds at that frame; what each stage produced comes with the frame's result
(``FrameResult.raw_detections``, ``.view("grid")``, ``.view("heatmap")``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from rspu import config as config_mod
from rspu.detector.draw import draw_fisheye, draw_grid
from rspu.io.frames import decode_all
from rspu.pipeline import Pipeline
from rspu.sim import cache


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--scene")
    g.add_argument("--preset", default="default")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--frames", default="100")
    ap.add_argument("--model", default="")
    ap.add_argument("--out", default="look")
    a = ap.parse_args()
    scene = Path(a.scene) if a.scene else cache.scene(a.preset, a.seconds, a.seed)
    want = sorted(int(v) for v in a.frames.split(","))
    cfg = config_mod.with_overrides(config_mod.load(scene / "site.toml", site=False),
                                    {"detection": {"method": "learned",
                                                   "learned": {"model": a.model}}})
    pipe = Pipeline(cfg)
    grid = pipe.detector.grid
    gt = [json.loads(line)["objects"] for line in open(scene / "gt.jsonl")]
    frames, _ = decode_all(scene / "video.mp4", want[-1] + 1)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for seq, img in enumerate(frames):
        res = pipe.process(img, seq, 0)
        if seq not in want:
            continue
        g_obj = [o for o in gt[seq] if o.get("visible_px", 99) >= 30]
        tracks = [t for t in res.tracks if t.state == "confirmed"]
        dets = res.raw_detections
        cv2.imwrite(str(out / f"{scene.name}-{seq:05d}-fisheye.png"),
                    draw_fisheye(img, pipe.cam, dets, g_obj, tracks))
        cv2.imwrite(str(out / f"{scene.name}-{seq:05d}-grid.png"),
                    draw_grid(res.view("grid"), grid, dets, g_obj, tracks, scale=3))
        hm = cv2.applyColorMap((res.view("heatmap") * 255).astype(np.uint8), cv2.COLORMAP_JET)
        cv2.imwrite(str(out / f"{scene.name}-{seq:05d}-heat.png"),
                    cv2.resize(hm, None, fx=8, fy=8, interpolation=cv2.INTER_NEAREST))
        print(f"frame {seq}: {len(g_obj)} vehicles, {len(dets)} detections, "
              f"{len(tracks)} confirmed tracks -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
