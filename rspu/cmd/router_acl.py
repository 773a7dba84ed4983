"""``rspu router-acl SITE|UNIT.toml ... -o acl.json5``: the site router's access rules.

One subject per unit certificate (CN ``rspu-unit-<site>``, ``deploy/zenoh/make-certs.sh DIR
SITE``) allowed to write only that site's keys: ``rspu/<site>/**``, its ROS 2 topic and the ROS
graph tokens of its node (rules in ``rspu.service.access``). Give a unit's config file when its
``[ros2]`` names are not the defaults (domain, namespace, node name or topic); a bare site id
means the defaults. The router loads the file with ``rspu router --config router.json5 --acl
acl.json5``. Exit 2: a bad site id or config file, two units whose keys overlap, or an output
path that is one of the inputs.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("units", nargs="+", metavar="SITE|UNIT.toml",
                   help="a site id (default [ros2] names) or a unit's config file")
    p.add_argument("--output", "-o", default="-",
                   help="file to write (atomically), '-' for stdout")


def main(args: argparse.Namespace) -> int:
    from ..io.atomic import write_bytes_atomic
    from ..service.access import AccessError, render, units_from_args

    out = args.output
    if out != "-":
        for it in args.units:
            if Path(it).exists() and Path(it).resolve() == Path(out).resolve():
                print(f"rspu router-acl: --output {out} is one of the inputs: not overwritten",
                      file=sys.stderr)
                return 2
    command = "rspu router-acl " + " ".join(shlex.quote(u) for u in args.units)
    try:
        text = render(units_from_args(list(args.units)), command)  # ConfigError: exit 2 (cli)
    except AccessError as e:
        print(f"rspu router-acl: {e}", file=sys.stderr)
        return 2
    if out == "-":
        sys.stdout.write(text)
    else:
        write_bytes_atomic(out, text.encode())
        print(f"rspu router-acl: {len(args.units)} unit(s) -> {out}", file=sys.stderr)
    return 0
