"""``rspu bench``: detection methods side by side (the background models and the learned
detector, ``--methods``) through the same pipeline on the same frames.

Speed claims are ratios within one run: every method sees the same decoded frames in memory, in
the same process, one after the other, and the table shows accuracy (CLEAR-MOT in metres,
position error, stopped/moving recall, pixel F-measure) next to per-stage medians and p95.
A second table puts the whole clip next to the steady state (from 60 s; clips are 120 s by
default for that) with the recall by class of difficulty (rspu.eval.tracking). ``--oracle gt-masks``
adds a run with the ground-truth vehicle masks in place of the background model (and
``gt-footprints`` with the true footprints in place of detection too): the ceiling of each part.
``--suite unseen --n 3`` renders random sites (seeds 101..) nobody tuned on and prints one table
(rspu.eval.measure).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from .. import config as config_mod
from ..config import BackgroundConfig, Config
from ..eval import measure
from ..eval.report import format_summary
from ..eval.variants import VARIANTS
from ..io.frames import decode_all
from ..io.images import write_text_atomic
from ..io.progress import Progress
from ..pipeline.offline import process_frames
from ..pipeline import Pipeline
from ..sim import cache
from ..detector.stage import PARTS
from ..vision.background import make_background
from ..io.argtypes import bounded, clip_seconds, non_negative, non_negative_int

STAGES = ("decode", "background", "detection", "interpret", "tracking", "geo", "learn",
          "encode")

def _presets() -> list[str]:
    from ..sim.presets import CHOICES

    return list(CHOICES)


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--scene", help="a scene folder written by `rspu simulate`")
    g.add_argument("--preset", default="default", choices=_presets(),
                   help="simulate this preset (cached in ~/.cache/rspu or $RSPU_CACHE)")
    p.add_argument("--seconds", type=clip_seconds, default=120.0,
                   help="length of a simulated scene (default 120: the steady state is scored "
                        "from 60 s on)")
    p.add_argument("--seed", type=non_negative_int, default=1,
                   help="random seed of the simulated scene (same seed = same scene)")
    p.add_argument("--methods", default=None,
                   help=f"comma list of {', '.join(VARIANTS)} (default cascade,mog2,knn,stock; "
                        "with --suite cascade)")
    p.add_argument("--oracle", action="append", default=[], choices=measure.ORACLES,
                   help="also run an oracle: gt-masks = ground-truth vehicle masks in place of "
                        "the background model (MOTA with perfect masks); gt-footprints = true "
                        "footprints in place of detection and localisation too (the tracker's "
                        "ceiling). Repeatable")
    p.add_argument("--suite", choices=measure.SUITES,
                   help="score a set of scenes in one table instead of one scene: unseen = "
                        "random sites (seeds --first-seed..), standard = the four standard "
                        "scenes, hard = queues and dusk-low")
    p.add_argument("--n", type=bounded(int, 1, 100), default=3,
                   help="--suite unseen: how many sites (default 3)")
    p.add_argument("--first-seed", type=non_negative_int, default=101,
                   help="--suite unseen: seed of the first site (default 101)")
    p.add_argument("--steady-from", type=non_negative, default=measure.STEADY_FROM_S, metavar="S",
                   help="steady state scored from S seconds on (default 60)")
    p.add_argument("--max-frames", type=non_negative_int, default=0,
                   help="process only the first N frames (0 = all; then nothing is scored)")
    p.add_argument("--threads", type=non_negative_int, default=0,
                   help="OpenCV threads for the run (cv2.setNumThreads: remap, resize, the "
                        "network; the onnxruntime backend takes as many); default 0 = OpenCV's "
                        "own choice, one per core")
    p.add_argument("--json", metavar="FILE", help="write all numbers here")
    p.add_argument("--keep", metavar="DIR",
                   help="keep tracks and masks of each method under this folder")


def _stats(v: list[float]) -> tuple[float, float]:
    a = np.asarray(v) * 1000.0
    return (float(np.median(a)), float(np.percentile(a, 95))) if len(a) else (0.0, 0.0)


def run_variant(cfg: Config, frames: list[np.ndarray], decode_s: list[float],
                out_dir: Path, label: str) -> dict:
    """Process the frames; write tracks.jsonl and masks; return per-stage times (and, for the
    learned detector, the wall and CPU time of each part of its detection stage)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    prog = Progress(len(frames), f"bench {label}")
    pipe = Pipeline(cfg)
    clock = getattr(getattr(pipe.detector, "net", None), "clock", None)
    parts: dict[str, tuple[list[float], list[float]]] = {}

    def on_frame(_res) -> None:
        prog.update()
        if clock is not None:
            for k, (w, c) in clock.parts.items():
                pw, pc = parts.setdefault(k, ([], []))
                pw.append(w)
                pc.append(c)

    run = process_frames(pipe, enumerate(frames, 1), out_dir / "tracks.jsonl",
                         out_dir / "masks", on_frame=on_frame)
    prog.close()
    st: dict[str, list[float]] = {k: [] for k in STAGES}
    st.update(run.stages)
    st["decode"] = list(decode_s)
    t_all = run.core_s
    dec = float(np.sum(decode_s))
    r = {"stages_ms": {k: _stats(v) for k, v in st.items()},
         "fps_core": len(frames) / t_all if t_all else 0.0,
         "fps_with_decode": len(frames) / (t_all + dec) if t_all else 0.0}
    if parts:
        r["detection_parts_ms"] = parts_stats(parts)
    return r


