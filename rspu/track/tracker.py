"""Multi-vehicle tracker on the road plane.

Per track an IMM Kalman filter (quiet CV + manoeuvring CV + CA + zero-velocity models, see
rspu.track.kalman) fed with the detection's own covariance (+ a floor); association by
Hungarian on Mahalanobis distance + ln det S (+ a small size term) with chi^2 and Euclidean gates,
cascaded: confirmed/lost tracks first, then tentative ones, then leftovers start new tentative
tracks. All tracks live in shared arrays so predict/update are a handful of vectorised numpy
calls per frame regardless of the number of tracks.

``update`` runs named steps: associate (tracking.gates) -> correct (the filter update, hits,
confirmation) -> coast (unmatched tracks; tracking.coast) -> spawn (new tracks from leftovers;
tracking.spawn) -> prune (duplicates, diverged, lost too long; tracking.lifecycle) -> report
(speed, stopped, heading; tracking.state, tracking.heading).

Lifecycle: tentative --(confirm_hits hits within confirm_window_s)--> confirmed <--> lost
(unmatched confirmed, coasting on the prediction; slow ones with damped velocity)
--(max_lost_s, or max_lost_stopped_s if it had been stopped >= stopped_confirm_s)--> deleted.
Tentative tracks die after tentative_max_misses consecutive misses or when the confirmation
window expires. Leftover detections inside the footprint of a just-updated track do not start
tracks (split blobs), and a confirmed track sitting inside an older one's footprint for
merge_after_s is dropped (duplicate). IDs are 1, 2, 3, ... and never reused.

Heading: velocity direction (IMM estimate) when fast and certain enough; frozen while slow or
stopped; the footprint yaw (folded to the nearest of its two directions) for a track that never
moved. Optionally (yaw_fuse > 0) an independent footprint yaw corrects the velocity heading's lag
in turns; yaws that merely echo the heading prior we gave the localiser are ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import MeasurementConfig, MotionConfig, TrackingConfig
from ..objects import Detection, Track
from . import assign, kalman

D = kalman.D
_EPS = 1e-9  # time comparisons: a limit reached exactly counts as reached
DIVERGED_SPEED_FACTOR = 1.5  # a track faster than this x gates.max_speed_mps has diverged
ADAPT_MIN_HITS = 5  # covariance adaptation learns from confirmed tracks with this many hits...
ADAPT_MIN_TRACKS = 3  # ...when at least this many are matched in the frame
ADAPT_RATE = 0.02  # EMA rate of the learned covariance scale (~5 s at 10 fps)


def model_spec(cfg: MotionConfig) -> list[tuple[str, float]]:
    """IMM models from the config; model 0 is always the quiet CV model."""
    spec = [("cv", cfg.process_noise_low)]
    if cfg.imm_models in ("cv2", "cv2_ca", "zv_cv2_ca"):
        spec.append(("cv", cfg.process_noise))
    if cfg.imm_models.endswith("_ca"):
        spec.append(("ca", cfg.jerk_noise))
    if cfg.imm_models.startswith("zv"):
        spec.append(("zv", cfg.zv_noise))
    return spec


@dataclass
class _Meta:
    """Per-track bookkeeping that is not part of the filter state."""

    id: int
    confirmed: bool
    hits: int
    misses: int  # consecutive
    first_t: float
    last_t: float
    length: float
    width: float
    bbox: tuple[int, int, int, int]
    last_z: tuple[float, float] = (0.0, 0.0)  # position of the last associated detection
    heading: float = 0.0
    heading_src: str = "none"  # none | yaw | velocity
    speed: float = 0.0
    yaw_corr: float = 0.0  # low-passed (footprint yaw - velocity heading): removes the CV lag
    stopped: bool = False
    stopped_since: float = math.inf  # time the stopped flag last became True
    overlap_since: float = math.inf  # time this track started sitting on an older one
    det_index: int = -1
    frames: int = 1  # updates since the first hit (hits + all misses)


def _meas_covs(dets: list[Detection], cfg: MeasurementConfig, scale: float = 1.0
               ) -> tuple[np.ndarray, np.ndarray]:
    """Detection covariances (D,2,2), symmetrised, scaled, plus a floor; a fallback where invalid.

    Returns (r, r0): r is what the filter uses, r0 the validated input before scale and floor.
    """
    n = len(dets)
    r = np.empty((n, 2, 2))
    fallback = np.eye(2) * cfg.meas_sigma_m**2
    for j, d in enumerate(dets):
        c = d.cov
        if isinstance(c, np.ndarray) and c.shape == (2, 2):
            r[j] = c
        else:
            try:
                r[j] = np.asarray(c, dtype=float).reshape(2, 2)
            except (TypeError, ValueError):
                r[j] = fallback
    r = 0.5 * (r + np.swapaxes(r, 1, 2))
    a, b, c = r[:, 0, 0], r[:, 0, 1], r[:, 1, 1]
    bad = ~(np.isfinite(r).all(axis=(1, 2)) & (a >= 0.0) & (c >= 0.0) & (a * c - b * b >= -1e-12))
    if bad.any():
        r[bad] = fallback
    r0 = r.copy()
    r *= cfg.meas_cov_scale * scale
    r[:, 0, 0] += cfg.meas_floor_m**2
    r[:, 1, 1] += cfg.meas_floor_m**2
    return r, r0


@dataclass
class _Measurements:
    """This frame's detections as arrays: positions, covariances and sizes."""

    z: np.ndarray  # (n, 2) positions
    r: np.ndarray  # (n, 2, 2) covariances the filter uses
    r0: np.ndarray  # (n, 2, 2) validated input covariances (before scale and floor)
    size: np.ndarray  # (n, 2) length >= width

    @classmethod
    def of(cls, dets: list[Detection], cfg: MeasurementConfig, scale: float) -> "_Measurements":
        nd = len(dets)
        z = np.array([[d.x, d.y] for d in dets], float).reshape(nd, 2)
        r, r0 = _meas_covs(dets, cfg, scale)
        sd = np.array([(d.length, d.width) for d in dets], float).reshape(nd, 2)
        sd.sort(axis=1)
        return cls(z, r, r0, sd[:, ::-1])


