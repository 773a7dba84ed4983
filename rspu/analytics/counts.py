"""Turning-movement counts: each track's entry approach -> exit approach, by class, in bins.

A track's movement is the approach whose entry polygon it was first seen in and the approach
whose exit polygon it was last seen in (the contract of ``[[approaches]]``). A track lost and picked up again
under a new id (occlusion in the box) keeps its entry: a track that starts outside every entry
within ``stitch_s`` and ``stitch_m`` of where a lost one (entry seen, no exit) was heading
continues it; a track first seen just past an entry (last seen just short of an exit) is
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
    continued: bool = False  # a later track took over its entry (a broken track, stitched)
    r_min: float = math.inf  # closest it came to the intersection's centre (m)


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
        self.stitch_s = min(float(acfg.stitch_s), self.end_s)
        self.stitch_m = float(acfg.stitch_m)
        # a tracker confirms a track a few frames after the vehicle appears, and loses it a
        # little before it leaves: a track first seen just past an entry (or last seen just
        # short of an exit), moving along the approach, is placed in it by its own velocity
        self.extrapolate_s = float(acfg.extrapolate_s)
        self.log: list[tuple[int, str, str, float]] | None = None  # a list: every finished
        #   track as (id, "A->B" or "", class, last seen) (evaluation pairs them with the truth)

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
            if tr is None:
                tr = self.tracks[vid] = _Track(t, t)
                new.append((i, tr))
            tr.last_seen = t
            h = math.radians(float(vehicles.heading[i]))
            sp = float(vehicles.speed[i])
            tr.last = (float(vehicles.xy[i, 0]), float(vehicles.xy[i, 1]), sp * math.sin(h),
                       sp * math.cos(h))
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
            if ent[i] < 0 and self.stitch_s > 0:
                self._stitch(t, tr)
            if not tr.entry and self.extrapolate_s > 0:
                self._extrapolate(tr, t, "entry", -1.0)
        self._finish(lambda tr: t - tr.last_seen >= self.end_s - 1e-9)
        return self._close(t)

    def _stitch(self, t: float, tr: _Track) -> None:
        """``tr`` just appeared outside every entry: continue the nearest lost track whose
        entry was seen and whose exit was not, if it was last seen at most ``stitch_s`` ago
        and ``tr`` is where it was going (within ``stitch_m`` + 2 m per second of the gap)."""
        best, best_d = None, math.inf
        x, y = tr.last[0], tr.last[1]
        for p in self.tracks.values():
            dt = t - p.last_seen
            if p is tr or p.continued or not p.entry or dt <= 0 or dt > self.stitch_s + 1e-9:
                continue
            if p.exit and p.exit_t > p.entry_t:
                continue
            px, py, vx, vy = p.last
            d = math.hypot(px + vx * dt - x, py + vy * dt - y)
            if d <= self.stitch_m + 2.0 * dt and d < best_d:
                best, best_d = p, d
        if best is not None:
            best.continued = True
            tr.entry, tr.entry_t = best.entry, best.entry_t
            tr.points += best.points
            tr.lengths = best.lengths[-200:] + tr.lengths
            tr.cls = tr.cls or best.cls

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
        self._finish(lambda tr: True)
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

    def _finish(self, done) -> None:
        for tid in [tid for tid, tr in self.tracks.items() if done(tr)]:
            tr = self.tracks.pop(tid)
            if tr.continued:  # counted by the track that took it over
                if self.log is not None:
                    self.log.append((tid, "", "", tr.last_seen))
                continue
            if tr.entry and not (tr.exit and tr.exit_t > tr.entry_t) and self.extrapolate_s > 0:
                self._extrapolate(tr, tr.last_seen, "exit", 1.0)
            ok = (tr.points >= self.min_points and tr.entry and tr.exit
                  and tr.exit_t > tr.entry_t)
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
                self.log.append((tid, f"{tr.entry}->{tr.exit}" if ok else "", cls, tr.last_seen))

    def _close(self, t: float) -> list[Bin]:
        k = self._index(t - self.end_s) - 1  # bins ending at or before t - track_end_s
        # ... and none a running track could still be counted into (it was in its exit before
        # the bin's end and lingers in view), unless that has been going on for HOLD_S
        held = [self._index(tr.exit_t) for tr in self.tracks.values()
                if tr.exit and not tr.continued and math.isfinite(tr.exit_t)]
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
                            tr.continued, tr.r_min]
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
                                           float(row[12]) if len(row) > 12 else math.inf)
        self._finish(lambda tr: True)
        return True
