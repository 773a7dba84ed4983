"""The detector alone on rendered validation sites, and its oracles (numpy + OpenCV; no torch).

``score`` runs a model (any ``infer(blob) -> heads`` callable: the ONNX file through
``cv2.dnn`` or a PyTorch module) over whole validation grids and reports recall and precision
within 1 m and 3 m of the true footprint centre, the matched error, recall per 10 m band and
per class. ``oracle`` replaces one head at a time by the truth (peak positions, sub-cell
offsets, the votes) so the term that holds the error is named by a number; sizes and yaw do
not move a centre, so their errors are reported instead of an oracle of them.

``rspu train --evaluate MODEL.onnx`` prints these tables (see ``rspu.cmd.train``).
"""

from __future__ import annotations

import numpy as np

from ..detector import channels
from ..detector.decode import decode, decode_votes
from ..detector.layout import (CLASSES, OUT_BODY, OUT_HEAT, OUT_OFF, OUT_VOTE, STRIDE)
from .samples import MIN_VISIBLE_PX, SimFrame, match_centres
from .targets import make_targets

BANDS_M = (0, 10, 20, 30, 40, 50, 60)
ORACLES = ("none", "peaks", "offsets", "peaks+offsets", "votes", "peaks+votes")


def frame_input(fr: SimFrame, size: int, cell_m: float, in_ch: int,
                background: bool = True) -> np.ndarray:
    """(1, C, S, S) input of a whole validation grid (no augmentation); v2 with the frame's
    rendered empty road as the background unless ``background`` is False."""
    geom = channels.geometry(size, cell_m, fr.hc)
    bg = fr.bg if (background and in_ch == channels.V2_CH) else None
    return channels.build(fr.img, fr.valid, geom, in_ch, bg)[None]


def _truth(fr: SimFrame, size: int, cell_m: float, range_m: float) -> dict:
    half = 0.5 * size * cell_m
    o = fr.objs
    col = (o[:, 0] + half) / cell_m
    row = (half - o[:, 1]) / cell_m
    seen = o[:, 7] >= MIN_VISIBLE_PX
    t = make_targets(np.stack([col, row, o[:, 2], o[:, 3], o[:, 4], o[:, 5]], 1)[seen],
                     np.stack([col, row, o[:, 2], o[:, 3]], 1)[~seen], size, cell_m)
    if fr.ids is not None:
        from .votes import vote_targets

        t |= vote_targets(fr.ids, np.stack([col, row], 1), o[:, 6], seen, STRIDE, cell_m,
                          fr.hc, (size / 2.0, size / 2.0))
    return t


def apply_oracle(out: np.ndarray, truth: dict, oracle: str) -> np.ndarray:
    out = out.copy()
    if "peaks" in oracle:
        h = np.clip(truth["heat"], 1e-4, 1 - 1e-4)
        out[OUT_HEAT] = np.log(h / (1 - h))
    if "offsets" in oracle:
        m = truth["reg_w"] > 0
        for ch in (0, 1):
            out[OUT_OFF.start + ch][m] = truth["reg"][ch][m]
    if "votes" in oracle:
        if out.shape[0] <= OUT_BODY or "votes" not in truth:
            raise ValueError("the votes oracle needs a model with vote heads and vehicle ids")
        b = truth["body"] > 0
        out[OUT_BODY] = np.where(b, 9.0, -9.0)
        for ch in (0, 1):
            out[OUT_VOTE.start + ch][b] = truth["votes"][ch][b]
    return out


