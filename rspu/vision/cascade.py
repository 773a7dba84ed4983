"""The thesis' cascaded adaptive background (Algorithm 1), made cheap.

Structure per frame (step numbers are Algorithm 1's), all at the model scale (``cfg.cascade.scale``
of the frame, at least ``min_model_px`` on the longer side), float32 BGR, in *reference
illumination* (the frame divided by the illumination gain field ``L``, see below):

* steps 4-7, AFD 1 (eq. 3.1-3.2): ``d1 = |x - y_{t-1}|^2``, ``m1 = d1 > afd_threshold^2``,
  MorphoTrans = closing + dilation, OR the tracker's ``hold``; ``y1`` = running average of the
  frame into the previous background, only where ``m1`` is 0 (``cv2.accumulateWeighted`` with a
  mask), the object region keeps the last background.
* step 8, GMM g1 on ``y1``: a per-pixel Gaussian (mean + variance, eq. 3.4 with N = 1, diagonal
  covariance shared by the channels): samples within ``k_sigma`` sigma update the mean at
  ``g_lr``; the variance follows every sample (capped), so a persistent mismatch widens the
  Gaussian until it matches - our stand-in for the thesis' re-initialisation of a non-matching
  component. Output ``y2`` = mean.
* step 9, GMM g2 on the raw (illumination-normalised) frames, rate ``g2_lr``: ``y3``.
* steps 10-13, AFD 2: ``m2 = |y3 - y2|^2 > afd_threshold^2`` (+ MorphoTrans, + ``hold``);
  ``y4 = y2`` blended with ``y3`` at ``lr`` where ``m2`` is 0.
* step 14, GMM g3 on ``y4``: its mean is the background ``y_t``.

What the thesis does not have and we add:

* Illumination gain field ``L`` (coarse grid, per channel): each frame the ratio frame /
  background is estimated on cells that are confidently background (not previous foreground,
  not held, in the ROI, and - second pass - consistent with a smooth gain), smoothed by a
  normalised Gaussian convolution with a weak prior on the robust global ratio, and multiplied
  into ``L``. Because the cascade works on ``frame / L``, the background everywhere - also under
  stopped, held vehicles, where the field is interpolated from the surrounding road - follows
  cloud shadows and dusk, and the road under a stopped car is right when the car leaves.
* Blink rate: EMA of pixels whose foreground runs end after at most 2 frames; it raises the
  final threshold there (swaying vegetation, camera jitter at edges) but not on busy lanes.
* Classify, then learn: the final mask tests the frame against ``y_{t-1}`` (the background
  before this frame's update), so the cascade's update for the frame (:meth:`learn`: blink rate,
  steps 4-14, ghosts; about half the cost) is off the latency path: a live worker runs it after
  the frame's tracks went out. Testing against the background before the frame's own update
  also keeps a slow vehicle's newest pixels from being half-learned before they are tested.
* Final mask: ``|frame - y_{t-1} * L|^2`` compared with the per-pixel threshold at the model scale,
  shadow pixels removed (:mod:`rspu.vision.shadow`), the normalised distance upsampled
  bilinearly to full resolution and thresholded (sub-pixel edges), then a small opening.
* Illumination-invariant test: a candidate whose change is a pure brightness scaling (ratio
  0.35-0.9 for shadows, up to 1.6 for light returning) with the background's chromaticity and
  texture (window test, rescued next to strong outlines, see :mod:`rspu.vision.shadow`) is not
  foreground; on dark backgrounds the threshold shrinks ~sqrt(luma) (not where
  pixels blink).
* Ghosts: a vehicle in the bootstrap median that drives off leaves a "ghost" AFD would never
  update (``ghost_held_ratio`` > 0 also resets held components on stronger evidence: the
  tracker can hold a ghost merged with the vehicle that left it; off by default: a held vehicle
  is far more often a real one than a ghost).
  Every ``ghost_every`` frames, static foreground components whose outline is an edge of the
  background but not of the frame are reset to the frame; static un-held foreground older than
  ``fade_frames`` is learned (parked cars). By default ``hold`` pixels are never touched.
* Bootstrap: temporal median of the first ``bootstrap_frames`` frames (robust to moving
  vehicles), or the ``initial`` image.
* Cost: the GMM modules run on a schedule (``g_every`` = 2: g1 + g3, then g2) at twice their
  rate; shadows are tested at half the model scale. About 1.3x one MOG2 apply at 960x960
  (``bench_background``).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..config import BackgroundConfig
from ..io.images import write_image_atomic
from .shadow import shadow_mask

_ONES3 = np.ones((1, 3), np.float32)
_THIRD3 = np.full((1, 3), 1.0 / 3.0, np.float32)


def _gray_grad(img: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    return cv2.magnitude(gx, gy)


def _edges(img: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_BGR2GRAY)
    return cv2.Canny(g, 40, 100)


def _rect(n: int) -> np.ndarray | None:
    return cv2.getStructuringElement(cv2.MORPH_RECT, (n, n)) if n > 1 else None


class _Gauss:
    """Per-pixel single Gaussian (GMM module with N = 1, eq. 3.3-3.4) on float32 BGR images."""

    def __init__(self, init: np.ndarray, var0: float, lr: float, k: float, sigma_min: float):
        self.mu = init.astype(np.float32).copy()
        self.var = np.full(init.shape[:2], var0, np.float32)
        self.lr, self.k2, self.vmin = float(lr), float(k) ** 2, float(sigma_min) ** 2
        self.rate = np.full(init.shape, self.lr, np.float32)  # for masked accumulateProduct

    def update(self, z: np.ndarray) -> np.ndarray:
        """Feed sample image ``z``; return the mean (the module's background output)."""
        d = cv2.subtract(z, self.mu)
        d2 = cv2.transform(cv2.multiply(d, d), _THIRD3)  # per-channel mean square
        var = cv2.max(self.var, self.vmin)
        kvar = cv2.multiply(var, self.k2)
        match = cv2.compare(d2, kvar, cv2.CMP_LT)  # ||z - mu|| < k sigma
        cv2.accumulateProduct(d, self.rate, self.mu, mask=match)  # mu += lr (z - mu), matched
        # variance follows every sample (capped at 4 k^2 var): a persistent mismatch widens it
        cv2.accumulateWeighted(cv2.min(d2, cv2.multiply(kvar, 4.0)), self.var, self.lr)
        return self.mu


class CascadeBackground:
    """Algorithm 1 with illumination gain field, blink-adaptive threshold and shadow removal."""

    def __init__(self, cfg: BackgroundConfig, shape: tuple[int, int],
                 roi: np.ndarray | None = None, initial: np.ndarray | None = None) -> None:
        self.cfg = cfg
        c = cfg.cascade
        self.H, self.W = int(shape[0]), int(shape[1])
        s = max(c.scale, min(1.0, c.min_model_px / max(self.H, self.W)))
        self.w, self.h = max(8, round(self.W * s)), max(8, round(self.H * s))
        self.full = (self.w, self.h) == (self.W, self.H)
        self.gw = max(2, -(-self.w // c.gain_cell_px))
        self.gh = max(2, -(-self.h // c.gain_cell_px))
        if roi is not None:
            roi = (roi > 0).astype(np.uint8) * 255
        self.roi = roi
        self.roi_s = None if roi is None else cv2.resize(roi, (self.w, self.h),
                                                         interpolation=cv2.INTER_NEAREST)
        self.k_morph = _rect(c.morph_px)
        self.k_open = _rect(cfg.open_px)
        self.k_dil = _rect(5)
        self.afd_t2 = float(c.afd_threshold) ** 2
        self.fg_t2 = float(c.fg_threshold) ** 2
        self.L = np.ones((self.gh, self.gw, 3), np.float32)
        self.L_up = np.ones((self.h, self.w, 3), np.float32)
        self._lr3 = np.full((self.h, self.w, 3), c.lr, np.float32)
        self.blink = np.zeros((self.h, self.w), np.float32)
        self.run = np.zeros((self.h, self.w), np.uint8)
        self.prev_raw = np.zeros((self.h, self.w), np.uint8)
        self.prev_out = np.zeros((self.h, self.w), np.uint8)
        self._boot: list[np.ndarray] = []
        self.g1 = self.g2 = self.g3 = None
        self.n = 0
        self.ghosts_removed = 0
        self._gh_prev: np.ndarray | None = None
        self._gh_count = np.zeros((self.h, self.w), np.uint8)
        self._sh_med: float | None = None  # online cast-shadow ratio estimate (median, spread)
        self._sh_spread = 0.0
        self._pending: tuple | None = None  # (x, raw, hold_s) of a classified frame
        self.detect_mask: np.ndarray | None = None  # this frame's mask for detection, if different
        self.shadow_mask: np.ndarray | None = None  # model-scale shadow-like pixels, if tested
        if initial is not None:
            self._start(self._small(initial).astype(np.float32))

    # ------------------------------------------------------------------ state
    @property
    def ready(self) -> bool:
        return self.g3 is not None

    def _small(self, img: np.ndarray) -> np.ndarray:
        if self.full:
            return img
        return cv2.resize(img, (self.w, self.h), interpolation=cv2.INTER_AREA)

    def _start(self, bg: np.ndarray) -> None:
        c = self.cfg.cascade
        v0 = float(max(c.sigma_min, 5.0)) ** 2
        e = c.g_every
        self.g1 = _Gauss(bg, v0, min(1.0, c.g_lr * e), c.k_sigma, c.sigma_min)
        self.g2 = _Gauss(bg, v0, min(1.0, c.g2_lr * e), c.k_sigma, c.sigma_min)
        self.g3 = _Gauss(bg, v0, min(1.0, c.g_lr * e), c.k_sigma, c.sigma_min)
        self._boot = []

    def background(self) -> np.ndarray:
        """Current background in the current illumination, BGR uint8, full resolution."""
        if self.g3 is None:
            if self._boot:
                b = np.median(np.stack(self._boot), axis=0).astype(np.uint8)
            else:
                return np.zeros((self.H, self.W, 3), np.uint8)
        else:
            b = np.clip(cv2.multiply(self.g3.mu, self.L_up), 0, 255).astype(np.uint8)
        if not self.full:
            b = cv2.resize(b, (self.W, self.H), interpolation=cv2.INTER_LINEAR)
        return b

    def save(self, path: str | Path) -> None:
        write_image_atomic(path, self.background())

    # ------------------------------------------------------------------ illumination
    def _gain(self, xs: np.ndarray, bg: np.ndarray, valid: np.ndarray) -> None:
        """Update the low-frequency gain field L (frame / background) from confident pixels."""
        c = self.cfg.cascade
        fc = cv2.resize(xs, (self.gw, self.gh), interpolation=cv2.INTER_AREA)
        bc = cv2.multiply(cv2.resize(bg, (self.gw, self.gh), interpolation=cv2.INTER_AREA),
                          self.L)
        frac = cv2.resize(valid, (self.gw, self.gh), interpolation=cv2.INTER_AREA)
        w = (frac > 242).astype(np.float32)  # cells >= 95 % confident background
        if w.sum() < 0.1 * w.size:  # nearly everything changed (exposure jump): use all cells
            w = (cv2.resize(self._free, (self.gw, self.gh), interpolation=cv2.INTER_AREA)
                 > 242).astype(np.float32)
            if w.sum() < 4:
                return
        ratio = fc / np.maximum(bc, 1.0)
        sel = w > 0
        gglob = np.median(ratio[sel], axis=0).astype(np.float32)  # robust global gain (3,)
        sig = float(c.gain_sigma_cells)
        bmean = np.maximum(bc[sel].mean(axis=0), 1.0).astype(np.float32)
        lam = 0.05
        G = None
        for _ in range(2):  # 2nd pass drops cells inconsistent with the smooth field (vehicles)
            w3 = cv2.merge([w, w, w])
            num = cv2.GaussianBlur(fc * w3, (0, 0), sig)
            den = cv2.GaussianBlur(bc * w3, (0, 0), sig)
            G = (num + lam * gglob * bmean) / (den + lam * bmean)
            res = cv2.transform(cv2.absdiff(fc, G * bc), _ONES3)
            # L1 over channels of cell means; relative part: smooth light changes stay in
            tol = 0.5 * c.afd_threshold + 6.0 + 0.15 * cv2.transform(G * bc, _ONES3)
            w = w * (res < tol)
        step = float(c.gain_max_step)
        np.clip(G, 1.0 - step, 1.0 + step, out=G)
        self.L *= G
        np.clip(self.L, 0.05, 20.0, out=self.L)
        self.L_up = cv2.resize(self.L, (self.w, self.h), interpolation=cv2.INTER_LINEAR)

    # ------------------------------------------------------------------ per frame
    def apply(self, frame_bgr: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray:
        """Return the final foreground (uint8 0/255, full resolution) and update the model."""
        out = self.classify(frame_bgr, hold)
        self.learn()
        return out

    def classify(self, frame_bgr: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray:
        """The frame's foreground against the current background (the latency path).

        The model update for this frame (Algorithm 1's cascade) is left pending for
        :meth:`learn`, which a live worker runs after the frame's tracks went out; the next
        ``classify`` runs it first if nobody did. ``hold``: the previous frame's vehicles.
        """
        cfg, c = self.cfg, self.cfg.cascade
        if self._pending is not None:
            self.learn()
        self.n += 1
        small = self._small(frame_bgr)
        if self.g3 is None:  # bootstrap: temporal median of the first frames
            self._boot.append(small.copy())
            if len(self._boot) >= max(1, cfg.bootstrap_frames):
                self._start(np.median(np.stack(self._boot), axis=0).astype(np.float32))
            return np.zeros((self.H, self.W), np.uint8)
        xs = small.astype(np.float32)
        hold_s = self._hold_small(hold)
        # ---- illumination gain field (ours): weights = not held, not previous output, in ROI
        free = np.full((self.h, self.w), 255, np.uint8) if hold_s is None else \
            cv2.bitwise_not(hold_s)
        if self.roi_s is not None:
            free = cv2.bitwise_and(free, self.roi_s)
        self._free = free
        # shadow/light pixels stay in: the field must follow cloud shadows; the halo a smooth
        # field leaves around a sharp shadow edge passes the shadow/light test instead
        valid = cv2.bitwise_and(free, cv2.bitwise_not(cv2.dilate(self.prev_out, self.k_dil)))
        self._gain(xs, self.g3.mu, valid)
        # (ours) pixels that blink often (>= 10 % of frames: vegetation): higher threshold here,
        # and learned even when they differ (learn)
        self._blink_s = cv2.blur(self.blink, (9, 9))
        # ---- final foreground (ours): frame vs the background y_{t-1} in the frame's
        # illumination (classify, then learn: the frame's own update does not shift its test)
        bg = cv2.multiply(self.g3.mu, self.L_up)
        d = cv2.subtract(xs, bg)
        dist = cv2.transform(cv2.multiply(d, d), _ONES3)
        # blink kept as 0..255; spread over a 9x9 neighbourhood: the pixels of a swaying tree
        # that stay foreground for longer runs sit among ones that blink
        t2 = cv2.multiply(self._blink_s, float(c.blink_gain) / 255.0)
        t2 += 1.0
        t2 = cv2.multiply(t2, t2)
        t2 *= self.fg_t2
        if c.dark_luma > 0:  # (ours) darker background, smaller contrasts: T ~ sqrt(luma)
            f = cv2.transform(bg, np.full((1, 3), 1.0 / (3.0 * c.dark_luma), np.float32))
            f = cv2.max(f, self._blink_s * (1.0 / 25.5))  # not where it blinks (>= 10 %)
            t2 = cv2.multiply(t2, np.clip(f, 0.36, 1.0, out=f))
        score = cv2.divide(dist, t2)
        raw = cv2.compare(score, 1.0, cv2.CMP_GT)
        if self.roi_s is not None:
            raw = cv2.bitwise_and(raw, self.roi_s)
        self.detect_mask = None
        self.shadow_mask = None  # model-scale shadow-like pixels (the scene interpreter's label)
        loose = None
        if cfg.shadow.enabled and cv2.countNonZero(raw):
            sh, loose = self._shadows(xs, bg, raw)
            self.shadow_mask = sh if loose is None else loose
            if cv2.countNonZero(sh):
                raw = cv2.bitwise_and(raw, cv2.bitwise_not(sh))
                score = cv2.bitwise_and(score, score, mask=raw)
        out = self._output(score, raw)
        if loose is not None:  # the detection mask: every shadow-like pixel out
            raw_d = cv2.bitwise_and(raw, cv2.bitwise_not(loose))
            self.detect_mask = self._output(cv2.bitwise_and(score, score, mask=raw_d), raw_d,
                                            keep=False)
        self._pending = (cv2.divide(xs, self.L_up), raw, hold_s)  # frame in reference light
        return out

    def learn(self) -> None:
        """Run the pending frame's model update: blink rate, Algorithm 1 steps 4-14, ghosts.

        It uses the hold ``classify`` was given (the previous frame's vehicles), so the update
        needs nothing the frame's detection produces and can run after the result went out.
        No-op if nothing is pending.
        """
        if self._pending is None:
            return
        x, raw, hold_s = self._pending
        self._pending = None
        c = self.cfg.cascade
        # ---- blink rate (ours): foreground runs that end after <= 2 frames. Leaves and
        # camera jitter flicker; a vehicle covers a pixel for many frames, so busy lanes do
        # not raise their own threshold.
        ended = cv2.bitwise_and(self.prev_raw, cv2.bitwise_not(raw))
        blinks = cv2.bitwise_and(ended, cv2.compare(self.run, 2, cv2.CMP_LE))
        self.run = cv2.bitwise_and(cv2.add(self.run, 1), raw)  # consecutive fg frames
        # rate x 255: rises at blink_lr, decays 10x slower (else a raised threshold stops the
        # blinks, the rate decays, and the tree comes back: an oscillation)
        slow = self.blink * (1.0 - 0.1 * c.blink_lr)
        cv2.accumulateWeighted(blinks, self.blink, c.blink_lr)
        cv2.max(self.blink, slow, self.blink)
        self.prev_raw = raw
        y_prev = self.g3.mu
        # ---- steps 4-7: AFD 1 (eq. 3.1, 3.2)
        d = cv2.subtract(x, y_prev)
        d1 = cv2.transform(cv2.multiply(d, d), _ONES3)
        m1 = cv2.compare(d1, self.afd_t2, cv2.CMP_GT)
        m1 = cv2.bitwise_and(m1, cv2.compare(self._blink_s, 0.1 * 255.0, cv2.CMP_LT))
        m1 = self._morpho(m1, hold_s)
        y1 = y_prev.copy()  # eq. 3.2: y1 = (1 - lr) y + lr x on the background, y elsewhere
        cv2.accumulateProduct(d, self._lr3, y1, mask=cv2.bitwise_not(m1))
        # ---- step 8: g1(y1); step 9: g2(x_t)
        # the three GMM modules run on a schedule (cfg.cascade.g_every = 2: g1 and g3 on one
        # frame, g2 on the next) at g_every times their rate: the same time constants at half
        # the cost. A skipped module outputs its current mean.
        ph = self.n % c.g_every
        run13, run2 = ph == 0, ph == (1 % c.g_every)
        y2 = self.g1.update(y1) if run13 else self.g1.mu
        y3 = self.g2.update(x) if run2 else self.g2.mu
        # ---- steps 10-13: AFD 2 between g2 (raw frames) and g1
        d = cv2.subtract(y3, y2)
        m2 = cv2.compare(cv2.transform(cv2.multiply(d, d), _ONES3), self.afd_t2, cv2.CMP_GT)
        m2 = self._morpho(m2, hold_s)
        y4 = y2.copy()  # step 13: y4 = (1 - lr) y2 + lr y3 where m2 is 0, y2 elsewhere
        cv2.accumulateProduct(d, self._lr3, y4, mask=cv2.bitwise_not(m2))
        # ---- step 14: g3(y4) -> background y_t
        if run13:
            self.g3.update(y4)
        if c.ghost_every and self.n % c.ghost_every == 0:
            self._ghosts(x, hold_s)

    def _hold_small(self, hold: np.ndarray | None) -> np.ndarray | None:
        if hold is None or self.full:
            return hold
        return cv2.resize(hold, (self.w, self.h), interpolation=cv2.INTER_NEAREST)

    def _ghosts(self, x: np.ndarray, hold_s: np.ndarray | None) -> None:
        """Remove ghosts: foreground where the background holds an object the scene no longer has.

        A bootstrap median (or a stale ``initial`` image) can contain a vehicle; AFD never
        updates foreground, so its ghost would stay forever. Candidate pixels are foreground but
        static (the frame agrees with g2, the model of the raw frames). Per connected component
        the gradient energy along its outline is compared: a stopped vehicle has its edges in
        the frame, a ghost has them in the background only. Ghost components (never held ones)
        are reset to the frame in all three Gaussian modules.
        """
        c = self.cfg.cascade
        prev, self._gh_prev = self._gh_prev, x.copy()
        if prev is None:
            return
        d = cv2.subtract(x, prev)  # static: the frame did not change since the last check
        static = cv2.compare(cv2.transform(cv2.multiply(d, d), _ONES3), self.afd_t2 * 0.25,
                             cv2.CMP_LT)
        cand = cv2.bitwise_and(self.prev_out, static)
        # held pixels stay candidates: the tracker can confirm (and hold) a ghost whose blob was
        # merged with the vehicle that drove out of it; only clear ghost evidence resets them
        if hold_s is not None and c.ghost_held_ratio <= 0:
            cand = cv2.bitwise_and(cand, cv2.bitwise_not(hold_s))
        # persistence: candidate at ghost_checks consecutive checks
        self._gh_count = cv2.bitwise_and(cv2.add(self._gh_count, 1), cand)
        cand = cv2.compare(self._gh_count, c.ghost_checks, cv2.CMP_GE)
        if cv2.countNonZero(cand) < 8:
            return
        fade = cv2.compare(self._gh_count, max(1, c.fade_frames // max(1, c.ghost_every)),
                           cv2.CMP_GE) if c.fade_frames else None
        k3 = self.k_morph if self.k_morph is not None else _rect(3)
        n, lab = cv2.connectedComponents(cand, connectivity=8)
        # outline: 1-2 px ring on both sides of the candidate's boundary
        band = cv2.morphologyEx(cand, cv2.MORPH_GRADIENT, _rect(3)) > 0
        lab = cv2.dilate(lab.astype(np.float32), _rect(3)).astype(np.int32)  # label the ring
        ef_img = cv2.dilate(_edges(x), _rect(3)) > 0
        eb_img = cv2.dilate(_edges(self.g3.mu), _rect(3)) > 0
        lb = lab[band]
        cnt = np.bincount(lb, minlength=n).astype(np.float64)
        ef = np.bincount(lb, weights=ef_img[band], minlength=n) / np.maximum(cnt, 1)
        eb = np.bincount(lb, weights=eb_img[band], minlength=n) / np.maximum(cnt, 1)
        gf = np.bincount(lb, weights=_gray_grad(x)[band], minlength=n) / np.maximum(cnt, 1)
        gb = np.bincount(lb, weights=_gray_grad(self.g3.mu)[band], minlength=n) / np.maximum(cnt, 1)
        # ghost: the outline is an edge of the background, not of the frame (Canny edge
        # fraction, or gradient energy)
        ghost = ((eb > c.ghost_edge_ratio * ef + 0.05)
                 | (gb > c.ghost_edge_ratio * gf + 2.0)) & (cnt >= 12)
        if hold_s is not None and c.ghost_held_ratio > 0:  # held: more evidence, both measures
            inside = cand > 0
            held = np.bincount(lab[inside], weights=(hold_s[inside] > 0), minlength=n) / \
                np.maximum(np.bincount(lab[inside], minlength=n), 1)
            r2 = c.ghost_held_ratio * c.ghost_edge_ratio
            strong = (eb > r2 * ef + 0.1) & (gb > r2 * gf + 3.0)
            ghost &= (held < 0.05) | strong
        ghost[0] = False
        gm = None
        if ghost.any():
            gm = cv2.dilate((ghost[lab] & (cand > 0)).astype(np.uint8) * 255, k3)
        if fade is not None and hold_s is not None:
            fade = cv2.bitwise_and(fade, cv2.bitwise_not(hold_s))  # fading never touches hold
        if fade is not None and cv2.countNonZero(fade):
            gm = fade if gm is None else cv2.bitwise_or(gm, fade)
        if gm is None:
            return
        if hold_s is not None and c.ghost_held_ratio <= 0:
            gm = cv2.bitwise_and(gm, cv2.bitwise_not(hold_s))
        for g in (self.g1, self.g2, self.g3):
            cv2.copyTo(x, gm, g.mu)
        self._gh_count[gm > 0] = 0
        self.ghosts_removed += int(ghost.sum())

    def _shadows(self, xs: np.ndarray, bg: np.ndarray, raw: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray | None]:
        """Cast-shadow pixels among ``raw``; on models above 320 px at half the model scale
        (shadows are smooth; this keeps the test at ~1/4 of its cost)."""
        cfg = self.cfg.shadow
        args = (cfg.ratio_min, cfg.ratio_max, cfg.chroma, cfg.texture, cfg.light_max,
                cfg.texture_win, cfg.grow_px)
        lc = cfg.detect_chroma
        st: dict | None = {} if (cfg.adapt or lc > 0) else None
        if max(self.w, self.h) <= 320:
            sm = shadow_mask(xs, bg, raw, *args, stats=st, tex_cap=cfg.texture_cap,
                             loose_chroma=lc)
        else:
            hw = (self.w // 2, self.h // 2)
            sm = shadow_mask(cv2.resize(xs, hw, interpolation=cv2.INTER_AREA),
                             cv2.resize(bg, hw, interpolation=cv2.INTER_AREA),
                             cv2.resize(raw, hw, interpolation=cv2.INTER_NEAREST), *args, stats=st,
                             tex_cap=cfg.texture_cap, loose_chroma=lc)
        if st and cfg.adapt:
            sm = self._adapt_shadow(sm, st["r"], st["seed"])
        loose = None if st is None else st.get("loose")
        if sm.shape[:2] != (self.h, self.w):
            sm = cv2.resize(sm, (self.w, self.h), interpolation=cv2.INTER_NEAREST)
            if loose is not None:
                loose = cv2.resize(loose, (self.w, self.h), interpolation=cv2.INTER_NEAREST)
        if loose is not None:
            loose = cv2.bitwise_or(loose, sm)
        return sm, loose

    def _adapt_shadow(self, sm: np.ndarray, r: np.ndarray, seed: np.ndarray) -> np.ndarray:
        """Online estimate of the scene's dominant cast-shadow ratio (median and robust spread
        of the darkening pixels that passed all shadow tests, EMA over frames). Shadow pixels
        much darker than that (dark cars, windscreens) are given back to the foreground, so the
        configured ratio window only bounds the estimate instead of deciding."""
        cfg = self.cfg.shadow
        rs = r[(seed > 0) & (r < 1.0)]
        if rs.size >= 200:
            med = float(np.median(rs))
            spread = 1.4826 * float(np.median(np.abs(rs - med)))
            if self._sh_med is None:
                self._sh_med, self._sh_spread = med, spread
            else:
                a = cfg.adapt_lr
                self._sh_med += a * (med - self._sh_med)
                self._sh_spread += a * (spread - self._sh_spread)
        if self._sh_med is None:
            return sm
        lo = self._sh_med - max(0.1, 3.0 * self._sh_spread)
        if lo <= cfg.ratio_min:
            return sm
        return cv2.bitwise_and(sm, cv2.compare(r, lo, cv2.CMP_GE))

    def _morpho(self, m: np.ndarray, hold_s: np.ndarray | None) -> np.ndarray:
        """Algorithm 1 steps 6/12 MorphoTrans: close small holes, grow over object edges."""
        if self.k_morph is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self.k_morph)
            m = cv2.dilate(m, self.k_morph)
        if hold_s is not None:
            m = cv2.bitwise_or(m, hold_s)
        return m

    def _output(self, score: np.ndarray, raw: np.ndarray, keep: bool = True) -> np.ndarray:
        """Full-resolution mask from the model-scale score; ``keep``: it is the output mask
        (remembered for the next frame's gain weights and the ghost test)."""
        if self.k_open is not None:
            out_s = cv2.morphologyEx(raw, cv2.MORPH_OPEN, self.k_open)
        else:
            out_s = raw
        if keep:
            self.prev_out = out_s
        if self.full:
            out = out_s
        else:
            # soft mask 0..255 (score 1 = 128), bilinear upsampling, threshold at 128: sub-pixel
            # outlines at full resolution, and uint8 keeps the upscale cheap
            soft = cv2.convertScaleAbs(score, alpha=128.0)
            up = cv2.resize(soft, (self.W, self.H), interpolation=cv2.INTER_LINEAR)
            _, out = cv2.threshold(up, 128, 255, cv2.THRESH_BINARY)
            if self.k_open is not None:
                out = cv2.morphologyEx(out, cv2.MORPH_OPEN, self.k_open)
        if self.roi is not None:
            out = cv2.bitwise_and(out, self.roi)
        return out
