"""Command line entry point: ``rspu <command> ...``, a dispatcher only.

Each command lives in its own module under ``rspu.cmd`` exposing ``add_arguments(parser)`` and
``main(args) -> int``; only the chosen module is imported, so ``rspu echo`` starts without
loading OpenCV's whole stack.
A ConfigError anywhere exits 2 with the key path and reason.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .config import ConfigError

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("rspu.cmd.demo", "run the live service on a generated synthetic intersection"),
    "run": ("rspu.cmd.run", "the live service: ingest, track, publish on Zenoh, serve metrics"),
    "replay": ("rspu.cmd.replay", "process a video as fast as possible, write tracks as JSON lines"),
    "masks": ("rspu.cmd.masks", "write foreground masks (bin%06d.png) for a video or CDnet folder"),
    "simulate": ("rspu.cmd.simulate", "render a synthetic fisheye intersection with ground truth"),
    "eval": ("rspu.cmd.eval", "score tracks and masks against ground truth (CLEAR-MOT, pixels)"),
    "bench": ("rspu.cmd.bench", "background methods side by side: accuracy and per-stage time"),
    "latency": ("rspu.cmd.latency", "measure the live service's capture->receive latency end to end"),
    "echo": ("rspu.cmd.echo", "subscribe to a site's tracks (or --cpm its CPMs) and print them"),
    "cpm-bench": ("rspu.cmd.cpm_bench", "ETSI CPM size and encode time for 1/10/50 objects"),
    "calibrate": ("rspu.cmd.calibrate", "estimate the camera pose/intrinsics and check it on a frame"),
    "calib-bench": ("rspu.cmd.calib_bench", "pose-from-GCP accuracy on random cameras"),
    "router": ("rspu.cmd.router", "run a Zenoh router session that units and vehicles connect to"),
    "train": ("rspu.cmd.train", "render training data and train the footprint detector (extra [train])"),
    "detect": ("rspu.cmd.detect", "detect vehicles in images (top-down photos or calibrated frames), JSON lines"),
    "check-config": ("rspu.cmd.check_config",
                     "validate a config file (exit 0 if good, 2 if not); --explain every key"),
}


def _top_help() -> str:
    w = max(map(len, COMMANDS))
    lines = ["usage: rspu <command> [options]", "", "commands:"]
    lines += [f"  {n:<{w}}  {h}" for n, (_, h) in COMMANDS.items()]
    lines += ["", "rspu <command> --help for a command's options."]
    return "\n".join(lines)


def run(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_top_help())
        return 0 if argv else 2
    if argv[0] == "--version":
        from . import __version__

        print(__version__)
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"rspu: unknown command {name!r}\n\n{_top_help()}", file=sys.stderr)
        return 2
    modname, helptext = COMMANDS[name]
    mod = importlib.import_module(modname)
    parser = argparse.ArgumentParser(prog=f"rspu {name}", description=helptext)
    mod.add_arguments(parser)
    args = parser.parse_args(rest)
    try:
        return int(mod.main(args) or 0)
    except ConfigError as e:
        print(f"rspu {name}: config error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def main_entry() -> None:
    sys.exit(run())


if __name__ == "__main__":
    main_entry()