def parts_stats(parts: dict[str, tuple[list[float], list[float]]], skip: int = 5) -> dict:
    """Per part and their total per frame: wall and CPU median / p90 (ms), the first ``skip``
    frames left out (first runs allocate)."""
    out: dict[str, dict[str, float]] = {}
    n = min(len(w) for w, _ in parts.values())
    tot_w = np.zeros(max(0, n - skip))
    tot_c = np.zeros(max(0, n - skip))
    for k in [p for p in PARTS if p in parts]:
        w = np.asarray(parts[k][0][skip:n]) * 1000.0
        c = np.asarray(parts[k][1][skip:n]) * 1000.0
        if not len(w):
            continue
        tot_w += w
        tot_c += c
        out[k] = _pstats(w, c)
    if len(tot_w):
        out["total"] = _pstats(tot_w, tot_c)
    return out


def _pstats(w: np.ndarray, c: np.ndarray) -> dict[str, float]:
    return {"wall_median": float(np.median(w)), "wall_p90": float(np.percentile(w, 90)),
            "cpu_median": float(np.median(c)), "cpu_p90": float(np.percentile(c, 90))}


def format_parts(rows: dict[str, dict], threads: int) -> str:
    """The learned detection stage by part: wall and CPU (the process's, all threads) ms."""
    out = []
    for name, r in rows.items():
        p = r.get("detection_parts_ms")
        if not p:
            continue
        la = " ".join(f"{v:.1f}" for v in os.getloadavg())
        out.append(f"{name}: detection stage by part, {threads} OpenCV thread(s), ms per frame "
                   "(CPU = the process's CPU time, all threads; wall includes waiting for a "
                   f"core on a loaded machine; load average now {la})")
        out.append(f"  {'part':<14} {'wall med':>8} {'p90':>6} {'CPU med':>8} {'p90':>6}")
        for k, v in p.items():
            out.append(f"  {k:<14} {v['wall_median']:8.2f} {v['wall_p90']:6.2f} "
                       f"{v['cpu_median']:8.2f} {v['cpu_p90']:6.2f}")
    return "\n".join(out)


