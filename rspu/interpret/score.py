"""Score of an explanation (a set of hypotheses) of one region of changed pixels.

cost(E) = sum over the region's cells of weight * mismatch(observed label, rendered label)
        + sum over vehicles of their own silhouette weight * (vehicle cost + class prior
          + yaw cost * angle to the lane field)
        + overlap cost * (footprint overlap / smaller footprint) * silhouette weight.

Why relative to the silhouette weight: a far car covers a tenth of the cells a near one does;
a cost per vehicle in cells would make far vehicles free and near ones unaffordable. Why the
mismatch table is asymmetric: an observed shadow cell rendered as vehicle is cheap (a dark car
taken for shadow by the background model), and a cell the renderer says is cast shadow costs
little whatever is observed there (the sun estimate is approximate), so a vehicle's own shadow
never pulls its footprint.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .hypothesis import Hyp
from .raster import BG, SHADOW, VEHICLE, RoadRaster


def mismatch_table(shadow_as_vehicle: float, sun_known: bool) -> np.ndarray:
    """c[observed, rendered] for labels (BG, SHADOW, VEHICLE).

    With the sun known every vehicle renders its own shadow, so a shadow cell nothing casts
    is dearer than a vehicle over it (evidence of a dark vehicle); without it, shadow left
    unexplained is cheaper than a vehicle over it (a vehicle must not grow into its shadow).
    """
    c = np.zeros((3, 3), np.float32)
    c[BG, VEHICLE] = 1.0
    c[VEHICLE, BG] = 1.0
    c[VEHICLE, SHADOW] = 0.6
    c[BG, SHADOW] = 0.1
    if sun_known:
        c[SHADOW, VEHICLE] = shadow_as_vehicle
        c[SHADOW, BG] = shadow_as_vehicle + 0.2
    else:
        c[SHADOW, VEHICLE] = shadow_as_vehicle
        c[SHADOW, BG] = max(shadow_as_vehicle - 0.1, 0.0)
    return c


class RegionScene:
    """One region's crop of the grid with its cost maps; evaluates explanations."""

    def __init__(self, raster: RoadRaster, labels: np.ndarray, box: tuple[int, int, int, int],
                 table: np.ndarray, sun_d: np.ndarray | None, vehicle_cost: float,
                 overlap_cost: float, yaw_cost: float, lane_yaw=None,
                 member: np.ndarray | None = None) -> None:
        c0, r0, c1, r1 = box
        self.rs = raster
        self.off = (c0, r0)
        self.obs = labels[r0:r1, c0:c1]
        w = raster.weight[r0:r1, c0:c1]
        self.w_raw = w
        if member is not None:  # vehicle cells of other regions: neither evidence nor against
            w = np.where((self.obs == VEHICLE) & ~member, 0.0, w).astype(np.float32)
        self.w = w
        m = [table[self.obs, k] * w for k in range(3)]
        self.base = float(m[BG].sum())
        self.d_veh = m[VEHICLE] - m[BG]
        self.d_sh = m[SHADOW] - m[BG]
        self.sun_d = sun_d
        self.lam_n, self.lam_o, self.lam_y = vehicle_cost, overlap_cost, yaw_cost
        self.lam_seed = 0.5 * vehicle_cost  # a tracked vehicle is expected to be there
        self.lane_yaw = lane_yaw  # callable (x, y) -> yaw deg or None
        self._veh = np.zeros(self.obs.shape, np.uint8)
        self._sh = np.zeros(self.obs.shape, np.uint8)
        self.evals = 0
        self.budget = None  # the frame's search.Budget, counting evaluations

    # ------------------------------------------------------------------ rendering
    def render(self, hyps: list[Hyp]) -> tuple[np.ndarray, np.ndarray]:
        veh, sh = self._veh, self._sh
        veh[:] = 0
        sh[:] = 0
        P, Hc = self.rs.P, self.rs.Hc
        for h in hyps:
            self.rs.fill(veh, h.silhouette(P, Hc), 1, self.off)
            if self.sun_d is not None:
                self.rs.fill(sh, h.shadow(self.sun_d), 1, self.off)
        return veh, sh

    def own_weight(self, h: Hyp) -> float:
        """Weight of the cells the hypothesis' footprint covers (its size on the grid; the
        silhouette would make vehicles of a radial queue, whose roofs hide each other, too
        dear to keep). Rendered in the footprint's own window, not the whole crop: the same
        cells in the same order, so the same sum."""
        w = h.memo.get("w")
        if w is None:
            F = h.footprint()
            box = self.window(F)
            tot = 0.0
            if box is not None:
                c0, r0, c1, r1 = box
                one = np.zeros((r1 - r0, c1 - c0), np.uint8)
                self.rs.fill(one, F, 1, (self.off[0] + c0, self.off[1] + r0))
                tot = float(self.w_raw[r0:r1, c0:c1][one.view(bool)].sum())
            w = h.memo["w"] = max(tot, 1.0)
        return w

    def window(self, poly: np.ndarray) -> tuple[int, int, int, int] | None:
        """Crop cells (c0, r0, c1, r1) holding everything a fill of ``poly`` can touch."""
        lo = poly.min(0)
        hi = poly.max(0)
        rs = self.rs
        k = 1.0 / rs.cell
        h, w = self.obs.shape
        c0 = max(int((lo[0] - rs.x0) * k) - 1 - self.off[0], 0)
        c1 = min(int((hi[0] - rs.x0) * k) + 2 - self.off[0], w)
        r0 = max(int((rs.y0 - hi[1]) * k) - 1 - self.off[1], 0)
        r1 = min(int((rs.y0 - lo[1]) * k) + 2 - self.off[1], h)
        if c1 <= c0 or r1 <= r0:
            return None
        return c0, r0, c1, r1

    def support(self, h: Hyp, vehicle_only: bool = False) -> float:
        """Fraction of the hypothesis' silhouette weight observed as vehicle (or shadow)."""
        g = h.silhouette(self.rs.P, self.rs.Hc)
        k = 1.0 / self.rs.cell
        hgt, wid = self.obs.shape
        lo, hi = g.min(0), g.max(0)
        c0 = max(int((lo[0] - self.rs.x0) * k) - 1 - self.off[0], 0)
        c1 = min(int((hi[0] - self.rs.x0) * k) + 2 - self.off[0], wid)
        r0 = max(int((self.rs.y0 - hi[1]) * k) - 1 - self.off[1], 0)
        r1 = min(int((self.rs.y0 - lo[1]) * k) + 2 - self.off[1], hgt)
        if c1 <= c0 or r1 <= r0:
            return 0.0
        one = np.zeros((r1 - r0, c1 - c0), np.uint8)
        self.rs.fill(one, g, 1, (self.off[0] + c0, self.off[1] + r0))
        sel = one.view(bool)
        w = self.w_raw[r0:r1, c0:c1]
        tot = float(w[sel].sum())
        if tot <= 0:
            return 0.0
        o = self.obs[r0:r1, c0:c1]
        ok = (o == VEHICLE) if vehicle_only else (o != BG)
        return float(w[sel & ok].sum()) / tot

    # ------------------------------------------------------------------ cost
    def cost(self, hyps: list[Hyp]) -> float:
        self.evals += 1
        veh, sh = self.render(hyps)
        vb = veh.view(bool)
        c = self.base + float(self.d_veh[vb].sum())
        if self.sun_d is not None:
            sb = sh.view(bool) & ~vb
            c += float(self.d_sh[sb].sum())
        for i, h in enumerate(hyps):
            ow = self.own_weight(h)
            pen = self.lam_n + h.prior
            if self.lane_yaw is not None and self.lam_y > 0:
                ly = self.lane_yaw(h.x, h.y)
                if ly is not None:
                    pen += self.lam_y * math.radians(abs(_axis_diff(h.yaw, ly)))
            c += ow * pen
            if self.lam_o > 0:
                Fi = h.footprint().astype(np.float32)
                ai = h.L * h.W
                for g in hyps[i + 1:]:
                    if abs(g.x - h.x) + abs(g.y - h.y) > 0.5 * (h.L + g.L) + 0.5 * (h.W + g.W):
                        continue
                    a, _ = cv2.intersectConvexConvex(Fi, g.footprint().astype(np.float32))
                    if a > 0:
                        frac = a / max(min(ai, g.L * g.W), 1e-3)
                        c += self.lam_o * frac * min(ow, self.own_weight(g))
        return c

    def residual(self, hyps: list[Hyp]) -> np.ndarray:
        """Observed vehicle cells of the region no hypothesis' silhouette covers (bool)."""
        veh, _ = self.render(hyps)
        return (self.obs == VEHICLE) & (veh == 0) & (self.w > 0)


