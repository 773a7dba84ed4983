"""Command line entry point: ``rspu <command> ...``, a dispatcher only.

Each command lives in its own module under ``rspu.cmd`` exposing ``add_arguments(parser)`` and
``main(args) -> int``; only the chosen module is imported, so ``rspu echo`` starts without
loading OpenCV's whole stack.
A ConfigError anywhere exits 2 with the key path and reason; an OutputError (an output path that
is an input or cannot be written, rspu.io.outputs) exits 2 naming the option and the path; a
WriteError (the disk filled up while writing, rspu.io.atomic) exits 2 naming the file.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("rspu.cmd.demo", "run the live service on a generated synthetic intersection"),
    "run": ("rspu.cmd.run", "the live service: ingest, track, publish on Zenoh, serve metrics"),
    "replay": ("rspu.cmd.replay", "process a video as fast as possible, write tracks as JSON lines"),
    "masks": ("rspu.cmd.masks", "write foreground masks (bin%06d.png) for a video or CDnet folder"),
    "simulate": ("rspu.cmd.simulate", "render a synthetic fisheye intersection with ground truth"),
    "eval": ("rspu.cmd.eval", "score tracks and masks against ground truth (CLEAR-MOT, pixels)"),
    "counts": ("rspu.cmd.counts", "turning-movement counts by bin (CSV, JSON, plot) from the "
                                  "unit's state or a tracks file"),
    "zones": ("rspu.cmd.zones", "draft [[approaches]] and lane zones from where vehicles travel "
                                "and stop (zones suggest)"),
    "bench": ("rspu.cmd.bench", "detection methods side by side (background models, the learned "
                                "detector): accuracy and per-stage time"),
    "latency": ("rspu.cmd.latency", "measure the live service's capture->receive latency end to end"),
    "echo": ("rspu.cmd.echo", "subscribe to a site's tracks (or --cpm its CPMs, --ros2 its ROS 2 "
                              "messages) and print them"),
    "status": ("rspu.cmd.status", "ask a running unit how it is (source, FPS, latency, worker)"),
    "cpm-bench": ("rspu.cmd.cpm_bench", "ETSI CPM size and encode time for 1/10/50 objects"),
    "ros2-bench": ("rspu.cmd.ros2_bench",
                   "ROS 2 TrackedObjects size and encode time for 1/10/50 objects"),
    "calibrate": ("rspu.cmd.calibrate", "estimate the camera pose/intrinsics and check it on a frame"),
    "calib-bench": ("rspu.cmd.calib_bench", "pose-from-GCP accuracy on random cameras"),
    "router": ("rspu.cmd.router", "run a Zenoh router session that units and vehicles connect to"),
    "train": ("rspu.cmd.train", "render training data and train the footprint detector (PyTorch's "
                                "CPU build + extra [train]: README)"),
    "adapt": ("rspu.cmd.adapt", "fine-tune the footprint detector for one site from its own "
                                "unlabelled video (PyTorch's CPU build + extra [train])"),
    "detect": ("rspu.cmd.detect", "detect vehicles in images (top-down photos or calibrated frames), JSON lines"),
    "router-acl": ("rspu.cmd.router_acl",
                   "write the site router's access rules: each unit writes only its own site's keys"),
    "check-config": ("rspu.cmd.check_config",
                     "validate a config file (exit 0 if good, 2 if not); --explain every key"),
}


class HelpFormatter(argparse.HelpFormatter):
    """Every option shows its default, once: "(default: X)" unless its help already says what
    the default is, or it has none worth showing (None, False, "", [])."""

    def _get_help_string(self, action: argparse.Action) -> str:
        h = action.help or ""
        if "default" in h.lower() or action.help == argparse.SUPPRESS:
            return h
        d = action.default
        if d is None or d is False or d == "" or d == [] or d is argparse.SUPPRESS \
                or not action.option_strings:
            return h
        return f"{h} (default: %(default)s)"


# long-running commands for which SIGTERM/SIGINT/SIGHUP mean "stop cleanly, exit 0" from the
# first moment on (rspu.service.stopsignals)
STOP_ON_SIGNAL = {"run"}


def _top_help() -> str:
    w = max(map(len, COMMANDS))
    lines = ["usage: rspu <command> [options]", "", "commands:"]
    lines += [f"  {n:<{w}}  {h}" for n, (_, h) in COMMANDS.items()]
    lines += ["", "rspu <command> --help for a command's options; rspu --version for the "
              "version."]
    return "\n".join(lines)


def run(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in STOP_ON_SIGNAL:  # first of all: a signal from now on is a clean stop
        from .service import stopsignals

        stopsignals.install(exit_at_once=True)
    from .config import ConfigError  # after the handlers: importing the config schema is slow
    from .io.atomic import WriteError
    from .io.outputs import OutputError

    if not argv or argv[0] in ("-h", "--help"):
        print(_top_help())
        return 0 if argv else 2
    if argv[0] in ("--version", "-V"):
        from . import __version__

        print(__version__)
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"rspu: unknown command {name!r}\n\n{_top_help()}", file=sys.stderr)
        return 2
    modname, helptext = COMMANDS[name]
    mod = importlib.import_module(modname)
    parser = argparse.ArgumentParser(prog=f"rspu {name}", description=helptext,
                                     formatter_class=HelpFormatter)
    mod.add_arguments(parser)
    args = parser.parse_args(rest)
    try:
        return int(mod.main(args) or 0)
    except ConfigError as e:
        print(f"rspu {name}: config error: {_redact(str(e))}", file=sys.stderr)
        return 2
    except OutputError as e:
        print(f"rspu {name}: {_redact(str(e))}", file=sys.stderr)
        return 2
    except WriteError as e:  # a full disk, a read-only mount, a FIFO nobody reads
        print(f"rspu {name}: cannot write {_redact(str(e.filename))}: {e.strerror} (nothing "
              "there was replaced: an earlier file is as it was)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def _redact(text: str) -> str:
    """Errors can quote a config value (a camera URL): never its password."""
    from .service.redact import redact_text

    return redact_text(text)


def main_entry() -> None:
    sys.exit(run())


if __name__ == "__main__":
    main_entry()