def format_steady_table(rows: dict[str, dict], steady_from_s: float) -> str:
    """Whole clip next to the steady state, with the recall by difficulty class."""
    lines: list[tuple[str, dict]] = []
    for name, r in rows.items():
        s = r.get("summary")
        if not s:
            continue
        lines.append((name, s["whole"]))
        if s.get("steady"):
            lines.append((f"{name} {steady_from_s:g}s-", s["steady"]))
    if not lines:
        return ""
    return (f"whole clip and steady state (rows '{steady_from_s:g}s-': scored from "
            f"{steady_from_s:g} s on), recall by class of difficulty:\n"
            + format_summary(lines, "run") + "\n" + measure.LEGEND)


def _g(d: dict, *keys, default=float("nan")):
    for k in keys:
        if not isinstance(d, dict) or k not in d or d[k] is None:
            return default
        d = d[k]
    return d


def format_table(rows: dict[str, dict]) -> str:
    hdr = (f"{'method':<8} {'MOTA':>6} {'IDF1':>5} {'IDSW':>5} {'err':>5} {'p95':>5} {'stopR':>5} "
           f"{'movR':>5} {'pixF':>5} | " + " ".join(f"{s[:5]:>11}" for s in STAGES) + f" | {'FPS':>5} {'+dec':>5}")
    lines = [hdr, "-" * len(hdr)]
    for name, r in rows.items():
        t, px = r.get("tracking", {}), r.get("pixels", {})
        acc = (f"{_g(t, 'mota'):6.3f} {_g(t, 'idf1'):5.3f} {int(_g(t, 'idsw', default=0)):5d} "
               f"{_g(t, 'error_m', 'mean'):5.2f} {_g(t, 'error_m', 'p95'):5.2f} "
               f"{_g(t, 'stopped', 'recall'):5.3f} {_g(t, 'moving', 'recall'):5.3f} {_g(px, 'f_measure'):5.3f}")
        sm = r["stages_ms"]
        tm = " ".join(f"{sm[s][0]:5.1f}/{sm[s][1]:5.1f}" for s in STAGES)
        lines.append(f"{name:<8} {acc} | {tm} | {r['fps_core']:5.1f} {r['fps_with_decode']:5.1f}")
    lines.append("stage columns: median/p95 ms per frame; FPS = core only, +dec = including decode")
    return "\n".join(lines)


def main_suite(args: argparse.Namespace, methods: list[str]) -> int:
    sc = measure.suite_scenes(args.suite, args.n, args.seconds, args.first_seed)
    print(f"bench: suite {args.suite}: {', '.join(f'{p} seed {s}' for _, p, s, _ in sc)} "
          f"({args.seconds:g} s), runs {', '.join(methods + [f'oracle:{o}' for o in args.oracle])}")
    res = measure.run_suite(sc, methods, args.oracle, out_root=args.keep,
                            steady_from_s=args.steady_from, max_frames=args.max_frames,
                            log=lambda m: print(m, flush=True))
    print()
    for label, r in res.items():
        print(f"{label}: {r['description']}")
    print(measure.format_suite(res))
    if args.json:
        write_text_atomic(args.json, json.dumps(res, indent=1, default=float) + "\n")
    return 0


