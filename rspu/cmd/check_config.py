"""``rspu check-config``: validate a site config (exit 0 if good, 2 if not), including what the
configured detector needs to run (the learned detector's model loaded and run once);
``--explain`` prints every key with its value and a one-line description."""

from __future__ import annotations

import argparse
import sys

from .. import config
from ..geometry.sanity import FORCE_CHECK_HELP, check_camera


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", nargs="?", help="TOML config file (with --explain: optional)")
    p.add_argument("--explain", action="store_true",
                   help="print every key (the file's values, else the defaults) with its meaning")
    p.add_argument("--force", action="store_true", help=FORCE_CHECK_HELP)


def main(args: argparse.Namespace) -> int:
    if args.file is None and not args.explain:
        raise config.ConfigError("", "give a config file (or --explain for the defaults)")
    cfg = config.load(args.file) if args.file else config.Config()
    for w in check_camera(cfg, args.file, args.force) if args.file else []:
        print(f"rspu check-config: warning (--force): {w}", file=sys.stderr)
    if args.file:  # the files it names: a config check-config accepts must run
        from ..service import preflight

        preflight.check(cfg, args.file)
    if args.explain:
        from ..service.redact import redact_text

        print(redact_text(config.explain(cfg)), end="")  # source.url without its password
        return 0
    from ..pipeline import check_detector

    check_detector(cfg)  # the model loads, is what its description says, and runs
    how = ("detection learned" if cfg.detection.method == "learned"
           else f"detection contour on background {cfg.background.method}")
    print(f"{args.file}: OK (site {cfg.site.id}, {how})")
    return 0
