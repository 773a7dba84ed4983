"""``rspu run``: the live service (rspu.service.daemon) on a site config."""

from __future__ import annotations

import argparse
import os

from .. import config


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", "-c", required=True, help="site TOML config")
    p.add_argument("--status-line", action="store_true",
                   help="print a one-line status (fps, latency, tracks, drops) every second to stderr")
    p.add_argument("--state", metavar="DIR", default="",
                   help="state directory: everything the unit learns (background, ...) is kept "
                        "there, checked at start (systemd: ${STATE_DIRECTORY}); overrides "
                        "[background] save_path")
    p.add_argument("--log-format", choices=("text", "json"), help="override [log] format")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"),
                   help="override [log] level")
    from ..geometry.sanity import FORCE_HELP

    p.add_argument("--force", action="store_true", help=FORCE_HELP)


def main(args: argparse.Namespace) -> int:
    from ..geometry.sanity import check_camera
    from ..service import logs, preflight
    from ..service.daemon import serve

    cfg = config.load(args.config)
    log = logs.setup(args.log_format or cfg.log.format, args.log_level or cfg.log.level)
    for w in check_camera(cfg, args.config, args.force):
        log.warning("camera check failed, running anyway (--force): %s", w)
    if not cfg.source.url:
        raise config.ConfigError("source.url", "required for `rspu run`", args.config)
    if args.state:
        try:
            os.makedirs(args.state, exist_ok=True)
        except OSError as e:
            raise config.ConfigError("--state", f"cannot create {args.state}: {e.strerror or e}",
                                     args.config) from None
        if not os.access(args.state, os.W_OK):
            raise config.ConfigError("--state", f"{args.state} is not writable by this user",
                                     args.config)
    if cfg.background.save_path and not args.state:
        _check_save_path(cfg.background.save_path, args.config)
    preflight.check(cfg, args.config, state_dir=args.state)  # the files it names (check-config too)
    return serve(cfg, status_line=args.status_line, state_dir=args.state)


def _check_save_path(path: str, cfg_file: str) -> None:
    """The background is saved there every few seconds: a parent that is a file is a config
    error now, not a "save failed" every 30 s; a missing directory is created, and said so."""
    import logging

    parent = os.path.dirname(os.path.abspath(path))
    if os.path.exists(parent) and not os.path.isdir(parent):
        raise config.ConfigError("background.save_path", f"{parent} is a file, not a directory",
                                 cfg_file)
    if not os.path.isdir(parent):
        try:
            os.makedirs(parent, exist_ok=True)
        except OSError as e:
            raise config.ConfigError("background.save_path", f"cannot create {parent}: "
                                     f"{e.strerror or e}", cfg_file) from None
        logging.getLogger("rspu.daemon").info("created %s for background.save_path", parent)