@dataclass
class _Estimate:
    """Filter state of all tracks during an update: per model state, covariance, weights."""

    x: np.ndarray  # (n, M, D)
    p: np.ndarray  # (n, M, D, D)
    mu: np.ndarray  # (n, M)


def _wrap360(a: float) -> float:
    a = math.fmod(a, 360.0)
    return a + 360.0 if a < 0.0 else a


def _angdiff(a: float, b: float) -> float:
    """Signed a - b in (-180, 180]."""
    d = math.fmod(a - b + 180.0, 360.0)
    if d < 0.0:
        d += 360.0
    return d - 180.0


class Tracker:
    """Ground-plane multi-object tracker; see the module docstring for the lifecycle."""

    def __init__(self, cfg: TrackingConfig) -> None:
        self.cfg = cfg
        self._spec = model_spec(cfg.motion)
        self._m = M = len(self._spec)
        # New tracks: motion unknown, so the zero-velocity model starts unlikely (it must earn
        # its weight; starting it at 1/M lets a fast first-seen car be believed half-stopped).
        kinds = [k for k, _ in self._spec]
        mu0 = np.array([0.02 if k == "zv" else 1.0 for k in kinds])
        self._mu0 = mu0 / mu0.sum()
        self._t: float | None = None  # time all filter states refer to
        self._x = np.zeros((0, M, D))
        self._p = np.zeros((0, M, D, D))
        self._mu = np.zeros((0, M))
        self._meta: list[_Meta] = []
        self._next_id = 1
        self._rscale = 1.0  # learned inflation of Detection.cov (see _adapt_rscale)
        self._cache: tuple | None = None  # (t, n, xp, pp, c)
        self._last: list[Track] = []
        self._report_list: list[Track] = []
        self._forget: set[int] = set()  # ids to drop at the next update unless matched

    def forget(self, ids) -> None:
        """Drop these tracks at the next update unless a detection is associated with them
        (the scene interpreter saw no vehicle where they are predicted)."""
        self._forget |= set(ids)

    # ------------------------------------------------------------------ prediction
    def _predicted(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(self._meta)
        if self._cache is not None and self._cache[0] == t and self._cache[1] == n:
            return self._cache[2], self._cache[3], self._cache[4]
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        xp, pp, c = kalman.mix_predict(
            self._x, self._p, self._mu, dt, self._spec, self.cfg.motion.imm_switch_rate,
            self.cfg.motion.zv_entry_speed_mps,
        )
        self._cache = (t, n, xp, pp, c)
        return xp, pp, c

    def predict(self, t: float) -> list[Track]:
        """Predicted state of all live tracks at t (no update; cached, repeatable).

        state is "tentative" or "confirmed" (a prediction has no association, so tracks that are
        currently coasting are "confirmed" here, "lost" in update()'s output); det_index is -1.
        """
        if not self._meta:
            return []
        xp, pp, c = self._predicted(t)
        xc, pc = kalman.combine(xp, pp, c)
        return self._tracks(xc, pc, matched=None)

    # ------------------------------------------------------------------ update
    def update(self, dets: list[Detection], t: float) -> list[Track]:
        """One frame: associate, correct, coast, spawn, prune, report. Returns all live tracks
        (:meth:`reportable` gives the ones to publish)."""
        t = float(t)
        if self._t is not None and t < self._t:
            t = self._t  # time went backwards (clock glitch): treat as a repeat of the last time
        dt = 0.0 if self._t is None else t - self._t
        xp, pp, c = self._predicted(t)
        z = _Measurements.of(dets, self.cfg.measurement, self._rscale)
        xc, pc = kalman.combine(xp, pp, c)
        pairs, free = self._associate(xc, pc, z, t, [d.track_id for d in dets])
        if pairs and self.cfg.measurement.meas_cov_adapt_max > 1.0:
            self._adapt_rscale(pairs, xc, pc, z.z, z.r0)
        est = self._correct(pairs, xp, pp, c, z, dets, t)
        matched = dict(pairs)
        self._coast(est, xc, matched, dt)
        meta = self._spawn(est, free, matched, z, dets, t)
        self._prune(est, meta, t)
        return self._report(dets, t)

    def _associate(self, xc: np.ndarray, pc: np.ndarray, z: _Measurements, t: float,
                   track_ids: list[int] | None = None) -> tuple[list[tuple[int, int]], list[int]]:
        """Seeded detections first (the scene interpreter fitted them from a track's own
        prediction: a vehicle inside a merged queue keeps its id), then cascaded Hungarian:
        confirmed/lost tracks (with the size term), then tentative ones (tighter chi^2 gate,
        speed gate). Returns (track, detection) pairs and the detections left over."""
        g = self.cfg.gates
        n = len(self._meta)
        sig_pos = np.sqrt(np.maximum(np.linalg.eigvalsh(pc[:, :2, :2])[:, -1], 0.0)) if n else np.zeros(0)
        egate = g.gate_m + np.minimum(3.0 * sig_pos, g.gate_growth_max_m)
        st = np.array([[m.length, m.width] for m in self._meta], float).reshape(n, 2)
        pairs: list[tuple[int, int]] = []
        if track_ids and any(k >= 0 for k in track_ids):
            by_id = {m.id: i for i, m in enumerate(self._meta)}
            taken: set[int] = set()
            for j, k in enumerate(track_ids):
                i = by_id.get(k, -1)
                if i >= 0 and i not in taken and math.hypot(*(z.z[j] - xc[i, :2])) <= egate[i]:
                    pairs.append((i, j))
                    taken.add(i)
        pre_t = {i for i, _ in pairs}
        pre_d = {j for _, j in pairs}
        conf_idx = [i for i, m in enumerate(self._meta) if m.confirmed and i not in pre_t]
        tent_idx = [i for i, m in enumerate(self._meta) if not m.confirmed and i not in pre_t]
        det_free = [j for j in range(len(z.z)) if j not in pre_d]
        for idx, size_w in ((conf_idx, max(g.size_cost, 1e-9)), (tent_idx, 0.0)):
            if not idx or not det_free:
                continue
            ti = np.array(idx)
            dj = np.array(det_free)
            cost = assign.cost_matrix(
                xc[ti, :2], pc[ti, :2, :2], z.z[dj], z.r[dj], egate[ti],
                g.gate_chi2 if size_w else g.tentative_gate_chi2,
                st[ti], z.size[dj], size_w,
            )
            if size_w == 0.0 and g.max_speed_mps > 0.0:
                # Tentative tracks have a vague velocity: also gate on the speed implied by the
                # jump from their last detection (clutter lining up at 40 m/s is not a car).
                lz = np.array([self._meta[i].last_z for i in idx])
                el = np.array([t - self._meta[i].last_t for i in idx])
                zz = z.z[dj]
                jump = np.hypot(zz[None, :, 0] - lz[:, None, 0], zz[None, :, 1] - lz[:, None, 1])
                sz = 3.0 * np.sqrt(z.r[dj][None, :, 0, 0] + z.r[dj][None, :, 1, 1])
                lim = g.max_speed_mps * el[:, None] + sz
                cost[jump > lim] = assign.INF_COST
            pr, _, free = assign.match(cost)
            pairs += [(idx[a], det_free[b]) for a, b in pr]
            det_free = [det_free[b] for b in free]
        return pairs, det_free

    def _correct(self, pairs: list[tuple[int, int]], xp: np.ndarray, pp: np.ndarray,
                 c: np.ndarray, z: _Measurements, dets: list[Detection], t: float) -> _Estimate:
        """Filter update of the matched tracks; hits, misses, size EMA and confirmation."""
        est = _Estimate(xp.copy(), pp.copy(), c.copy())
        if pairs:
            ti = np.array([a for a, _ in pairs])
            dj = np.array([b for _, b in pairs])
            xu, pu, muu = kalman.update(xp[ti], pp[ti], c[ti], z.z[dj], z.r[dj])
            est.x[ti], est.p[ti], est.mu[ti] = xu, pu, muu
        matched = dict(pairs)
        lc = self.cfg.lifecycle
        zl, sdl = z.z.tolist(), z.size.tolist()
        a = self.cfg.state.size_ema
        for i, m in enumerate(self._meta):
            j = matched.get(i, -1)
            m.det_index = j
            m.frames += 1
            if j >= 0:
                m.hits += 1
                m.misses = 0
                m.last_t = t
                m.bbox = dets[j].bbox
                m.last_z = (zl[j][0], zl[j][1])
                m.length = (1 - a) * m.length + a * sdl[j][0]
                m.width = (1 - a) * m.width + a * sdl[j][1]
                if (not m.confirmed and m.hits >= lc.confirm_hits
                        and t - m.first_t <= lc.confirm_window_s + _EPS):
                    m.confirmed = True
            else:
                m.misses += 1
        return est

    def _coast(self, est: _Estimate, xc: np.ndarray, matched: dict[int, int], dt: float) -> None:
        """Unmatched tracks keep their prediction; slow ones have their velocity damped so a lost
        stopped car does not drift."""
        n = len(self._meta)
        if dt <= 0.0 or not n:
            return
        cc = self.cfg.coast
        spd = np.hypot(xc[:, 2], xc[:, 3]).tolist()
        damp = math.exp(-dt / cc.coast_damp_s)
        for i in range(n):
            if i not in matched and (spd[i] < cc.coast_damp_below_mps or self._meta[i].stopped):
                est.x[i, :, 2:4] *= damp
                est.x[i, :, 4:] = 0.0

    def _spawn(self, est: _Estimate, free: list[int], matched: dict[int, int],
               z: _Measurements, dets: list[Detection], t: float) -> list[_Meta]:
        """New tentative tracks from the leftover detections that are not fragments of a track
        updated this frame. Extends ``est`` and ``matched``; returns the metadata of all tracks."""
        n = len(self._meta)
        free = self._not_fragments(est, free, matched, z)
        mc = self.cfg.motion
        new_x, new_p, new_meta = [], [], []
        zl, sdl = z.z.tolist(), z.size.tolist()
        for j in free:
            d = dets[j]
            x0 = np.zeros(D)
            x0[:2] = z.z[j]
            p0 = np.zeros((D, D))
            p0[:2, :2] = z.r[j]
            p0[2, 2] = p0[3, 3] = mc.init_speed_sigma_mps**2
            p0[4, 4] = p0[5, 5] = mc.init_accel_sigma_mps2**2
            new_x.append(np.broadcast_to(x0, (self._m, D)))
            new_p.append(np.broadcast_to(p0, (self._m, D, D)))
            meta = _Meta(
                id=self._next_id, confirmed=self.cfg.lifecycle.confirm_hits <= 1, hits=1,
                misses=0, first_t=t, last_t=t, length=sdl[j][0], width=sdl[j][1], bbox=d.bbox,
                last_z=(zl[j][0], zl[j][1]),
                det_index=j,
            )
            self._next_id += 1
            if d.yaw_deg is not None and math.isfinite(d.yaw_deg):
                y = _wrap360(float(d.yaw_deg))
                meta.heading = y if y < 90.0 or y >= 270.0 else _wrap360(y + 180.0)
                meta.heading_src = "yaw"
            new_meta.append(meta)
            matched[n + len(new_meta) - 1] = j
        if new_meta:
            est.x = np.concatenate([est.x, np.array(new_x)])
            est.p = np.concatenate([est.p, np.array(new_p)])
            est.mu = np.concatenate([est.mu, np.broadcast_to(self._mu0, (len(new_meta), self._m))])
        return self._meta + new_meta

    def _not_fragments(self, est: _Estimate, free: list[int], matched: dict[int, int],
                       z: _Measurements) -> list[int]:
        """A leftover detection close to / inside the footprint of a vehicle that was just
        updated is a fragment of it (split blob, shadow), not a new vehicle."""
        sc = self.cfg.spawn
        if not (free and matched and (sc.spawn_min_dist_m > 0.0 or sc.spawn_footprint_margin_m >= 0.0)):
            return free
        mi = list(matched)
        upd_pos = est.x[mi, 0, :2]
        zf = z.z[free]
        ex = zf[:, None, 0] - upd_pos[None, :, 0]
        ey = zf[:, None, 1] - upd_pos[None, :, 1]
        frag = np.hypot(ex, ey) < sc.spawn_min_dist_m
        if sc.spawn_footprint_margin_m >= 0.0:
            h = np.radians([self._meta[i].heading for i in mi])
            ux, uy = np.sin(h), np.cos(h)  # heading unit vector (x east, y north)
            along = np.abs(ex * ux + ey * uy)
            across = np.abs(-ex * uy + ey * ux)
            half_l = np.array([0.5 * self._meta[i].length for i in mi])
            half_w = np.array([0.5 * self._meta[i].width for i in mi])
            mg = sc.spawn_footprint_margin_m
            frag |= (along < half_l + mg) & (across < half_w + mg)
        return [j for j, f in zip(free, frag.any(1).tolist()) if not f]

    def _prune(self, est: _Estimate, meta: list[_Meta], t: float) -> None:
        """Delete duplicates, diverged tracks and tracks lost for too long; the survivors become
        the tracker's state at ``t``."""
        lc = self.cfg.lifecycle
        max_speed = self.cfg.gates.max_speed_mps
        # a confirmed track whose centre has sat inside an older confirmed track's footprint for
        # merge_after_s follows the same vehicle (a persistent split blob)
        dup = self._duplicates(est.x, meta, t) if self.cfg.spawn.merge_after_s > 0.0 else set()
        keep = []
        vv = (est.mu[:, None, :] @ est.x[:, :, 2:4])[:, 0] if len(meta) else np.zeros((0, 2))
        spd_all = np.hypot(vv[:, 0], vv[:, 1]).tolist()
        for i, m in enumerate(meta):
            if i in dup or (m.id in self._forget and m.last_t != t):
                keep.append(False)  # (forgotten: the interpreter saw no vehicle where it is)
                continue
            if max_speed > 0.0 and spd_all[i] > DIVERGED_SPEED_FACTOR * max_speed:
                keep.append(False)  # diverged / implausible
                continue
            if m.confirmed:
                # Long patience only for a car seen standing for a while (its blob may fade into
                # the background), not for a track that merely lost its car.
                long = m.stopped and m.last_t - m.stopped_since >= lc.stopped_confirm_s
                lim = lc.max_lost_stopped_s if long else lc.max_lost_s
                alive = t - m.last_t <= lim + _EPS
            else:
                alive = m.misses <= lc.tentative_max_misses and (
                    t - m.first_t <= lc.confirm_window_s + _EPS
                )
            keep.append(alive)
        if not all(keep):
            k = np.array(keep, bool)
            est.x, est.p, est.mu = est.x[k], est.p[k], est.mu[k]
            meta = [m for m, a in zip(meta, keep) if a]
        self._x, self._p, self._mu, self._meta = est.x, est.p, est.mu, meta
        self._forget = set()
        self._t = t
        self._cache = None

    def _report(self, dets: list[Detection], t: float) -> list[Track]:
        """Derived quantities (speed, stopped, heading) and the tracks of this frame."""
        xo, po = kalman.combine(self._x, self._p, self._mu)
        self._derive(xo, po, dets, t)
        self._last = self._tracks(xo, po, matched=True)
        self._report_list = [
            tr for tr, m in zip(self._last, self._meta) if m.confirmed and self._reportable(tr, m, t)
        ]
        return list(self._last)

    def reportable(self) -> list[Track]:
        """Tracks to publish for the last frame: confirmed + updated, or briefly coasting."""
        return list(self._report_list)

    # ------------------------------------------------------------------ helpers
    def _adapt_rscale(self, pairs, xc, pc, z, r0) -> None:
        """Learn how over-confident the localiser's covariance is, from settled tracks.

        For a consistent filter E|z - x_pred|^2 = tr P + s tr R0; s is estimated per frame from
        confirmed tracks with >= ADAPT_MIN_HITS hits and low-passed, clipped to
        [1, meas_cov_adapt_max]. With an honest localiser s stays ~1.
        """
        settled = [(a, b) for a, b in pairs
                   if self._meta[a].confirmed and self._meta[a].hits >= ADAPT_MIN_HITS]
        if len(settled) < ADAPT_MIN_TRACKS:
            return
        ti = np.array([a for a, _ in settled])
        dj = np.array([b for _, b in settled])
        e2 = ((z[dj] - xc[ti, :2]) ** 2).sum(1)
        trp = pc[ti, 0, 0] + pc[ti, 1, 1]
        trr = np.maximum(r0[dj, 0, 0] + r0[dj, 1, 1], 1e-6)
        est = float(np.mean((e2 - trp) / trr))
        a = ADAPT_RATE
        self._rscale = min(max((1 - a) * self._rscale + a * est, 1.0),
                           self.cfg.measurement.meas_cov_adapt_max)

    def _duplicates(self, x: np.ndarray, meta: list[_Meta], t: float) -> set[int]:
        """Indices of confirmed tracks that have overlapped an older one for merge_after_s."""
        ci = [i for i, m in enumerate(meta) if m.confirmed]
        if len(ci) < 2:
            for i in ci:
                meta[i].overlap_since = math.inf
            return set()
        pos = x[ci, 0, :2]
        ex = pos[:, None, 0] - pos[None, :, 0]  # [a, b]: a's centre relative to b
        ey = pos[:, None, 1] - pos[None, :, 1]
        h = np.radians([meta[i].heading for i in ci])
        ux, uy = np.sin(h)[None, :], np.cos(h)[None, :]
        along = np.abs(ex * ux + ey * uy)
        across = np.abs(-ex * uy + ey * ux)
        hl = np.array([0.5 * meta[i].length for i in ci])[None, :]
        hw = np.array([0.5 * meta[i].width for i in ci])[None, :]
        inside = (along < hl) & (across < hw)
        ids = np.array([meta[i].id for i in ci])
        inside &= ids[:, None] > ids[None, :]  # only the younger (higher id) is the duplicate
        hit = inside.any(1).tolist()
        out = set()
        for k, i in enumerate(ci):
            m = meta[i]
            if not hit[k]:
                m.overlap_since = math.inf
                continue
            if m.overlap_since == math.inf:
                m.overlap_since = t
            if t - m.overlap_since >= self.cfg.spawn.merge_after_s - _EPS:
                out.add(i)
        return out

    def _reportable(self, tr: Track, m: _Meta, t: float) -> bool:
        if m.det_index >= 0:
            return True
        gap = t - m.last_t
        if gap > self.cfg.coast.coast_s + _EPS:
            return False
        c = tr.cov
        lam = 0.5 * (c[0, 0] + c[1, 1]) + math.sqrt(0.25 * (c[0, 0] - c[1, 1]) ** 2 + c[0, 1] ** 2)
        return math.sqrt(max(lam, 0.0)) <= self.cfg.coast.coast_max_sigma_m

    def _derive(self, xo: np.ndarray, po: np.ndarray, dets: list[Detection], t: float) -> None:
        """Speed EMA, stopped hysteresis and heading for every track after the update."""
        sc, hc = self.cfg.state, self.cfg.heading
        v = xo[:, 2:4].tolist()
        pv = (0.5 * (po[:, 2, 2] + po[:, 3, 3])).tolist()
        for i, m in enumerate(self._meta):
            vx, vy = v[i]
            spd = math.hypot(vx, vy)
            sv = math.sqrt(max(pv[i], 0.0))
            if m.hits <= 2 and m.det_index >= 0:
                m.speed = spd
            else:
                a = sc.speed_ema
                m.speed = (1 - a) * m.speed + a * spd
            if m.stopped:
                if m.speed > sc.stopped_speed_mps * sc.stopped_hysteresis:
                    m.stopped = False
                    m.stopped_since = math.inf
            elif m.speed < sc.stopped_speed_mps and sv < sc.stopped_speed_mps:
                # (sv: a new track's velocity is unknown, not zero)
                m.stopped = True
                m.stopped_since = t
            yaw = None
            if 0 <= m.det_index < len(dets):
                yaw = dets[m.det_index].yaw_deg
                if yaw is not None and not math.isfinite(yaw):
                    yaw = None
                # A localiser given our heading as its prior may echo it back (box3d does):
                # that is no measurement, and fusing it would lock in a bias.
                if yaw is not None and m.heading_src == "velocity" and abs(
                    math.remainder(float(yaw) - m.heading, 90.0)
                ) < 1e-6:
                    yaw = None
            sh = math.degrees(sv / spd) if spd > 1e-6 else 180.0  # heading sigma (deg)
            if spd > hc.heading_min_speed_mps and sh < hc.heading_max_sigma_deg and not m.stopped:
                hv = _wrap360(math.degrees(math.atan2(vx, vy)))
                if m.heading_src == "velocity":
                    # Noisy (slow, just started) velocity headings only nudge the last one.
                    g = min(1.0, (hc.heading_sigma_ref_deg / sh) ** 2)
                    hv = _wrap360(m.heading - hc.yaw_fuse * m.yaw_corr + g * _angdiff(
                        hv, m.heading - hc.yaw_fuse * m.yaw_corr))
                if yaw is not None and hc.yaw_fuse > 0.0:
                    # Complementary filter: velocity heading (smooth, lags in turns) + low-passed
                    # footprint-yaw residual (noisy, no lag). Residuals beyond the gate are
                    # ignored (yaw of a merged/occluded blob), the correction is bounded.
                    dy = _angdiff(_wrap360(float(yaw)), hv)
                    if dy > 90.0:
                        dy -= 180.0
                    elif dy < -90.0:
                        dy += 180.0
                    if abs(dy) <= hc.yaw_fuse_gate_deg:
                        m.yaw_corr += hc.yaw_fuse_ema * (dy - m.yaw_corr)
                else:
                    m.yaw_corr *= 1.0 - hc.yaw_fuse_ema
                m.heading = _wrap360(hv + hc.yaw_fuse * m.yaw_corr)
                m.heading_src = "velocity"
            elif m.heading_src != "velocity" and yaw is not None:
                y = _wrap360(float(yaw))
                if abs(_angdiff(y, m.heading)) > 90.0:
                    y = _wrap360(y + 180.0)
                if m.heading_src == "yaw":
                    m.heading = _wrap360(m.heading + hc.yaw_ema * _angdiff(y, m.heading))
                else:
                    m.heading = y
                m.heading_src = "yaw"

    def _tracks(self, xc: np.ndarray, pc: np.ndarray, matched: bool | None) -> list[Track]:
        """Track objects from combined states; ``matched`` None = a prediction (no "lost")."""
        xs = xc[:, :4].tolist()
        covs = pc[:, :2, :2].copy()
        vcovs = pc[:, 2:4, 2:4].copy()
        out = []
        for i, m in enumerate(self._meta):
            x, y, vx, vy = xs[i]
            if not m.confirmed:
                state = "tentative"
            elif matched is None or m.det_index >= 0:
                state = "confirmed"
            else:
                state = "lost"
            out.append(
                Track(
                    id=m.id, state=state, x=x, y=y, vx=vx, vy=vy, cov=covs[i],
                    length=m.length, width=m.width, heading_deg=m.heading, speed_mps=m.speed,
                    stopped=m.stopped, first_t=m.first_t, last_t=m.last_t, hits=m.hits,
                    bbox=m.bbox, det_index=m.det_index if matched else -1, frames=m.frames,
                    vel_cov=vcovs[i], heading_src=m.heading_src,
                )
            )
        return out
