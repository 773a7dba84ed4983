#!/usr/bin/env python3
"""Look before tuning: draw what the interpreter sees and measure ceilings with true masks.

    python tools/interpret_debug.py draw --preset dense --seed 1 --frames 150,300 --out DIR
    python tools/interpret_debug.py ceiling --preset dense --seed 1 [--no-interpret]

``draw`` runs the pipeline over a simulated scene and writes, for the chosen frames, a PNG with
the frame, the vehicle mask (red tint), shadow labels (blue tint), the ground-truth footprints
(green), the fast path / interpreter detections (yellow: searched, orange: fast path) and the
reported tracks (white ids). ``ceiling`` feeds the ground-truth masks instead of the background
model (what the mask -> vehicles step alone can reach) and prints the CLEAR-MOT figures.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import cv2
import msgspec
import numpy as np

from rspu import config as config_mod
from rspu.eval.measure import score_run
from rspu.interpret.raster import rect_corners
from rspu.pipeline import Pipeline, build_detector, site_geometry
from rspu.pipeline.offline import process_frames
from rspu.sim.cache import scene as scene_dir


class TruthBackground:
    """Stands in for the background model: the scene's ground-truth mask of each frame."""

    detect_mask = None
    shadow_mask = None

    def __init__(self, scene: Path) -> None:
        self.files = sorted((scene / "groundtruth").glob("gt*.png"))
        self.k = 0

    def classify(self, frame, hold=None):
        m = cv2.imread(str(self.files[min(self.k, len(self.files) - 1)]), cv2.IMREAD_GRAYSCALE)
        self.k += 1
        return np.where(m == 255, 255, 0).astype(np.uint8)

    def learn(self):
        pass

    def background(self):
        return np.zeros(cv2.imread(str(self.files[0])).shape[:2] + (3,), np.uint8)


OVERRIDE: dict = {}  # interpret.* values given with --set KEY=VALUE


def _cfg(scene: Path, interpret: bool) -> config_mod.Config:
    cfg = config_mod.load(scene / "site.toml")
    raw = msgspec.to_builtins(cfg)
    raw.setdefault("interpret", {}).update(OVERRIDE)
    raw["interpret"]["enabled"] = interpret
    return config_mod.from_dict(raw)


def _pipeline(cfg: config_mod.Config, scene: Path, truth: bool) -> Pipeline:
    """The configured pipeline; ``truth``: the ground-truth masks in place of the background
    model (passed to the detector, not patched in)."""
    cam, roi = site_geometry(cfg)
    det = build_detector(cfg, cam, roi, background=TruthBackground(scene) if truth else None)
    return Pipeline(cfg, detector=det, cam=cam)


def _frames(scene: Path):
    cap = cv2.VideoCapture(str(scene / "video.mp4"))
    while True:
        ok, img = cap.read()
        if not ok:
            break
        yield img
    cap.release()


def ceiling(scene: Path, interpret: bool, out: Path, max_frames: int = 0, truth: bool = True
            ) -> dict:
    pipe = _pipeline(_cfg(scene, interpret), scene, truth)
    ti: list[float] = []
    out.mkdir(parents=True, exist_ok=True)
    process_frames(pipe, enumerate(_frames(scene), 1), out / "tracks.jsonl", out / "masks",
                   max_frames, on_frame=lambda res: ti.append(res.timings.get("interpret", 0.0)))
    if max_frames:
        from rspu.eval.inputs import load_gt, load_tracks, pole_foot_from_site
        from rspu.eval.tracking import EvalParams, evaluate_tracking

        gt = {k: v for k, v in load_gt(scene / "gt.jsonl").items() if k < max_frames}
        p = EvalParams(pole_foot=pole_foot_from_site(scene / "site.toml"))
        r = {"tracking": evaluate_tracking(gt, load_tracks(out / "tracks.jsonl"), p)}
    else:
        r = score_run(scene, out)
    r["interpret_ms_mean"] = 1000.0 * float(np.mean(ti)) if ti else 0.0
    return r


def _poly(img, cam, poly_xy, color, th=1):
    pts = np.hstack([poly_xy, np.zeros((len(poly_xy), 1))])
    dense = []
    for a, b in zip(pts, np.roll(pts, -1, 0)):
        for s in np.linspace(0, 1, 6, endpoint=False):
            dense.append(a + s * (b - a))
    uv = cam.world_to_pixel(np.array(dense))
    if np.isfinite(uv).all():
        cv2.polylines(img, [uv.astype(np.int32)], True, color, th)


