"""Multi-vehicle tracker on the road plane.

Per track an IMM Kalman filter (quiet CV + manoeuvring CV + CA + zero-velocity models, see
rspu.track.kalman) fed with the detection's own covariance (+ a floor); association by
Hungarian on Mahalanobis distance + ln det S (+ a small size term) with chi^2 and Euclidean gates,
cascaded: confirmed/lost tracks first, then tentative ones, then leftovers start new tentative
tracks. All tracks live in shared arrays so predict/update are a handful of vectorised numpy
calls per frame regardless of the number of tracks.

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

from rspu.config import Tracking
from rspu.objects import Detection, Track
from rspu.track import assign, kalman

D = kalman.D


def model_spec(cfg: Tracking) -> list[tuple[str, float]]:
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


def _meas_covs(dets: list[Detection], cfg: Tracking, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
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

    def __init__(self, cfg: Tracking, fps: float = 10.0) -> None:
        self.cfg = cfg
        self.fps = float(fps)
        self._spec = model_spec(cfg)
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
        self._report: list[Track] = []

    # ------------------------------------------------------------------ prediction
    def _predicted(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(self._meta)
        if self._cache is not None and self._cache[0] == t and self._cache[1] == n:
            return self._cache[2], self._cache[3], self._cache[4]
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        xp, pp, c = kalman.mix_predict(
            self._x, self._p, self._mu, dt, self._spec, self.cfg.imm_switch_rate,
            self.cfg.zv_entry_speed_mps,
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
        return self._tracks(xc, pc, [m.confirmed for m in self._meta], matched=None)

    # ------------------------------------------------------------------ update
    def update(self, dets: list[Detection], t: float) -> list[Track]:
        """Associate this frame's detections, update/coast/spawn/delete; all live tracks."""
        cfg = self.cfg
        t = float(t)
        if self._t is not None and t < self._t:
            t = self._t  # time went backwards (clock glitch): treat as a repeat of the last time
        dt = 0.0 if self._t is None else t - self._t
        xp, pp, c = self._predicted(t)
        n = len(self._meta)
        nd = len(dets)
        z = np.array([[d.x, d.y] for d in dets], float).reshape(nd, 2)
        r, r0 = _meas_covs(dets, cfg, self._rscale)
        sd = np.array([(d.length, d.width) for d in dets], float).reshape(nd, 2)
        sd.sort(axis=1)
        sd = sd[:, ::-1]  # length >= width

        xc, pc = kalman.combine(xp, pp, c)
        sig_pos = np.sqrt(np.maximum(np.linalg.eigvalsh(pc[:, :2, :2])[:, -1], 0.0)) if n else np.zeros(0)
        egate = cfg.gate_m + np.minimum(3.0 * sig_pos, cfg.gate_growth_max_m)
        st = np.array([[m.length, m.width] for m in self._meta], float).reshape(n, 2)

        conf_idx = [i for i, m in enumerate(self._meta) if m.confirmed]
        tent_idx = [i for i, m in enumerate(self._meta) if not m.confirmed]
        det_free = list(range(nd))
        pairs: list[tuple[int, int]] = []
        for idx, size_w in ((conf_idx, max(cfg.size_cost, 1e-9)), (tent_idx, 0.0)):
            if not idx or not det_free:
                continue
            ti = np.array(idx)
            dj = np.array(det_free)
            cost = assign.cost_matrix(
                xc[ti, :2], pc[ti, :2, :2], z[dj], r[dj], egate[ti],
                cfg.gate_chi2 if size_w else cfg.tentative_gate_chi2,
                st[ti], sd[dj], size_w,
            )
            if size_w == 0.0 and cfg.max_speed_mps > 0.0:
                # Tentative tracks have a vague velocity: also gate on the speed implied by the
                # jump from their last detection (clutter lining up at 40 m/s is not a car).
                lz = np.array([self._meta[i].last_z for i in idx])
                el = np.array([t - self._meta[i].last_t for i in idx])
                jump = np.hypot(z[dj][None, :, 0] - lz[:, None, 0], z[dj][None, :, 1] - lz[:, None, 1])
                sz = 3.0 * np.sqrt(r[dj][None, :, 0, 0] + r[dj][None, :, 1, 1])
                lim = cfg.max_speed_mps * el[:, None] + sz
                cost[jump > lim] = assign.INF_COST
            pr, _, free = assign.match(cost)
            pairs += [(idx[a], det_free[b]) for a, b in pr]
            det_free = [det_free[b] for b in free]

        if pairs and cfg.meas_cov_adapt_max > 1.0:
            self._adapt_rscale(pairs, xc, pc, z, r0)

        # --- filter update (matched) / coast (unmatched)
        x_new, p_new, mu_new = xp.copy(), pp.copy(), c.copy()
        if pairs:
            ti = np.array([a for a, _ in pairs])
            dj = np.array([b for _, b in pairs])
            xu, pu, muu = kalman.update(xp[ti], pp[ti], c[ti], z[dj], r[dj])
            x_new[ti], p_new[ti], mu_new[ti] = xu, pu, muu
        matched = {a: b for a, b in pairs}
        if dt > 0.0 and n:
            # Damp the velocity of slow coasting tracks so a lost stopped car does not drift.
            spd = np.hypot(xc[:, 2], xc[:, 3]).tolist()
            damp = math.exp(-dt / cfg.coast_damp_s)
            for i in range(n):
                if i not in matched and (spd[i] < cfg.coast_damp_below_mps or self._meta[i].stopped):
                    x_new[i, :, 2:4] *= damp
                    x_new[i, :, 4:] = 0.0

        # --- bookkeeping
        zl, sdl = z.tolist(), sd.tolist()
        a = cfg.size_ema
        for i, m in enumerate(self._meta):
            j = matched.get(i, -1)
            m.det_index = j
            if j >= 0:
                d = dets[j]
                m.hits += 1
                m.misses = 0
                m.last_t = t
                m.bbox = d.bbox
                m.last_z = (zl[j][0], zl[j][1])
                m.length = (1 - a) * m.length + a * sdl[j][0]
                m.width = (1 - a) * m.width + a * sdl[j][1]
                if (not m.confirmed and m.hits >= cfg.confirm_hits
                        and t - m.first_t <= cfg.confirm_window_s + 1e-9):
                    m.confirmed = True
            else:
                m.misses += 1

        # --- spawn new tentative tracks from leftovers (not on top of a just-updated track)
        new_x, new_p, new_meta = [], [], []
        if det_free and matched and (cfg.spawn_min_dist_m > 0.0 or cfg.spawn_footprint_margin_m >= 0.0):
            # A leftover detection close to / inside the footprint of a vehicle that was just
            # updated is a fragment of it (split blob, shadow), not a new vehicle.
            mi = list(matched)
            upd_pos = x_new[mi, 0, :2]
            zf = z[det_free]
            ex = zf[:, None, 0] - upd_pos[None, :, 0]
            ey = zf[:, None, 1] - upd_pos[None, :, 1]
            frag = np.hypot(ex, ey) < cfg.spawn_min_dist_m
            if cfg.spawn_footprint_margin_m >= 0.0:
                h = np.radians([self._meta[i].heading for i in mi])
                ux, uy = np.sin(h), np.cos(h)  # heading unit vector (x east, y north)
                along = np.abs(ex * ux + ey * uy)
                across = np.abs(-ex * uy + ey * ux)
                half_l = np.array([0.5 * self._meta[i].length for i in mi])
                half_w = np.array([0.5 * self._meta[i].width for i in mi])
                mg = cfg.spawn_footprint_margin_m
                frag |= (along < half_l + mg) & (across < half_w + mg)
            det_free = [j for j, f in zip(det_free, frag.any(1).tolist()) if not f]
        for j in det_free:
            d = dets[j]
            x0 = np.zeros(D)
            x0[:2] = z[j]
            p0 = np.zeros((D, D))
            p0[:2, :2] = r[j]
            p0[2, 2] = p0[3, 3] = cfg.init_speed_sigma_mps**2
            p0[4, 4] = p0[5, 5] = cfg.init_accel_sigma_mps2**2
            new_x.append(np.broadcast_to(x0, (self._m, D)))
            new_p.append(np.broadcast_to(p0, (self._m, D, D)))
            meta = _Meta(
                id=self._next_id, confirmed=cfg.confirm_hits <= 1, hits=1, misses=0,
                first_t=t, last_t=t, length=sdl[j][0], width=sdl[j][1], bbox=d.bbox,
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
            x_new = np.concatenate([x_new, np.array(new_x)])
            p_new = np.concatenate([p_new, np.array(new_p)])
            mu_new = np.concatenate([mu_new, np.broadcast_to(self._mu0, (len(new_meta), self._m))])
        meta_all = self._meta + new_meta

        # --- duplicates: a confirmed track whose centre has sat inside an older confirmed track's
        # footprint for merge_after_s follows the same vehicle (a persistent split blob): drop it.
        dup = self._duplicates(x_new, meta_all, t) if cfg.merge_after_s > 0.0 else set()

        # --- deletion
        keep = []
        vv = (mu_new[:, None, :] @ x_new[:, :, 2:4])[:, 0] if len(meta_all) else np.zeros((0, 2))
        spd_all = np.hypot(vv[:, 0], vv[:, 1]).tolist()
        for i, m in enumerate(meta_all):
            if i in dup:
                keep.append(False)
                continue
            if cfg.max_speed_mps > 0.0 and spd_all[i] > 1.5 * cfg.max_speed_mps:
                keep.append(False)  # diverged / implausible
                continue
            if m.confirmed:
                # Long patience only for a car seen standing for a while (its blob may fade into
                # the background), not for a track that merely lost its car.
                long = m.stopped and m.last_t - m.stopped_since >= cfg.stopped_confirm_s
                lim = cfg.max_lost_stopped_s if long else cfg.max_lost_s
                alive = t - m.last_t <= lim + 1e-9
            else:
                alive = m.misses <= cfg.tentative_max_misses and (
                    t - m.first_t <= cfg.confirm_window_s + 1e-9
                )
            keep.append(alive)
        if not all(keep):
            k = np.array(keep, bool)
            x_new, p_new, mu_new = x_new[k], p_new[k], mu_new[k]
            meta_all = [m for m, a in zip(meta_all, keep) if a]
        self._x, self._p, self._mu, self._meta = x_new, p_new, mu_new, meta_all
        self._t = t
        self._cache = None

        # --- outputs
        xo, po = kalman.combine(self._x, self._p, self._mu)
        self._derive(xo, po, dets, t)
        self._last = self._tracks(xo, po, [m.confirmed for m in meta_all], matched=True)
        self._report = [
            tr for tr, m in zip(self._last, meta_all) if m.confirmed and self._reportable(tr, m, t)
        ]
        return list(self._last)

    def reportable(self) -> list[Track]:
        """Tracks to publish for the last frame: confirmed + updated, or briefly coasting."""
        return list(self._report)

    # ------------------------------------------------------------------ helpers
    def _adapt_rscale(self, pairs, xc, pc, z, r0) -> None:
        """Learn how over-confident the localiser's covariance is, from settled tracks.

        For a consistent filter E|z - x_pred|^2 = tr P + s tr R0; s is estimated per frame from
        confirmed tracks with >= 5 hits and low-passed (~5 s at 10 fps), clipped to
        [1, meas_cov_adapt_max]. With an honest localiser s stays ~1.
        """
        ti = np.array([a for a, b in pairs if self._meta[a].confirmed and self._meta[a].hits >= 5])
        if len(ti) < 3:
            return
        dj = np.array([b for a, b in pairs if self._meta[a].confirmed and self._meta[a].hits >= 5])
        e2 = ((z[dj] - xc[ti, :2]) ** 2).sum(1)
        trp = pc[ti, 0, 0] + pc[ti, 1, 1]
        trr = np.maximum(r0[dj, 0, 0] + r0[dj, 1, 1], 1e-6)
        est = float(np.mean((e2 - trp) / trr))
        a = 0.02
        self._rscale = min(max((1 - a) * self._rscale + a * est, 1.0), self.cfg.meas_cov_adapt_max)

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
            if t - m.overlap_since >= self.cfg.merge_after_s - 1e-9:
                out.add(i)
        return out

    def _reportable(self, tr: Track, m: _Meta, t: float) -> bool:
        if m.det_index >= 0:
            return True
        gap = t - m.last_t
        if gap > self.cfg.coast_s + 1e-9:
            return False
        c = tr.cov
        lam = 0.5 * (c[0, 0] + c[1, 1]) + math.sqrt(0.25 * (c[0, 0] - c[1, 1]) ** 2 + c[0, 1] ** 2)
        return math.sqrt(max(lam, 0.0)) <= self.cfg.coast_max_sigma_m

    def _derive(self, xo: np.ndarray, po: np.ndarray, dets: list[Detection], t: float) -> None:
        """Speed EMA, stopped hysteresis and heading for every track after the update."""
        cfg = self.cfg
        v = xo[:, 2:4].tolist()
        pv = (0.5 * (po[:, 2, 2] + po[:, 3, 3])).tolist()
        for i, m in enumerate(self._meta):
            vx, vy = v[i]
            spd = math.hypot(vx, vy)
            sv = math.sqrt(max(pv[i], 0.0))
            if m.hits <= 2 and m.det_index >= 0:
                m.speed = spd
            else:
                a = cfg.speed_ema
                m.speed = (1 - a) * m.speed + a * spd
            if m.stopped:
                if m.speed > cfg.stopped_speed_mps * cfg.stopped_hysteresis:
                    m.stopped = False
                    m.stopped_since = math.inf
            elif m.speed < cfg.stopped_speed_mps and sv < cfg.stopped_speed_mps:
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
            if spd > cfg.heading_min_speed_mps and sh < cfg.heading_max_sigma_deg and not m.stopped:
                hv = _wrap360(math.degrees(math.atan2(vx, vy)))
                if m.heading_src == "velocity":
                    # Noisy (slow, just started) velocity headings only nudge the last one.
                    g = min(1.0, (cfg.heading_sigma_ref_deg / sh) ** 2)
                    hv = _wrap360(m.heading - cfg.yaw_fuse * m.yaw_corr + g * _angdiff(
                        hv, m.heading - cfg.yaw_fuse * m.yaw_corr))
                if yaw is not None and cfg.yaw_fuse > 0.0:
                    # Complementary filter: velocity heading (smooth, lags in turns) + low-passed
                    # footprint-yaw residual (noisy, no lag). Residuals beyond the gate are
                    # ignored (yaw of a merged/occluded blob), the correction is bounded.
                    dy = _angdiff(_wrap360(float(yaw)), hv)
                    if dy > 90.0:
                        dy -= 180.0
                    elif dy < -90.0:
                        dy += 180.0
                    if abs(dy) <= cfg.yaw_fuse_gate_deg:
                        m.yaw_corr += cfg.yaw_fuse_ema * (dy - m.yaw_corr)
                else:
                    m.yaw_corr *= 1.0 - cfg.yaw_fuse_ema
                m.heading = _wrap360(hv + cfg.yaw_fuse * m.yaw_corr)
                m.heading_src = "velocity"
            elif m.heading_src != "velocity" and yaw is not None:
                y = _wrap360(float(yaw))
                if abs(_angdiff(y, m.heading)) > 90.0:
                    y = _wrap360(y + 180.0)
                if m.heading_src == "yaw":
                    m.heading = _wrap360(m.heading + cfg.yaw_ema * _angdiff(y, m.heading))
                else:
                    m.heading = y
                m.heading_src = "yaw"

    def _tracks(
        self, xc: np.ndarray, pc: np.ndarray, confirmed: list[bool], matched: bool | None
    ) -> list[Track]:
        xs = xc[:, :4].tolist()
        covs = pc[:, :2, :2].copy()
        pq = self._mu[:, 0].tolist() if matched else [0.5] * len(xs)
        out = []
        t = self._t if self._t is not None else 0.0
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
                    bbox=m.bbox, det_index=m.det_index if matched else -1,
                    extra={
                        "since_update_s": t - m.last_t,
                        "p_quiet": pq[i],
                        "heading_src": m.heading_src,
                    },
                )
            )
        return out
