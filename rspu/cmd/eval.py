"""``rspu eval``: score tracks (CLEAR-MOT, IDF1, ground error) and masks (CDnet) against truth.

The scoring is the library :mod:`rspu.eval` (``tracking``, ``pixels``, ``report``); this module
is its command line: the options, the input checks and the report, JSON and plot it writes."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from .. import config
from ..eval.inputs import EvalError, load_gt, load_tracks, pole_foot_from_site, scored_overlap
from ..eval.pixels import pixel_metrics
from ..eval.report import format_report, format_whole_steady, summary_row
from ..eval.tracking import EvalParams, TrackPaths, evaluate_whole_and_steady, scored_paths
from ..io.images import write_text_atomic
from ..io.outputs import OutputPlan


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gt", required=True, metavar="DIR",
                   help="scene directory: gt.jsonl + site.toml (tracking) and/or groundtruth/"
                        "gt%%06d.png, ROI.bmp, temporalROI.txt (pixels; a CDnet folder works)")
    p.add_argument("--tracks", metavar="FILE", help="rspu.tracks/1 JSON lines (rspu replay)")
    p.add_argument("--masks", metavar="DIR", help="predicted masks bin%%06d.png (1-based, 0/255)")
    p.add_argument("--plot", metavar="PNG", help="write a figure (trajectories, error by range; PNG, PDF, SVG, ... by "
                        "the extension)")
    p.add_argument("--json", metavar="FILE", help="write every number as JSON")
    p.add_argument("--site", metavar="TOML", help="camera config for the pole foot "
                   "(default DIR/site.toml; without one the ENU origin is used)")
    p.add_argument("--range", type=float, default=60.0, dest="range_m", metavar="M",
                   help="score GT vehicles within this ground distance of the pole foot "
                        "(default 60, as the thesis); farther ones are don't-care")
    p.add_argument("--gate", type=float, default=3.0, dest="gate_m", metavar="M",
                   help="largest GT-track distance that can be a match (default 3)")
    p.add_argument("--min-visible-px", type=float, default=30.0, metavar="N",
                   help="score only GT vehicles with at least N visible pixels after occlusion "
                        "(default 30): a car hidden behind a bus, or a sliver at the image edge, "
                        "cannot be detected from the image; it is don't-care (finding it is no "
                        "TP, missing it is no FN, a track on it is no FP)")
    p.add_argument("--stopped-s", type=float, default=10.0, metavar="S",
                   help="a GT vehicle stopped for at least S seconds counts as stopped (default 10)")
    p.add_argument("--moving-mps", type=float, default=1.0, metavar="V",
                   help="a GT vehicle at least this fast counts as moving (default 1.0)")
    p.add_argument("--first-seq", type=int, default=0, metavar="N",
                   help="score tracking from 0-based frame N on (e.g. skip background warm-up)")
    p.add_argument("--steady-from", type=float, default=60.0, metavar="S",
                   help="also score the steady state, from S seconds of the clip on (default "
                        "60; 0 = off), and print it next to the whole clip")
    p.add_argument("--dark-luma", type=float, default=50.0, metavar="L",
                   help="difficulty class 'dark': paint luma below L (default 50)")
    p.add_argument("--long-shadow-m", type=float, default=5.0, metavar="M",
                   help="difficulty class 'long shadow': cast shadow longer than M (default 5)")
    p.add_argument("--analytics", action="store_true",
                   help="also score presence calls, queues and turning-movement counts against "
                        "the same engine fed the true footprints (site.toml's [[approaches]] and "
                        "[[zones]], or the simulator's roads from scene.json)")
    p.add_argument("--bin-s", type=int, default=0, metavar="S",
                   help="--analytics: count bin (default: [analytics] bin_s; a short clip "
                        "wants e.g. 60)")
    p.add_argument("--far-m", type=float, default=40.0, metavar="M",
                   help="difficulty class 'far': farther than M from the pole foot (default 40)")


def main(args: argparse.Namespace) -> int:
    formats = None
    if args.plot:  # check before the (long) scoring, not after it
        try:
            import matplotlib  # noqa: F401
            from matplotlib.figure import Figure
        except ImportError:
            print("rspu eval: --plot needs matplotlib, which is an optional extra: "
                  "pip install 'rspu[eval]' (or pip install matplotlib)", file=sys.stderr)
            return 2
        formats = tuple(f".{k}" for k in Figure().canvas.get_supported_filetypes())
    (OutputPlan().read(args.gt, "--gt").read(args.tracks, "--tracks").read(args.masks, "--masks")
     .read(args.site, "--site").write(getattr(args, "json", None), "--json")
     .write(args.plot, "--plot", formats=formats).check())
    try:
        res, paths = run_eval(args)
    except EvalError as e:
        print(f"rspu eval: {e}", file=sys.stderr)
        return 2
    print(format_report(res))
    ws = format_whole_steady(res)
    if ws:
        print("\n" + ws)
    if "analytics" in res:
        from ..eval.analytics import format_analytics

        print("\n" + format_analytics(res["analytics"]))
    if args.json:
        write_text_atomic(args.json, json.dumps(public_result(res), indent=2) + "\n")
    if args.plot:
        from ..eval.plot import plot

        plot(res, Path(args.gt), args.plot, paths)
    return 0


# option -> (attribute, lower bound, bound excluded, upper bound): a gate of -1 is squared into
# a valid one, a range of 0 scores nothing, a range of 1e9 made 10^8 error-by-range rows (17 s
# and 781 MB at 1e7): each bound is what the number can mean
PARAM_BOUNDS = {"--range": ("range_m", 0.0, True, 1000.0),  # as roi.max_range_m
                "--gate": ("gate_m", 0.0, True, 50.0),  # farther is not the same vehicle
                "--min-visible-px": ("min_visible_px", 0.0, False, 1e8),  # pixels of a frame
                "--stopped-s": ("stopped_s", 0.0, True, 86_400.0),
                "--moving-mps": ("moving_mps", 0.0, False, 100.0),  # 360 km/h
                "--first-seq": ("first_seq", 0, False, 1e12),
                "--steady-from": ("steady_from", 0.0, False, 86_400.0),
                "--dark-luma": ("dark_luma", 0.0, False, 255.0),  # luma is 0-255
                "--long-shadow-m": ("long_shadow_m", 0.0, False, 1000.0),
                "--far-m": ("far_m", 0.0, True, 1000.0)}


def check_params(args: argparse.Namespace) -> None:
    """EvalError naming the first option whose value no score can use."""
    for opt, (attr, lo, strict, hi) in PARAM_BOUNDS.items():
        v = getattr(args, attr, None)
        if v is None:
            continue
        if not math.isfinite(v) or (v <= lo if strict else v < lo) or v > hi:
            raise EvalError(f"{opt} {v:g}: must be {'>' if strict else '>='} {lo:g} and <= "
                            f"{hi:g} (finite)")


def run_eval(args: argparse.Namespace) -> tuple[dict, TrackPaths | None]:
    """The scores (as written with --json) and, when tracks were scored, where they went."""
    check_params(args)
    gt_dir = Path(args.gt)
    if not gt_dir.is_dir():
        raise EvalError(f"--gt {gt_dir}: not a directory")
    if not args.tracks and not args.masks:
        raise EvalError("nothing to score: give --tracks and/or --masks")
    res: dict = {"gt_dir": str(gt_dir)}
    paths = None
    if args.tracks:
        gt_file = gt_dir / "gt.jsonl"
        if not gt_file.exists():
            raise EvalError(f"--tracks needs {gt_file}, which does not exist")
        if not Path(args.tracks).exists():
            raise EvalError(f"--tracks {args.tracks}: no such file")
        site = Path(args.site) if args.site else gt_dir / "site.toml"
        if site.exists():
            pf = pole_foot_from_site(site)
        elif args.site:
            raise EvalError(f"--site {site}: no such file")
        else:
            print(f"rspu eval: warning: no {site}; using the ENU origin as the pole foot",
                  file=sys.stderr)
            pf = (0.0, 0.0)
        params = EvalParams(range_m=args.range_m, gate_m=args.gate_m,
                            min_visible_px=args.min_visible_px, stopped_s=args.stopped_s,
                            moving_mps=args.moving_mps, pole_foot=pf, first_seq=args.first_seq,
                            dark_luma=getattr(args, "dark_luma", 50.0),
                            long_shadow_m=getattr(args, "long_shadow_m", 5.0),
                            far_m=getattr(args, "far_m", 40.0))
        fps = None
        if site.exists():
            fps = float(config.load(site).source.fps)
        notes: list[str] = []
        site_id = config.load(site).site.id if site.exists() else ""
        gt = load_gt(gt_file, notes)
        hyp = load_tracks(args.tracks, notes, site=site_id)
        note = scored_overlap(gt, hyp, gt_file, args.tracks, args.first_seq)
        for n in notes + ([note] if note else []):  # said before the numbers, not under them
            print(f"rspu eval: warning: {n}", file=sys.stderr)
        if notes:
            res["notes"] = notes
        ws = evaluate_whole_and_steady(gt, hyp, params, getattr(args, "steady_from", 0.0), fps)
        if args.plot:
            paths = scored_paths(gt, hyp, params)
        res["tracking"] = ws["whole"]
        if note:
            res["tracking"]["scored_note"] = note
        if ws["steady_from_s"] > 0:
            res["steady"] = {"from_s": ws["steady_from_s"], "first_seq": ws["steady_first_seq"],
                             "tracking": ws["steady"]}
    if getattr(args, "analytics", False):
        if not args.tracks:
            raise EvalError("--analytics needs --tracks")
        from ..eval.analytics import evaluate, read_batches, read_gt_objects, site_with_layout

        if not site.exists():
            raise EvalError(f"--analytics needs the site config ({site}): its camera and zones")
        b = getattr(args, "bin_s", 0)
        if b and (b < 1 or 3600 % b):
            raise EvalError(f"--bin-s {b}: must divide an hour (e.g. 60, 300, 900)")
        acfg, where = site_with_layout(site, gt_dir, b or None)
        res["analytics"] = evaluate(acfg, read_gt_objects(gt_file), read_batches(args.tracks),
                                    fps or 10.0, args.first_seq)
        res["analytics"]["layout_from"] = where
    if args.masks:
        if not Path(args.masks).is_dir():
            raise EvalError(f"--masks {args.masks}: not a directory")
        if not (gt_dir / "groundtruth").is_dir():
            raise EvalError(f"--masks needs {gt_dir / 'groundtruth'}, which does not exist")
        res["pixels"] = pixel_metrics(gt_dir, args.masks)
        st = res.get("steady")
        if st and st.get("first_seq") is not None:
            res["steady"]["pixels"] = pixel_metrics(
                gt_dir, args.masks, (st["first_seq"] + 1, res["pixels"]["last"]))
    return res, paths


def public_result(res: dict) -> dict:
    """The result as written with --json: with the whole-clip and steady-state summary rows."""
    out = dict(res)
    st = out.get("steady")
    if st:
        out["summary"] = {"whole": summary_row(out.get("tracking"), out.get("pixels")),
                          "steady": summary_row(st.get("tracking"), st.get("pixels"))
                          if st.get("first_seq") is not None else None}
    return out
