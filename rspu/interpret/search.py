"""Search for the explanation of one region: seeds, chain proposals, local moves.

Cheap first: the tracker's predictions (a queue that formed while rspu watched is made of
vehicles that were tracked one by one; their predicted boxes are nearly exact) are refined by a
few shifts and kept if they pay for themselves. What they leave unexplained is filled along the
lane axis as a 1-D chain (dynamic programming over count and positions; class lengths from the
priors). Then greedy local moves - shift, rotate, change class, split, merge, delete - until no
move helps or the frame's time budget is spent.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import cv2
import numpy as np

from .hypothesis import CLASSES, Hyp
from .raster import VEHICLE
from .score import Explanation, RegionScene


MIN_CHAIN_SUPPORT = 0.8  # fraction of a proposed vehicle's silhouette that must be vehicle


class Budget:
    """The frame's search budget: evaluations (deterministic: the same frames give the same
    tracks on a loaded machine) and, as a safety net, wall time."""

    def __init__(self, max_evals: int, deadline_s: float) -> None:
        self.max_evals = max_evals
        self.deadline = deadline_s
        self.used = 0

    def over(self, factor: float = 1.0) -> bool:
        return (self.used >= factor * self.max_evals
                or time.perf_counter() > self.deadline + (factor - 1.0) * 0.01)


def _moves(h: Hyp, fine: bool) -> list[Hyp]:
    u = h.axis
    v = np.array([u[1], -u[0]])
    steps = (0.15, 0.4) if fine else (0.3, 0.8)
    out = []
    for s in steps:
        for sgn in (1, -1):
            dx, dy = sgn * s * u
            out.append(h.moved(x=h.x + dx, y=h.y + dy))
            dx, dy = sgn * 0.6 * s * v
            out.append(h.moved(x=h.x + dx, y=h.y + dy))
    for a in ((4.0, -4.0) if fine else (8.0, -8.0)):
        out.append(h.moved(yaw=h.yaw + a))
    return out


def refine(ex: Explanation, h: Hyp, deadline: Budget, rounds: int = 4, fine: bool = True,
           classes: bool = False) -> Hyp:
    """First-improvement coordinate descent of one member; returns its final version."""
    for _ in range(rounds):
        if deadline.over():
            break
        best, bd = None, -1e-6
        cands = _moves(h, fine)
        if classes and not h.seeded:
            cands += [h.with_class(c) for c in CLASSES if c != h.cls]
        for m in cands:
            d = ex.delta(h, m)
            if d < bd:
                best, bd = m, d
        if best is None:
            break
        ex.apply(h, best, bd)
        h = best
    return h


def chain_proposals(sc: RegionScene, resid: np.ndarray, axis_yaw: Callable[[float, float], float | None],
                    lam: float = 0.25) -> list[Hyp]:
    """Vehicles filling the residual: per lane strip a 1-D DP over the lane axis.

    Footprint evidence: a residual cell p whose outward image T(p) (for a car's height) is also
    vehicle: where the footprints of the region lie, without the roofs' projections beyond them.
    """
    rs = sc.rs
    step = 2 if resid.size > 4000 else 1  # every other cell of a big region is enough here
    rr, cc = np.nonzero(resid[::step, ::step])
    rr, cc = rr * step, cc * step
    if len(rr) < 8:
        return []
    cr = np.stack([cc + sc.off[0] + 0.5, rr + sc.off[1] + 0.5], axis=1)
    xy = rs.to_enu(cr)
    s = rs.Hc / (rs.Hc - CLASSES["car"][2])
    t = rs.to_cell(rs.P + (xy - rs.P) * s) - np.array(sc.off)
    ti = np.floor(t).astype(int)
    h, w = sc.obs.shape
    ok = (ti[:, 0] >= 0) & (ti[:, 0] < w) & (ti[:, 1] >= 0) & (ti[:, 1] < h)
    fe = np.zeros(len(xy), bool)
    fe[ok] = sc.obs[ti[ok, 1], ti[ok, 0]] == VEHICLE
    pts = xy[fe] if fe.sum() >= 8 else xy
    wts = sc.w[rr, cc][fe] if fe.sum() >= 8 else sc.w[rr, cc]
    c = np.average(pts, axis=0, weights=np.maximum(wts, 1e-3))
    yaw = axis_yaw(float(c[0]), float(c[1]))
    if yaw is None:
        # no lane learned here (no traffic seen): not a place where queues form (a lit-up
        # ring at the lens' edge, a cloud's shadow on the verge)
        return []
    hr = math.radians(yaw)
    u = np.array([math.sin(hr), math.cos(hr)])
    v = np.array([u[1], -u[0]])
    pa, pb = (pts - c) @ u, (pts - c) @ v
    out: list[Hyp] = []
    cell = rs.cell
    lane_w = 3.3
    span = pb.max() - pb.min()
    m = max(1, int(round(span / lane_w))) if span > 2.8 else 1
    edges = np.linspace(pb.min(), pb.max() + 1e-6, m + 1)
    for k in range(m):
        sel = (pb >= edges[k]) & (pb < edges[k + 1]) if m > 1 else np.ones(len(pb), bool)
        if sel.sum() < 8:
            continue
        a, b = pa[sel], pb[sel]
        lo = float(a.min())
        bin_m = 0.5  # the profile's bins (the DP's cost is linear in their number)
        nb = int(math.ceil((a.max() - lo) / bin_m)) + 1
        cnt = np.bincount(((a - lo) / bin_m).astype(int), weights=None, minlength=nb)
        # fraction of a car's width covered, per bin: cells per bin ~ (bin/cell) * (W/cell)
        occ = np.minimum(1.0, cnt.astype(np.float64) * (step * cell) ** 2
                         / (bin_m * CLASSES["car"][1]))
        for (s0, s1, name) in _chain_dp(occ, bin_m, lam):
            ca = lo + 0.5 * (s0 + s1) * bin_m
            in_seg = (a >= lo + s0 * bin_m) & (a < lo + s1 * bin_m)
            cb = float(np.median(b[in_seg])) if in_seg.any() else float(np.median(b))
            p = c + ca * u + cb * v
            ly = axis_yaw(float(p[0]), float(p[1]))
            if ly is None or abs(_axdiff(ly, yaw)) > 25.0:
                continue  # off the lanes
            out.append(Hyp.of_class(float(p[0]), float(p[1]), float(ly), name))
    return out


def _chain_dp(occ: np.ndarray, cell: float, lam: float, gap_m: float = 1.0
              ) -> list[tuple[int, int, str]]:
    """Segment a 1-D occupancy profile into vehicles: skipping an occupied bin costs its
    occupancy, a vehicle of class c costs its empty bins plus ``lam`` per bin of length, and
    is followed by a gap whose bins are free whatever is seen there (the roof's projection of
    a queued vehicle hides the gap behind it). Plain lists: ~100 bins, 4 classes."""
    n = len(occ)
    lens = [(c, max(2, int(round(CLASSES[c][0] / cell))), 1.0 + 2.0 * CLASSES[c][3]) for c in CLASSES]
    gap = int(round(gap_m / cell))
    empty = [0.0]
    for o in occ.tolist():
        empty.append(empty[-1] + 1.0 - o)
    oc = occ.tolist()
    inf = float("inf")
    best = [inf] * (n + 1)
    best[0] = 0.0
    back: list[tuple[int, str | None]] = [(-1, None)] * (n + 1)
    for i in range(n):
        bi = best[i]
        if bi == inf:
            continue
        if bi + oc[i] < best[i + 1]:
            best[i + 1] = bi + oc[i]
            back[i + 1] = (i, None)
        for c, Lb, pf in lens:
            e = i + Lb if i + Lb < n else n
            cost = bi + empty[e] - empty[i] + (i + Lb - e) + lam * Lb * pf
            j = e + gap if e + gap < n else n
            if cost < best[j]:
                best[j] = cost
                back[j] = (i, c)
    segs = []
    j = n
    Ls = {c: Lb for c, Lb, _ in lens}
    while j > 0:
        i, c = back[j]
        if c is not None:
            segs.append((i, i + Ls[c], c))
        j = i
    return segs[::-1]


def explain(sc: RegionScene, seeds: list[Hyp], axis_yaw: Callable[[float, float], float | None],
            deadline: Budget, seed_support: float = 0.6, chains: bool = True,
            chain_support: float = MIN_CHAIN_SUPPORT, vehicle_only: bool = True
            ) -> tuple[list[Hyp], set[int]]:
    """Best explanation found before ``deadline``; also the ids of seeds without support.

    Always done (a few evaluations per vehicle): stopped seeds are checked, not moved; the
    chain proposals for the residual are added where they pay. Within the budget: moving seeds
    and new vehicles are refined, then local moves.
    """
    ex = Explanation(sc)
    dropped: set[int] = set()
    for h in seeds:
        if h.seeded and sc.support(h, vehicle_only) < seed_support:  # no vehicle there now
            if h.track_id >= 0:
                dropped.add(h.track_id)
            continue
        if h.stopped:
            ex.add_fast(h)
        else:
            ex.apply(None, h, ex.delta(None, h))
    for h in sorted([g for g in ex.hyps if g.seeded and not g.stopped], key=lambda g: -g.track_id):
        d = ex.delta(h, None)  # youngest first: a duplicate track of a vehicle goes
        if d < 0:
            ex.apply(h, None, d)
            dropped.add(h.track_id)
    for h in [g for g in ex.hyps if g.seeded and not g.stopped]:
        refine(ex, h, deadline, rounds=2, fine=True)
    for it in range(2 if chains else 0):
        if deadline.over(1.5):
            break
        resid = ex.residual()
        if float(sc.w[resid].sum()) < 40.0:
            break
        added = []
        for p in chain_proposals(sc, resid, axis_yaw):
            # a queued vehicle's silhouette is vehicle all over; a ghost or shadow smear that
            # the chain would fill with cars is not
            if sc.support(p, vehicle_only=True) < chain_support:
                continue
            d = ex.delta(None, p)
            if d < 0:
                ex.apply(None, p, d)
                added.append(p)
        if not added:
            break
        for h in added:
            refine(ex, h, deadline, rounds=2, fine=False, classes=True)
        if deadline.over():
            break
    if not deadline.over():
        _local(ex, deadline)
    return list(ex.hyps), dropped


def _local(ex: Explanation, deadline: Budget) -> None:
    """Split / merge / delete / refine until nothing improves or time is up."""
    for _ in range(3):
        changed = False
        for h in list(ex.hyps):
            if deadline.over():
                return
            if h not in ex.hyps:
                continue
            d = ex.delta(h, None)
            if d < 0:
                ex.apply(h, None, d)
                changed = True
                continue
            if not h.seeded and h.L > 6.0:  # split a long one into two cars
                u = h.axis
                off = 0.5 * (CLASSES["car"][0] + 0.6)
                a = Hyp.of_class(h.x + off * u[0], h.y + off * u[1], h.yaw, "car")
                b = Hyp.of_class(h.x - off * u[0], h.y - off * u[1], h.yaw, "car")
                d1 = ex.delta(h, a)
                ex.apply(h, a, d1)
                d2 = ex.delta(None, b)
                if d1 + d2 < 0:
                    ex.apply(None, b, d2)
                    changed = True
                    continue
                d3 = ex.delta(a, h)
                ex.apply(a, h, d3)
            if h.stopped:
                continue
            h2 = refine(ex, h, deadline, rounds=2, fine=True, classes=not h.seeded)
            changed |= h2 is not h
        # merge: two unseeded neighbours along one axis into one longer vehicle
        free = [g for g in ex.hyps if not g.seeded]
        for i, a in enumerate(free):
            for b in free[i + 1:]:
                if deadline.over():
                    return
                if a not in ex.hyps or b not in ex.hyps:
                    continue
                if math.hypot(a.x - b.x, a.y - b.y) > 0.5 * (a.L + b.L) + 1.5:
                    continue
                for name in ("van", "truck", "bus"):
                    m = Hyp.of_class(0.5 * (a.x + b.x), 0.5 * (a.y + b.y), a.yaw, name)
                    d1 = ex.delta(a, m)
                    ex.apply(a, m, d1)
                    d2 = ex.delta(b, None)
                    if d1 + d2 < 0:
                        ex.apply(b, None, d2)
                        changed = True
                        break
                    d3 = ex.delta(m, a)
                    ex.apply(m, a, d3)
        changed |= chain_shifts(ex, deadline)
        if not changed:
            return


def try_group(ex: Explanation, olds: list[Hyp], news: list[Hyp | None]) -> bool:
    """Replace several members at once; keep it only if the total cost goes down."""
    done, tot = [], 0.0
    for o, n in zip(olds, news):
        d = ex.delta(o, n)
        ex.apply(o, n, d)
        tot += d
        done.append((o, n))
    if tot < -1e-6:
        return True
    for o, n in reversed(done):
        if n is None:
            ex.apply(None, o, ex.delta(None, o))
        else:
            ex.apply(n, o, ex.delta(n, o))
    return False


def chain_shifts(ex: Explanation, deadline: Budget, steps=(0.5,)) -> bool:
    """Shift one end of a queue together: a vehicle and every free one beyond it along its
    axis (one-at-a-time moves cannot fix a chain whose members are all off the same way)."""
    changed = False
    for s in steps:
        for h in list(ex.hyps):
            if deadline.over():
                return changed
            if h not in ex.hyps or h.seeded:
                continue
            u = h.axis
            p0 = h.x * u[0] + h.y * u[1]
            for sgn in (1.0, -1.0):
                grp = [g for g in ex.hyps if not g.seeded and abs(_axdiff(g.yaw, h.yaw)) < 20.0
                       and sgn * ((g.x * u[0] + g.y * u[1]) - p0) >= -1e-6
                       and abs(-(g.x - h.x) * u[1] + (g.y - h.y) * u[0]) < 1.5]
                if len(grp) < 2 or len(grp) > 6:
                    continue
                dx, dy = sgn * s * u
                if try_group(ex, grp, [g.moved(x=g.x + dx, y=g.y + dy) for g in grp]):
                    changed = True
                    break
    return changed


def _axdiff(a: float, b: float) -> float:
    return math.remainder(a - b, 180.0)