def draw(scene: Path, frames: list[int], out: Path, truth_masks: bool = False) -> list[Path]:
    cfg = _cfg(scene, True)
    pipe = _pipeline(cfg, scene, truth_masks)
    cam = pipe.cam
    gt = [json.loads(ln) for ln in open(scene / "gt.jsonl")]
    out.mkdir(parents=True, exist_ok=True)
    written = []
    last = max(frames)
    for seq, img in enumerate(_frames(scene)):
        if seq > last:
            break
        res = pipe.process(img, seq, 0)
        if seq not in frames:
            continue
        vis = img.copy()
        m = res.mask > 0
        vis[m] = (0.5 * vis[m] + 0.5 * np.array([0, 0, 255])).astype(np.uint8)
        sm = res.shadow
        if sm is not None:
            s = cv2.resize(sm, (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST) > 0
            vis[s & ~m] = (0.5 * vis[s & ~m] + 0.5 * np.array([255, 0, 0])).astype(np.uint8)
        for o in gt[seq]["objects"]:
            if o.get("visible_px", 0) < 30:
                continue
            F = rect_corners(o["x_m"], o["y_m"], o["heading_deg"], o["length_m"], o["width_m"])
            _poly(vis, cam, F, (0, 255, 0), 1)
        r = res.interpretation
        if r is not None:
            searched = {id(h) for h in r.hyps}
            for d in r.detections:
                F = rect_corners(d.x, d.y, d.yaw_deg or 0.0, d.length, d.width)
                col = (0, 255, 255) if d.track_id >= 0 or d.blob is None or any(
                    abs(h.x - d.x) < 1e-6 and abs(h.y - d.y) < 1e-6 for h in r.hyps) else (0, 140, 255)
                _poly(vis, cam, F, col, 1)
            del searched
        for t in res.tracks:
            uv = cam.world_to_pixel(np.array([[t.x, t.y, 0.0]]))[0]
            if np.isfinite(uv).all():
                cv2.putText(vis, str(t.id), (int(uv[0]) + 3, int(uv[1]) - 3),
                            cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
                cv2.circle(vis, (int(uv[0]), int(uv[1])), 2, (255, 255, 255), -1)
        vis = pipe.interp.lanes.draw(vis, cam, step=3)
        p = out / f"frame{seq:04d}.png"
        cv2.imwrite(str(p), vis)
        written.append(p)
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python tools/interpret_debug.py")
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("draw", "ceiling"):
        p = sub.add_parser(name)
        p.add_argument("--preset", default="default")
        p.add_argument("--seed", type=int, default=1)
        p.add_argument("--seconds", type=float, default=60.0)
        p.add_argument("--set", action="append", default=[], help="interpret KEY=VALUE")
        if name == "draw":
            p.add_argument("--frames", default="150,300")
            p.add_argument("--out", default="interp-draw")
            p.add_argument("--truth-masks", action="store_true")
        else:
            p.add_argument("--no-interpret", action="store_true")
            p.add_argument("--max-frames", type=int, default=0)
            p.add_argument("--model", action="store_true", help="the background model, not true masks")
            p.add_argument("--json")
    a = ap.parse_args(argv)
    for kv in a.set:
        k, v = kv.split("=", 1)
        OVERRIDE[k] = json.loads(v)
    scene = scene_dir(a.preset, a.seconds, a.seed)
    if a.cmd == "draw":
        for p in draw(scene, [int(v) for v in a.frames.split(",")], Path(a.out), a.truth_masks):
            print(p)
        return 0
    with tempfile.TemporaryDirectory(prefix="rspu-ceiling-") as tmp:
        r = ceiling(scene, not a.no_interpret, Path(tmp), a.max_frames, not a.model)
    t = r.get("tracking", {})
    print(f"{a.preset}/{a.seed} {'model' if a.model else 'truth'} masks, {a.set}, interpret={'off' if a.no_interpret else 'on'}: "
          f"MOTA {t.get('mota', float('nan')):.3f} IDF1 {t.get('idf1', float('nan')):.3f} "
          f"err {t.get('error_m', {}).get('mean', float('nan')):.2f} "
          f"p95 {t.get('error_m', {}).get('p95', float('nan')):.2f} "
          f"stopR {t.get('stopped', {}).get('recall', float('nan')):.3f} "
          f"movR {t.get('moving', {}).get('recall', float('nan')):.3f} "
          f"interpret {r['interpret_ms_mean']:.2f} ms/frame")
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
