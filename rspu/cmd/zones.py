"""``rspu zones suggest``: draft [[approaches]] and lane [[zones]] as TOML from where vehicles
travel and stop (a tracks file, or a video run through the core first), for an installer to
edit (rspu.analytics.suggest)."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from .. import config as config_mod
from ..io.images import write_text_atomic
from ..io.outputs import OutputPlan

VIDEO_SUFFIXES = (".mp4", ".mkv", ".avi", ".mov", ".ts", ".h264", ".webm")


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    s = sub.add_parser("suggest", help="draft approaches, lanes and stop bars as TOML",
                       description="Draft [[approaches]] and lane [[zones]] (a stop bar and an "
                       "advance zone per lane) from where vehicles travel and stop, as TOML for "
                       "an installer to check (the live view, calibrate check) and edit.")
    s.add_argument("input", metavar="TRACKS|VIDEO",
                   help="rspu.tracks/1 JSON lines, or a video (run through the core first)")
    s.add_argument("--config", required=True, help="site TOML (camera, roi.max_range_m)")
    s.add_argument("--out", metavar="FILE", help="write the draft here (default: stdout)")
    s.add_argument("--max-frames", type=int, default=0, help="VIDEO: stop after N frames")


def main(args: argparse.Namespace) -> int:
    from ..analytics.suggest import suggest, tracks_from_batches
    from ..analytics.tracksfile import TracksFileError, batches
    from ..geometry.camera import FisheyeCamera

    cfg = config_mod.load(args.config)
    (OutputPlan().read(args.config, "--config").read(args.input, "TRACKS|VIDEO")
     .write(args.out, "--out").check())
    src = Path(args.input)
    if not src.exists():
        print(f"rspu zones: {src}: no such file", file=sys.stderr)
        return 2
    tmp = None
    if src.suffix.lower() in VIDEO_SUFFIXES or src.is_dir():
        from ..offline.replay import run_replay

        tmp = tempfile.NamedTemporaryFile(suffix=".jsonl", delete=False)
        tmp.close()
        print(f"zones: running {src} through the core for its tracks", file=sys.stderr)
        run_replay(cfg, str(src), tmp.name, max_frames=args.max_frames)
        src = Path(tmp.name)
    try:
        tracks = tracks_from_batches(batches(src))
    except TracksFileError as e:
        print(f"rspu zones: {e}", file=sys.stderr)
        return 2
    finally:
        if tmp is not None:
            Path(tmp.name).unlink(missing_ok=True)
    foot = FisheyeCamera.from_config(cfg.camera).pole_foot
    d = suggest(tracks, foot, cfg.roi.max_range_m)
    for n in d["notes"]:
        print(f"zones: {n}", file=sys.stderr)
    body = {"approaches": d["approaches"], "zones": d["zones"]}
    text = (f"# drafted by rspu zones suggest from {args.input} ({len(tracks)} tracks): check it "
            "in the live view or `rspu calibrate check` and edit\n"
            + config_mod.dumps_toml({k: v for k, v in body.items() if v}))
    try:  # the draft must load with this site's camera and disc
        import tomllib

        raw = tomllib.loads(config_mod.dumps_toml(
            {k: v for k, v in config_mod.read_toml(args.config).items()
             if k not in ("approaches", "zones")}) + "\n" + text)
        config_mod.from_dict(raw)
    except config_mod.ConfigError as e:
        print(f"zones: warning: the draft does not load as it is ({e}); edit it", file=sys.stderr)
    if args.out:
        write_text_atomic(args.out, text)
        print(f"zones: wrote {len(d['approaches'])} approaches and {len(d['zones'])} zones to "
              f"{args.out}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0 if d["approaches"] else 2
