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
    view: str = "grid"  # grid = the road-plane grid; fisheye = the half-size fisheye image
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
        """Bounds of the options: ValueError naming the flag."""
        def bad(name: str, why: str) -> None:
            raise ValueError(f"--{name.replace('_', '-')} {getattr(self, name)!r}: {why}")

        if self.inputs not in ("v1", "v2"):
            bad("inputs", "v1 or v2")
        if self.target not in ("centre", "votes"):
            bad("target", "centre or votes")
        if self.target == "votes" and self.inputs != "v2":
            bad("target", "votes need --inputs v2 (their per-vehicle pixels)")
        from .data import LOOK_SETS

        for k in ("looks", "val_looks"):
            if getattr(self, k) not in LOOK_SETS:
                bad(k, "one of " + ", ".join(repr(v) for v in LOOK_SETS))
        for k in ("bg_dropout", "bg_patches", "recolour", "road_looks", "negatives",
                  "photo_frac"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                bad(k, "a share between 0 and 1")
        limits = {"sites": (1, 2000), "frames_per_site": (1, 500), "epochs": (1, 200),
                  "samples_per_epoch": (16, 10 ** 6), "batch": (1, 512), "grid": (64, 1024),
                  "crop": (32, 1024), "threads": (1, 64), "workers": (1, 64)}
        for k, (lo, hi) in limits.items():
            if not lo <= getattr(self, k) <= hi:
                bad(k, f"between {lo} and {hi}")
        if self.crop > self.grid or self.crop % 16 or self.grid % 16:
            bad("crop", "a multiple of 16 no larger than --grid (itself a multiple of 16)")
        if not 0.05 <= self.cell_m <= 2.0:
            bad("cell_m", "between 0.05 and 2 m")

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
    "first_site": "random-preset seed of the first training site (never 1-120)",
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
    "photo_frac": "share of samples drawn from the drone photos",
    "drone": ("the drone-nadir-cars folder: photos to train on and to validate with, and car "
              "crops for rendering"),
    "drone_m_per_px": "metres per pixel of the drone photos",
    "real_data": "folder holding drone-nadir-cars and gridsmart-ucr for rendering",
    "drone_train_groups": "drone photo groups that train (comma list)",
    "drone_val_groups": "drone photo groups that only measure (comma list)",
    "view": "grid (the road-plane grid) or fisheye (the half-size fisheye image: a comparison run)",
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
