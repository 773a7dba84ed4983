"""``rspu calib-bench``: calibration accuracy on random cameras.

--mode clean/px30/m5/two (rspu.calib.bench): pose from GCPs, ground error of the solved pose
against the true one, and whether corrupted GCPs are named.
--mode auto (rspu.offline.calib_bench): the self-calibration (``calibrate auto``) on rendered random
sites: height, tilt and f errors, position error at 10/30/50 m, beside the GCP calibration of the
same sites.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..io.argtypes import bounded


def _seeds(s: str) -> list[int]:
    out: list[int] = []
    try:
        for part in s.split(","):
            if "-" in part:
                a, b = part.split("-")
                out += list(range(int(a), int(b) + 1))
            elif part:
                out.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r}: expected seeds like 200,201 or 200-203") from None
    if not out or len(out) > 1000 or min(out) < 0:
        raise argparse.ArgumentTypeError(f"{s!r}: 1 to 1000 non-negative seeds")
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..calib.bench import MODES

    p.add_argument("--cases", type=bounded(int, 1, 100_000), default=40, help="random cameras (seeds 0..N-1)")
    p.add_argument("--mode", choices=MODES + ("auto", "anchor"), default="clean",
                   help="clean, one GCP 30 px off, one 5 m off, two 5 m off; auto: the "
                        "self-calibration on rendered random sites; anchor: the two-point map "
                        "anchor (calibrate anchor / --map-point) on the random sites' cameras")
    p.add_argument("--seeds", type=_seeds, default=[200, 201, 202, 203],
                   help="auto: random-site seeds (200,201 or 200-203; the bench suites use 101..)")
    p.add_argument("--seconds", type=bounded(float, 0.0, 3600.0, strict=True), default=60.0,
                   help="auto: clip length rendered")
    p.add_argument("--cache", default="",
                   help="auto: scene cache folder (default: $RSPU_CACHE or ~/.cache/rspu)")
    p.add_argument("--json", default=None, help="auto: also write the rows as JSON here")
    p.add_argument("--quiet", action="store_true", help="only the summary")
    p.add_argument("--trials", type=bounded(int, 1, 100_000), default=200,
                   help="anchor: point pairs per seed and condition")
    p.add_argument("--calibrated", default=None, metavar="DIR",
                   help="anchor: use the cameras calibrate auto wrote as DIR/auto-SEED.toml "
                        "instead of the true ones")
    p.add_argument("--rescale", action="store_true", help="anchor: fit with --rescale")


def main(args: argparse.Namespace) -> int:
    if args.mode == "anchor":
        from ..offline.anchor_bench import run as run_anchor

        run_anchor(args.seeds, args.trials, calibrated=args.calibrated, rescale=args.rescale,
                   quiet=args.quiet)
        return 0
    if args.mode == "auto":
        from ..offline.calib_bench import run as run_auto
        from ..io.outputs import OutputPlan
        from ..sim.cache import cache_root

        OutputPlan().write(args.json, "--json").check()
        root = Path(args.cache) if args.cache else cache_root()
        run_auto(args.seeds, args.seconds, root, quiet=args.quiet, json_path=args.json)
        return 0
    from ..calib.bench import run

    run(args.cases, args.mode, args.quiet)
    return 0