def score(infer, frames: list[SimFrame], size: int, cell_m: float, in_ch: int,
          threshold: float = 0.3, range_m: float = 60.0, oracle: str = "none",
          use_votes: bool = True, background: bool = True, cache: dict | None = None,
          vote_kw: dict | None = None) -> dict:
    """Detector-alone numbers on whole grids (see the module's docstring). ``cache``: a
    dict that keeps the network's outputs per frame (another threshold or decode of the same
    model reuses them)."""
    half = 0.5 * size * cell_m
    gates = (1.0, 3.0)
    tp = {g: 0 for g in gates}
    fp = {g: 0 for g in gates}
    n_gt = 0
    errs: list[float] = []
    errs_r: list[float] = []  # signed radial error (m): + = beyond the true centre
    band = np.zeros((len(BANDS_M) - 1, 2))
    per_cls = np.zeros((len(CLASSES), 2))
    yaw_err: list[float] = []
    len_err: list[float] = []
    for fi, fr in enumerate(frames):
        key = (fi, background)
        if cache is not None and key in cache:
            out = cache[key]
        else:
            out = infer(frame_input(fr, size, cell_m, in_ch, background))
            if cache is not None:
                cache[key] = out
        if oracle != "none":
            out = apply_oracle(out, _truth(fr, size, cell_m, range_m), oracle)
        if use_votes and out.shape[0] > OUT_BODY:
            b = decode_votes(out, threshold, cell_m, fr.hc, (size / 2.0, size / 2.0),
                             **(vote_kw or {}))
        else:
            b = decode(out, threshold)
        det = np.stack([b.col * cell_m - half, half - b.row * cell_m], 1)
        keep = np.hypot(det[:, 0], det[:, 1]) <= range_m + 1.0
        det = det[keep]
        bk = b.select(keep)
        o = fr.objs
        r = np.hypot(o[:, 0], o[:, 1])
        care = (r <= range_m) & (o[:, 7] >= MIN_VISIBLE_PX)
        dont = ~care & (r <= range_m + 3.0)
        g = o[care]
        n_gt += len(g)
        for gate in gates:
            gi, di, dd = match_centres(g[:, :2], det, gate)
            left = np.setdiff1d(np.arange(len(det)), di)
            _, dj, _ = match_centres(o[dont][:, :2], det[left], gate)
            rest = np.setdiff1d(left, left[dj])  # neither a vehicle that counts nor don't-care
            fp[gate] += int(np.sum(np.hypot(det[rest, 0], det[rest, 1]) <= range_m))
            tp[gate] += len(gi)
            if gate == 1.0:
                errs.extend(dd.tolist())
                rg = np.hypot(g[gi, 0], g[gi, 1])
                u = g[gi, :2] / np.maximum(rg, 1e-6)[:, None]
                errs_r.extend(((det[di] - g[gi, :2]) * u).sum(1).tolist())
                rr = np.hypot(g[:, 0], g[:, 1])
                for k in range(len(BANDS_M) - 1):
                    m = (rr >= BANDS_M[k]) & (rr < BANDS_M[k + 1])
                    band[k, 1] += m.sum()
                    band[k, 0] += np.isin(np.nonzero(m)[0], gi).sum()
                for k in range(len(CLASSES)):
                    m = g[:, 5] == k
                    per_cls[k, 1] += m.sum()
                    per_cls[k, 0] += np.isin(np.nonzero(m)[0], gi).sum()
                for a, c in zip(gi, di):  # axis error (180 deg ambiguous) and length error
                    d = abs((float(bk.yaw_deg[c]) - float(g[a, 4])) % 180.0)
                    yaw_err.append(min(d, 180.0 - d))
                    len_err.append(abs(float(bk.length[c]) - float(g[a, 2])))
    res = {"gt": n_gt, "oracle": oracle, "threshold": threshold}
    for gate in gates:
        res[f"recall_{gate:g}m"] = tp[gate] / max(n_gt, 1)
        res[f"precision_{gate:g}m"] = tp[gate] / max(tp[gate] + fp[gate], 1)
    res["err_mean_m"] = float(np.mean(errs)) if errs else float("nan")
    res["err_p95_m"] = float(np.percentile(errs, 95)) if errs else float("nan")
    res["radial_bias_m"] = float(np.mean(errs_r)) if errs_r else float("nan")
    res["band_recall"] = [float(a / b) if b else None for a, b in band]
    res["band_n"] = [int(b) for _, b in band]
    res["class_recall"] = {c: (float(per_cls[k, 0] / per_cls[k, 1]) if per_cls[k, 1] else None)
                           for k, c in enumerate(CLASSES)}
    res["class_n"] = {c: int(per_cls[k, 1]) for k, c in enumerate(CLASSES)}
    res["yaw_err_p50_deg"] = float(np.median(yaw_err)) if yaw_err else float("nan")
    res["len_err_mean_m"] = float(np.mean(len_err)) if len_err else float("nan")
    return res


def row(name: str, r: dict) -> str:
    bands = " / ".join("-" if v is None else f"{v:.2f}" for v in r["band_recall"])
    cls = " / ".join("-" if v is None else f"{v:.2f}" for v in r["class_recall"].values())
    return (f"| {name} | {r['recall_1m']:.3f} | {r['precision_1m']:.3f} | {r['recall_3m']:.3f} | "
            f"{r['precision_3m']:.3f} | {r['err_mean_m']:.2f} | {r['err_p95_m']:.2f} | "
            f"{r['radial_bias_m']:+.2f} | {bands} | {cls} | {r['yaw_err_p50_deg']:.1f} |")


HEADER = ("| run | R 1 m | P 1 m | R 3 m | P 3 m | err m | p95 m | radial bias m | "
          "R 1 m per 10 m band 0-60 | R 1 m car / van / truck / bus | yaw p50 deg |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|")


def onnx_infer(path: str):
    """``infer`` of an ONNX model through OpenCV (the run-time backend)."""
    import cv2

    net = cv2.dnn.readNetFromONNX(str(path))

    def infer(blob: np.ndarray) -> np.ndarray:
        net.setInput(np.ascontiguousarray(blob, np.float32))
        return net.forward()[0]

    return infer
