"""``rspu simulate``: render a synthetic fisheye intersection with ground truth
(rspu.sim.export writes the "Synthetic scene directory" of docs/CONTRACTS.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..sim import presets
from ..sim.export import write_scene
from ..io.argtypes import clip_seconds, non_negative_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True,
                   help="output directory (created; an existing scene there is only replaced "
                        "with --overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the scene already in --out (its ground truth, video, site.toml)")
    p.add_argument("--seconds", type=clip_seconds, default=120.0, help="clip length")
    p.add_argument("--seed", type=non_negative_int, default=0,
                   help="random seed (same seed = same scene)")
    p.add_argument("--preset", default="default", choices=presets.CHOICES,
                   help="scene preset; 'random' draws an unseen site from --seed (pole 7-12 m, "
                        "yaw, tilt 0-5 deg, lens, lanes, queues at frame 0, time of day, clouds, "
                        "vehicle looks, exposure, blur, H.264 bit rate)")
    p.add_argument("--car-bank", default="", metavar="DRONE_SET",
                   help="the drone photo set: its training groups' cars dress the preset's "
                        "crop-look cars (without it they are drawn as models)")
    p.add_argument("--road-plate", default="", metavar="GRIDSMART_SET",
                   help="the GridSmart fisheye set: real asphalt texture for the preset's "
                        "road_detail")
    p.add_argument("--sample-png", default="", help="also save the middle frame as this image (.png, .jpg, ...)")
    p.add_argument("--codec", choices=["auto", "mp4v", "x264"], default="auto",
                   help="auto: libx264 through ffmpeg when it is on PATH, else OpenCV mp4v")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def main(args: argparse.Namespace) -> int:
    from ..io.outputs import OutputError, OutputPlan, is_scene_dir

    out = Path(args.out)
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        what = "a scene" if is_scene_dir(out) else "files"
        raise OutputError("--out", out, f"already holds {what}; rendering would replace them "
                          "(choose a new folder, or --overwrite)")
    (OutputPlan().write(out, "--out", kind="dir")
     .write(args.sample_png or None, "--sample-png", image=True).check())
    write_scene(Path(args.out), args.preset, args.seconds, args.seed, sample_png=args.sample_png,
                codec=args.codec, quiet=args.quiet, car_bank=args.car_bank or None,
                road_plate=args.road_plate or None)
    return 0