def main(args: argparse.Namespace) -> int:
    if args.threads:
        cv2.setNumThreads(args.threads)
    default = "cascade" if args.suite else "cascade,mog2,knn,stock"
    methods = [m.strip() for m in (args.methods or default).split(",") if m.strip()]
    for m in methods:
        if m not in VARIANTS:
            print(f"rspu bench: unknown method {m!r} (choose from {', '.join(VARIANTS)})")
            return 2
    from ..io.outputs import OutputPlan

    (OutputPlan().read(args.scene, "--scene").write(args.json, "--json")
     .write(args.keep, "--keep", kind="dir").check())
    if args.suite:
        return main_suite(args, methods)
    scene = Path(args.scene) if args.scene else cache.scene(args.preset, args.seconds, args.seed)
    cfg = config_mod.load(scene / "site.toml", site=False)
    frames, dec = decode_all(scene / "video.mp4", args.max_frames)
    if not frames:
        print(f"rspu bench: no frames in {scene / 'video.mp4'}")
        return 2
    print(f"bench: {len(frames)} frames of {scene} ({frames[0].shape[1]}x{frames[0].shape[0]}), "
          f"methods {', '.join(methods)}")
    keep = Path(args.keep) if args.keep else None
    tmp = tempfile.TemporaryDirectory(prefix="rspu-bench-") if keep is None else None
    root = keep or Path(tmp.name)
    rows: dict[str, dict] = {}
    try:
        for m in methods:
            out = root / m
            r = run_variant(config_mod.with_overrides(cfg, VARIANTS[m]), frames, dec, out, m)
            r.update(measure.score_run(scene, out, args.steady_from) if args.max_frames == 0 else {})
            rows[m] = r
        for o in args.oracle:  # the same pipeline with one part replaced by the ground truth
            out = root / f"oracle-{o}"
            info = measure.run_scene(scene, out, oracle=o, max_frames=args.max_frames)
            r = {"fps_core": info.fps, "oracle": o}
            r.update(measure.score_run(scene, out, args.steady_from) if args.max_frames == 0 else {})
            rows[f"oracle:{o}"] = r
        try:
            rows_bg = bench_background(frames[: min(len(frames), 150)], cfg.background)
        except Exception as e:  # the table above is the main result
            rows_bg = {"error": str(e)}
    finally:
        if tmp is not None:
            tmp.cleanup()
    print()
    print(format_table({k: v for k, v in rows.items() if "stages_ms" in v}))
    parts = format_parts(rows, cv2.getNumThreads())
    if parts:
        print("\n" + parts)
    st = format_steady_table(rows, args.steady_from)
    if st:
        print("\n" + st)
    print("\nbackground apply alone, same frames (times in ms):")
    if "error" in rows_bg:
        print(f"  (not measured: {rows_bg['error']})")
    else:
        for name, v in rows_bg.items():
            val = f"{v:8.2f}" if isinstance(v, float) else f"{v!s:>8}"
            print(f"  {name:<24} {val}")
    if args.json:
        write_text_atomic(args.json, json.dumps({"scene": str(scene), "frames": len(frames),
                                                 "methods": rows, "background": rows_bg},
                                                indent=1, default=float))
    return 0


def bench_background(frames: list[np.ndarray], cfg: BackgroundConfig | None = None,
                     warmup: int = 5) -> dict:
    """Time one stock MOG2 apply vs one cascade apply on the same frames, interleaved.

    Both models start from the median of the first frames (no bootstrap in the timed part).
    Returns median/p95 milliseconds of each and their ratio (the requirement: cascade median at
    most 1.5x MOG2 median on 960x960).
    """
    import msgspec

    if cfg is None:
        cfg = BackgroundConfig()
    frames = [np.ascontiguousarray(f) for f in frames]
    h, w = frames[0].shape[:2]
    init = np.median(np.stack(frames[: min(len(frames), 15)]), axis=0).astype(np.uint8)
    casc = make_background(msgspec.structs.replace(cfg, method="cascade"), (h, w), initial=init)
    mog = cv2.createBackgroundSubtractorMOG2(history=cfg.stock.history,
                                             varThreshold=cfg.stock.var_threshold,
                                             detectShadows=True)
    mog.apply(init, learningRate=1.0)
    tm: list[float] = []
    tc: list[float] = []
    for i, f in enumerate(frames):
        t0 = time.perf_counter()
        mog.apply(f)
        t1 = time.perf_counter()
        casc.apply(f)
        t2 = time.perf_counter()
        if i >= warmup:
            tm.append(t1 - t0)
            tc.append(t2 - t1)
    if not tm:
        raise ValueError(f"bench_background needs more than {warmup} frames")
    mm, mp = _stats(tm)
    cm, cp = _stats(tc)
    return {"frames": len(tm), "width": w, "height": h, "threads": cv2.getNumThreads(),
            "mog2_median_ms": mm, "mog2_p95_ms": mp,
            "cascade_median_ms": cm, "cascade_p95_ms": cp,
            "ratio_median": cm / mm if mm > 0 else float("inf")}
