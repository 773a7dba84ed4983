"""``rspu train``: render training data with the simulator and train the footprint network.

Needs the optional extra ``[train]`` (PyTorch, onnx); running the unit never does. Every
option of :class:`rspu.train.config.TrainConfig` is a flag (``--sites 64``, ``--widths
16,32,48,96``, ``--drone DIR``, ...). Deterministic from ``--seed``; run again with the same
flags to resume after the last finished epoch.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict, fields
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    from dataclasses import MISSING

    from ..train.config import EMPTY, HELP, TrainConfig

    d = TrainConfig()
    defaults = asdict(d)
    p.add_argument("--out", default=d.out, help=HELP["out"])
    p.add_argument("--install", action="store_true",
                   help="copy the exported model into the package's rspu/models/ when done")
    p.add_argument("--evaluate", default="", metavar="MODEL.onnx[,...]",
                   help="train nothing: print the detector-alone tables of these models on the "
                        "validation and held-out-look sites (no PyTorch needed)")
    p.add_argument("--oracles", action="store_true",
                   help="with --evaluate: also the rows with one head replaced by the truth")
    p.add_argument("--eval-json", default="", help="with --evaluate: write the numbers here")
    p.add_argument("--eval-threshold", type=float, default=0.0,
                   help="with --evaluate: score threshold (default: each model's own)")
    for name in _FLAGS:
        v = defaults[name]
        shown = (",".join(str(x) for x in v) if isinstance(v, list)
                 else (v if v != "" else EMPTY[name]))
        p.add_argument(f"--{name.replace('_', '-')}", dest=name, default=MISSING,
                       help=f"{HELP[name]} (default: {shown})")


_FLAGS = ("cache", "seed", "first_site", "sites", "frames_per_site", "spacing_s", "val_sites",
          "val_frames", "grid", "cell_m", "plane_m", "crop", "batch", "epochs", "samples_per_epoch",
          "lr", "weight_decay", "photo_frac", "drone", "drone_m_per_px", "drone_train_groups",
          "drone_val_groups", "real_data", "labels", "inputs", "target", "looks",
          "bg_dropout", "bg_patches", "recolour", "road_looks", "negatives", "val_looks",
          "val_looks_sites", "widths", "head", "depth", "workers",
          "loader_workers", "threads")


TORCH_INSTALL = "pip install torch==2.13.0"  # the CPU build (README, "Training the detector")


def main(args: argparse.Namespace) -> int:
    from dataclasses import MISSING

    from ..train.config import TrainConfig, problems

    kw: dict = {"out": args.out}
    types = {f.name: f for f in fields(TrainConfig)}
    for name in _FLAGS:
        v = getattr(args, name)
        if v is MISSING:
            continue
        d = TrainConfig().__getattribute__(name)
        try:
            if isinstance(d, list):
                kw[name] = [int(x) for x in str(v).split(",") if x.strip()]
            elif isinstance(d, bool):
                kw[name] = str(v).lower() in ("1", "true", "yes")
            else:
                kw[name] = type(d)(v)
        except ValueError:
            what = ("a comma list of integers" if isinstance(d, list) else
                    {"int": "an integer", "float": "a number"}.get(type(d).__name__, "value"))
            print(f"rspu train: --{name.replace('_', '-')}: not {what}: {v!r}",
                  file=sys.stderr)
            return 2
    assert set(kw) <= set(types)
    cfg = TrainConfig(**kw)
    bad = problems(cfg)  # before PyTorch: a wrong flag is named on any machine, at once
    if bad:
        for line in bad:
            print(f"rspu train: {line}", file=sys.stderr)
        return 2
    if cfg.drone and not (Path(cfg.drone) / "images").is_dir():
        print(f"rspu train: --drone {cfg.drone}: no images/ folder there", file=sys.stderr)
        return 2
    if args.evaluate:
        return _evaluate(cfg, args)
    if cfg.real_data and not Path(cfg.real_data).is_dir():
        print(f"rspu train: --real-data {cfg.real_data}: not a folder", file=sys.stderr)
        return 2
    from ..io.outputs import OutputPlan

    (OutputPlan().read(cfg.drone or None, "--drone").read(cfg.real_data or None, "--real-data")
     .write(cfg.out, "--out", kind="dir").write(cfg.cache or None, "--cache", kind="dir")
     .check())
    try:
        import torch  # noqa: F401

        from ..train.loop import train
    except ImportError as e:
        if e.name and e.name.split(".")[0] == "torch":
            print("rspu train: needs PyTorch (only training does; the unit runs the model with "
                  f"OpenCV). Install its CPU build: {TORCH_INSTALL}", file=sys.stderr)
        else:
            print(f"rspu train: needs the training extra ({e.name} missing): pip install "
                  f"'rspu[train]' (and PyTorch's CPU build: {TORCH_INSTALL})", file=sys.stderr)
        return 2
    try:
        onnx = train(cfg)
    except ValueError as e:
        print(f"rspu train: {e}", file=sys.stderr)
        return 2
    print(f"train: wrote {onnx} and {onnx.with_suffix('.json')}; card {Path(cfg.out) / 'model_card.md'}")
    if args.install:
        import shutil

        from ..detector.model import MODELS_DIR

        for src in (onnx, onnx.with_suffix(".json"), Path(cfg.out) / "model_card.md"):
            shutil.copyfile(src, MODELS_DIR / src.name)
        print(f"train: installed into {MODELS_DIR}")
    return 0


def _evaluate(cfg, args: argparse.Namespace) -> int:
    """``--evaluate``: the detector-alone tables (rspu.train.report), no PyTorch."""
    from ..config import ConfigError
    from ..train import report

    if not 0.0 <= args.eval_threshold < 1.0:
        print("rspu train: --eval-threshold: must be 0-1 (0 = each model's own)", file=sys.stderr)
        return 2
    try:
        return report.run(cfg, [m for m in args.evaluate.split(",") if m], args.oracles,
                          args.eval_json, args.eval_threshold)
    except (ValueError, ConfigError) as e:
        print(f"rspu train: {e}", file=sys.stderr)
        return 2
