"""``rspu counts``: turning-movement counts by bin, as CSV (traffic-count tools), JSON and a plot.

From the live unit's state directory (``--state DIR``: the bins ``rspu run --state DIR`` kept),
or by counting a recorded tracks file exactly as the live unit does (``--tracks FILE``: the
same engine, rspu.analytics.engine)."""

from __future__ import annotations

import argparse
import json
import sys

from .. import config as config_mod
from ..io.images import write_text_atomic
from ..io.outputs import OutputPlan


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="site TOML with [[approaches]] ([analytics] "
                   "bin_s sets the bin)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--tracks", metavar="FILE", help="rspu.tracks/1 JSON lines to count (a "
                     "recording of rspu/<site>/tracks, or rspu replay's output with --clock video)")
    src.add_argument("--state", metavar="DIR", help="the live unit's state directory (rspu run "
                     "--state DIR): export the bins it counted")
    p.add_argument("--clock", choices=["capture", "video"], default="capture",
                   help="--tracks: time of a batch = its capture_ns (UTC, the live unit's clock) "
                        "or seq / source.fps (a replayed video: bins from the video's start)")
    p.add_argument("--csv", metavar="FILE", help="write the bins as CSV: Interval Start, then one "
                   "column per approach x movement x class")
    p.add_argument("--json", metavar="FILE", help='write {"bins": [{"start_s", "end_s", '
                   '"movements": {"<from>-><to>": {"<class>": n}}}]}')
    p.add_argument("--plot", metavar="PNG", help="draw the counts by bin (needs matplotlib)")
    p.add_argument("--from", dest="t_from", metavar="T", help="first bin start (seconds or ISO "
                   "8601, UTC unless it says otherwise)")
    p.add_argument("--to", dest="t_to", metavar="T", help="last bin end (seconds or ISO 8601)")


def main(args: argparse.Namespace) -> int:
    from ..analytics.export import parse_time, plot, select, stamp, to_csv, to_json, totals

    cfg = config_mod.load(args.config)
    if not cfg.approaches:
        print(f"rspu counts: {args.config}: approaches: none configured (add [[approaches]] "
              "with name, entry and exit, or draft them with `rspu zones suggest`)",
              file=sys.stderr)
        return 2
    try:
        t_from = parse_time(args.t_from) if args.t_from else None
        t_to = parse_time(args.t_to) if args.t_to else None
    except ValueError as e:
        print(f"rspu counts: --from/--to: {e}", file=sys.stderr)
        return 2
    if args.plot:  # before the counting, not after it
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("rspu counts: --plot needs matplotlib: pip install 'rspu[eval]'", file=sys.stderr)
            return 2
    (OutputPlan().read(args.config, "--config").read(args.tracks, "--tracks")
     .write(args.csv, "--csv").write(args.json, "--json")
     .write(args.plot, "--plot", formats=(".png", ".svg", ".pdf")).check())
    if args.tracks:
        from ..analytics.tracksfile import TracksFileError, run_file

        try:
            an, bins = run_file(cfg, args.tracks, args.clock,
                                progress=lambda n: print(f"counts: {n} batches", file=sys.stderr,
                                                         flush=True))
        except FileNotFoundError:
            print(f"rspu counts: --tracks {args.tracks}: no such file", file=sys.stderr)
            return 2
        except TracksFileError as e:
            print(f"rspu counts: {e}", file=sys.stderr)
            return 2
        layout = an.layout
    else:
        from ..analytics.layout import Layout
        from ..analytics.store import load_bins

        layout = Layout.from_config(cfg)
        bins, why = load_bins(args.state, cfg)
        if why:
            print(f"rspu counts: --state {args.state}: {why}", file=sys.stderr)
            return 2
    bins = select(bins, t_from, t_to)
    tot = totals(bins)
    n = sum(sum(c.values()) for c in tot.values())
    print(f"{len(bins)} bins of {cfg.analytics.bin_s} s"
          + (f" from {stamp(bins[0].start_s)} to {stamp(bins[-1].end_s)}" if bins else "")
          + f": {n} vehicles counted, {sum(b.incomplete for b in bins)} tracks incomplete "
          "(no entry or no exit seen)")
    for mv in sorted(tot):
        frm, to = mv.split("->")
        turn = layout.movement(frm, to) if frm in layout.by_name and to in layout.by_name else "?"
        by = ", ".join(f"{c} {k}" for c, k in sorted(tot[mv].items()))
        print(f"  {mv:<12} {turn:<8} {sum(tot[mv].values()):>5}  ({by})")
    if args.csv:
        write_text_atomic(args.csv, to_csv(bins, layout))
    if args.json:
        write_text_atomic(args.json, json.dumps(to_json(bins, layout, site=cfg.site.id),
                                                indent=1) + "\n")
    if args.plot:
        plot(bins, layout, args.plot, title=f"{cfg.site.id}: counts by bin")
    return 0
