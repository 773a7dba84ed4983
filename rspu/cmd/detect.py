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
    p.add_argument("--labels", metavar="DIR",
                   help="top-down: YOLO label files <image stem>.txt: score the detections")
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
    if args.labels and args.top_down is None:
        print("rspu detect: --labels scores top-down photos (needs --top-down)", file=sys.stderr)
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
