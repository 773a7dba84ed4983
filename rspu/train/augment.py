"""Looks the network will not meet in training, and a background estimate as a real one is.

All on road-plane grid crops (numpy/OpenCV, one generator per sample):

- :func:`recolour_vehicles`: per-vehicle colour (channel mixing, gain), dark cars in shade,
  noise texture; uses the renderer's own per-vehicle pixels, so no paint is the cue.
- :func:`road_looks`: a low-frequency tint and texture over the road, the same in the frame
  and its background (what both show is road, whatever it looks like).
- :func:`hard_negatives`: markings drawn on the road plane (arrows, crosswalk bars, text,
  manholes, tree beds, checkered paving): in the frame and the background alike, sometimes
  in the frame only (something new that is not a vehicle).
- :func:`degrade_background`: the empty-road render made into an estimate: ghosts of other
  moments' vehicles and sometimes of this frame's (a vehicle a real estimate absorbed), an
  exposure and tint change, blur, noise and a pixel of misregistration; and background
  dropout (whole crop, or patches, "unknown").
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def recolour_vehicles(img: np.ndarray, ids: np.ndarray, rng: np.random.Generator,
                      p: float = 0.4) -> np.ndarray:
    """``img`` (H, W, 3) uint8, ``ids`` (H, W) vehicle index + 1 (0 = none)."""
    present = np.unique(ids)
    present = present[present > 0]
    if not len(present):
        return img
    out = img.astype(np.float32)
    for v in present:
        u = rng.random()
        if u > p:
            continue
        m = ids == v
        px = out[m]
        if u < 0.12 * p / 0.4:  # dark car in shade
            px = px * rng.uniform(0.18, 0.5)
        elif u < 0.2 * p / 0.4:  # a texture of its own
            base = rng.uniform(20, 235, 3)
            px = base[None, :] + rng.normal(0, rng.uniform(4, 30), px.shape)
        else:  # channel mixing about a random permutation, and a gain
            M = np.eye(3)[rng.permutation(3)] * rng.uniform(0.6, 1.0) + rng.uniform(0, 0.25, (3, 3))
            M /= M.sum(1, keepdims=True)
            px = px @ M.T * rng.uniform(0.6, 1.3)
        out[m] = px
    return np.clip(out, 0, 255).astype(np.uint8)


def _smooth_field(h: int, w: int, rng: np.random.Generator, cells: int, amp: float) -> np.ndarray:
    z = rng.normal(0, 1, (cells, cells)).astype(np.float32)
    return cv2.resize(z, (w, h), interpolation=cv2.INTER_CUBIC) * amp


def road_looks(img: np.ndarray, bg: np.ndarray | None, ids: np.ndarray,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray | None]:
    """The same tint and texture over the road in the frame and in its background."""
    h, w = img.shape[:2]
    gain = (1.0 + _smooth_field(h, w, rng, int(rng.integers(3, 12)), rng.uniform(0.03, 0.15)))
    gain = gain[..., None] * rng.uniform(0.8, 1.2, 3)[None, None, :].astype(np.float32)
    add = _smooth_field(h, w, rng, int(rng.integers(20, 60)), rng.uniform(0, 8))[..., None]
    road = (ids == 0)[..., None]
    f = img.astype(np.float32)
    f = np.where(road, f * gain + add, f)
    out_bg = None
    if bg is not None:
        out_bg = np.clip(bg.astype(np.float32) * gain + add, 0, 255).astype(np.uint8)
    return np.clip(f, 0, 255).astype(np.uint8), out_bg


def _marking_layer(h: int, w: int, rng: np.random.Generator, n: int, cell_m: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 paint and (H, W) uint8 coverage of ``n`` markings of random kinds
    (sizes in metres, ``cell_m`` per grid cell)."""
    paint = np.zeros((h, w, 3), np.uint8)
    cov = np.zeros((h, w), np.uint8)
    s = 1.0 / cell_m
    for _ in range(n):
        kind = int(rng.integers(7))
        c = (float(rng.uniform(0, w)), float(rng.uniform(0, h)))
        a = float(rng.uniform(0, 2 * math.pi))
        col = ((228, 230, 230) if rng.random() < 0.7 else (60, 190, 220))
        col = tuple(float(v) * rng.uniform(0.7, 1.05) for v in col)
        ca, sa = math.cos(a), math.sin(a)

        def pts(local):
            q = np.asarray(local, float) * s
            return np.round(np.stack([c[0] + q[:, 0] * ca - q[:, 1] * sa,
                                      c[1] + q[:, 0] * sa + q[:, 1] * ca], 1) * 16).astype(np.int32)

        lay = np.zeros((h, w), np.uint8)
        if kind == 0:  # arrow
            L = rng.uniform(3.0, 6.0)
            poly = [(-0.12, 0), (0.12, 0), (0.12, L * 0.64), (0.45, L * 0.64), (0, L),
                    (-0.45, L * 0.64), (-0.12, L * 0.64)]
            cv2.fillPoly(lay, [pts(poly)], 1, cv2.LINE_AA, shift=4)
        elif kind == 1:  # crosswalk bars
            k = int(rng.integers(2, 7))
            bl = rng.uniform(2.5, 4.5)
            for i in range(k):
                x = i * 1.1
                cv2.fillPoly(lay, [pts([(x, 0), (x + 0.5, 0), (x + 0.5, bl), (x, bl)])], 1,
                             cv2.LINE_AA, shift=4)
        elif kind == 2:  # text on the road
            txt = "".join(chr(int(rng.integers(65, 91))) for _ in range(int(rng.integers(2, 6))))
            scale = rng.uniform(0.6, 1.6)
            M = cv2.getRotationMatrix2D(c, math.degrees(a), 1.0)
            tmp = np.zeros((h, w), np.uint8)
            cv2.putText(tmp, txt, (int(c[0]), int(c[1])), cv2.FONT_HERSHEY_SIMPLEX, scale, 1,
                        int(rng.integers(1, 4)), cv2.LINE_AA)
            lay = cv2.warpAffine(tmp, M, (w, h), flags=cv2.INTER_NEAREST)
        elif kind == 3:  # manhole / drain
            r = rng.uniform(0.3, 0.6) * s
            cv2.circle(lay, (int(c[0]), int(c[1])), int(max(r, 1)), 1, -1, cv2.LINE_AA)
            col = tuple(float(v) for v in rng.uniform(40, 90) * np.ones(3))
        elif kind == 4:  # tree bed / planter: a dark green-brown textured patch
            sz = rng.uniform(1.2, 3.5, 2)
            cv2.fillPoly(lay, [pts([(0, 0), (sz[0], 0), (sz[0], sz[1]), (0, sz[1])])], 1,
                         cv2.LINE_AA, shift=4)
            col = tuple(float(v) for v in (rng.uniform(20, 60), rng.uniform(40, 110),
                                           rng.uniform(30, 80)))
        elif kind == 5:  # checkered / brick paving
            sz = rng.uniform(2.0, 6.0, 2)
            cv2.fillPoly(lay, [pts([(0, 0), (sz[0], 0), (sz[0], sz[1]), (0, sz[1])])], 1,
                         cv2.LINE_AA, shift=4)
            q = max(1, int(rng.uniform(0.3, 0.8) * s))
            yy, xx = np.mgrid[0:h, 0:w]
            chk = (((xx // q) + (yy // q)) % 2).astype(np.uint8)
            lay = lay * (1 + chk)  # two tones
            col = tuple(float(v) for v in rng.uniform(60, 200, 3))
        else:  # a dark or light patch (repair, oil, puddle)
            ax = (int(rng.uniform(0.4, 2.5) * s), int(rng.uniform(0.3, 1.5) * s))
            cv2.ellipse(lay, (int(c[0]), int(c[1])), ax, math.degrees(a), 0, 360, 1, -1,
                        cv2.LINE_AA)
            col = tuple(float(v) for v in rng.uniform(20, 160) * np.ones(3))
        m = lay > 0
        base = np.array(col, np.float32)
        tone = np.where(lay[m] == 2, 0.65, 1.0)[:, None]
        paint[m] = np.clip(base[None, :] * tone + rng.normal(0, 5, (m.sum(), 3)), 0, 255)
        cov[m] = 1
    return paint, cov


def hard_negatives(img: np.ndarray, bg: np.ndarray | None, ids: np.ndarray,
                   valid: np.ndarray, rng: np.random.Generator, n_max: int = 6,
                   cell_m: float = 0.375) -> tuple[np.ndarray, np.ndarray | None]:
    """Markings on the road (never over a vehicle's pixels)."""
    h, w = img.shape[:2]
    paint, cov = _marking_layer(h, w, rng, int(rng.integers(1, n_max + 1)), cell_m)
    m = (cov > 0) & (valid > 0)
    alpha = rng.uniform(0.6, 1.0)
    on_frame = m & (ids == 0)
    img = img.copy()
    img[on_frame] = (img[on_frame] * (1 - alpha) + paint[on_frame] * alpha).astype(np.uint8)
    if bg is not None and rng.random() > 0.1:  # 10 %: new on the road, not in the background
        bg = bg.copy()
        bg[m] = (bg[m] * (1 - alpha) + paint[m] * alpha).astype(np.uint8)
    return img, bg


def degrade_background(bg: np.ndarray, img: np.ndarray, ids: np.ndarray, valid: np.ndarray,
                       ghosts: list[tuple[np.ndarray, np.ndarray]], rng: np.random.Generator,
                       ) -> np.ndarray:
    """A rendered empty road -> what a running estimate holds. ``ghosts``: (image, ids) of
    other moments of the same site on the same crop (their vehicles leave faint traces)."""
    out = bg.astype(np.float32)
    for gimg, gids in ghosts:
        gm = (gids > 0)
        if not gm.any():
            continue
        a = rng.uniform(0.1, 0.5)
        out[gm] = out[gm] * (1 - a) + gimg[gm].astype(np.float32) * a
    if rng.random() < 0.25:  # this frame's own vehicles, some absorbed (a missed waiting car)
        for v in np.unique(ids[ids > 0]):
            if rng.random() < 0.35:
                m = ids == v
                a = rng.uniform(0.3, 1.0)
                out[m] = out[m] * (1 - a) + img[m].astype(np.float32) * a
    # exposure and white balance drift between the estimate and now
    out *= (rng.uniform(0.85, 1.15) * rng.uniform(0.95, 1.05, 3))[None, None, :]
    if rng.random() < 0.5:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.3, 1.3))
    if rng.random() < 0.4:  # misregistration by about a pixel
        M = np.float32([[1, 0, rng.uniform(-1, 1)], [0, 1, rng.uniform(-1, 1)]])
        out = cv2.warpAffine(out, M, (out.shape[1], out.shape[0]), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
    if rng.random() < 0.5:
        out += rng.normal(0, rng.uniform(0.5, 3.0), out.shape).astype(np.float32)
    return np.clip(out, 0, 255).astype(np.uint8)


def known_mask(shape: tuple[int, int], rng: np.random.Generator, p_none: float,
               p_patches: float) -> np.ndarray | None:
    """Where the background is known: None = nowhere (dropout), else (H, W) uint8 0/1
    (patches unknown: a start-up, cells a held vehicle never let the estimate see)."""
    u = rng.random()
    if u < p_none:
        return None
    h, w = shape
    k = np.ones((h, w), np.uint8)
    if u < p_none + p_patches:
        for _ in range(int(rng.integers(1, 5))):
            c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
            ax = (int(rng.uniform(3, w / 3)), int(rng.uniform(3, h / 3)))
            cv2.ellipse(k, c, ax, float(rng.uniform(0, 180)), 0, 360, 0, -1)
    return k
