"""``rspu replay``: every frame of a video through the core, as fast as it goes.

Writes one ``rspu.tracks/1`` JSON object per frame (the daemon's message) and, with ``--masks``,
the final foreground mask of each frame as ``bin%06d.png``. Decoding runs ahead on one thread and
PNG writing on another, so the core has the main thread to itself. With ``--cpm FILE`` it also
writes the ETSI CPMs ``rspu run`` would publish (``[v2x]`` settings), one hex line per message,
timed on the video's clock (first frame + seq / source.fps; see rspu.v2x.stream.CpmHexWriter).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import config as config_mod
from ..config import Config
from ..geometry.sanity import FORCE_HELP, check_camera
from ..io.atomic import WriteError
from ..io.outputs import OutputPlan
from ..io.rate import file_fps, rate_problem
from ..io.start import start_background
from ..offline.replay import run_replay
from ..io.argtypes import non_negative_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("video", help="video file or folder of frames")
    p.add_argument("--config", required=True, help="site TOML (camera geometry is required)")
    p.add_argument("--out", required=True, help="tracks JSON-lines output")
    p.add_argument("--masks", help="folder for bin%%06d.png foreground masks (1-based)")
    p.add_argument("--background",
                   help="start from this saved background image (default: background.image)")
    p.add_argument("--save-background", help="write the final background image here")
    p.add_argument("--state", metavar="DIR", default="",
                   help="state directory shared with `rspu run --state`: start from its "
                        "background (if it fits this camera) and save the final one there")
    p.add_argument("--max-frames", type=non_negative_int, default=0,
                   help="stop after N frames (0 = all)")
    p.add_argument("--cpm", metavar="FILE",
                   help="also write the ETSI CPMs (UPER, one hex line per message) to FILE")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)


def output_plan(args: argparse.Namespace, cfg: Config, state_bg: str = "") -> OutputPlan:
    """What replay reads and writes: checked before the first frame (rspu.io.outputs)."""
    # the state directory's background is read at start and replaced at the end on purpose
    bg_in = args.background if not state_bg or args.background != state_bg else ""
    plan = (OutputPlan().read(args.video, "VIDEO").read(args.config, "--config")
            .read(bg_in, "--background").read(cfg.background.image, "background.image")
            .read(cfg.roi.png, "roi.png"))
    plan.write(args.out, "--out").write(args.cpm, "--cpm").write(args.masks, "--masks", kind="dir")
    if args.save_background:
        plan.write(args.save_background, "--save-background", image=True)
    return plan


def main(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    for w in check_camera(cfg, args.config, args.force):
        print(f"rspu replay: warning (--force): {w}", file=sys.stderr)
    if not Path(args.video).exists():
        print(f"rspu replay: no such video or folder: {args.video}", file=sys.stderr)
        return 2
    unit_state = None
    if args.state:
        from ..io.state import UnitState

        try:
            Path(args.state).mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise config_mod.ConfigError("--state", f"cannot create {args.state}: "
                                                    f"{e.strerror or e}") from None
        unit_state = UnitState(args.state, cfg)
        if unit_state.check_at_start() and not args.background:
            args.background = unit_state.background_path
        args.save_background = args.save_background or unit_state.background_path
    output_plan(args, cfg, unit_state.background_path if unit_state else "").check()
    # an explicit --background must be readable; background.image is used as the service uses
    # it (a missing file means bootstrapping)
    bg = start_background(cfg.background, args.background or "")
    if args.background and (bg is None or not Path(args.background).is_file()):
        print(f"rspu replay: cannot read background image {args.background}", file=sys.stderr)
        return 2
    if bg is not None and bg.shape[:2] != (cfg.camera.height, cfg.camera.width):
        # a background of another camera (or size) would be stretched over this one's road
        which = "--background" if args.background else "background.image"
        path = args.background or cfg.background.image
        print(f"rspu replay: {which} {path}: {bg.shape[1]}x{bg.shape[0]}, but the camera of "
              f"{args.config} is {cfg.camera.width}x{cfg.camera.height}: a background must be a "
              "frame of this camera (nothing was written)", file=sys.stderr)
        return 2
    why = rate_problem(file_fps(args.video), cfg.source.fps, f"{args.video}")
    if why:  # the tracker's clock is [source] fps, for files too (rspu.io.rate)
        print(f"rspu replay: warning: {why}", file=sys.stderr)
    from ..pipeline import build_pipeline, check_detector

    check_detector(cfg)  # a model that does not load or run: a config error naming the key
    try:  # a config check-config accepts must run: anything still failing here is one line
        pipe = build_pipeline(cfg, bg)
    except Exception as e:  # noqa: BLE001
        print(f"rspu replay: cannot start with {args.config}: {type(e).__name__}: {e}",
              file=sys.stderr)
        return 2
    try:
        summary, pipe = run_replay(cfg, args.video, args.out, args.masks, bg, args.max_frames,
                                   args.quiet, args.cpm, pipe=pipe)
    except WriteError:  # an output failed (full disk): the CLI names the file
        raise
    except OSError as e:  # the input cannot be opened: same classification as `rspu run`
        print(f"rspu replay: {e}", file=sys.stderr)
        return 2
    if summary["frames"] == 0:
        why = (f"all {summary['rejected']} frames rejected ({summary['rejected_why']})"
               if summary["rejected"] else "the input holds no readable frame")
        print(f"rspu replay: nothing processed: {why}", file=sys.stderr)
        return 2
    if summary["rejected"]:
        print(f"rspu replay: {summary['rejected']} frame(s) rejected: {summary['rejected_why']}",
              file=sys.stderr)
    if args.save_background:
        if not pipe.save_background(args.save_background):
            print(f"rspu replay: no background saved to {args.save_background}: the "
                  f"{cfg.detection.method} detector learns none", file=sys.stderr)
        elif unit_state is not None and args.save_background == unit_state.background_path:
            unit_state.saved()
    st = "  ".join(f"{k} {v} ms" for k, v in summary["stage_ms_median"].items())
    print(f"replay: {summary['frames']} frames in {summary['seconds']} s = {summary['fps']} FPS "
          f"(median per stage: {st}) -> {args.out}")
    if "cpm" in summary:
        c = summary["cpm"]
        print(f"cpm: {c['messages']} messages, {c['objects']} objects, {c['bytes']} bytes "
              f"-> {args.cpm}")
    return 0
