"""``rspu masks INPUT --out DIR``: foreground masks for a video or a CDnet frame folder.

Writes ``DIR/bin%06d.png`` (0/255) with the input's numbering (CDnet ``in%06d.jpg`` numbers;
video: 1-based frame index), so CDnet-style scorers and ``rspu eval`` can compare them with
``groundtruth/gt%06d.png``. Needs no camera geometry; a config file only supplies
``[background]``. A CDnet ``ROI.bmp`` next to the frames (``INPUT/ROI.bmp`` or
``INPUT/../ROI.bmp``) zeroes the output outside it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import msgspec
import numpy as np

from .. import config
from ..io.frames import iter_frames
from ..io.images import MaskWriter, read_image
from ..io.outputs import OutputPlan
from ..io.start import start_background
from ..vision.background import make_background
from ..io.argtypes import non_negative_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="video file or folder of CDnet frames (in%%06d.jpg)")
    p.add_argument("--out", required=True, help="output folder for bin%%06d.png")
    p.add_argument("--config", help="TOML config (only [background] is used)")
    p.add_argument("--method", choices=["cascade", "mog2", "knn"],
                   help="override background.method")
    p.add_argument("--roi", help="0/255 ROI image (default: CDnet ROI.bmp if present)")
    p.add_argument("--save-background", help="write the final background image here (.png, .jpg, ...: by "
                                                  "the extension)")
    p.add_argument("--max-frames", type=non_negative_int, default=0,
                   help="stop after this many frames (0 = all)")


def _find_roi(src: Path, explicit: str | None) -> np.ndarray | None:
    cands = [Path(explicit)] if explicit else []
    if src.is_dir():
        cands += [src / "ROI.bmp", src.parent / "ROI.bmp"]
    else:
        cands += [src.parent / "ROI.bmp"]
    for c in cands:
        if c.is_file():
            roi = read_image(c, grey=True)
            if roi is not None:
                return roi
        elif explicit and c == Path(explicit):
            raise SystemExit(f"rspu masks: cannot read ROI {c}")
    return None


def main(args: argparse.Namespace) -> int:
    cfg = config.load(args.config, site=False).background if args.config else config.BackgroundConfig()
    if args.method:
        cfg = msgspec.structs.replace(cfg, method=args.method)
    src = Path(args.input)
    if not src.exists():
        print(f"rspu masks: {src}: no such file or folder", file=sys.stderr)
        return 2
    (OutputPlan().read(src, "INPUT").read(args.roi, "--roi").read(args.config, "--config")
     .read(cfg.image, "background.image")
     .write(args.out, "--out", kind="dir")
     .write(args.save_background, "--save-background", image=True).check())
    out = Path(args.out)
    roi = _find_roi(src, args.roi)
    writer = MaskWriter(out)
    model = None
    n = 0
    t_model = 0.0
    t0 = time.perf_counter()
    for num, frame in iter_frames(src):
        if model is None:
            h, w = frame.shape[:2]
            if roi is not None and roi.shape[:2] != (h, w):
                roi = cv2.resize(roi, (w, h), interpolation=cv2.INTER_NEAREST)
            initial = start_background(cfg)
            if initial is not None and initial.shape[:2] != (h, w):
                print(f"rspu masks: background.image {cfg.image}: {initial.shape[1]}x"
                      f"{initial.shape[0]}, but the frames of {src} are {w}x{h}: a background "
                      "must be a frame of this camera", file=sys.stderr)
                writer.close()
                return 2
            model = make_background(cfg, (h, w), roi=roi, initial=initial)
            print(f"rspu masks: {src} {w}x{h}, method {cfg.method}"
                  f"{', ROI' if roi is not None else ''} -> {out}", flush=True)
        ta = time.perf_counter()
        mask = model.apply(frame)
        t_model += time.perf_counter() - ta
        writer.put(num, mask)
        n += 1
        if n % 200 == 0:
            el = time.perf_counter() - t0
            print(f"  {n} frames, {n / el:.1f} FPS", flush=True)
        if args.max_frames and n >= args.max_frames:
            break
    writer.close()
    if model is None:
        print(f"rspu masks: no frames in {src}", file=sys.stderr)
        return 2
    if args.save_background:
        model.save(args.save_background)
    el = time.perf_counter() - t0
    print(f"rspu masks: {n} frames in {el:.1f} s ({n / el:.1f} FPS overall, "
          f"background {1e3 * t_model / n:.2f} ms/frame), masks in {out}")
    return 0
