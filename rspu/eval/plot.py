"""The ``rspu eval --plot`` figure: where the tracks went, how far off they were, pixel scores.

Kept apart from the scoring so that matplotlib is imported only when a plot is asked for.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .tracking import TrackPaths


def _first_frame(gt_dir: Path) -> np.ndarray | None:
    """First video frame as RGB (for a small inset), or None."""
    import cv2

    for name in ("background.png",):
        p = gt_dir / name
        if p.exists():
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is not None:
                return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    v = gt_dir / "video.mp4"
    if v.exists():
        cap = cv2.VideoCapture(str(v))
        ok, img = cap.read()
        cap.release()
        if ok:
            return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    inp = sorted((gt_dir / "input").glob("in*.jpg")) if (gt_dir / "input").is_dir() else []
    if inp:
        img = cv2.imread(str(inp[0]), cv2.IMREAD_COLOR)
        if img is not None:
            return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return None


def plot(res: dict, gt_dir: Path, out: str | Path, paths: TrackPaths | None = None) -> None:
    """The figure of ``rspu eval``'s result ``res``; ``paths`` (tracking.scored_paths) are the
    trajectories drawn (none without them)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, px = res.get("tracking"), res.get("pixels")
    fig = plt.figure(figsize=(14, 6.5) if t else (7, 4), dpi=100)
    if t:
        gs = fig.add_gridspec(2, 2, width_ratios=[1.15, 1], height_ratios=[2, 1] if px else [1, 0.001])
        ax = fig.add_subplot(gs[:, 0])
        _trajectories(ax, t, gt_dir, paths or TrackPaths({}, {}))
        axb = fig.add_subplot(gs[0, 1])
        _error_bars(axb, t)
        if px:
            _pixel_table(fig.add_subplot(gs[1, 1]), px)
    else:
        gs = fig.add_gridspec(1, 2, width_ratios=[1, 1.3])
        img = _first_frame(gt_dir)
        axi = fig.add_subplot(gs[0, 0])
        if img is not None:
            axi.imshow(img)
        axi.set_title(gt_dir.name, fontsize=9)
        axi.axis("off")
        _pixel_table(fig.add_subplot(gs[0, 1]), px)
    fig.tight_layout()
    import io as _io

    from ..io.atomic import write_bytes_atomic

    buf = _io.BytesIO()  # rendered in memory, then renamed into place: never a torn figure
    fig.savefig(buf, format=Path(out).suffix.lstrip(".").lower() or "png")
    plt.close(fig)
    write_bytes_atomic(out, buf.getvalue())


def _trajectories(ax, t: dict, gt_dir: Path, paths: TrackPaths) -> None:
    pr = t["params"]
    pf = pr["pole_foot"]
    first = True
    for path in paths.gt.values():
        a = np.asarray(path)
        ax.plot(a[:, 0], a[:, 1], "-", color="tab:blue", lw=2.2, alpha=0.55,
                label="ground truth (scored)" if first else None)
        first = False
    first = True
    for path in paths.tracks.values():
        a = np.asarray(path)
        ax.plot(a[:, 0], a[:, 1], "-", color="tab:orange", lw=0.9,
                label="tracks" if first else None)
        first = False
    th = np.linspace(0, 2 * np.pi, 256)
    r = pr["range_m"]
    ax.plot(pf[0] + r * np.cos(th), pf[1] + r * np.sin(th), "k--", lw=0.8,
            label=f"scored range {r:g} m")
    ax.plot([pf[0]], [pf[1]], "k^", ms=8, label="pole")
    ax.set_aspect("equal")
    lim = r * 1.08
    ax.set_xlim(pf[0] - lim, pf[0] + lim)
    ax.set_ylim(pf[1] - lim, pf[1] + lim)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title(f"MOTA {_n(t['mota'])}  MOTP {_n(t['motp_m'])} m  IDF1 {_n(t['idf1'])}  "
                 f"IDSW {t['idsw']}  FP {t['fp']}  FN {t['fn']}", fontsize=10)
    img = _first_frame(gt_dir)
    if img is not None:
        ins = ax.inset_axes([0.74, 0.74, 0.25, 0.25])
        ins.imshow(img)
        ins.set_xticks([])
        ins.set_yticks([])


def _error_bars(ax, t: dict) -> None:
    bands = t["error_by_range"]
    x = np.arange(len(bands))
    mean = [b["mean"] if b["mean"] is not None else 0.0 for b in bands]
    p95 = [b["p95"] if b["p95"] is not None else 0.0 for b in bands]
    ax.bar(x - 0.2, mean, 0.4, label="mean", color="tab:blue")
    ax.bar(x + 0.2, p95, 0.4, label="p95", color="tab:red", alpha=0.7)
    for k, b in enumerate(bands):
        ax.text(k, max(mean[k], p95[k]), f"n={b['n']}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, [f"{b['lo_m']:g}-{b['hi_m']:g}" for b in bands])
    ax.set_xlabel("ground distance from the pole (m)")
    ax.set_ylabel("position error (m)")
    e = t["error_m"]
    ax.set_title(f"positioning error: mean {_n(e['mean'])} m, median {_n(e['median'])} m, "
                 f"p95 {_n(e['p95'])} m", fontsize=10)
    top = max(mean + p95 + [0.1])
    ax.set_ylim(0, top * 1.25)
    ax.legend(fontsize=8, loc="upper left", ncol=2)
    ax.grid(axis="y", alpha=0.3)


def _pixel_table(ax, px: dict) -> None:
    ax.axis("off")
    rows = [["frames", f"{px['first']}-{px['last']} ({px['frames']})"],
            ["TP / FP", f"{px['tp']} / {px['fp']}"], ["TN / FN", f"{px['tn']} / {px['fn']}"],
            ["precision", _n(px["precision"], 4)], ["recall", _n(px["recall"], 4)],
            ["FPR / FNR", f"{_n(px['fpr'], 4)} / {_n(px['fnr'], 4)}"],
            ["PWC", _n(px["pwc"], 4)], ["F-measure", _n(px["f_measure"], 4)]]
    tab = ax.table(cellText=rows, colLabels=["pixels (CDnet rules)", ""], loc="center",
                   cellLoc="left")
    tab.auto_set_font_size(False)
    tab.set_fontsize(9)
    tab.scale(1, 1.25)


def _n(v: float | None, nd: int = 3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"
