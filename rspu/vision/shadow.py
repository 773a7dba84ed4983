"""Cast-shadow test (the thesis counts shadows as vehicle; we must not).

A cast shadow on the road only removes direct sunlight: the pixel gets darker by a ratio
(``ratio_min``..``ratio_max``) but keeps the road's chromaticity (all three channel ratios agree)
and its texture (frame gradients = ratio x background gradients). A dark car also darkens the
road, but its paint/glass replace the road's texture and its edges are strong; a coloured car
changes the channel ratios. The test runs at the model scale on candidate foreground pixels.
Uniform dark-grey car bodies on smooth grey asphalt pass all three tests; their outlines do not,
so the detector's hole filling recovers them (measured in tests/test_background.py).

The texture test is a window mean, so a shadow pixel next to the vehicle that casts it fails
only because the vehicle's outline falls in its window; with the hole filling downstream that
leaves a ring that is filled back in. ``tex_win`` lets such a pixel pass when a nearby window
is clean and its own window fails only moderately (``tex_cap``): strong outlines (a dark car's
edge) still fail. Optional: ``grow`` (penumbra) and the online shadow-ratio estimate in
:mod:`rspu.vision.cascade` (off by default: both also eat dark-grey cars, see the report).
"""

from __future__ import annotations

import cv2
import numpy as np

_ONES3 = np.ones((1, 3), np.float32)
_BOX = (5, 5)


def _grad(gray: np.ndarray) -> np.ndarray:
    """|d/dx| + |d/dy| in grey levels per pixel (Sobel 3x3 scaled by 1/8)."""
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    return cv2.add(cv2.absdiff(gx, 0), cv2.absdiff(gy, 0))


def shadow_mask(frame: np.ndarray, bg: np.ndarray, cand: np.ndarray, ratio_min: float,
                ratio_max: float, chroma: float, texture: float,
                light_max: float = 0.0, tex_win: int = 1, grow: int = 0,
                stats: dict | None = None, tex_cap: float = 1e9,
                loose_chroma: float = 0.0) -> np.ndarray:
    """uint8 0/255 mask of candidate pixels that look like a cast shadow (or, with
    ``light_max`` > 1, like a pure brightening of the background, e.g. a cloud moving off).

    ``frame`` and ``bg`` are float32 BGR in the same (frame) illumination; ``cand`` uint8 0/255.
    ``tex_win`` > 1: a pixel also passes the texture test if a 5x5 window within that
    neighbourhood does (min filter of the window means) and its own window misses the threshold
    by less than ``tex_cap`` x, so shadow pixels next to the vehicle are not failed by an
    outline that merely falls in their window. ``grow``: penumbra - shadow pixels spread this many pixels into candidates whose
    ratio lies between the shadow's and ``light_max`` (the soft edge of a shadow or of a cloud's
    shadow) with the background's chroma. ``stats``: if a dict, receives ``r`` (luminance ratio)
    and ``seed`` (pixels that passed all three tests, before growing), for online estimation.
    ``loose_chroma`` > 0 (needs ``stats``): ``stats["loose"]`` receives the candidates that pass
    the ratio test and a chroma test at this tolerance, without the texture test.
    """
    s_f = cv2.transform(frame, _ONES3)
    s_b = cv2.transform(bg, _ONES3)
    r = cv2.divide(s_f + 3.0, s_b + 3.0)  # luminance ratio I/B
    lum = cv2.inRange(r, ratio_min, ratio_max)
    if light_max > 1.0:  # the same test for light returning (a cloud moving off): 1/max..light_max
        lum = cv2.bitwise_or(lum, cv2.inRange(r, 1.0 / ratio_max, light_max))
    # chromaticity: per-channel ratios I_c/B_c all close to r (sum of |r_c - r| < 1.5 chroma r)
    rc = cv2.divide(frame + 1.0, bg + 1.0)
    dev = cv2.transform(cv2.absdiff(rc, cv2.merge([r, r, r])), _ONES3)
    chrom = cv2.compare(dev, r * (1.5 * chroma), cv2.CMP_LT)
    # texture: local mean of |grad I - r grad B| small
    g_f = _grad(s_f * (1.0 / 3.0))
    g_b = _grad(s_b * (1.0 / 3.0))
    tdiff = cv2.blur(cv2.absdiff(g_f, cv2.multiply(g_b, r)), _BOX)
    tex = cv2.compare(tdiff, texture, cv2.CMP_LT)
    if tex_win > 1:  # rescue only moderate failures: a car's own outline stays a failure
        near = cv2.erode(tdiff, cv2.getStructuringElement(cv2.MORPH_RECT, (tex_win, tex_win)))
        tex = cv2.bitwise_or(tex, cv2.bitwise_and(cv2.compare(near, texture, cv2.CMP_LT),
                                                  cv2.compare(tdiff, tex_cap * texture,
                                                              cv2.CMP_LT)))
    m = cv2.bitwise_and(cv2.bitwise_and(lum, chrom), cv2.bitwise_and(tex, cand))
    if stats is not None:
        stats["r"], stats["seed"] = r, m
        if loose_chroma > 0:
            ch2 = cv2.compare(dev, r * (1.5 * loose_chroma), cv2.CMP_LT)
            stats["loose"] = cv2.bitwise_and(cv2.bitwise_and(lum, ch2), cand)
    if grow > 0 and cv2.countNonZero(m):
        r_hi = light_max if light_max > 1.0 else 1.0  # light edges too (a cloud moving off)
        soft = cv2.bitwise_and(cv2.bitwise_and(chrom, cand), cv2.inRange(r, ratio_min, r_hi))
        k = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
        for _ in range(grow):
            m = cv2.bitwise_and(cv2.dilate(m, k), soft)
    return m
