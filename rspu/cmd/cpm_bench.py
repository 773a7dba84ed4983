"""``rspu cpm-bench``: ETSI CPM size and encode time per message for 1/10/50 objects
(measured by rspu.v2x.bench)."""

from __future__ import annotations

import argparse

from ..io.argtypes import bounded


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--repeat", type=bounded(int, 0, 10_000_000, strict=True), default=200,
                   help="encodes per object count (median)")
    p.add_argument("--max-message-bytes", type=bounded(int, 64, 65535), default=1100,
                   help="segmentation limit for the 'segments' column ([v2x] max_message_bytes)")


def main(args: argparse.Namespace) -> int:
    from ..v2x.bench import run

    rows = run(repeat=args.repeat, max_message_bytes=args.max_message_bytes)
    print(f"{'objects':>7} {'bytes':>6} {'B/obj':>6} {'encode ms':>10} {'asn1tools ms':>13}  "
          f"segments at {args.max_message_bytes} B")
    for r in rows[:-1]:
        print(f"{r['objects']:>7} {r['bytes']:>6} {r['bytes_per_object']:>6.1f} "
              f"{r['encode_ms']:>10.3f} {r['asn1tools_ms']:>13.3f}  {r['segments']} "
              f"({', '.join(map(str, r['segment_bytes']))} B)")
    print(f"first encoder (spec load + compile): {rows[-1]['first_encoder_s']:.3f} s")
    return 0
