"""Turning-movement counts: each track's entry approach -> exit approach, by class, in bins.

A track's movement is the approach whose entry polygon it was first seen in and the approach
whose exit polygon it was last seen in (the contract of ``[[approaches]]``). A track broken in
two (occlusion in the box, a vehicle missed while it crosses under the pole, a queued one
whose track dies before the light turns green) is joined again when both ends
are known: a *head* (seen in an entry, ended without an exit) waits, finished, for a *tail* (a
track that began outside every entry and reached an exit). When a tail finishes, the heads
that ended at most ``stitch_s`` before it began (or overlap it by at most ``OVERLAP_S``: a
tracker coasts a lost track a few frames), from which its first position is ahead (not back
out along the head's approach) and about the mean of the two speeds x the gap away (within
``stitch_m`` + ``SPEED_TOL_MPS`` x the gap), are assigned to the tails one to one (Hungarian;
cost: the gap and the distance error relative to their bounds), together with the running
tails that compete for them; a joined pair counts once, as the head's entry -> the tail's exit,
when the tail finishes. A stopped head picked up again on the spot by a track seen in its
entry (a queued vehicle) is continued by that one. A head no tail took within its wait
(``stitch_s`` after it ended, and while a candidate tail still runs; at most ``HOLD_S``) is
incomplete. A track first seen just past an entry (last seen just short of an exit) is
placed in it by its own velocity (``extrapolate_s``: a tracker confirms late and loses early).
A U-turn counts only if the track went into the intersection (closer to its centre than the
approach's entry and exit reach): otherwise it is two vehicles under one id (incomplete).
A track is finished when it has not been seen for ``track_end_s``; it is counted then, in the
bin of the last time it was seen in its exit, if it was seen in at least ``min_track_points``
batches, entered before it exited, and has both ends (otherwise it is counted as
``incomplete`` in the bin it was last seen in). A bin
``[k bin_s, (k + 1) bin_s)`` closes once the clock passes its end by ``track_end_s`` and no
running track was in its exit before that end (at most ``HOLD_S`` later): a closed bin never
changes (a later count goes to the first open bin). The class is by the
median length over the track (light below ``HEAVY_LENGTH_M``, heavy above) unless the input
knows it (ground truth).

The same object counts a live stream (``rspu run``), a recorded tracks file (``rspu counts``)
and the ground truth (``rspu eval --analytics``); ``state`` / ``load_state`` carry it across a
restart (tracks still running are counted at load: their tracker is gone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..config import AnalyticsConfig
from .layout import Layout
from .vehicles import Vehicles, length_class

OVERLAP_S = 1.0  # a tail may begin this long before its head's last sighting (coasting)
MAX_TURN_COS = math.cos(math.radians(120.0))  # a head and its tail differ by at most a turn
STOPPED_MPS, SAME_SPOT_M = 1.0, 3.0  # a stopped head picked up again in its lane: within this
SPEED_TOL_MPS = 1.0  # a broken track's gap: distance = mean of the two speeds x gap, give or
#                    take stitch_m + this x gap (speed estimates at a track's ends are rough)
MAX_EMPTY_BINS = 96 * 7  # a data gap longer than a week of 15-min bins is not filled with zeros
HOLD_S = 60.0  # longest a bin waits for a track seen in its exit before the bin ended
KEEP_CLOSED = 96 * 400  # closed bins kept in memory / state (> a year of 15-min bins)


@dataclass
class _Track:
    first_seen: float
    last_seen: float
    points: int = 0
    entry: str = ""
    entry_t: float = math.nan
    exit: str = ""
    exit_t: float = math.nan
    lengths: list[float] = field(default_factory=list)
    cls: str = ""
    last: tuple[float, float, float, float] = (math.nan, math.nan, 0.0, 0.0)  # x, y, vx, vy
    continued: bool = False  # a later track took over its entry (a broken track, joined)
    r_min: float = math.inf  # closest it came to the intersection's centre (m)
    first: tuple[float, float, float, float] = (math.nan, math.nan, 0.0, 0.0)  # at first_seen
    pending: bool = False  # a finished head waiting for its tail


@dataclass
class Finished:
    """A finished track as evaluation sees it (``MovementCounter.log``)."""

    id: int
    movement: str  # "A->B", "" when not counted
    cls: str
    last_seen: float
    entry: str
    exit: str
    continued: bool  # a later track took it over (counted there)


@dataclass
class Bin:
    start_s: float
    end_s: float
    movements: dict[str, dict[str, int]] = field(default_factory=dict)  # "A->B" -> cls -> n
    incomplete: int = 0

    def add(self, movement: str, cls: str) -> None:
        m = self.movements.setdefault(movement, {})
        m[cls] = m.get(cls, 0) + 1

    def total(self) -> int:
        return sum(sum(c.values()) for c in self.movements.values())

    def to_dict(self) -> dict:
        return {"start_s": self.start_s, "end_s": self.end_s,
                "movements": {k: dict(sorted(v.items())) for k, v in sorted(self.movements.items())},
                "incomplete": self.incomplete}

    @classmethod
    def from_dict(cls, d: dict) -> "Bin":
        return cls(float(d["start_s"]), float(d["end_s"]),
                   {str(k): {str(c): int(n) for c, n in v.items()}
                    for k, v in d.get("movements", {}).items()}, int(d.get("incomplete", 0)))


class MovementCounter:
    def __init__(self, layout: Layout, acfg: AnalyticsConfig) -> None:
        self.layout = layout
        self.bin_s = float(acfg.bin_s)
        self.end_s = float(acfg.track_end_s)
        self.min_points = int(acfg.min_track_points)
        self.tracks: dict[int, _Track] = {}
        self.open: dict[int, Bin] = {}  # bin index -> counts so far
        self.closed: list[Bin] = []
        self.next_close: int | None = None  # the first bin index not yet closed
        self.now = -math.inf
        # a track lost and picked up again as a new one (common where vehicles occlude each
        # other in the box) keeps its entry: a new track that starts outside every entry within
        # this window of where a lost one (entry seen, no exit yet) was going continues it
        self.stitch_s = float(acfg.stitch_s)
        self.stitch_m = float(acfg.stitch_m)
        # a tracker confirms a track a few frames after the vehicle appears, and loses it a
        # little before it leaves: a track first seen just past an entry (or last seen just
        # short of an exit), moving along the approach, is placed in it by its own velocity
        self.extrapolate_s = float(acfg.extrapolate_s)
        self.joins: list[tuple[int, int, float]] = []  # (head, tail, cost) with ``log`` on
        self.log: list[Finished] | None = None  # a list: every finished track (evaluation
        #   pairs them with the truth)

    # ------------------------------------------------------------------ input
    def update(self, t: float, vehicles: Vehicles) -> list[Bin]:
        """One batch at time t (s). Returns the bins that closed."""
        self.now = max(self.now, t)
        if self.next_close is None:
            self.next_close = self._index(t)
        n = len(vehicles)
        aps = self.layout.approaches
        # first approach (config order) whose entry / exit holds each vehicle; -1 none
        ent = np.full(n, -1)
        ext = np.full(n, -1)
        for j in range(len(aps) - 1, -1, -1):
            ent[aps[j].entry.contains_many(vehicles.xy)] = j
            ext[aps[j].exit.contains_many(vehicles.xy)] = j
        new = []
        r = np.hypot(*(vehicles.xy - self.layout.box_centre).T) if n else np.zeros(0)
        for i in range(n):
            vid = int(vehicles.ids[i])
            tr = self.tracks.get(vid)
            h = math.radians(float(vehicles.heading[i]))
            sp = float(vehicles.speed[i])
            state = (float(vehicles.xy[i, 0]), float(vehicles.xy[i, 1]), sp * math.sin(h),
                     sp * math.cos(h))
            if tr is None:
                tr = self.tracks[vid] = _Track(t, t, first=state)
                new.append((i, tr))
            tr.last_seen = t
            tr.pending = False  # seen again under its id: not lost after all
            tr.last = state
            tr.r_min = min(tr.r_min, float(r[i]))
            tr.points += 1
            tr.lengths.append(float(vehicles.length[i]))
            if len(tr.lengths) > 400:  # a vehicle parked for hours: a thinned sample is enough
                tr.lengths = tr.lengths[::2]
            if vehicles.cls[i]:
                tr.cls = vehicles.cls[i]
            if not tr.entry and ent[i] >= 0:
                tr.entry, tr.entry_t = aps[ent[i]].name, t
            if ext[i] >= 0:
                tr.exit, tr.exit_t = aps[ext[i]].name, t
        for i, tr in new:
            if not tr.entry and self.extrapolate_s > 0:
                self._extrapolate(tr, t, "entry", -1.0)
            if tr.entry and self.stitch_s > 0:
                for hd in self.tracks.values():
                    if hd.pending and self._succeeds(hd, tr):
                        hd.pending, hd.continued = False, True
        self._finish(lambda tr: t - tr.last_seen >= self.end_s - 1e-9)
        return self._close(t)

    # ------------------------------------------------------------------ joining
    @staticmethod
    def _complete(tr: _Track) -> bool:
        return bool(tr.entry and tr.exit and tr.exit_t > tr.entry_t)

    def _is_head(self, tr: _Track) -> bool:
        return (bool(tr.entry) and not tr.continued and not self._complete(tr)
                and tr.points >= self.min_points)

    @staticmethod
    def _is_tail(tr: _Track) -> bool:
        return not tr.entry and bool(tr.exit) and not tr.continued

    def _succeeds(self, hd: _Track, tr: _Track) -> bool:
        """``tr`` (seen in an entry) picked the head's vehicle up again where it was lost (a
        queued vehicle's track broken and restarted in its lane): the head is no longer open,
        ``tr`` counts the vehicle."""
        dt = tr.first_seen - hd.last_seen
        return (tr is not hd and tr.entry == hd.entry and -OVERLAP_S <= dt <= self.stitch_s + 1e-9
                and math.hypot(hd.last[2], hd.last[3]) < STOPPED_MPS
                and math.hypot(tr.first[0] - hd.last[0], tr.first[1] - hd.last[1]) <= SAME_SPOT_M)

    def _join_cost(self, hd: _Track, tl: _Track) -> float:
        """How well tail ``tl`` continues head ``hd`` (lower is better; inf: impossible)."""
        dt = tl.first_seen - hd.last_seen
        if dt < -OVERLAP_S or dt > self.stitch_s + 1e-9 or tl.exit == hd.entry:
            return math.inf
        hx, hy, hvx, hvy = hd.last
        tx, ty, tvx, tvy = tl.first
        if not (math.isfinite(hx) and math.isfinite(tx)):
            return math.inf
        g = max(dt, 0.0)
        d = math.hypot(tx - hx, ty - hy)
        # in the gap the vehicle went from the head's last speed to the tail's first: about
        # their mean times the gap (a queued one pulling away, a fast one going straight on)
        # (a tracker's first speed lags: the tail's speed is the higher of its first and last)
        v_tail = max(math.hypot(tvx, tvy), math.hypot(tl.last[2], tl.last[3]))
        err = abs(d - 0.5 * (math.hypot(hvx, hvy) + v_tail) * g)
        tol = self.stitch_m + SPEED_TOL_MPS * g
        if err > tol:
            return math.inf
        vt = (tl.last[2], tl.last[3]) if math.hypot(tl.last[2], tl.last[3]) > v_tail - 1e-9 \
            else (tvx, tvy)
        if math.hypot(hvx, hvy) >= 1.0 and math.hypot(*vt) >= 1.0:  # a turn, not a reversal
            cosang = (hvx * vt[0] + hvy * vt[1]) / (math.hypot(hvx, hvy) * math.hypot(*vt))
            if cosang < MAX_TURN_COS:
                return math.inf
        if d > self.stitch_m and (tx - hx) * vt[0] + (ty - hy) * vt[1] < 0.0:
            return math.inf  # the tail drives back towards where the head was lost
        if d > self.stitch_m:  # ahead: into the intersection from the head's approach, or on
            b = math.radians(self.layout.by_name[hd.entry].bearing_in)
            if (tx - hx) * math.sin(b) + (ty - hy) * math.cos(b) < 0.0:
                return math.inf
        return g / max(self.stitch_s, 1e-3) + err / tol

    def _join(self, finishing: list[_Track]) -> None:
        """Assign heads to the finishing tails (and the running ones that compete for the same
        heads) one to one; a finishing tail given a head takes over its entry."""
        from scipy.optimize import linear_sum_assignment

        heads = [tr for tr in self.tracks.values() if tr.pending]
        if not heads or not finishing:
            return
        done = {id(tr) for tr in finishing}
        tails = finishing + [tr for tr in self.tracks.values()
                             if not tr.pending and self._is_tail(tr) and id(tr) not in done]
        cost = np.array([[self._join_cost(h, tl) for tl in tails] for h in heads])
        ok = np.isfinite(cost)
        if not ok[:, :len(finishing)].any():
            return
        r, c = linear_sum_assignment(np.where(ok, cost, 1e6))
        for i, j in zip(r, c):
            if j < len(finishing) and ok[i, j]:
                hd, tl = heads[i], tails[j]
                if self.log is not None:
                    ids = {id(v): k for k, v in self.tracks.items()}
                    self.joins.append((ids[id(hd)], ids[id(tl)], round(float(cost[i, j]), 3)))
                hd.continued, hd.pending = True, False
                tl.entry, tl.entry_t = hd.entry, hd.entry_t
                tl.points += hd.points
                tl.lengths = hd.lengths[-200:] + tl.lengths
                tl.cls = tl.cls or hd.cls
                tl.r_min = min(tl.r_min, hd.r_min)

    def _head_waits(self, hd: _Track) -> bool:
        """A pending head waits while a tail could still claim it: ``stitch_s`` after it ended,
        and while a running track that began in time (a candidate tail) runs, up to HOLD_S."""
        age = self.now - hd.last_seen
        if age > HOLD_S:
            return False
        if age <= self.stitch_s + 1e-9:
            return True
        return any(not tr.pending and not tr.entry and not tr.continued
                   and -OVERLAP_S <= tr.first_seen - hd.last_seen <= self.stitch_s + 1e-9
                   for tr in self.tracks.values())

    def _extrapolate(self, tr: _Track, t: float, what: str, sign: float) -> None:
        """Entry (``sign`` -1: back along the velocity from the first position) or exit (+1:
        ahead from the last one), within ``extrapolate_s``, of an approach whose direction of
        travel there is within 60 deg of the track's."""
        x, y, vx, vy = tr.last
        sp = math.hypot(vx, vy)
        if sp < 1.0 or not math.isfinite(x):
            return
        hd = math.degrees(math.atan2(vx, vy)) % 360.0
        steps = max(1, int(round(self.extrapolate_s / 0.1)))
        for k in range(1, steps + 1):
            dt = k * 0.1
            px, py = x + sign * vx * dt, y + sign * vy * dt
            for a in self.layout.approaches:
                poly, b = (a.entry, a.bearing_in) if what == "entry" else (a.exit, a.bearing_out)
                if abs((hd - b + 180.0) % 360.0 - 180.0) <= 60.0 and poly.contains(px, py):
                    if what == "entry":
                        tr.entry, tr.entry_t = a.name, t - dt
                    else:
                        tr.exit, tr.exit_t = a.name, t + dt
                    return

    def tick(self, t: float) -> list[Bin]:
        """The clock moved without a batch (live unit, once a second)."""
        return self.update(t, Vehicles([])) if self.next_close is not None else []

    def finish(self) -> list[Bin]:
        """End of the input (a recorded file): count every track, close every bin."""
        self._finish(lambda tr: True, flush=True)
        if self.next_close is None:
            return []
        last = max([self._index(self.now)] + list(self.open))
        return self._close_through(last)

    # ------------------------------------------------------------------ bins
    def _index(self, t: float) -> int:
        return int(math.floor(t / self.bin_s + 1e-9))

    def _bin(self, k: int) -> Bin:
        b = self.open.get(k)
        if b is None:
            b = self.open[k] = Bin(k * self.bin_s, (k + 1) * self.bin_s)
        return b

    def _finish(self, done, flush: bool = False) -> None:
        """Count the tracks ``done`` says have ended (in the order they were last seen: a head
        ends before its tail). A head without exit waits (``pending``) for a tail; ``flush``:
        the input ended, nothing waits."""
        ended = sorted(((tid, tr) for tid, tr in self.tracks.items()
                        if not tr.pending and done(tr)), key=lambda x: x[1].last_seen)
        joining = self.stitch_s > 0
        for tid, tr in ended:
            if tr.entry and not self._complete(tr) and self.extrapolate_s > 0:
                self._extrapolate(tr, tr.last_seen, "exit", 1.0)
            if joining and self._is_head(tr):
                tr.pending = True  # counted when a tail takes it, or incomplete at expiry
                if any(self._succeeds(tr, o) for o in self.tracks.values() if o.entry
                       and not o.pending and not o.continued):
                    tr.pending, tr.continued = False, True
        if joining:
            tails = [tr for _, tr in ended if self._is_tail(tr)]
            self._join(tails)
        for tid, tr in ended:
            if tr.pending:
                continue
            self._count(tid, self.tracks.pop(tid))
        for tid in [tid for tid, tr in self.tracks.items()
                    if tr.continued or (tr.pending and (flush or not self._head_waits(tr)))]:
            tr = self.tracks.pop(tid)
            tr.pending = False
            self._count(tid, tr)

    def _count(self, tid: int, tr: _Track) -> None:
        if tr.continued:  # counted by the track that took it over
            if self.log is not None:
                self.log.append(Finished(tid, "", "", tr.last_seen, tr.entry, tr.exit, True))
            return
        ok = tr.points >= self.min_points and self._complete(tr)
        if ok and tr.entry == tr.exit:  # a U-turn is made in the intersection; entering and
            # leaving by one approach without going there is two vehicles under one id
            ok = tr.r_min < self.layout.by_name[tr.entry].box_r
        # a movement belongs to the bin of the last time it was seen in its exit (what the
        # truth and every tracker see alike); anything else to the bin it was last seen in
        k = self._index(tr.exit_t if ok else tr.last_seen)
        if self.next_close is not None and k < self.next_close:
            k = self.next_close  # a closed bin never changes (a late track, a restart)
        b = self._bin(k)
        lens = sorted(tr.lengths)
        cls = tr.cls or (length_class(lens[len(lens) // 2]) if lens else "light")
        if ok:
            b.add(f"{tr.entry}->{tr.exit}", cls)
        elif tr.points >= self.min_points:
            b.incomplete += 1
        if self.log is not None:
            self.log.append(Finished(tid, f"{tr.entry}->{tr.exit}" if ok else "", cls,
                                     tr.last_seen, tr.entry, tr.exit, False))

    def _close(self, t: float) -> list[Bin]:
        k = self._index(t - self.end_s) - 1  # bins ending at or before t - track_end_s
        # ... and none a running track could still be counted into (it was in its exit before
        # the bin's end and lingers in view), unless that has been going on for HOLD_S
        held = [self._index(tr.exit_t) for tr in self.tracks.values()
                if tr.exit and not tr.continued and not tr.pending and math.isfinite(tr.exit_t)]
        if held:
            k_hold = min(held) - 1
            if k_hold < k and t - (k_hold + 1) * self.bin_s < HOLD_S:
                k = k_hold
        return self._close_through(k)

    def _close_through(self, k: int) -> list[Bin]:
        out: list[Bin] = []
        if self.next_close is None or k < self.next_close:
            return out
        if k - self.next_close > MAX_EMPTY_BINS:  # a long outage: skip to the bins with data
            first = min([k] + [j for j in self.open if j >= self.next_close])
            self.next_close = max(self.next_close, first)
        for j in range(self.next_close, k + 1):
            out.append(self.open.pop(j, None) or Bin(j * self.bin_s, (j + 1) * self.bin_s))
        self.next_close = k + 1
        self.closed.extend(out)
        del self.closed[:-KEEP_CLOSED]
        return out

    def current(self) -> Bin:
        """The counts so far of the bin the clock is in (for the live view)."""
        k = self._index(self.now) if math.isfinite(self.now) else 0
        b = self.open.get(k)
        return b if b is not None else Bin(k * self.bin_s, (k + 1) * self.bin_s)

    def all_bins(self) -> list[Bin]:
        """Closed bins, then the open ones (counts so far), in time order."""
        return list(self.closed) + [self.open[k] for k in sorted(self.open)]

    # ------------------------------------------------------------------ restarts
    def state(self) -> dict:
        return {"bin_s": self.bin_s, "next_close": self.next_close, "now": self.now,
                "closed": [b.to_dict() for b in self.closed],
                "open": [b.to_dict() for _, b in sorted(self.open.items())],
                "tracks": [[tid, tr.first_seen, tr.last_seen, tr.points, tr.entry, tr.entry_t,
                            tr.exit, tr.exit_t, tr.lengths[-200:], tr.cls, list(tr.last),
                            tr.continued, tr.r_min, list(tr.first), tr.pending]
                           for tid, tr in self.tracks.items()]}

    def load_state(self, st: dict) -> bool:
        """Continue from a stored state (False: another bin size; start empty). The tracks that
        were running are counted now: the tracker that followed them is gone."""
        if float(st.get("bin_s", -1)) != self.bin_s:
            return False
        self.closed = [Bin.from_dict(d) for d in st.get("closed", [])]
        self.open = {self._index(b.start_s + 1e-6): b
                     for b in (Bin.from_dict(d) for d in st.get("open", []))}
        nc = st.get("next_close")
        self.next_close = int(nc) if nc is not None else None
        self.now = float(st.get("now", -math.inf))
        self.tracks = {}
        for row in st.get("tracks", []):
            tid, fs, ls, pts, en, et, ex, xt, lens, cls = row[:10]
            last = tuple(float(v) for v in row[10]) if len(row) > 10 else (math.nan,) * 2 + (0.0,) * 2
            self.tracks[int(tid)] = _Track(float(fs), float(ls), int(pts), str(en), float(et),
                                           str(ex), float(xt), [float(x) for x in lens], str(cls),
                                           last, bool(row[11]) if len(row) > 11 else False,
                                           float(row[12]) if len(row) > 12 else math.inf,
                                           tuple(float(v) for v in row[13]) if len(row) > 13
                                           else last, bool(row[14]) if len(row) > 14 else False)
        for tr in self.tracks.values():
            tr.pending = False  # every track ends now: heads and tails are joined among them
        self._finish(lambda tr: True, flush=True)
        return True
