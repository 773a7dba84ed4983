"""``rspu adapt VIDEO|FRAMES --config site.toml --out DIR``: fine-tune the footprint detector for
one site from the site's own unlabelled video (rspu.train.adapt).

The video's temporal median is the site's empty road (``background.png`` in DIR: look at it, a
car parked all along stays in it); the contour path's long moving tracks say where the roads
are; rendered vehicles are pasted onto the median through the site's camera; the base model
(the shipped one, or ``--model``) is fine-tuned on them on the CPU. DIR then holds
``footprint.onnx`` + ``footprint.json``: set ``[detection.learned] model = "DIR/footprint.onnx"``
(and ``[detection] method = "learned"``) in the site config. Needs PyTorch (training only);
the unit runs the result with OpenCV. Run again with the same flags to resume.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..io.argtypes import bounded

NAME = "rspu adapt"
TORCH_INSTALL = "pip install torch==2.13.0"  # the CPU build (as rspu train says)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("video", help="the site's own video file or folder of frames (unlabelled)")
    p.add_argument("--config", required=True, help="the site config ([camera] of this video)")
    p.add_argument("--out", required=True, help="output folder (model, checkpoint, caches)")
    p.add_argument("--seed", type=int, default=0, help="seed of the pasted frames and samples")
    p.add_argument("--minutes", type=bounded(float, 0.5, 600.0), default=30.0,
                   help="wall-clock budget of the fine-tuning; later epochs are skipped")
    p.add_argument("--model", default="", help="base ONNX model (default: the shipped one)")
    p.add_argument("--drone", default="",
                   help="drone-nadir-cars folder: real car crops (groups 0-4) as vehicle "
                        "looks and its photos mixed in (default: none)")
    p.add_argument("--crop-looks", type=bounded(float, -1.0, 1.0), default=0.7,
                   help="with --drone: the share of pasted cars wearing a real drone crop, the "
                        "other vehicles lofted models; -1: each random preset's own mix, plain "
                        "boxes too (the first, worse settings)")
    p.add_argument("--photo-frac", type=bounded(float, 0.0, 0.9), default=0.3,
                   help="with --drone: the share of samples that are real top-down photos")
    p.add_argument("--frames", type=bounded(int, 8, 5000), default=160,
                   help="pasted training frames")
    p.add_argument("--epochs", type=bounded(int, 1, 100), default=6, help="fine-tuning epochs")
    p.add_argument("--samples-per-epoch", type=bounded(int, 64, 200000), default=3200,
                   help="crops per epoch")
    p.add_argument("--lr", type=bounded(float, 1e-6, 0.1), default=5e-4, help="learning rate")
    p.add_argument("--track-frames", type=bounded(int, 10, 10**7), default=1500,
                   help="video frames the contour path tracks to find the roads")
    p.add_argument("--median-frames", type=bounded(int, 5, 1000), default=60,
                   help="frames spread over the video for the empty-road median")


def _fail(msg: str) -> int:
    print(f"{NAME}: {msg}", file=sys.stderr)
    return 2


def main(args: argparse.Namespace) -> int:
    import cv2

    from .. import config
    from ..io.frames import frame_count
    from ..io.outputs import OutputPlan

    video = Path(args.video)
    if not video.exists():
        return _fail(f"{video}: no such video or folder")
    cfg = config.load(args.config)  # a ConfigError names the key (exit 2)
    if args.model and not Path(args.model).is_file():
        return _fail(f"--model {args.model}: no such file")
    if args.model and not Path(args.model).with_suffix(".json").is_file():
        return _fail(f"--model {args.model}: no description "
                     f"{Path(args.model).with_suffix('.json').name} beside it")
    if args.drone and not (Path(args.drone) / "images").is_dir():
        return _fail(f"--drone {args.drone}: no images/ folder there")
    (OutputPlan().read(video, "VIDEO").read(args.config, "--config")
     .read(args.model or None, "--model").write(args.out, "--out", kind="dir").check())
    if not frame_count(video):
        return _fail(f"{video}: no frames (an empty folder or an unreadable video)")
    from ..offline.site_background import sample_frames, temporal_median

    try:
        first = sample_frames(video, 1)[0]
    except ValueError as e:
        return _fail(str(e))
    want = (cfg.camera.height, cfg.camera.width)
    if first.shape[:2] != want:
        return _fail(f"{video}: frames are {first.shape[1]}x{first.shape[0]}, the [camera] of "
                     f"{args.config} says {want[1]}x{want[0]}: not this camera's config")
    try:
        import torch  # noqa: F401

        from ..train.adapt import AdaptConfig, adapt
    except ImportError as e:
        if e.name and e.name.split(".")[0] == "torch":
            return _fail("needs PyTorch (only adapting does; the unit runs the model with "
                         f"OpenCV). Install its CPU build: {TORCH_INSTALL}")
        return _fail(f"needs the training extra ({e.name} missing): pip install 'rspu[train]'")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bgp = out / "background.png"
    if bgp.exists():
        bg = cv2.imread(str(bgp), cv2.IMREAD_COLOR)
    else:
        print(f"adapt: the empty road: median of {args.median_frames} frames of {video}",
              file=sys.stderr)
        bg = temporal_median(sample_frames(video, args.median_frames))
        cv2.imwrite(str(bgp), bg)
    a = AdaptConfig(out=str(out), seed=args.seed, minutes=args.minutes, model=args.model,
                    frames=args.frames, epochs=args.epochs,
                    samples_per_epoch=args.samples_per_epoch, lr=args.lr, drone=args.drone,
                    photo_frac=args.photo_frac,
                    crop_looks=args.crop_looks,
                    track_frames=args.track_frames)
    try:
        onnx = adapt(a, cfg, str(video), bg)
    except ValueError as e:
        return _fail(str(e))
    print(f"adapt: wrote {onnx} and {onnx.with_suffix('.json')} ({out / 'adapt.json'}); in the "
          f"site config: [detection.learned] model = \"{onnx}\"")
    return 0
