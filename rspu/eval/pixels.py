"""Pixel scores of foreground masks, by the CDnet 2014 comparator.

Frames inside ``temporalROI.txt``, pixels inside ``ROI.bmp``; ground-truth 85 (outside ROI) and
170 (unknown) are skipped, 50 (shadow) is background, 255 is foreground; counts are summed over
the sequence before the ratios.
"""

from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .inputs import EvalError

# CDnet ground-truth value -> 0 background, 2 foreground, 4 not scored; adding the predicted bit
# (0/1) gives one code per (truth, prediction) pair, counted with a single histogram per frame
_CDNET_LUT = np.zeros(256, np.uint8)
_CDNET_LUT[255] = 2
_CDNET_LUT[85] = 4
_CDNET_LUT[170] = 4


class MissingMask(EvalError):
    def __init__(self, frame: int, path: Path) -> None:
        self.frame = frame
        super().__init__(f"predicted mask for scored frame {frame} is missing: {path}")


def temporal_roi(gt_dir: Path) -> tuple[int, int] | None:
    f = gt_dir / "temporalROI.txt"
    if not f.exists():
        return None
    a = f.read_text().split()
    try:
        first, last = int(a[0]), int(a[1])
    except (IndexError, ValueError):
        raise EvalError(f"{f}: expected two frame numbers 'FIRST LAST', got {' '.join(a)!r}") \
            from None
    if not 1 <= first <= last:
        raise EvalError(f"{f}: frames {first}-{last}: need 1 <= FIRST <= LAST")
    return first, last


def pixel_metrics(gt_dir: str | Path, mask_dir: str | Path, frames: tuple[int, int] | None = None,
                  workers: int = 2) -> dict:
    """CDnet 2014 counts summed over the scored frames (1-based file numbers).

    ``frames`` defaults to ``temporalROI.txt`` or, without it, every ``groundtruth/gt*.png``.
    Raises MissingMask for the first scored frame without ``bin%06d.png``.
    """
    import cv2

    gt_dir, mask_dir = Path(gt_dir), Path(mask_dir)
    gdir = gt_dir / "groundtruth"
    if frames is None:
        frames = temporal_roi(gt_dir)
    if frames is None:
        nums = sorted(int(f.stem[2:]) for f in gdir.glob("gt[0-9]*.png"))
        if not nums:
            raise EvalError(f"no ground-truth masks in {gdir}")
        frames = (nums[0], nums[-1])
    first, last = frames
    todo = list(range(first, last + 1))
    for n in todo:  # fail before any work, with the first missing frame
        if not (mask_dir / f"bin{n:06d}.png").exists():
            raise MissingMask(n, mask_dir / f"bin{n:06d}.png")
        if not (gdir / f"gt{n:06d}.png").exists():
            raise EvalError(f"ground-truth mask for scored frame {n} is missing: {gdir}/gt{n:06d}.png")

    roi_img = None
    roi_path = gt_dir / "ROI.bmp"
    if roi_path.exists():
        roi_img = cv2.imread(str(roi_path), cv2.IMREAD_GRAYSCALE)
    state: dict = {"roi_out": None, "shape": None, "resized": 0}

    def count(n: int) -> np.ndarray:
        g = cv2.imread(str(gdir / f"gt{n:06d}.png"), cv2.IMREAD_GRAYSCALE)
        b = cv2.imread(str(mask_dir / f"bin{n:06d}.png"), cv2.IMREAD_GRAYSCALE)
        if g is None:
            raise EvalError(f"cannot read {gdir}/gt{n:06d}.png")
        if b is None:
            raise EvalError(f"cannot read {mask_dir}/bin{n:06d}.png")
        if b.shape != g.shape:
            b = cv2.resize(b, (g.shape[1], g.shape[0]), interpolation=cv2.INTER_NEAREST)
            state["resized"] += 1
        code = cv2.LUT(g, _CDNET_LUT)
        ro = _roi_out(g.shape)
        if ro is not None:
            code = cv2.max(code, ro)
        _, pos = cv2.threshold(b, 127, 1, cv2.THRESH_BINARY)
        code = cv2.add(code, pos)
        if code.size < 1 << 24:  # calcHist counts in float32: exact below 2^24 pixels
            h = cv2.calcHist([code], [0], None, [6], [0, 6]).ravel()
        else:
            h = np.bincount(code.ravel(), minlength=6)
        # codes: 0 bg/neg (TN), 1 bg/pos (FP), 2 fg/neg (FN), 3 fg/pos (TP), 4-5 not scored
        return np.array([h[3], h[1], h[0], h[2]], np.int64)

    def _roi_out(shape: tuple[int, int]) -> np.ndarray | None:
        if roi_img is None:
            return None
        if state["shape"] != shape:  # computed once (per GT size)
            r = roi_img
            if r.shape != shape:
                r = cv2.resize(r, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
            state["roi_out"] = np.where(r > 127, 0, 4).astype(np.uint8)
            state["shape"] = shape
        return state["roi_out"]

    if todo:
        _roi_out(cv2.imread(str(gdir / f"gt{todo[0]:06d}.png"), cv2.IMREAD_GRAYSCALE).shape)
    with ThreadPoolExecutor(max_workers=max(1, workers)) as ex:
        tot = sum(ex.map(count, todo), np.zeros(4, np.int64))
    if state["resized"]:
        print(f"rspu eval: warning: {state['resized']} predicted masks differ in size from the "
              "ground truth; resized with nearest neighbour", file=sys.stderr)
    tp, fp, tn, fn = (int(x) for x in tot)
    return {"frames": len(todo), "first": first, "last": last, **cdnet_ratios(tp, fp, tn, fn)}


def cdnet_ratios(tp: int, fp: int, tn: int, fn: int) -> dict:
    """The CDnet 2014 ratios from summed counts.

    FNR is FN / (TP + FN) (= 1 - recall), as in the CDnet code. The thesis prints FN / (FP + TN),
    which is a typo (that denominator is the number of negatives).
    """
    def div(a: float, b: float) -> float | None:
        return a / b if b else None

    prec, rec = div(tp, tp + fp), div(tp, tp + fn)
    total = tp + fp + tn + fn
    f = (2 * prec * rec / (prec + rec)) if prec is not None and rec is not None and prec + rec else None
    return {"tp": tp, "fp": fp, "tn": tn, "fn": fn, "precision": prec, "recall": rec,
            "specificity": div(tn, tn + fp), "fpr": div(fp, fp + tn), "fnr": div(fn, tp + fn),
            "pwc": div(100.0 * (fp + fn), total), "f_measure": f}
