"""``rspu router --listen tcp/0.0.0.0:7447``: a Zenoh router for sites that have none.

Units (``[zenoh] mode = "client"``, ``connect = ["tcp/ROUTER:7447"]``) and vehicles connect to it;
it routes ``rspu/**`` between them. Routers can be chained (``--connect`` to another router).
TLS with mutual authentication and access control come from a Zenoh JSON5 file (``--config``,
examples in ``deploy/zenoh/``); ``--listen``/``--connect`` given here replace the file's endpoints,
``--acl`` (the rules ``rspu router-acl`` writes per site) replaces its ``access_control``.

It is a plain Zenoh session in ``router`` mode (eclipse-zenoh's Python package; no ``zenohd``
binary needed). Multicast scouting is off unless ``--multicast``. Runs until SIGTERM/SIGINT,
then exits 0. Exit 2: bad arguments, an unreadable/invalid config file, or a listen endpoint
that cannot be bound (port in use, address not on this host).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
EXIT_CONFIG = 2


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", "-l", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default: {DEFAULT_LISTEN}, or the "
                        "config file's)")
    p.add_argument("--connect", "-e", action="append", default=[], metavar="ENDPOINT",
                   help="another router to connect to, repeatable")
    p.add_argument("--config", "-c", default="",
                   help="Zenoh JSON5 config file applied first (TLS, access control)")
    p.add_argument("--acl", default="", metavar="FILE",
                   help="access rules written by `rspu router-acl` (JSON5): replace the config "
                        "file's access_control")
    p.add_argument("--multicast", action="store_true", help="enable multicast scouting")


def build_config(args: argparse.Namespace):
    import zenoh

    conf = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    if args.acl:
        with open(args.acl, encoding="utf-8") as f:
            conf.insert_json5("access_control", f.read())
    listen = args.listen
    if listen is None:
        try:
            have = json.loads(conf.get_json("listen/endpoints"))
        except Exception:  # noqa: BLE001 - absent key
            have = None
        if isinstance(have, dict):
            have = have.get("router")
        listen = None if have else [DEFAULT_LISTEN]
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(args.connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(args.multicast)))
    from ..service.publish import disable_shared_memory

    disable_shared_memory(conf, args.config)
    return conf, listen


def access_summary(conf) -> str:
    """One phrase on the access control in force (an operator who forgot ``--acl`` sees it)."""
    try:
        acl = json.loads(conf.get_json("access_control")) or {}
    except Exception:  # noqa: BLE001 - absent key
        acl = {}
    if not acl.get("enabled"):
        return "access control off"
    subjects = [cn for s in acl.get("subjects") or [] for cn in s.get("cert_common_names") or []]
    return (f"access control on (default {acl.get('default_permission', 'deny')}, "
            f"{len(acl.get('rules') or [])} rules for {len(subjects)} certificate names)")


def main(args: argparse.Namespace) -> int:
    import zenoh

    stop = threading.Event()
    prev = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        try:
            conf, listen = build_config(args)
        except (zenoh.ZError, OSError, ValueError) as e:
            from ..service.publish import zenoh_error_text

            where = ", ".join(f for f in (args.config, args.acl) if f) or "<arguments>"
            print(f"rspu router: config error: {where}: {zenoh_error_text(e)}", file=sys.stderr)
            return EXIT_CONFIG
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as e:
            from ..service.publish import zenoh_error_text

            print(f"rspu router: cannot listen on {listen or 'the config file endpoints'}: "
                  f"{zenoh_error_text(e)}\n"
                  "  (port already in use? another router running? address not on this host?)",
                  file=sys.stderr)
            return EXIT_CONFIG
        with session:
            zid = str(session.info.zid())
            print(f"rspu router {zid}: listening on {', '.join(listen or ['(config file)'])}"
                  + (f", connecting to {', '.join(args.connect)}" if args.connect else "")
                  + f"; {access_summary(conf)}", file=sys.stderr, flush=True)
            while not stop.wait(0.5):
                pass
            print("rspu router: stopping", file=sys.stderr, flush=True)
    finally:
        for sig, h in prev.items():
            signal.signal(sig, h)
    return 0
