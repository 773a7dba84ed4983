"""``rspu calib-bench``: pose-from-GCP accuracy on random cameras (rspu.calib.bench): ground
error of the solved pose against the true one, and whether corrupted GCPs are named."""

from __future__ import annotations

import argparse

from ..io.argtypes import bounded


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..calib.bench import MODES

    p.add_argument("--cases", type=bounded(int, 1, 100_000), default=40, help="random cameras (seeds 0..N-1)")
    p.add_argument("--mode", choices=MODES, default="clean",
                   help="clean, one GCP 30 px off, one 5 m off, two 5 m off")
    p.add_argument("--quiet", action="store_true", help="only the summary line")


def main(args: argparse.Namespace) -> int:
    from ..calib.bench import run

    run(args.cases, args.mode, args.quiet)
    return 0
