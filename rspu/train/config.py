"""The settings of ``rspu train`` (no PyTorch needed to read them: the command's help shows them).

The defaults reproduce the shipped model: ``rspu train --drone DIR`` (DIR = the
drone-nadir-cars folder). Each field is a flag of ``rspu train`` (``--frames-per-site 24``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass
class TrainConfig:
    out: str = "runs/footprint"
    cache: str = ""  # rendered sites (default: <rspu cache>/train)
    seed: int = 0
    first_site: int = 1001
    sites: int = 64
    frames_per_site: int = 24
    spacing_s: float = 4.0
    val_sites: list[int] = field(default_factory=lambda: list(range(111, 117)))
    val_frames: int = 8
    grid: int = 320
    cell_m: float = 0.375
    plane_m: float = 0.0  # height of the resampled plane (1.4 = roof height: measured worse)
    crop: int = 160
    batch: int = 16
    epochs: int = 12
    samples_per_epoch: int = 6400
    lr: float = 2e-3
    weight_decay: float = 1e-4
    photo_frac: float = 0.25
    drone: str = ""  # drone-nadir-cars folder ("" = no photos)
    drone_m_per_px: float = 0.049
    real_data: str = ""  # drone crops + GridSmart asphalt for rendering ("" = --drone's parent)
    drone_train_groups: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    drone_val_groups: list[int] = field(default_factory=lambda: [5, 6, 7, 8, 9])
    labels: int = 0  # 1: the true vehicle pixels as an extra channel (the background-label ceiling)
    inputs: str = "v1"  # v1 = image + position; v2 = + range, bearing, background estimate
    target: str = "centre"  # centre = heatmap + offset; votes = + dense votes, body, height
    looks: str = ""  # vehicle looks of the training sites ("" = each site's mix; nobox, ...)
    bg_dropout: float = 0.25  # v2: share of samples without a background
    bg_patches: float = 0.2  # v2: share with patches of it unknown
    recolour: float = 0.4  # v2: share of samples with vehicles recoloured
    road_looks: float = 0.5  # v2: share with the road re-tinted and textured
    negatives: float = 0.5  # v2: share with markings drawn on the road
    val_looks: str = "box"  # v2: the held-out-look validation sites' looks ("" = none)
    val_looks_sites: list[int] = field(default_factory=lambda: [117, 118, 119, 120])
    widths: list[int] = field(default_factory=lambda: [16, 32, 48, 96])
    head: int = 32
    depth: list[int] = field(default_factory=lambda: [1, 1, 2, 2])  # see net.DEPTH
    workers: int = 2  # rendering processes
    loader_workers: int = 1
    threads: int = 1  # measured: 1 thread trains 3-5x faster than 2 on a shared 2-core box

    def check(self) -> None:
        """ValueError naming every option out of its bounds (:func:`problems`)."""
        bad = problems(self)
        if bad:
            raise ValueError("; ".join(bad))

    def data_key(self) -> dict:
        """What the trained weights depend on (a resumed run must match it)."""
        d = asdict(self)
        for k in ("out", "cache", "workers", "loader_workers", "threads", "epochs"):
            d.pop(k)
        return d


# how an empty default reads in the help
EMPTY: dict[str, str] = {"cache": "<rspu cache>/train", "drone": "none",
                         "real_data": "--drone's parent", "looks": "each site's mix",
                         "val_looks": "none"}

HELP: dict[str, str] = {
    "out": "output folder (checkpoint, curves.png, model_card.md, footprint.onnx)",
    "cache": "where rendered training sites are kept",
    "seed": "seed of the sample draws and the initial weights",
    "first_site": ("random-preset seed of the first training site, at least 121 (1-120 are "
                   "the standard presets and the validation/benchmark sites)"),
    "sites": "training sites",
    "frames_per_site": "frames rendered per site",
    "spacing_s": "seconds of traffic between the frames of a site",
    "val_sites": "validation sites (random-preset seeds, comma list)",
    "val_frames": "frames per validation site",
    "grid": "input grid size (cells)",
    "cell_m": "grid cell size (m)",
    "plane_m": "height of the resampled plane above the road (m)",
    "crop": "training crop size (cells)",
    "batch": "samples per optimiser step",
    "epochs": "epochs",
    "samples_per_epoch": "samples per epoch",
    "lr": "AdamW learning rate (cosine schedule)",
    "weight_decay": "AdamW weight decay",
    "photo_frac": "share of samples drawn from the drone photos (with --drone)",
    "drone": ("the drone-nadir-cars folder: photos to train on and to validate with, and car "
              "crops for rendering"),
    "drone_m_per_px": "metres per pixel of the drone photos",
    "real_data": "folder holding drone-nadir-cars and gridsmart-ucr for rendering",
    "drone_train_groups": "drone photo groups that train (comma list)",
    "drone_val_groups": "drone photo groups that only measure (comma list)",
    "labels": ("1: the true vehicle pixels as an extra channel (the background-label ceiling; "
               "a comparison run)"),
    "inputs": "v1 (image, position) or v2 (+ range, bearing, background estimate channels)",
    "target": "centre (heatmap + offset) or votes (+ dense votes to the footprint, body, height)",
    "looks": "vehicle looks of the training sites: '' (each site's mix), nobox, nomodel, box, model",
    "bg_dropout": "v2: share of samples whose background is withheld (0-1)",
    "bg_patches": "v2: share of samples with patches of the background unknown (0-1)",
    "recolour": "v2: share of samples with vehicles recoloured, darkened or retextured (0-1)",
    "road_looks": "v2: share of samples with the road re-tinted and textured (0-1)",
    "negatives": "v2: share of samples with markings drawn on the road (0-1)",
    "val_looks": "v2: looks of the held-out-look validation sites ('' = none)",
    "val_looks_sites": "v2: the held-out-look validation sites (comma list)",
    "widths": "channels at strides 2, 4, 8, 16 (comma list)",
    "head": "decoder channels at stride 4",
    "depth": "extra 3x3 convolutions at strides 4, 8, 16 and in the decoder (comma list)",
    "workers": "rendering processes",
    "loader_workers": "sample-making processes",
    "threads": "PyTorch threads",
}


# Every option's bounds, checked before PyTorch is imported (a wrong flag is named at once, on
# a machine without PyTorch too): (lowest, highest, why) per number; lists by item.
# ``--epochs 0``, ``--batch 0`` and ``--samples-per-epoch`` below the batch were a
# ZeroDivisionError, ``--sites 0`` a NumPy ValueError, ``--grid 0`` an OpenCV assertion.
BOUNDS: dict[str, tuple[float, float, str]] = {
    "seed": (0, 2**32 - 1, "a NumPy seed"),
    "first_site": (121, 2**31 - 1, "seeds 1-120 are the standard presets and the validation "
                   "and benchmark sites: training on them would score the model on its "
                   "training data"),
    "sites": (1, 10_000, "training sites to render"),
    "frames_per_site": (1, 1_000, "frames rendered per site"),
    "spacing_s": (0.1, 3_600.0, "seconds of traffic between two frames"),
    "val_frames": (1, 1_000, "frames per validation site"),
    "grid": (32, 2_048, "cells a side of the model's input, a multiple of 16"),
    "cell_m": (0.05, 2.0, "metres a cell: a car must span several cells"),
    "plane_m": (0.0, 5.0, "metres above the road"),
    "crop": (32, 2_048, "cells a side, a multiple of 16, at most --grid"),
    "batch": (1, 1_024, "samples per step"),
    "epochs": (1, 10_000, "passes"),
    "samples_per_epoch": (1, 10_000_000, "samples, at least one --batch"),
    "lr": (1e-7, 1.0, "a learning rate"),
    "weight_decay": (0.0, 1.0, "a weight decay"),
    "photo_frac": (0.0, 1.0, "a share"),
    "drone_m_per_px": (0.001, 1.0, "metres per photo pixel"),
    "labels": (0, 1, "0 or 1"),
    "bg_dropout": (0.0, 1.0, "a share"),
    "bg_patches": (0.0, 1.0, "a share"),
    "recolour": (0.0, 1.0, "a share"),
    "road_looks": (0.0, 1.0, "a share"),
    "negatives": (0.0, 1.0, "a share"),
    "head": (1, 1_024, "channels"),
    "workers": (1, 64, "processes"),
    "loader_workers": (0, 64, "processes (0 = in the training process)"),
    "threads": (1, 256, "threads"),
}
LIST_BOUNDS: dict[str, tuple[int, int, int | None, str]] = {  # lo, hi per item, exact length
    "val_sites": (1, 2**31 - 1, None, "random-preset seeds"),
    "val_looks_sites": (1, 2**31 - 1, None, "random-preset seeds"),
    "drone_train_groups": (0, 9, None, "drone-nadir-cars groups 0-9"),
    "drone_val_groups": (0, 9, None, "drone-nadir-cars groups 0-9"),
    "widths": (1, 1_024, 4, "channels at strides 2, 4, 8, 16"),
    "depth": (0, 8, 4, "convolutions at strides 4, 8, 16 and in the decoder"),
}


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def problems(cfg: TrainConfig) -> list[str]:
    """What is wrong with ``cfg``, one line per option (empty: it can train)."""
    out: list[str] = []
    for name, (lo, hi, why) in BOUNDS.items():
        v = getattr(cfg, name)
        if not (lo <= v <= hi) or v != v:
            out.append(f"{_flag(name)} {_num(v)}: must be {_num(lo)}-{_num(hi)} ({why})")
    for name, (lo, hi, n, why) in LIST_BOUNDS.items():
        v = getattr(cfg, name)
        if n is not None and len(v) != n:
            out.append(f"{_flag(name)} {','.join(map(str, v))}: expected {n} values ({why})")
        elif not v and name != "drone_train_groups" and name != "drone_val_groups":
            out.append(f"{_flag(name)}: empty ({why})")
        bad = [x for x in v if not lo <= x <= hi]
        if bad:
            out.append(f"{_flag(name)} {','.join(map(str, v))}: {bad[0]} is not in {lo}-{hi} "
                       f"({why})")
    for name in ("grid", "crop"):
        if getattr(cfg, name) % 16:
            out.append(f"{_flag(name)} {getattr(cfg, name)}: must be a multiple of 16 (the "
                       "network halves it four times)")
    if cfg.crop > cfg.grid:
        out.append(f"--crop {cfg.crop}: larger than --grid {cfg.grid} (a crop is cut from a grid)")
    if cfg.samples_per_epoch < cfg.batch:
        out.append(f"--samples-per-epoch {cfg.samples_per_epoch}: below --batch {cfg.batch}: an "
                   "epoch would hold no whole step")
    both = sorted(set(cfg.drone_train_groups) & set(cfg.drone_val_groups))
    if both:
        out.append(f"--drone-train-groups/--drone-val-groups: group {both[0]} is in both: a "
                   "group that measures must not train")
    if cfg.inputs not in ("v1", "v2"):
        out.append(f"--inputs {cfg.inputs!r}: v1 or v2")
    if cfg.target not in ("centre", "votes"):
        out.append(f"--target {cfg.target!r}: centre or votes")
    elif cfg.target == "votes" and cfg.inputs != "v2":
        out.append("--target votes: needs --inputs v2 (the sites' per-vehicle pixels)")
    from .data import LOOK_SETS

    for k in ("looks", "val_looks"):
        if getattr(cfg, k) not in LOOK_SETS:
            out.append(f"{_flag(k)} {getattr(cfg, k)!r}: one of "
                       + ", ".join(repr(v) for v in LOOK_SETS))
    seeds = range(cfg.first_site, cfg.first_site + cfg.sites)
    clash = sorted(set(seeds) & set(cfg.val_sites))
    if clash:
        out.append(f"--val-sites: site {clash[0]} is also a training site (--first-site "
                   f"{cfg.first_site} --sites {cfg.sites})")
    return out
