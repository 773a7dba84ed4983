"""Network output -> footprints: 3x3 max-pool peaks of the centre heatmap, no NMS.

Everything is read at the peak cell: the sub-cell offset, log length and width, the long axis
from (sin 2a, cos 2a), the class from the class logits. Results are in input-grid cells (the
caller maps cells to metres or to photo pixels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .layout import CLASSES, OUT_CLS, OUT_HEAT, OUT_OFF, OUT_SIZE, OUT_YAW, STRIDE


@dataclass
class Boxes:
    """N decoded footprints: centre in input cells (col, row; cell centres at +0.5), size (m),
    long-axis yaw (deg clockwise from grid north, [0, 180)), class index and score."""

    col: np.ndarray
    row: np.ndarray
    length: np.ndarray
    width: np.ndarray
    yaw_deg: np.ndarray
    cls: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return len(self.score)

    def select(self, keep: np.ndarray) -> "Boxes":
        return Boxes(*(getattr(self, f)[keep] for f in self.__dataclass_fields__))

    @property
    def class_names(self) -> list[str]:
        return [CLASSES[int(c)] for c in self.cls]


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def decode(out: np.ndarray, threshold: float = 0.3, max_n: int = 400,
           stride: int = STRIDE) -> Boxes:
    """``out`` (N_OUT, H, W) raw network output of one image."""
    logit = np.ascontiguousarray(out[OUT_HEAT], np.float32)
    # peaks on the logit (monotone in the score): no exp over the whole map; a threshold of 0
    # or 1 (both valid settings: everything / nothing) stays finite
    t = min(max(float(threshold), 1e-6), 1.0 - 1e-6)
    lthr = math.log(t / (1.0 - t))
    mx = cv2.dilate(logit, np.ones((3, 3), np.uint8))
    rr, cc = np.nonzero((logit >= mx) & (logit >= lthr))
    if len(rr) > max_n:
        top = np.argsort(-logit[rr, cc])[:max_n]
        rr, cc = rr[top], cc[top]
    off = out[OUT_OFF][:, rr, cc]
    size = np.exp(out[OUT_SIZE][:, rr, cc])
    yv = out[OUT_YAW][:, rr, cc]
    yaw = (np.degrees(0.5 * np.arctan2(yv[0], yv[1]))) % 180.0
    cls = np.argmax(out[OUT_CLS][:, rr, cc], axis=0) if len(rr) else np.zeros(0, int)
    return Boxes(col=(cc + 0.5 + off[0]) * stride, row=(rr + 0.5 + off[1]) * stride,
                 length=size[0], width=size[1], yaw_deg=yaw, cls=cls,
                 score=sigmoid(logit[rr, cc]))


def footprint_corners(cx: float, cy: float, yaw_deg: float, length: float, width: float
                      ) -> np.ndarray:
    """(4, 2) corners in a north-up frame (x east, y north) of a footprint of yaw clockwise
    from north."""
    h = math.radians(yaw_deg)
    u = np.array([math.sin(h), math.cos(h)])
    v = np.array([u[1], -u[0]])
    c = np.array([cx, cy])
    a, b = 0.5 * length * u, 0.5 * width * v
    return np.array([c + a + b, c + a - b, c - a - b, c - a + b])


def decode_votes(out: np.ndarray, threshold: float, cell_m: float, hc: float,
                 origin: tuple[float, float] | None, stride: int = STRIDE, **vote_kw) -> Boxes:
    """:func:`decode`, then each peak moved to the body-weighted mean of the dense votes near
    it (models with the vote heads; :mod:`rspu.detector.votes`)."""
    from .layout import OUT_BODY, OUT_VOTE
    from .votes import refine

    b = decode(out, threshold, stride=stride)
    if not len(b) or out.shape[0] <= OUT_BODY:
        return b
    c, r, _ = refine(b.col, b.row, out[OUT_BODY], out[OUT_VOTE], stride, cell_m, hc, origin,
                     **vote_kw)
    b.col, b.row = c, r
    return b
