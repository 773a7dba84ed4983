"""The network's input channels, built the same way by training and at run time.

Two layouts (the model's description names its own by its input channel count):

- ``v1`` (6 channels, the first shipped model): B, G, R in [-0.5, 0.5] times validity; east and
  north offset of the cell from the pole foot over the camera height; validity.
- ``v2`` (13 channels): the six of ``v1``; range over the camera height, cos and sin of the
  bearing from the pole foot (a fully convolutional net cannot otherwise tell which way and how
  far a body leans: the lean of a point at height h is r h / (Hc - h) along the bearing); the
  site's background estimate B, G, R (the empty road on the same grid, 0 where unknown) and
  where it is known (0/1). With the background the net can learn "what differs from this road,
  and how to split and place it", a cue that is nearly the same in a render and on a real
  street; without one (start-up, a photo) the known channel says so and the net falls back on
  appearance. A top-down photo has no lean: its geometry channels are all 0.
"""

from __future__ import annotations

import numpy as np

V1_CH = 6
V2_CH = 13
LAYOUTS = {V1_CH: "v1", V2_CH: "v2"}

# v2 channel indices
C_IMG = slice(0, 3)
C_EN = slice(3, 5)
C_VALID = 5
C_RANGE = 6
C_BEAR = slice(7, 9)
C_BG = slice(9, 12)
C_BG_KNOWN = 12


def geometry(size: int | tuple[int, int], cell_m: float, hc: float,
             origin: tuple[float, float] | None = None) -> np.ndarray:
    """(5, H, W) float32: east/Hc, north/Hc, range/Hc, cos and sin of the bearing (east =
    cos) of each cell centre from the pole foot, which lies at input-cell coordinates
    ``origin`` (col, row; default the grid centre). ``hc`` <= 0: a top-down view, all 0."""
    h, w = (size, size) if isinstance(size, int) else size
    if hc <= 0:
        return np.zeros((5, h, w), np.float32)
    oc, orow = origin if origin is not None else (w / 2.0, h / 2.0)
    east = ((np.arange(w) + 0.5 - oc) * cell_m)[None, :].repeat(h, 0)
    north = (-(np.arange(h) + 0.5 - orow) * cell_m)[:, None].repeat(w, 1)
    r = np.hypot(east, north)
    rs = np.maximum(r, 1e-6)
    return np.stack([east / hc, north / hc, r / hc, east / rs, north / rs]).astype(np.float32)


def fill(out: np.ndarray, img: np.ndarray, valid: np.ndarray, geom: np.ndarray,
         bg: np.ndarray | None = None, bg_known: np.ndarray | None = None) -> np.ndarray:
    """Write the network input into ``out`` ((C, H, W) float32, C = 6 or 13).

    ``img``/``bg`` (H, W, 3) uint8 grid images, ``valid``/``bg_known`` (H, W) 0/1 (any
    dtype), ``geom`` from :func:`geometry`. ``bg`` None: the background is unknown
    everywhere."""
    fill_fixed(out, valid, geom)
    return fill_frame(out, img, valid, bg, bg_known)


def fill_fixed(out: np.ndarray, valid: np.ndarray, geom: np.ndarray) -> np.ndarray:
    """The channels that are the same in every frame of one camera (position, validity,
    range, bearing): written once per camera at run time (:func:`fill` writes them too)."""
    c = out.shape[0]
    if c not in LAYOUTS:
        raise ValueError(f"{c} input channels: rspu knows {sorted(LAYOUTS)}")
    out[C_EN] = geom[0:2]
    out[C_VALID] = valid.astype(np.float32, copy=False)
    if c == V2_CH:
        out[C_RANGE] = geom[2]
        out[C_BEAR] = geom[3:5]
    return out


def fill_frame(out: np.ndarray, img: np.ndarray, valid: np.ndarray,
               bg: np.ndarray | None = None, bg_known: np.ndarray | None = None) -> np.ndarray:
    """The channels that change per frame (the image; v2: the background and where it is
    known), beside fixed channels :func:`fill_fixed` wrote."""
    c = out.shape[0]
    if c not in LAYOUTS:
        raise ValueError(f"{c} input channels: rspu knows {sorted(LAYOUTS)}")
    v = valid.astype(np.float32, copy=False)
    out[C_IMG] = img.transpose(2, 0, 1)
    out[C_IMG] *= 1.0 / 255.0
    out[C_IMG] -= 0.5
    out[C_IMG] *= v[None]
    if c == V1_CH:
        return out
    if bg is None:
        out[C_BG] = 0.0
        out[C_BG_KNOWN] = 0.0
        return out
    k = v if bg_known is None else v * bg_known.astype(np.float32, copy=False)
    out[C_BG] = bg.transpose(2, 0, 1)
    out[C_BG] *= 1.0 / 255.0
    out[C_BG] -= 0.5
    out[C_BG] *= k[None]
    out[C_BG_KNOWN] = k
    return out


def build(img: np.ndarray, valid: np.ndarray, geom: np.ndarray, channels: int = V2_CH,
          bg: np.ndarray | None = None, bg_known: np.ndarray | None = None) -> np.ndarray:
    """A new (C, H, W) float32 input (see :func:`fill`)."""
    out = np.empty((channels,) + img.shape[:2], np.float32)
    return fill(out, img, valid, geom, bg, bg_known)