def _f32(h: Hyp) -> np.ndarray:
    """The footprint as float32 (what intersectConvexConvex takes), converted once per hyp."""
    f = h.memo.get("F32")
    if f is None:
        f = h.memo["F32"] = h.footprint().astype(np.float32)
    return f


def _axis_diff(a: float, b: float) -> float:
    """Difference of two axes (mod 180) in (-90, 90]."""
    d = math.fmod(a - b, 180.0)
    if d > 90.0:
        d -= 180.0
    elif d <= -90.0:
        d += 180.0
    return d


class Explanation:
    """A set of hypotheses on a region with coverage counts, for cheap incremental moves.

    A move (replace, add or remove one hypothesis) is evaluated on the window its old and new
    polygons cover only; the counts make the union exact without re-rendering the others.
    """

    def __init__(self, scene: RegionScene, hyps: list[Hyp] | None = None) -> None:
        self.sc = scene
        self.hyps: list[Hyp] = []
        shp = scene.obs.shape
        self.cv = np.zeros(shp, np.int16)
        self.cs = np.zeros(shp, np.int16)
        self.cost = scene.base
        self._ver = 0  # bumped by every apply: keys the cached member prior
        self._pc: tuple[int, Hyp, float] | None = None
        for h in hyps or []:
            d = self.delta(None, h)
            self.apply(None, h, d)

    # ------------------------------------------------------------------ pieces
    def _win(self, polys: list[np.ndarray]) -> tuple[int, int, int, int] | None:
        return self.sc.window(np.vstack(polys) if len(polys) > 1 else polys[0])

    def _polys(self, h: Hyp) -> list[np.ndarray]:
        out = [h.silhouette(self.sc.rs.P, self.sc.rs.Hc)]
        if self.sc.sun_d is not None:
            out.append(h.shadow(self.sc.sun_d))
        return out

    def _render(self, h: Hyp, win) -> tuple[np.ndarray, np.ndarray | None]:
        c0, r0, c1, r1 = win
        off = (self.sc.off[0] + c0, self.sc.off[1] + r0)
        polys = self._polys(h)
        mv = np.zeros((r1 - r0, c1 - c0), np.uint8)
        self.sc.rs.fill(mv, polys[0], 1, off)
        ms = None
        if len(polys) > 1:
            ms = np.zeros_like(mv)
            self.sc.rs.fill(ms, polys[1], 1, off)
        return mv, ms

    def _masks(self, h: Hyp) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray | None]:
        """``h``'s silhouette and shadow counts (int16), rendered once in their own window.

        Why: a refine round prices ten moves of one member, each re-rendering the member;
        cached, a move renders only the new candidate and pastes the rest. Filling at an
        integer cell offset is translation-exact, so the pasted cells equal a fresh fill.
        """
        c = h.memo.get("M")
        if c is not None and c[0] is self.sc:
            return c[1]
        polys = self._polys(h)
        win = self._win(polys)
        if win is None:
            out = None
        else:
            mv, ms = self._render(h, win)
            out = (win, mv.astype(np.int16), None if ms is None else ms.astype(np.int16))
        h.memo["M"] = (self.sc, out)
        return out

    def _union(self, old: Hyp | None, new: Hyp | None) -> tuple[int, int, int, int] | None:
        """The window a move touches: the union of the members' cached windows (what
        ``_win`` of all their polygons gives, without stacking them again)."""
        hs = [h for h in (old, new) if h is not None]
        if not hs:
            return None
        ms = [self._masks(h) for h in hs]
        if any(m is None for m in ms):  # a polygon off the crop: the exact window as before
            return self._win([p for h in hs for p in self._polys(h)])
        if len(ms) == 1:
            return ms[0][0]
        a, b = ms[0][0], ms[1][0]
        return min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])

    def _add(self, cv: np.ndarray, cs: np.ndarray, win, h: Hyp, sgn: int) -> None:
        """Add ``sgn`` times ``h``'s cached coverage to the counts ``cv``/``cs`` of ``win``."""
        m = self._masks(h)
        if m is None:
            return
        (a0, b0, a1, b1), mv, ms = m
        c0, r0 = win[0], win[1]
        sl = (slice(b0 - r0, b1 - r0), slice(a0 - c0, a1 - c0))
        if sgn > 0:
            cv[sl] += mv
            if ms is not None:
                cs[sl] += ms
        else:
            cv[sl] -= mv
            if ms is not None:
                cs[sl] -= ms

    def _pix(self, cv: np.ndarray, cs: np.ndarray, win) -> float:
        c0, r0, c1, r1 = win
        v = (cv > 0).view(np.uint8)
        c = float(np.vdot(self.sc.d_veh[r0:r1, c0:c1], v))
        if self.sc.sun_d is not None:
            s = ((cs > 0) & (cv <= 0)).view(np.uint8)
            c += float(np.vdot(self.sc.d_sh[r0:r1, c0:c1], s))
        return c

    def _prior(self, h: Hyp, others: list[Hyp]) -> float:
        sc = self.sc
        ow = sc.own_weight(h)
        pen = (sc.lam_seed if h.seeded else sc.lam_n) + h.prior
        if sc.lane_yaw is not None and sc.lam_y > 0:
            ly = sc.lane_yaw(h.x, h.y)
            if ly is not None:
                pen += sc.lam_y * math.radians(abs(_axis_diff(h.yaw, ly)))
        c = ow * pen
        if sc.lam_o > 0 and others:
            Fi = _f32(h)
            ai = h.L * h.W
            r = 0.5 * h.L + 7.0  # half the longest vehicle + margin
            for g in others:
                if abs(g.x - h.x) > r or abs(g.y - h.y) > r:
                    continue
                if abs(g.x - h.x) + abs(g.y - h.y) > 0.5 * (h.L + g.L) + 0.5 * (h.W + g.W):
                    continue
                a, _ = cv2.intersectConvexConvex(Fi, _f32(g))
                if a > 0:
                    c += sc.lam_o * a / max(min(ai, g.L * g.W), 1e-3) * min(ow, sc.own_weight(g))
        return c

    def _member_prior(self, h: Hyp, others: list[Hyp]) -> float:
        """``_prior`` of a member against the rest, kept until the set changes: a refine
        round prices ten moves of the same member against the same others."""
        c = self._pc
        if c is not None and c[0] == self._ver and c[1] is h:
            return c[2]
        p = self._prior(h, others)
        self._pc = (self._ver, h, p)
        return p

    # ------------------------------------------------------------------ moves
    def delta(self, old: Hyp | None, new: Hyp | None) -> float:
        """Cost change of replacing ``old`` (a member, or None: add) by ``new`` (None: remove)."""
        self.sc.evals += 1
        if self.sc.budget is not None:
            self.sc.budget.used += 1
        win = self._union(old, new)
        d = 0.0
        if win is not None:
            c0, r0, c1, r1 = win
            cv = self.cv[r0:r1, c0:c1].copy()
            cs = self.cs[r0:r1, c0:c1].copy()
            before = self._pix(cv, cs, win)
            for h, sgn in ((old, -1), (new, 1)):
                if h is not None:
                    self._add(cv, cs, win, h, sgn)
            d += self._pix(cv, cs, win) - before
        others = [g for g in self.hyps if g is not old]
        if old is not None:
            d -= self._member_prior(old, others)
        if new is not None:
            d += self._prior(new, others)
        return d

    def add_fast(self, h: Hyp) -> None:
        """Add a member without pricing it (a stopped seed that is kept anyway): only the
        coverage counts change, ``cost`` is then relative."""
        self.apply(None, h, 0.0)

    def apply(self, old: Hyp | None, new: Hyp | None, d: float) -> None:
        self._ver += 1
        win = self._union(old, new)
        if win is not None:
            c0, r0, c1, r1 = win
            cv, cs = self.cv[r0:r1, c0:c1], self.cs[r0:r1, c0:c1]
            for h, sgn in ((old, -1), (new, 1)):
                if h is not None:
                    self._add(cv, cs, win, h, sgn)
        if old is not None:
            i = next(k for k, g in enumerate(self.hyps) if g is old)
            if new is not None:
                self.hyps[i] = new
            else:
                del self.hyps[i]
        elif new is not None:
            self.hyps.append(new)
        self.cost += d

    def residual(self) -> np.ndarray:
        """Observed vehicle cells no silhouette covers (bool)."""
        return (self.sc.obs == VEHICLE) & (self.cv <= 0) & (self.sc.w > 0)
