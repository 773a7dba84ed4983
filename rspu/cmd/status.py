"""``rspu status SITE``: ask a running unit how it is (the ``rspu/SITE/status`` queryable).

Prints the health JSON the unit answers with (source state and problem, FPS, latency, worker,
counters). Exit 0 with an answer, 3 if no unit answered within ``--timeout``, 1 if no Zenoh
session could be opened.
"""

from __future__ import annotations

import argparse
import json
import sys

from ..io.argtypes import bounded, site_id

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
EXIT_NO_ANSWER = 3


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("site", metavar="SITE_ID", type=site_id,
                   help="site id (the [site] id of the unit), or '*' for every site")
    p.add_argument("--connect", "-e", action="append", default=None,
                   help=f"Zenoh endpoint to connect to, repeatable (default: {DEFAULT_CONNECT}, or "
                        "the --zenoh-config file's)")
    p.add_argument("--mode", choices=("peer", "client"), default=None,
                   help="Zenoh session mode (default: peer; client with --zenoh-config)")
    p.add_argument("--timeout", "-t", type=bounded(float, 0.0, 3600.0, strict=True), default=3.0,
                   help="how long to wait for an answer (s)")
    p.add_argument("--zenoh-config", default="",
                   help="Zenoh JSON5 file applied first (TLS certificates)")


def main(args: argparse.Namespace) -> int:
    import zenoh

    from ..config import ZenohConfig
    from ..service.preflight import zenoh_file_problem
    from ..service.publish import keys, zenoh_config, zenoh_error_text

    why = zenoh_file_problem(args.zenoh_config) if args.zenoh_config else ""
    if why:  # said here, not as "cannot open a Zenoh client session to : ... lib.rs:1507"
        print(f"rspu status: --zenoh-config {args.zenoh_config}: {why}", file=sys.stderr)
        return 2
    endpoints = args.connect or ([] if args.zenoh_config else [DEFAULT_CONNECT])
    mode = args.mode or ("client" if args.zenoh_config else "peer")
    zc = ZenohConfig(mode=mode, listen=[], connect=endpoints, config_file=args.zenoh_config)
    key = keys(args.site)["status"]
    answers = 0
    try:
        with zenoh.open(zenoh_config(zc, listen=False)) as session:
            for reply in session.get(key, timeout=args.timeout):
                if reply.ok is None:
                    continue
                body = reply.ok.payload.to_bytes()
                try:
                    print(json.dumps(json.loads(body), indent=1))
                except ValueError:
                    print(body.decode(errors="replace"))
                answers += 1
    except zenoh.ZError as e:
        print(f"rspu status: cannot open a Zenoh {mode} session to {','.join(endpoints)}: "
              f"{zenoh_error_text(e)}", file=sys.stderr)
        return 1
    if not answers:
        print(f"rspu status: no unit answered on {key} within {args.timeout:g} s (endpoint "
              f"{','.join(endpoints)}, mode {mode}; is `rspu run` up and reachable?)",
              file=sys.stderr)
        return EXIT_NO_ANSWER
    return 0
