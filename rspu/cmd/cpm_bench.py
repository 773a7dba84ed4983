"""``rspu cpm-bench``: ETSI CPM size and encode time per message for 1/10/50 objects."""

from __future__ import annotations

import argparse

from .argtypes import bounded, positive_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--repeat", type=positive_int, default=200,
                   help="encodes per object count (median)")
    p.add_argument("--max-message-bytes", type=bounded(int, 64, 65535), default=1100,
                   help="segmentation limit for the 'segments' column ([v2x] max_message_bytes)")


def main(args: argparse.Namespace) -> int:
    from ..v2x.bench import main as bench_main

    return bench_main(["--repeat", str(args.repeat), "--max-message-bytes",
                       str(args.max_message_bytes)])
