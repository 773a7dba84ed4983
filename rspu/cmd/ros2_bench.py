"""``rspu ros2-bench``: ROS 2 TrackedObjects size and mapping + CDR encode time per batch for
1/10/50 objects (measured by rspu.ros2.bench)."""

from __future__ import annotations

import argparse

from ..io.argtypes import bounded


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--repeat", type=bounded(int, 1, 10_000_000), default=2000,
                   help="encodes per object count")


def main(args: argparse.Namespace) -> int:
    from ..ros2.bench import run

    print(f"{'objects':>7} {'bytes':>6} {'map+encode ms':>14} {'p95 ms':>7}  "
          f"{'full-message encoder ms':>23}")
    for r in run(repeat=args.repeat):
        print(f"{r['objects']:>7} {r['bytes']:>6} {r['median_ms']:>14.3f} {r['p95_ms']:>7.3f}  "
              f"{r['general_encoder_ms']:>23.3f}")
    print("(median over --repeat runs; map+encode = what the ROS 2 thread does per batch)")
    return 0
