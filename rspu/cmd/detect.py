"""``rspu detect``: the footprint detector on single images, one JSON line per image.

``rspu detect IMAGE... --top-down M_PER_PX`` takes straight-down photos at a known scale (a drone
photo); ``rspu detect FRAME... --config site.toml`` fisheye frames of a calibrated site (their
vehicles also get ``east_m``/``north_m``). Per image:
``{"image": NAME, "vehicles": [{"u", "v", "length_m", "width_m", "yaw_deg", "class", "score"}]}``
with u, v the footprint centre in that image's pixels and yaw the long axis clockwise from the
image's up direction (top-down) or from north (fisheye). ``--draw DIR`` writes annotated images;
``--labels DIR`` (YOLO ``cls cx cy w h`` files named like the images) scores top-down photos:
a match is a centre within ``--match-m`` (1.0 m); recall and precision per image group
(the name's prefix before ``_``) and for the group ranges of ``--report``.

``--labels FILE.json`` with ``--config`` scores real fisheye frames against hand-made footprint
labels (``rspu.fisheye-labels/1``, e.g. tests/data/msight-state-ellsworth-dev/nw.json): recall
and precision within 1 m and 3 m on the road (through the config), per 15 m band from the
pole, and in the image (centre within ``--match-px``, or inside the labelled footprint), which
no calibration error can hide. ``--method learned`` (the default of a config saying so) runs
the detector on the labelled frames; ``--method contour`` runs every input frame through the
core in order and scores the tracks it reports on the labelled frames (pass the whole frame
folder: the background needs the history); ``--tracks FILE`` scores an ``rspu replay`` of the
same folder instead.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from ..io.argtypes import bounded


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("images", nargs="+", help="image files, or folders of them")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--top-down", type=float, metavar="M_PER_PX",
                   help="the images look straight down at this many metres per pixel (at most "
                        "4 model cells a pixel: <= 1.5 with the shipped model)")
    g.add_argument("--config", help="the site config of the fisheye camera the frames come from")
    p.add_argument("--model", default="", help="ONNX model (default: [detection.learned] model "
                                               "of --config, or the shipped one)")
    p.add_argument("--threshold", type=bounded(float, 0.0, 1.0), default=0.0,
                   help="smallest score reported, 0-1 (default: [detection.learned] "
                        "score_threshold of --config, else the model's own; a single image has "
                        "no tracks, so the keep threshold does not apply)")
    p.add_argument("--out", help="write the JSON lines here instead of stdout (replaced at the "
                                 "end: a failed run leaves an earlier file as it was)")
    p.add_argument("--draw", metavar="DIR",
                   help="write annotated images into DIR as <image stem>.png (all at the end, "
                        "or none if the run fails)")
    p.add_argument("--labels", metavar="DIR|FILE",
                   help="top-down: a folder of YOLO label files <image stem>.txt; fisheye "
                        "(--config): an rspu.fisheye-labels/1 JSON file: score the detections")
    p.add_argument("--method", choices=("learned", "contour"),
                   help="fisheye --labels: the detection path (default: the config's "
                        "[detection] method); contour runs the whole sequence through the core")
    p.add_argument("--sequence", action="store_true",
                   help="fisheye --labels, learned: run the detector on every input frame in "
                        "order (a model with a background estimate sees the history), score the "
                        "labelled ones")
    p.add_argument("--score", choices=("tracks", "detections"), default="tracks",
                   help="fisheye --labels, --method contour: score the tracks the core reports "
                        "(default) or the footprints its detector gave the tracker")
    p.add_argument("--tracks", metavar="FILE",
                   help="fisheye --labels: score this rspu replay output of the same frames "
                        "instead of running a detector")
    p.add_argument("--match-px", type=float, default=10.0,
                   help="fisheye --labels: the image match distance (px, default 10)")
    p.add_argument("--uncertain", choices=("score", "ignore"), default="score",
                   help="fisheye --labels: labels flagged uncertain are scored (default) or "
                        "don't-care")
    p.add_argument("--label-centre", choices=("corners", "near-edge"), default="corners",
                   help="fisheye --labels: a label's centre is its four corners' (default), or "
                        "placed from its visible near edge and the class's width through the "
                        "config (the hidden far side of a label tends to carry the body's lean)")
    p.add_argument("--skip-first", type=int, default=0, metavar="N",
                   help="fisheye --labels: leave out labelled frames among the first N input "
                        "frames (a background model has no history there; the sequence still "
                        "runs through them)")
    p.add_argument("--json", metavar="FILE", help="fisheye --labels: every number as JSON")
    p.add_argument("--match-m", type=bounded(float, 0.0, 50.0, strict=True), default=1.0, help="--labels: match distance (m)")
    p.add_argument("--report", default="0-4,5-9",
                   help="--labels: group ranges to sum up (default 0-4,5-9)")


IMAGE_EXT = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}


def _images(items: list[str]) -> list[Path]:
    out = []
    for it in items:
        p = Path(it)
        if p.is_dir():
            out += sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_EXT)
        else:
            out.append(p)
    return out


def _unreadable(p: Path) -> str:
    """Why ``p`` is no image to read ("" if it looks like one): checked for every input before
    the first is processed, so a bad file in a folder fails the run before it starts."""
    if not p.exists():
        return "no such image"
    if not p.is_file():
        return "not a file"
    try:
        with open(p, "rb") as f:
            head = f.read(16)
    except OSError as e:
        return f"cannot read it ({e.strerror or e})"
    if not head:
        return "an empty file, not an image"
    if not cv2.haveImageReader(str(p)):
        return "not an image OpenCV can read"
    return ""


def _plan(args: argparse.Namespace, paths: list[Path], model: str) -> dict[Path, Path]:
    """Check every output before the first image (rspu.io.outputs): the images, the config, the
    model and the labels are inputs; ``--out`` and each drawing are outputs. Returns input ->
    drawing."""
    from ..detector.model import resolve
    from ..io.outputs import OutputError, OutputPlan

    plan = OutputPlan()
    for it in args.images:
        plan.read(it, "IMAGE")
    m = resolve(model or None)
    plan.read(args.config, "--config").read(str(m), "--model").read(str(m.with_suffix(".json")),
                                                                   "--model")
    plan.read(args.labels, "--labels")
    plan.write(args.out, "--out")
    drawings: dict[Path, Path] = {}
    if args.draw:
        d = Path(args.draw)
        for p in paths:
            if p.resolve().parent == d.resolve():
                raise OutputError("--draw", args.draw, f"is the folder of the input {p}: outputs "
                                  "never go among the inputs; choose another folder")
        plan.write(d, "--draw", kind="dir")
        owner: dict[Path, Path] = {}
        for p in paths:
            q = d / f"{p.stem}.png"
            o = owner.setdefault(q, p)
            if o.resolve() != p.resolve():
                raise OutputError("--draw", q, f"would be the drawing of both {o} and {p} (a "
                                  "drawing is named after its image): draw them in separate "
                                  "runs or rename one")
            drawings[p] = q
            if d.is_dir():
                plan.write(q, f"--draw (drawing of {p})", image=True)
    plan.check()
    return drawings


def main(args: argparse.Namespace) -> int:
    from .. import config as config_mod
    from ..detector.load import load_model
    from ..detector.thresholds import thresholds
    from ..detector.topdown import grid_problem, scale_problem
    from ..io.atomic import AtomicFile, AtomicFiles

    paths = _images(args.images)
    if not paths:
        print(f"rspu detect: no images ({', '.join(sorted(IMAGE_EXT))}) in "
              f"{' '.join(args.images)}", file=sys.stderr)
        return 2
    for p in paths:
        why = _unreadable(p)
        if why:
            more = f" (one of {len(paths)} images; nothing was processed)" if len(paths) > 1 else ""
            print(f"rspu detect: {p}: {why}{more}", file=sys.stderr)
            return 2
    if args.top_down is not None and not (args.top_down > 0 and math.isfinite(args.top_down)):
        print("rspu detect: --top-down: metres per pixel must be > 0", file=sys.stderr)
        return 2
    if args.labels and args.config and Path(args.labels).is_file():
        return _score_fisheye(args, paths)
    if args.labels and args.top_down is None:
        print("rspu detect: --labels with --config is a label file (rspu.fisheye-labels/1 "
              f"JSON); {args.labels} is not a file", file=sys.stderr)
        return 2
    if args.method or args.tracks or args.json or args.sequence:
        print("rspu detect: --method, --sequence, --tracks and --json go with fisheye --labels "
              "FILE", file=sys.stderr)
        return 2
    if args.labels and not Path(args.labels).is_dir():
        print(f"rspu detect: --labels {args.labels}: not a folder", file=sys.stderr)
        return 2
    cfg = config_mod.load(args.config, site=False) if args.config else config_mod.Config()
    patch = {k: v for k, v in (("model", args.model), ("score_threshold", args.threshold)) if v}
    if patch:  # the options stand for these keys (checked the same way)
        cfg = config_mod.with_overrides(cfg, {"detection": {"learned": patch}})
    lc = cfg.detection.learned
    drawings = _plan(args, paths, lc.model)
    model = load_model(lc)
    spec = model.spec
    if args.top_down is not None:
        why = scale_problem(args.top_down, spec.cell_m)
        if why:
            print(f"rspu detect: --top-down {args.top_down:g}: {why}", file=sys.stderr)
            return 2
    if args.draw:
        Path(args.draw).mkdir(parents=True, exist_ok=True)
    thr = thresholds(spec.threshold, lc.score_threshold, tracking=False).report
    out = AtomicFile(args.out) if args.out else None
    drawn = AtomicFiles()
    counts: dict[str, list[int]] = {}

    def emit(line: dict) -> None:
        text = json.dumps(line) + "\n"
        if out is not None:
            out.write(text.encode())
        else:
            sys.stdout.write(text)

    def draw(p: Path, vis: np.ndarray) -> None:
        ok, buf = cv2.imencode(".png", vis)
        if not ok:
            raise OSError(f"could not encode the drawing of {p}")
        drawn.add(drawings[p], buf.tobytes())

    try:
        if args.config:
            from ..geometry.camera import FisheyeCamera
            from ..pipeline.registry import learned_net

            det = learned_net(cfg, FisheyeCamera.from_config(cfg.camera), tracking=False)
            for p in paths:
                img = _read(p)
                if img is None:
                    return 2
                if img.shape[:2] != (cfg.camera.height, cfg.camera.width):
                    print(f"rspu detect: {p}: {img.shape[1]}x{img.shape[0]}, the camera of "
                          f"{args.config} is {cfg.camera.width}x{cfg.camera.height} (nothing "
                          "was written)", file=sys.stderr)
                    return 2
                dets = det.detect(img)
                uv = det.cam.world_to_pixel(np.array([[d.x, d.y, 0.0] for d in dets])) \
                    if dets else np.zeros((0, 2))
                veh = [{"u": round(float(uv[i, 0]), 1), "v": round(float(uv[i, 1]), 1),
                        "east_m": round(d.x, 2), "north_m": round(d.y, 2),
                        "length_m": round(d.length, 2), "width_m": round(d.width, 2),
                        "yaw_deg": round(float(d.yaw_deg or 0.0), 1), "class": d.cls,
                        "score": round(d.score, 3)} for i, d in enumerate(dets)]
                emit({"image": p.name, "vehicles": veh})
                if args.draw:
                    from ..detector.draw import draw_fisheye

                    draw(p, draw_fisheye(img, det.cam, dets))
        else:
            from ..detector.topdown import detect_photo, match_photo, read_yolo

            for p in paths:
                img = _read(p)
                if img is None:
                    return 2
                why = grid_problem(img.shape[1], img.shape[0], args.top_down, spec.cell_m)
                if why:
                    print(f"rspu detect: {p}: {why} (nothing was written)", file=sys.stderr)
                    return 2
                vs = detect_photo(model.backend.infer, img, args.top_down, spec.cell_m, spec.size, thr)
                veh = [{"u": round(v.u, 1), "v": round(v.v, 1), "length_m": round(v.length_m, 2),
                        "width_m": round(v.width_m, 2), "yaw_deg": round(v.yaw_deg, 1),
                        "class": v.cls, "score": round(v.score, 3)} for v in vs]
                emit({"image": p.name, "vehicles": veh})
                lab = None
                if args.labels:
                    h, w = img.shape[:2]
                    lab = read_yolo(Path(args.labels) / f"{p.stem}.txt", w, h)
                    tp, fp, fn = match_photo(vs, lab, w, h, args.top_down, args.match_m)
                    c = counts.setdefault(p.stem.split("_")[0], [0, 0, 0, 0])
                    c[0] += tp
                    c[1] += fp
                    c[2] += fn
                    c[3] += 1
                if args.draw:
                    from ..detector.draw import draw_top_down

                    draw(p, draw_top_down(img, vs, args.top_down, lab))
        if out is not None:
            out.commit()
        drawn.commit()
    finally:
        if out is not None:
            out.discard()
        drawn.discard()
    if args.labels:
        rep = sys.stdout if args.out else sys.stderr
        rep.write(score_table(counts, args.report, args.match_m) + "\n")
    return 0


def _score_fisheye(args: argparse.Namespace, paths: list[Path]) -> int:
    """Score a detection path on real fisheye frames against hand-made footprint labels."""
    from .. import config as config_mod
    from ..eval.fisheye_labels import load_labels
    from ..eval.fisheye_run import (draw_match, labelled_paths, score_learned, score_sequence,
                                    score_tracks_file)
    from ..eval.footprint_score import Criterion, FootprintScore, format_score
    from ..eval.inputs import EvalError
    from ..geometry.camera import FisheyeCamera
    from ..io.atomic import AtomicFiles
    from ..io.images import write_text_atomic
    from ..io.outputs import OutputPlan
    from ..io.progress import Progress

    cfg = config_mod.load(args.config, site=False)
    patch = {k: v for k, v in (("model", args.model), ("score_threshold", args.threshold)) if v}
    if patch:  # the options stand for these keys (checked the same way)
        cfg = config_mod.with_overrides(cfg, {"detection": {"learned": patch}})
    plan = OutputPlan()
    for it in args.images:
        plan.read(it, "IMAGE")
    plan.read(args.config, "--config").read(args.labels, "--labels").read(args.tracks, "--tracks")
    plan.write(args.json, "--json")
    if args.draw:
        plan.write(args.draw, "--draw", kind="dir")
    plan.check()
    drawn = AtomicFiles()
    try:
        labels = load_labels(args.labels)
        if labels.image_size != [cfg.camera.width, cfg.camera.height]:
            raise EvalError(f"{args.labels}: labels of {labels.image_size[0]}x"
                            f"{labels.image_size[1]} images, the camera of {args.config} is "
                            f"{cfg.camera.width}x{cfg.camera.height}")
        if args.skip_first > 0:
            early = {p.name for p in paths[:args.skip_first]}
            labels.frames = [fr for fr in labels.frames if fr.image not in early]
            if not labels.frames:
                raise EvalError(f"--skip-first {args.skip_first}: no labelled frame is left")
        cam = FisheyeCamera.from_config(cfg.camera)
        crit = [Criterion("1 m", "m", 1.0), Criterion("3 m", "m", 3.0),
                Criterion(f"{args.match_px:g} px", "px", args.match_px),
                Criterion("in footprint", "in", 0.0)]
        score = FootprintScore(cam, crit, uncertain_dont_care=args.uncertain == "ignore",
                               centre=args.label_centre)
        images = labelled_paths(paths, labels, args.labels)
        method = args.method or cfg.detection.method
        what = f"tracks of {args.tracks}" if args.tracks else (
            (f"learned detector over the sequence ({len(paths)} frames)" if args.sequence
             else "learned detector, per frame") if method == "learned" else
            f"{method} path: {args.score} over the whole sequence ({len(paths)} frames)")

        def write_png(p, img, fm, _dets) -> None:
            ok, buf = cv2.imencode(".png", draw_match(img, cam, fm, labels, title=labels.camera))
            if not ok:
                raise OSError(f"could not encode the drawing of {p}")
            drawn.add(Path(args.draw) / f"{labels.camera}_{p.stem}.png", buf.tobytes())

        draw = write_png if args.draw else None
        if args.draw:
            Path(args.draw).mkdir(parents=True, exist_ok=True)
        if args.tracks:
            score_tracks_file(cam, args.tracks, paths, labels, score, draw)
        elif method == "learned":
            from ..pipeline.registry import learned_net

            det = learned_net(cfg, cam, tracking=False)
            bg = getattr(args, "background", None)  # a model that reads the site's empty road
            if bg and hasattr(det, "seed_background"):
                bgi = _read(Path(bg))
                if bgi is None:
                    return 2
                det.seed_background(bgi)
            if args.sequence:
                prog = Progress(len(paths), "sequence")
                score_learned(cam, det, images, labels, score, draw, every=paths,
                              progress=lambda: prog.update(1))
                prog.close()
            else:
                score_learned(cam, det, images, labels, score, draw)
        else:
            prog = Progress(len(paths), "sequence")
            score_sequence(config_mod.with_overrides(cfg, {"detection": {"method": method}}),
                           paths, labels, score, draw, progress=lambda: prog.update(1),
                           what=args.score)
            prog.close()
        drawn.commit()
    except EvalError as e:
        print(f"rspu detect: {e}", file=sys.stderr)
        return 2
    finally:
        drawn.discard()
    res = score.result()
    res.update({"labels": str(args.labels), "config": str(args.config), "method": what,
                "uncertain": args.uncertain, "label_centre": args.label_centre,
                "skip_first": args.skip_first, "images": [fr.image for fr in labels.frames]})
    table = format_score(res, f"{labels.camera}: {what}; labels {args.labels}; "
                              f"config {args.config}")
    print(table)
    if args.json:
        write_text_atomic(args.json, json.dumps(res, indent=1) + "\n")
    return 0


def _read(p: Path) -> np.ndarray | None:
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        print(f"rspu detect: {p}: not an image OpenCV can read (nothing was written)",
              file=sys.stderr)
    return img


def _ranges(spec: str) -> list[tuple[str, set[str]]]:
    out = []
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            a, b = part.split("-", 1)
            out.append((part, {str(k) for k in range(int(a), int(b) + 1)}))
        else:
            out.append((part, {part}))
    return out


def score_table(counts: dict[str, list[int]], report: str, match_m: float) -> str:
    """Recall/precision per group and per range of groups."""
    def row(name: str, c: list[int]) -> str:
        tp, fp, fn, n = c
        r = tp / (tp + fn) if tp + fn else float("nan")
        pr = tp / (tp + fp) if tp + fp else float("nan")
        return f"{name:<10} {n:6d} {tp + fn:6d} {tp:6d} {fp:6d} {fn:6d} {r:7.3f} {pr:7.3f}"

    lines = [f"top-down scoring (match: centre within {match_m:g} m; a car cut by the border: "
             "against our box clipped to the image)",
             f"{'group':<10} {'images':>6} {'cars':>6} {'tp':>6} {'fp':>6} {'fn':>6} "
             f"{'recall':>7} {'precis':>7}"]
    key = lambda g: (0, int(g)) if g.isdigit() else (1, g)  # noqa: E731
    for g in sorted(counts, key=key):
        lines.append(row(g, counts[g]))
    for name, gs in _ranges(report):
        tot = [0, 0, 0, 0]
        for g, c in counts.items():
            if g in gs:
                tot = [a + b for a, b in zip(tot, c)]
        if tot[3]:
            lines.append(row(f"groups {name}", tot))
    return "\n".join(lines)
