"""``rspu adapt``: fine-tune the footprint network for one site from the site's own unlabelled
video.

Steps (each kept in the output folder, so a run started again continues where it stopped):

1. ``placement.npz``: where the site's traffic drives, from the contour path's long moving tracks
   on the video (:mod:`.site_tracks`).
2. ``frames-*.npz``: rendered vehicles pasted onto the site's empty road (the video's temporal
   median, given by the command) through the site's camera, on the network's grid, with the
   renderer's truth (:mod:`.site_paste`); a second, smaller set drawn from another stream is
   the validation (it picks the score threshold: no real label is used anywhere).
3. ``checkpoint.pt`` after every epoch: the base model (the shipped ONNX, read back into
   PyTorch by :mod:`.from_onnx`) trained on crops of the pasted frames plus real top-down drone
   photos of the training groups (0-4) so the network keeps what it knew of real cars.
4. ``footprint.onnx`` + ``footprint.json`` (the site config's ``[detection.learned] model``),
   ``adapt.json`` (what was done, the validation per epoch, times).

Deterministic from ``seed``: the pasted frames, the sample draws and their order. ``minutes``
bounds the fine-tuning's wall clock: epochs after it are skipped (said in the log and in
``adapt.json``), which a slower machine would do sooner.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..config import Config
from ..geometry.camera import FisheyeCamera
from . import data, loop, samples, site_paste
from .config import TrainConfig
from .from_onnx import freeze_batchnorm, load_onnx_weights


@dataclass
class AdaptConfig:
    out: str
    seed: int = 0
    minutes: float = 30.0  # fine-tuning wall-clock budget
    model: str = ""  # base ONNX ("" = the shipped model)
    frames: int = 160  # pasted training frames
    val_frames: int = 24  # pasted validation frames (another stream)
    epochs: int = 6
    samples_per_epoch: int = 3200
    lr: float = 5e-4
    photo_frac: float = 0.3
    crop_looks: float = 0.7  # share of cars wearing a real drone crop (< 0: each preset's mix)
    drone: str = ""  # drone-nadir-cars (groups 0-4: photos and crop looks); "" = none
    track_frames: int = 1500  # video frames the contour path runs over for the placement
    threads: int = 1


def _log(msg: str) -> None:
    data.log(f"adapt: {msg}")


def _train_cfg(a: AdaptConfig, spec: dict) -> TrainConfig:
    net = spec["network"]
    return TrainConfig(out=a.out, seed=a.seed, grid=int(spec["input"][2]),
                       cell_m=float(spec["cell_m"]), plane_m=float(spec.get("plane_m", 0.0)),
                       crop=160, batch=16, epochs=a.epochs, samples_per_epoch=a.samples_per_epoch,
                       lr=a.lr, photo_frac=a.photo_frac if a.drone else 0.0, drone=a.drone,
                       widths=list(net["widths"]), head=int(net["head"]),
                       depth=list(net.get("depth", [0, 1, 2, 1])), threads=a.threads,
                       loader_workers=0)


def _frames_npz(path: Path, frames: list) -> None:
    objs = [f.objs for f in frames]
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, img=np.stack([f.img for f in frames]), valid=frames[0].valid,
             hc=np.float64(frames[0].hc), n=np.array([len(o) for o in objs]),
             objs=np.concatenate(objs) if objs else np.zeros((0, 8)))
    os.replace(tmp, path)


def _load_frames(path: Path) -> list:
    with np.load(path) as z:
        cut = np.cumsum(z["n"])[:-1]
        return [samples.SimFrame(img, z["valid"], float(z["hc"]), o, site=0)
                for img, o in zip(z["img"], np.split(z["objs"], cut))]


def pasted(cam: FisheyeCamera, background: np.ndarray, where, n: int, seed: int, stream: int,
           grid: int, cell_m: float, plane_m: float, out: Path, bank, label: str,
           crop_looks: float = -1.0) -> list:
    """The pasted frames of one stream (cached in ``out``)."""
    from ..io.progress import Progress

    crop = crop_looks if crop_looks >= 0 and bank is not None else None
    path = out / (f"frames-{label}-s{seed}-n{n}" + (f"-crop{crop:g}" if crop is not None else "")
                  + ".npz")
    if path.exists():
        return _load_frames(path)
    prog = Progress(n, f"paste {label} frames")
    fr = site_paste.site_frames(cam, background, where, n, seed * 7919 + stream, grid, cell_m,
                                plane_m, car_bank=bank, progress=prog, crop_frac=crop)
    prog.close(f"{sum(len(f.objs) for f in fr)} vehicles")
    _frames_npz(path, fr)
    return fr


def placement(cfg: Config, video: str, max_frames: int, out: Path) -> site_paste.Placement:
    from ..io.frames import frame_count, iter_frames
    from ..io.progress import Progress
    from .site_tracks import contour_tracks

    path = out / "placement.npz"
    if path.exists():
        with np.load(path) as z:
            return site_paste.Placement(z["xy"], z["heading_deg"], z["stopped"])
    total = frame_count(video)
    n = min(total, max_frames) if total else max_frames
    prog = Progress(n, "contour tracks")
    tr = contour_tracks(cfg, iter_frames(video), max_frames, prog)
    where = site_paste.placement_from_tracks(tr)
    prog.close(f"{len(where)} points of long moving tracks")
    np.savez(path, xy=where.xy, heading_deg=where.heading_deg, stopped=where.stopped)
    return where


def adapt(a: AdaptConfig, cfg: Config, video: str, background: np.ndarray) -> Path:
    """The whole run (see the module docstring); returns the exported ONNX path."""
    from ..detector.model import resolve
    from ..io.progress import Progress

    t_start = time.perf_counter()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(a.threads)
    base = resolve(a.model or None)
    spec = json.loads(base.with_suffix(".json").read_text())
    if int(spec["input"][1]) != 6 or spec.get("outputs", 11) != 11:
        raise ValueError(f"{base}: adapt fine-tunes the v1 model (6 inputs, centre target); "
                         f"this one has {spec['input'][1]} inputs, {spec.get('outputs')} outputs")
    tc = _train_cfg(a, spec)
    cam = FisheyeCamera.from_config(cfg.camera)
    bank = None
    if a.drone:
        from ..sim.drone import CarBank

        bank = CarBank(a.drone)  # groups 0-4 only (CarBank refuses the measuring groups)
    where = placement(cfg, video, a.track_frames, out)
    if not len(where):
        raise ValueError(f"{video}: the contour path tracked no moving vehicle long enough "
                         "to know where the site's roads are (a longer or busier video?)")
    t_place = time.perf_counter()
    frames = pasted(cam, background, where, a.frames, a.seed, 1, tc.grid, tc.cell_m, tc.plane_m,
                    out, bank, "train", a.crop_looks)
    vframes = pasted(cam, background, where, a.val_frames, a.seed, 2, tc.grid, tc.cell_m,
                     tc.plane_m, out, bank, "val", a.crop_looks)
    t_frames = time.perf_counter()
    photos = []
    if a.drone and a.photo_frac > 0:
        droot = Path(a.drone)
        photos = samples.load_photos(data.drone_images(droot, tuple(tc.drone_train_groups)),
                                     droot / "labels", tc.drone_m_per_px, tc.cell_m)
    net = dict(spec["network"], n_out=spec.get("outputs", 11))
    torch.manual_seed(a.seed)
    model = load_onnx_weights(base, net)
    key = {"adapt": asdict(a) | {"out": "", "minutes": 0, "threads": 0},
           "base_sha256": hashlib.sha256(base.read_bytes()).hexdigest()}
    opt = torch.optim.AdamW(model.parameters(), lr=a.lr, weight_decay=1e-4)
    steps = a.samples_per_epoch // tc.batch
    total = steps * a.epochs
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / 50) * 0.5 * (1 + math.cos(math.pi * min(s, total) / total)))
    hist: dict = {"epochs": [], "train_s": 0.0}
    ck = out / "checkpoint.pt"
    start = 0
    if ck.exists():
        st = torch.load(ck, weights_only=False)
        if st["key"] != key:
            raise ValueError(f"{ck} was made with other settings; use another --out or delete it")
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["opt"])
        sched.load_state_dict(st["sched"])
        hist, start = st["hist"], st["epoch"] + 1
        _log(f"resuming after epoch {start} from {ck}")
    if start == 0:
        hist["base"] = loop.validate_sim(model, vframes, tc, threshold=spec["threshold"])
        _log(f"base model on the pasted validation frames: R {hist['base']['recall']:.3f} "
             f"P {hist['base']['precision']:.3f} (threshold {spec['threshold']})")
    ds = loop.SampleSet(tc, frames, photos)
    budget_s = a.minutes * 60.0
    stopped_early = False
    for epoch in range(start, a.epochs):
        if hist["train_s"] >= budget_s:
            stopped_early = True
            _log(f"--minutes {a.minutes:g} reached after {epoch} epochs: stopping there")
            break
        ds.epoch = epoch
        dl = torch.utils.data.DataLoader(ds, batch_size=tc.batch, shuffle=False, num_workers=0,
                                         drop_last=True)
        model.train()
        freeze_batchnorm(model)
        prog = Progress(steps * tc.batch, f"fine-tune epoch {epoch + 1}/{a.epochs}")
        t0 = time.perf_counter()
        acc, n = 0.0, 0
        for batch in dl:
            ls = loop.losses(model(batch[0]), *batch[1:])
            opt.zero_grad()
            ls["total"].backward()
            nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            sched.step()
            acc += float(ls["total"].detach())
            n += 1
            prog.update(tc.batch, f"loss {acc / n:.3f}")
        prog.close(f"loss {acc / max(n, 1):.3f}")
        dt = time.perf_counter() - t0
        ev = {"epoch": epoch + 1, "train_s": dt, "loss": acc / max(n, 1),
              "val": loop.validate_sim(model, vframes, tc, threshold=spec["threshold"])}
        hist["epochs"].append(ev)
        hist["train_s"] += dt
        _log(f"epoch {epoch + 1}: loss {ev['loss']:.3f}, pasted validation R "
             f"{ev['val']['recall']:.3f} P {ev['val']['precision']:.3f} ({dt / 60:.1f} min)")
        tmp = out / "checkpoint.pt.tmp"
        torch.save({"model": model.state_dict(), "opt": opt.state_dict(),
                    "sched": sched.state_dict(), "epoch": epoch, "hist": hist, "key": key}, tmp)
        os.replace(tmp, ck)
    thr, sweep = loop.choose_threshold(model, vframes, tc)
    onnx = loop.export(model, tc, out, threshold=thr)
    summary = {"format": "rspu.adapt/1", "site": cfg.site.id, "video": str(video),
               "base_model": str(base), "base_sha256": key["base_sha256"], "settings": asdict(a),
               "placement_points": len(where), "stopped_points": int(where.stopped.sum()),
               "frames": len(frames), "val_frames": len(vframes),
               "vehicles": site_paste.class_counts(frames), "photos": len(photos),
               "threshold": {"chosen": thr, "sweep": sweep}, "history": hist,
               "stopped_early": stopped_early,
               "seconds": {"placement": round(t_place - t_start, 1),
                           "frames": round(t_frames - t_place, 1),
                           "fine_tune": round(hist["train_s"], 1),
                           "total_this_run": round(time.perf_counter() - t_start, 1)}}
    (out / "adapt.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    return onnx
