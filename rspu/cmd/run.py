"""``rspu run``: the live service (rspu.service.daemon) on a site config."""

from __future__ import annotations

import argparse

from .. import config


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", "-c", required=True, help="site TOML config")
    p.add_argument("--status-line", action="store_true",
                   help="print a one-line status (fps, latency, tracks, drops) every second to stderr")
    p.add_argument("--log-format", choices=("text", "json"), help="override [log] format")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"),
                   help="override [log] level")


def main(args: argparse.Namespace) -> int:
    from ..service import logs
    from ..service.daemon import serve

    cfg = config.load(args.config)
    logs.setup(args.log_format or cfg.log.format, args.log_level or cfg.log.level)
    if not cfg.source.url:
        raise config.ConfigError("source.url", "required for `rspu run`", args.config)
    return serve(cfg, status_line=args.status_line)
