"""``rspu check-config``: validate a site config (exit 0 if good, 2 if not); ``--explain`` prints
every key with its value and a one-line description."""

from __future__ import annotations

import argparse

from .. import config


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", nargs="?", help="TOML config file (with --explain: optional)")
    p.add_argument("--explain", action="store_true",
                   help="print every key (the file's values, else the defaults) with its meaning")


def main(args: argparse.Namespace) -> int:
    if args.file is None and not args.explain:
        raise config.ConfigError("", "give a config file (or --explain for the defaults)")
    cfg = config.load(args.file) if args.file else config.Config()
    if args.explain:
        from ..service.redact import redact_text

        print(redact_text(config.explain(cfg)), end="")  # source.url without its password
        return 0
    print(f"{args.file}: OK (site {cfg.site.id}, background {cfg.background.method})")
    return 0
