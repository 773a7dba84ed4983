"""``rspu train --evaluate MODEL.onnx[,...]``: the detector-alone tables (no PyTorch needed).

Renders (or reuses) the validation sites with their per-vehicle pixels and empty roads, and
the held-out-look sites (``--val-looks``, ``--val-looks-sites``), runs each model through
OpenCV as the unit does, and prints one markdown table per site set: recall / precision within
1 m and 3 m, matched error, the signed radial bias, recall per 10 m band and per class; with
``--oracles`` also the rows with one head replaced by the truth; ``--eval-threshold`` scores
at another threshold than the model's own.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from . import data, evaluate, samples
from .config import TrainConfig


def site_sets(cfg: TrainConfig) -> dict[str, list[Path]]:
    from ..sim.cache import cache_root

    real = cfg.real_data or (str(Path(cfg.drone).parent) if cfg.drone else "")
    if real:
        data.set_real_data(real)
    root = (Path(cfg.cache) if cfg.cache else cache_root() / "train") / data.renderer_tag(bool(real))
    root.mkdir(parents=True, exist_ok=True)
    sets = {"validation sites " + ",".join(map(str, cfg.val_sites)): data.render_sites(
        root, cfg.val_sites, cfg.val_frames, 9.0, cfg.workers, allow_reserved=True,
        label="render validation", masks=True, background=True)}
    if cfg.val_looks and cfg.val_looks_sites:
        name = f"held-out look '{cfg.val_looks}' sites " + ",".join(map(str, cfg.val_looks_sites))
        sets[name] = data.render_sites(root, cfg.val_looks_sites, cfg.val_frames, 9.0,
                                       cfg.workers, allow_reserved=True,
                                       label=f"render {cfg.val_looks}-look validation",
                                       masks=True, background=True, looks=cfg.val_looks)
    return sets


def run(cfg: TrainConfig, models: list[str], oracles: bool, out_json: str = "",
        threshold: float = 0.0) -> int:
    from ..detector.model import load_spec

    specs = [load_spec(m) for m in models]
    results: dict = {}
    for set_name, dirs in site_sets(cfg).items():
        frames = samples.load_sim_frames(dirs, cfg.grid, cfg.cell_m, v2=True)
        print(f"\n### {set_name} ({len(frames)} frames)\n\n{evaluate.HEADER}")
        results[set_name] = {}
        for spec in specs:
            if spec.size != cfg.grid or abs(spec.cell_m - cfg.cell_m) > 1e-9:
                print(f"rspu train: {spec.path}: grid {spec.size} x {spec.cell_m} m, the "
                      f"evaluation's is {cfg.grid} x {cfg.cell_m} m", file=sys.stderr)
                return 2
            inf = evaluate.onnx_infer(spec.path)
            rows = [("", "none", True, True)]
            if spec.n_out > 11:
                rows += [(" peak decode", "none", False, True)]
            if spec.in_ch > 6:
                rows += [(" no background", "none", True, False)]
            if oracles:
                rows += [(" oracle peaks", "peaks", True, True),
                         (" oracle offsets", "offsets", True, True),
                         (" oracle peaks+offsets", "peaks+offsets", False, True)]
                if spec.n_out > 11:
                    rows += [(" oracle votes", "votes", True, True),
                             (" oracle peaks+votes", "peaks+votes", True, True)]
            for suffix, orc, votes, bg in rows:
                name = f"{spec.path.parent.name}/{spec.path.name}{suffix}"
                thr = threshold or spec.threshold
                r = evaluate.score(inf, frames, cfg.grid, cfg.cell_m, spec.in_ch,
                                   threshold=thr, oracle=orc, use_votes=votes, background=bg)
                results[set_name][name] = r
                print(evaluate.row(name + f" @{thr:g}", r), flush=True)
    if out_json:
        Path(out_json).write_text(json.dumps(results, indent=1) + "\n")
    return 0
