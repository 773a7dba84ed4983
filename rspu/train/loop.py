"""``rspu train``: render the data, train the footprint network on the CPU, export ONNX.

Deterministic from ``seed``: every sample is drawn from a generator seeded by (seed, epoch,
index), the network's initial weights from ``seed``. Resumable: a checkpoint after every epoch
(``checkpoint.pt`` in the output folder: weights, optimiser, schedule, history); a run started
again with the same arguments continues after the last finished epoch. Writes the loss and
validation curves (``curves.png``), ``model_card.md``, ``history.json`` and the exported model
(``footprint.onnx`` + ``footprint.json``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..detector.layout import (CLASSES, IN_CH, N_OUT, N_OUT_VOTES, OUT_BODY, OUT_CLS, OUT_HEAT,
                               OUT_HEIGHT, OUT_OFF, OUT_SIZE, OUT_VOTE, OUT_YAW)
from . import data, samples
from .config import TrainConfig
from .net import build


# ------------------------------------------------------------------------------ dataset
class SampleSet(torch.utils.data.Dataset):
    def __init__(self, cfg: TrainConfig, frames: list, photos: list) -> None:
        self.cfg, self.frames, self.photos = cfg, frames, photos
        self.epoch = 0
        self.by_site: dict[int, list] = {}
        for f in frames:
            self.by_site.setdefault(f.site, []).append(f)
        self.aug = samples.V2Aug(cfg.bg_dropout, cfg.bg_patches, cfg.recolour, cfg.road_looks,
                                 cfg.negatives)

    def __len__(self) -> int:
        return self.cfg.samples_per_epoch

    def __getitem__(self, i: int):
        c = self.cfg
        rng = np.random.default_rng([c.seed, self.epoch, i])
        if c.inputs == "v2":
            return self._v2(rng)
        if self.photos and rng.random() < c.photo_frac:
            x, meta = samples.photo_sample(self.photos, rng, c.crop)
        else:
            fr = self.frames[int(rng.integers(len(self.frames)))]
            x, meta = samples.sim_sample(fr, rng, c.grid, c.crop, c.cell_m)
        t = samples.targets_for(meta, c.crop, c.cell_m)
        return (torch.from_numpy(x), torch.from_numpy(t["heat"]), torch.from_numpy(t["weight"]),
                torch.from_numpy(t["reg"]), torch.from_numpy(t["reg_w"]),
                torch.from_numpy(t["cls"]))


    def _v2(self, rng: np.random.Generator):
        c = self.cfg
        if self.photos and rng.random() < c.photo_frac:
            x, meta = samples.photo_sample_v2(self.photos, rng, c.crop)
        else:
            fr = self.frames[int(rng.integers(len(self.frames)))]
            x, meta = samples.sim_sample_v2(fr, self.by_site[fr.site], rng, c.grid, c.crop,
                                            c.cell_m, self.aug)
        t = samples.targets_v2(meta, c.crop, c.cell_m)
        extra = np.concatenate([t["body"][None], t["votes"], t["vote_w"][None],
                                t["height"][None], t["height_w"][None]])
        return (torch.from_numpy(x), torch.from_numpy(t["heat"]), torch.from_numpy(t["weight"]),
                torch.from_numpy(t["reg"]), torch.from_numpy(t["reg_w"]),
                torch.from_numpy(t["cls"]), torch.from_numpy(extra.astype(np.float32)))


# ------------------------------------------------------------------------------ loss
def losses(out: torch.Tensor, heat, weight, reg, reg_w, cls, extra=None
           ) -> dict[str, torch.Tensor]:
    """CenterNet's penalty-reduced focal loss on the heatmap; weighted L1 on offset, log size,
    axis; cross-entropy on the class; each normalised by the number of objects."""
    logit = out[:, OUT_HEAT]
    p = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    pos = (heat >= 0.999).float()
    n_pos = pos.sum().clamp(min=1.0)
    lp = -torch.log(p) * (1 - p) ** 2 * pos
    ln = -torch.log(1 - p) * p ** 2 * (1 - heat) ** 4 * (1 - pos) * weight
    l_heat = (lp.sum() + ln.sum()) / n_pos
    w = reg_w
    wsum = w.sum().clamp(min=1.0)
    l1 = lambda a, b: (torch.abs(a - b).sum(1) * w).sum() / wsum  # noqa: E731
    l_off = l1(out[:, OUT_OFF], reg[:, 0:2])
    l_size = l1(out[:, OUT_SIZE], reg[:, 2:4])
    l_yaw = l1(out[:, OUT_YAW], reg[:, 4:6])
    ce = nn.functional.cross_entropy(out[:, OUT_CLS], cls.clamp(min=0), reduction="none")
    l_cls = (ce * w * (cls >= 0)).sum() / wsum
    total = l_heat + l_off + l_size + l_yaw + 0.5 * l_cls
    res = {"total": total, "heat": l_heat, "off": l_off, "size": l_size, "yaw": l_yaw,
           "cls": l_cls}
    if extra is not None and out.shape[1] > OUT_BODY:
        # body: which cells show a vehicle (BCE where the heatmap counts); votes: smooth L1
        # (metres) on the body cells of vehicles that count; height: L1 on the same cells
        body, votes, vote_w = extra[:, 0], extra[:, 1:3], extra[:, 3]
        height, height_w = extra[:, 4], extra[:, 5]
        bw = weight
        l_body = (nn.functional.binary_cross_entropy_with_logits(
            out[:, OUT_BODY], body, reduction="none") * bw).sum() / bw.sum().clamp(min=1.0)
        vs = vote_w.sum().clamp(min=1.0)
        l_vote = (nn.functional.smooth_l1_loss(out[:, OUT_VOTE], votes, reduction="none",
                                               beta=0.5).sum(1) * vote_w).sum() / vs
        hs = height_w.sum().clamp(min=1.0)
        l_height = (torch.abs(out[:, OUT_HEIGHT] - height) * height_w).sum() / hs
        res |= {"body": l_body, "vote": l_vote, "height": l_height}
        res["total"] = total + l_body + l_vote + 0.3 * l_height
    return res


# ------------------------------------------------------------------------------ validation
def validate_sim(model: nn.Module, frames: list, cfg: TrainConfig, threshold: float = 0.3,
                 range_m: float = 60.0) -> dict:
    """Recall/precision (centre within 1.0 m, and 0.5 m), position error, recall per class,
    on whole validation grids (no augmentation)."""
    from ..detector.decode import decode

    model.eval()
    half = 0.5 * cfg.grid * cfg.cell_m
    tp = fp = fn = tp05 = 0
    errs: list[float] = []
    per_cls = np.zeros((len(CLASSES), 2))
    with torch.no_grad():
        for fr in frames:
            extra = None if fr.label is None else [fr.label.astype(np.float32) / 255.0]
            x = samples.assemble(fr.img, fr.valid, *_pos(cfg, fr.hc), samples.NoAug(), extra)
            out = model(torch.from_numpy(x)[None])[0].numpy()
            b = decode(out, threshold)
            dx = b.col * cfg.cell_m - half
            dy = half - b.row * cfg.cell_m
            det = np.stack([dx, dy], 1)
            det = det[np.hypot(det[:, 0], det[:, 1]) <= range_m + 1.0]
            o = fr.objs
            r = np.hypot(o[:, 0], o[:, 1])
            care = (r <= range_m) & (o[:, 7] >= samples.MIN_VISIBLE_PX)
            dont = ~care & (r <= range_m + 3.0)
            g = o[care]
            gi, di, dd = samples.match_centres(g[:, :2], det, 1.0)
            # detections matching a don't-care vehicle are not false positives
            left = np.setdiff1d(np.arange(len(det)), di)
            _, dj, _ = samples.match_centres(o[dont][:, :2], det[left], 1.0)
            fp += len(left) - len(dj) - int(np.sum(np.hypot(det[left, 0], det[left, 1]) > range_m))
            tp += len(gi)
            fn += len(g) - len(gi)
            tp05 += int(np.sum(dd <= 0.5))
            errs.extend(dd.tolist())
            for k in range(len(CLASSES)):
                m = g[:, 5] == k
                per_cls[k, 1] += m.sum()
                per_cls[k, 0] += np.isin(np.nonzero(m)[0], gi).sum()
    rec = tp / max(tp + fn, 1)
    return {"recall": rec, "precision": tp / max(tp + fp, 1), "recall_0.5m": tp05 / max(tp + fn, 1),
            "err_mean_m": float(np.mean(errs)) if errs else float("nan"),
            "err_p95_m": float(np.percentile(errs, 95)) if errs else float("nan"),
            "gt": tp + fn, "per_class_recall": {c: (per_cls[k, 0] / per_cls[k, 1]
                                                    if per_cls[k, 1] else None)
                                                for k, c in enumerate(CLASSES)}}


def _pos(cfg: TrainConfig, hc: float) -> tuple[np.ndarray, np.ndarray]:
    from ..detector.grid import RoadGrid

    g = RoadGrid(cfg.grid, cfg.cell_m, height_m=hc)
    pc = g.position_channels()
    return pc[0], pc[1]


def torch_infer(model: nn.Module):
    model.eval()

    def infer(blob: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model(torch.from_numpy(np.ascontiguousarray(blob, np.float32)))[0].numpy()

    return infer


def validate_v2(model: nn.Module, frames: list, cfg: TrainConfig, threshold: float = 0.3,
                cache: dict | None = None) -> dict:
    """The v1 validation's keys (recall / precision within 1 m, error) from
    :func:`rspu.train.evaluate.score` with the background, and the peak's decode against the
    votes' (the background's worth is measured by ``rspu train --evaluate``)."""
    from . import evaluate

    inf = torch_infer(model)
    cache = {} if cache is None else cache
    kw = dict(size=cfg.grid, cell_m=cfg.cell_m, in_ch=in_channels(cfg), threshold=threshold,
              cache=cache)
    r = evaluate.score(inf, frames, use_votes=cfg.target == "votes", **kw)
    out = {"recall": r["recall_1m"], "precision": r["precision_1m"],
           "recall_0.5m": float("nan"), "err_mean_m": r["err_mean_m"], "gt": r["gt"],
           "per_class_recall": r["class_recall"], "full": r}
    if cfg.target == "votes":
        pk = evaluate.score(inf, frames, use_votes=False, **kw)
        out["peak_decode"] = {"recall": pk["recall_1m"], "precision": pk["precision_1m"],
                              "err_mean_m": pk["err_mean_m"]}
    return out


def validate_photos(model: nn.Module, root: Path, groups: list[int], cfg: TrainConfig,
                    threshold: float = 0.3) -> dict:
    """Recall/precision on real top-down photos (match: centre within 1.0 m)."""
    import cv2

    from ..detector.topdown import detect_photo, match_photo, read_yolo

    model.eval()
    tp = fp = fn = 0

    def infer(blob):
        with torch.no_grad():
            return model(torch.from_numpy(blob))[0].numpy()

    for p in data.drone_images(root, tuple(groups)):
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        h, w = img.shape[:2]
        lab = read_yolo(root / "labels" / f"{p.stem}.txt", w, h)
        dets = detect_photo(infer, img, cfg.drone_m_per_px, cfg.cell_m, None, threshold,
                            in_ch=in_channels(cfg))
        a, b, c = match_photo(dets, lab, w, h, cfg.drone_m_per_px)
        tp, fp, fn = tp + a, fp + b, fn + c
    return {"recall": tp / max(tp + fn, 1), "precision": tp / max(tp + fp, 1), "cars": tp + fn}


# ------------------------------------------------------------------------------ run
def _log(msg: str) -> None:
    data.log(f"train: {msg}")


def prepare(cfg: TrainConfig) -> tuple[list, list, list]:
    """Render (cached) and load the training and validation frames and photos."""
    from ..sim.cache import cache_root

    real = cfg.real_data or (str(Path(cfg.drone).parent) if cfg.drone else "")
    if real:
        data.set_real_data(real)
    root = (Path(cfg.cache) if cfg.cache else cache_root() / "train") / data.renderer_tag(bool(real))
    root.mkdir(parents=True, exist_ok=True)
    seeds = list(range(cfg.first_site, cfg.first_site + cfg.sites))
    bad = [s for s in seeds if s in data.RESERVED_SEEDS]
    if bad:
        raise ValueError(f"training sites {bad[0]}.. overlap the reserved seeds 1-120")
    t0 = time.perf_counter()
    v2 = cfg.inputs == "v2"
    masks = bool(cfg.labels) or v2
    dirs = data.render_sites(root, seeds, cfg.frames_per_site, cfg.spacing_s, cfg.workers,
                             masks=masks, background=v2, looks=cfg.looks)
    vdirs = data.render_sites(root, cfg.val_sites, cfg.val_frames, 9.0, cfg.workers,
                              allow_reserved=True, label="render validation", masks=masks,
                              background=v2)
    t1 = time.perf_counter()
    if v2:
        frames = samples.load_sim_frames(dirs, cfg.grid, cfg.cell_m, False, cfg.plane_m, True)
        vframes = samples.load_sim_frames(vdirs, cfg.grid, cfg.cell_m, False, cfg.plane_m, True)
    else:
        frames = samples.load_sim_frames(dirs, cfg.grid, cfg.cell_m, bool(cfg.labels),
                                         cfg.plane_m)
        vframes = samples.load_sim_frames(vdirs, cfg.grid, cfg.cell_m, bool(cfg.labels),
                                          cfg.plane_m)
    photos = []
    if cfg.drone and cfg.photo_frac > 0:
        droot = Path(cfg.drone)
        photos = samples.load_photos(data.drone_images(droot, tuple(cfg.drone_train_groups)),
                                     droot / "labels", cfg.drone_m_per_px, cfg.cell_m)
    _log(f"data: {len(frames)} frames of {len(dirs)} sites, {len(vframes)} validation frames, "
         f"{len(photos)} photos (render {t1 - t0:.0f} s, load {time.perf_counter() - t1:.0f} s)")
    return frames, vframes, photos


def in_channels(cfg: TrainConfig) -> int:
    from ..detector.channels import V2_CH

    return V2_CH if cfg.inputs == "v2" else IN_CH + int(bool(cfg.labels))


def out_channels(cfg: TrainConfig) -> int:
    return N_OUT_VOTES if cfg.target == "votes" else N_OUT


def train(cfg: TrainConfig) -> Path:
    from ..io.progress import Progress

    cfg.check()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    t_start = time.perf_counter()
    frames, vframes, photos = prepare(cfg)
    t_data = time.perf_counter() - t_start
    torch.manual_seed(cfg.seed)
    model = build({"in_ch": in_channels(cfg), "widths": cfg.widths,
                   "head": cfg.head, "depth": cfg.depth, "n_out": out_channels(cfg)})
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = cfg.samples_per_epoch // cfg.batch
    total = steps_per_epoch * cfg.epochs
    warm = max(1, min(200, total // 10))
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / warm) * 0.5 * (1 + math.cos(math.pi * min(s, total) / total)))
    hist: dict = {"epochs": [], "data_s": t_data, "train_s": 0.0}
    ck = out / "checkpoint.pt"
    start = 0
    if ck.exists():
        st = torch.load(ck, weights_only=False)
        if {k: v for k, v in st["key"].items() if k != "view"} != cfg.data_key():
            raise SystemExit(f"rspu train: {ck} was made with other settings; use another --out "
                             "or delete it")
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["opt"])
        sched.load_state_dict(st["sched"])
        hist = st["hist"]
        hist["data_s"] = hist.get("data_s", 0.0) + t_data
        start = st["epoch"] + 1
        _log(f"resuming after epoch {start} from {ck}")
    ds = SampleSet(cfg, frames, photos)
    for epoch in range(start, cfg.epochs):
        ds.epoch = epoch
        dl = torch.utils.data.DataLoader(ds, batch_size=cfg.batch, shuffle=False,
                                         num_workers=cfg.loader_workers, drop_last=True)
        model.train()
        prog = Progress(steps_per_epoch * cfg.batch, f"train epoch {epoch + 1}/{cfg.epochs}")
        t0 = time.perf_counter()
        acc: dict[str, float] = {}
        n = 0
        for batch in dl:
            ls = losses(model(batch[0]), *batch[1:])
            opt.zero_grad()
            ls["total"].backward()
            nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            sched.step()
            for k, v in ls.items():
                acc[k] = acc.get(k, 0.0) + float(v.detach())
            n += 1
            prog.update(cfg.batch, f"loss {acc['total'] / n:.3f}")
        prog.close(f"loss {acc.get('total', 0) / max(n, 1):.3f}")
        dt = time.perf_counter() - t0
        ev = {"epoch": epoch + 1, "train_s": dt, "samples_per_s": n * cfg.batch / dt,
              "loss": {k: v / max(n, 1) for k, v in acc.items()}}
        if cfg.inputs == "v2":
            ev["val"] = validate_v2(model, vframes, cfg)
        else:
            ev["val"] = validate_sim(model, vframes, cfg)
        photos_now = cfg.inputs == "v1" or (epoch + 1) % 3 == 0 or epoch + 1 == cfg.epochs
        if cfg.drone and not cfg.labels and photos_now:
            ev["photos"] = validate_photos(model, Path(cfg.drone), cfg.drone_val_groups, cfg)
        hist["epochs"].append(ev)
        hist["train_s"] = hist.get("train_s", 0.0) + dt
        _log(_epoch_line(ev))
        tmp = out / "checkpoint.pt.tmp"
        torch.save({"model": model.state_dict(), "opt": opt.state_dict(),
                    "sched": sched.state_dict(), "epoch": epoch, "hist": hist,
                    "key": cfg.data_key()}, tmp)
        os.replace(tmp, ck)
        (out / "history.json").write_text(json.dumps(hist, indent=1, default=float) + "\n")
        plot_curves(hist, out / "curves.png")
    hist["total_s"] = time.perf_counter() - t_start
    if cfg.labels:  # a comparison run: its numbers are the result
        (out / "history.json").write_text(json.dumps(hist, indent=1, default=float) + "\n")
        return out / "history.json"
    thr, sweep = choose_threshold(model, vframes, cfg)
    hist["threshold"] = {"chosen": thr, "sweep": sweep}
    (out / "history.json").write_text(json.dumps(hist, indent=1, default=float) + "\n")
    onnx = export(model, cfg, out, threshold=thr)
    write_card(cfg, hist, frames, vframes, photos, out, onnx)
    return onnx


THRESHOLDS = (0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65)


def choose_threshold(model: nn.Module, vframes: list, cfg: TrainConfig) -> tuple[float, list]:
    """The score threshold with the best detection accuracy (TP - FP) / vehicles on the
    validation sites: the per-frame part of MOTA, which a false track costs as much as a missed
    vehicle (an F1 optimum keeps too many false peaks for a tracker). Never chosen on the
    photos that measure sim-to-real."""
    sweep = []
    cache: dict = {}
    for t in THRESHOLDS:
        v = (validate_v2(model, vframes, cfg, threshold=t, cache=cache) if cfg.inputs == "v2"
             else validate_sim(model, vframes, cfg, threshold=t))
        tp = v["recall"] * v["gt"]
        fp = tp / max(v["precision"], 1e-9) - tp
        sweep.append({"threshold": t, "recall": v["recall"], "precision": v["precision"],
                      "accuracy": (tp - fp) / max(v["gt"], 1)})
    best = max(sweep, key=lambda r: r["accuracy"])
    return best["threshold"], sweep


def _epoch_line(ev: dict) -> str:
    v = ev["val"]
    s = (f"epoch {ev['epoch']}: loss {ev['loss']['total']:.3f} (heat {ev['loss']['heat']:.3f}), "
         f"{ev['samples_per_s']:.0f} samples/s; validation sites recall {v['recall']:.3f} "
         f"precision {v['precision']:.3f} (0.5 m: {v['recall_0.5m']:.3f}), error "
         f"{v['err_mean_m']:.2f} m")
    if "photos" in ev:
        s += f"; photos recall {ev['photos']['recall']:.3f} precision {ev['photos']['precision']:.3f}"
    return s


def plot_curves(hist: dict, path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    ep = [e["epoch"] for e in hist["epochs"]]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for k in ("total", "heat", "off", "size", "yaw", "cls", "body", "vote", "height"):
        if hist["epochs"] and k in hist["epochs"][0]["loss"]:
            ax[0].plot(ep, [e["loss"][k] for e in hist["epochs"]], label=k)
    ax[0].set_yscale("log")
    ax[0].set_xlabel("epoch")
    ax[0].set_title("training loss")
    ax[0].legend()
    ax[1].plot(ep, [e["val"]["recall"] for e in hist["epochs"]], "b-", label="sim recall")
    ax[1].plot(ep, [e["val"]["precision"] for e in hist["epochs"]], "b--", label="sim precision")
    ax[1].plot(ep, [e["val"]["recall_0.5m"] for e in hist["epochs"]], "b:", label="sim recall 0.5 m")
    pe = [e for e in hist["epochs"] if "photos" in e]
    if pe:
        ax[1].plot([e["epoch"] for e in pe], [e["photos"]["recall"] for e in pe], "r.-",
                   label="photo recall")
        ax[1].plot([e["epoch"] for e in pe], [e["photos"]["precision"] for e in pe], "r.--",
                   label="photo precision")
    pk = [e for e in hist["epochs"] if "peak_decode" in e["val"]]
    if pk:
        ax[1].plot([e["epoch"] for e in pk], [e["val"]["peak_decode"]["recall"] for e in pk],
                   "g-", label="sim recall, peak decode")
    ax[1].set_ylim(0, 1)
    ax[1].set_xlabel("epoch")
    ax[1].set_title("validation (centre within 1 m)")
    ax[1].legend()
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ------------------------------------------------------------------------------ export
def export(model: nn.Module, cfg: TrainConfig, out: Path, name: str = "footprint",
           threshold: float = 0.3) -> Path:
    """ONNX with a static (1, IN_CH, grid, grid) input, BatchNorm folded, plus the sidecar
    ``<name>.json`` the runtime reads (input shape, cell size, classes, checksum)."""
    model.eval()
    x = torch.zeros(1, in_channels(cfg), cfg.grid, cfg.grid)
    path = out / f"{name}.onnx"
    torch.onnx.export(model, x, str(path), input_names=["grid"], output_names=["heads"],
                      opset_version=13, do_constant_folding=True, dynamo=False)
    _fold_onnx(path)
    spec = {"format": "rspu.footprint/1", "input": [1, in_channels(cfg), cfg.grid, cfg.grid],
            "cell_m": cfg.cell_m, "plane_m": cfg.plane_m, "outputs": out_channels(cfg),
            "stride": 4, "classes": list(CLASSES),
            "threshold": threshold, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "bytes": path.stat().st_size, "network": model.config}
    (out / f"{name}.json").write_text(json.dumps(spec, indent=1) + "\n")
    return path


def _fold_onnx(path: Path) -> None:
    """Keep the file lean: the exporter already folds BatchNorm into convolutions in eval
    mode with constant folding; only check the graph."""
    import onnx

    onnx.checker.check_model(onnx.load(str(path)))


def write_card(cfg: TrainConfig, hist: dict, frames: list, vframes: list, photos: list,
               out: Path, onnx: Path) -> None:
    last = hist["epochs"][-1] if hist["epochs"] else None
    n_obj = sum(int((f.objs[:, 7] >= samples.MIN_VISIBLE_PX).sum()) for f in frames)
    n_par = "?"
    try:
        import onnx as _o

        m = _o.load(str(onnx))
        n_par = sum(int(np.prod(t.dims)) for t in m.graph.initializer)
    except Exception:
        pass
    lines = [
        "# Footprint detector model card", "",
        f"- network: {json.dumps(cfg.widths)} channels at strides 2/4/8/16, extra convolutions "
        f"{json.dumps(cfg.depth)} (stride 4, 8, 16, decoder), decoder {cfg.head}, "
        f"heads at stride 4; {n_par} parameters; input {in_channels(cfg)}x{cfg.grid}x{cfg.grid} "
        f"(grid on the plane {cfg.plane_m:g} m above the road, {cfg.cell_m} m cells = "
        f"{cfg.grid * cfg.cell_m:g} m square)",
        f"- ONNX: `{onnx.name}`, {onnx.stat().st_size / 1e6:.2f} MB, sha256 in `{onnx.stem}.json`",
        f"- training data: random sites seeds {cfg.first_site}-{cfg.first_site + cfg.sites - 1} "
        f"({cfg.sites} sites x {cfg.frames_per_site} frames, {cfg.spacing_s:g} s apart: "
        f"{len(frames)} frames, {n_obj} visible vehicles)"
        + (f"; drone photos groups {cfg.drone_train_groups} ({len(photos)} photos, "
           f"{cfg.photo_frac:.0%} of samples)" if photos else ""),
        f"- validation: random sites {cfg.val_sites} ({len(vframes)} frames)"
        + (f"; drone photos groups {cfg.drone_val_groups}" if cfg.drone else ""),
        f"- training: {len(hist['epochs'])} epochs x {cfg.samples_per_epoch} samples "
        f"({cfg.crop}x{cfg.crop} crops, batch {cfg.batch}), AdamW lr {cfg.lr:g}, cosine; seed "
        f"{cfg.seed}",
        f"- time on this machine ({platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, {cfg.threads} threads): data {hist.get('data_s', 0) / 60:.1f} "
        f"min, training {hist.get('train_s', 0) / 60:.1f} min, total "
        f"{hist.get('total_s', 0) / 60:.1f} min (load average at the end "
        f"{os.getloadavg()[0]:.1f})", "",
        "| epoch | loss | sim recall | sim precision | recall 0.5 m | error m | photo recall | photo precision |",
        "|---|---|---|---|---|---|---|---|"]
    for e in hist["epochs"]:
        v, p = e["val"], e.get("photos", {})
        lines.append(f"| {e['epoch']} | {e['loss']['total']:.3f} | {v['recall']:.3f} | "
                     f"{v['precision']:.3f} | {v['recall_0.5m']:.3f} | {v['err_mean_m']:.2f} | "
                     f"{p.get('recall', float('nan')):.3f} | {p.get('precision', float('nan')):.3f} |")
    if "threshold" in hist:
        lines += ["", f"Score threshold {hist['threshold']['chosen']:g} (best (TP - FP) / "
                  "vehicles on the validation sites): " + ", ".join(
                      f"{r['threshold']:g}: R {r['recall']:.3f} P {r['precision']:.3f}"
                      for r in hist["threshold"]["sweep"])]
    if last and "full" in last["val"]:
        from .evaluate import HEADER, row

        lines += ["", "Last epoch on the validation sites (whole grids, threshold 0.3; "
                  "`rspu train --evaluate` prints the same table for any model):", "", HEADER,
                  row(f"epoch {last['epoch']}", last["val"]["full"])]
        if "peak_decode" in last["val"]:
            pk = last["val"]["peak_decode"]
            lines += ["", f"Decoded at the peak alone (no votes): recall {pk['recall']:.3f}, "
                      f"precision {pk['precision']:.3f}, error {pk['err_mean_m']:.2f} m."]
    if last:
        pc = last["val"]["per_class_recall"]
        lines += ["", "Validation recall per class (last epoch): "
                  + ", ".join(f"{k} {v:.3f}" if v is not None else f"{k} -" for k, v in pc.items())]
    lines += ["", "Reproduce: `rspu train " + " ".join(_cli_args(cfg)) + "`", ""]
    (out / "model_card.md").write_text("\n".join(lines))


def _cli_args(cfg: TrainConfig) -> list[str]:
    d = asdict(TrainConfig())
    out = []
    for k, v in asdict(cfg).items():
        if k in ("out", "cache", "workers", "loader_workers", "threads"):
            continue
        if v != d[k]:
            vv = ",".join(map(str, v)) if isinstance(v, list) else v
            out.append(f"--{k.replace('_', '-')} {vv}")
    return out
