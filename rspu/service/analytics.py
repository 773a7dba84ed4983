"""The live unit's analytics: presence calls, queues and counts published on Zenoh and as metrics.

The daemon hands every published batch to :meth:`LiveAnalytics.on_batch` and calls
:meth:`tick` once a second; the counting itself is rspu.analytics.engine, the code ``rspu
counts`` runs on a recorded file. Key expressions for site ``S``:

  ``rspu/S/zones``   put at once on every zone state change: msgpack ``ZoneState``
                     (get: every zone's current state, one reply each)
  ``rspu/S/queues``  put once a second: msgpack ``QueueReport``
  ``rspu/S/counts``  put at each bin end: msgpack ``CountBinMsg``

Counts survive restarts and crashes: the counter's running state (open bins, tracks under way)
is written to the state directory at most once a second while traffic flows and the closed bins
whenever a bin closes (rspu.analytics.store: atomic, fsync'ed), on a thread of their own so the
loop never waits on the disk. A kill loses at most the last second; the tracks under way at the
kill are counted at the next start.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import zenoh

from ..analytics.engine import Analytics, Events
from ..analytics.store import open_store
from ..analytics.vehicles import from_batch
from ..config import Config
from ..messages import (COUNTS_SCHEMA, QUEUES_SCHEMA, ZONES_SCHEMA, CountBinMsg, LaneQueueMsg,
                        QueueReport, TrackBatch, ZoneState, analytics_to_msgpack)
from .metrics import Metrics

log = logging.getLogger("rspu.analytics")

RUNNING, CLOSED = "analytics", "counts-closed"
SAVE_EVERY_S = 1.0


def keys(site_id: str) -> dict[str, str]:
    base = f"rspu/{site_id}"
    return {"zones": f"{base}/zones", "queues": f"{base}/queues", "counts": f"{base}/counts"}


def live_analytics(cfg: Config, metrics: Metrics, state_dir: str = "") -> "LiveAnalytics | None":
    """The unit's analytics, or None when the config has no zones and no approaches."""
    if not cfg.zones and not cfg.approaches:
        return None
    return LiveAnalytics(cfg, metrics, state_dir)


class LiveAnalytics:
    def __init__(self, cfg: Config, metrics: Metrics, state_dir: str = "") -> None:
        self.cfg, self.site, self.m = cfg, cfg.site.id, metrics
        self.engine = Analytics.from_config(cfg)
        self.keys = keys(self.site)
        self.zone_info = {z.name: z for z in self.engine.layout.zones}
        self.turns = {mv: self.engine.layout.movement(*mv.split("->"))
                      for mv in self.engine.layout.movements()}
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._queryable: zenoh.Queryable | None = None
        self._lock = threading.Lock()  # the queryable (a Zenoh thread) reads the states
        self._states: dict[str, bytes] = {}
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="rspu-analytics-save")
        self._dirty = False
        self._last_save = 0.0
        self._calling: dict[str, bool] = {}
        self.published = {"zones": 0, "queues": 0, "counts": 0}
        self.store = open_store(state_dir, cfg) if state_dir else None
        if self.store is not None:
            self._restore()
        for z in self.engine.layout.zones:
            metrics.zone_occupied.labels(zone=z.name).set(0)
            metrics.zone_calls.labels(zone=z.name)
            metrics.zone_failsafe.labels(zone=z.name).set(0)
        for ln in self.engine.layout.lanes:
            metrics.queue_vehicles.labels(approach=ln.approach, lane=str(ln.lane)).set(0)
            metrics.queue_length.labels(approach=ln.approach, lane=str(ln.lane)).set(0)
        for z in self.engine.presence.calls.values():
            self._remember(z.zone.name, z.state, z.since, z.ids, z.reason)

    # ------------------------------------------------------------------ restarts
    def _restore(self) -> None:
        c = self.engine.counter
        running = self.store.get(RUNNING)
        closed = self.store.get(CLOSED) or []
        if running is None and not closed:
            return
        st = dict(running or {"bin_s": c.bin_s})
        st["closed"] = closed
        done = {round(b["start_s"], 3) for b in closed}
        st["open"] = [b for b in st.get("open", []) if round(b["start_s"], 3) not in done]
        if closed and st.get("next_close") is not None:  # written between the two entries
            st["next_close"] = max(int(st["next_close"]),
                                   int(round(closed[-1]["end_s"] / c.bin_s)))
        if c.load_state(st):
            log.info("counts restored from the state directory: %d closed bins, %d open, "
                     "%d tracks under way counted", len(c.closed), len(c.open),
                     len((running or {}).get("tracks", [])))
            self._dirty = True

    def _save(self, closed_too: bool) -> None:
        if self.store is None:
            return
        st = self.engine.counter.state()
        closed = st.pop("closed")
        self._last_save = time.monotonic()
        self._dirty = False

        def write() -> None:
            try:
                if closed_too:
                    self.store.put(CLOSED, closed)
                self.store.put(RUNNING, st)
            except Exception as e:  # noqa: BLE001 - never fatal; the store retries
                log.warning("counts not stored: %s", e)

        self._pool.submit(write)

    # ------------------------------------------------------------------ Zenoh
    def start(self, session: zenoh.Session) -> None:
        enc = {k: zenoh.Encoding("application/msgpack").with_schema(s) for k, s in
               (("zones", ZONES_SCHEMA), ("queues", QUEUES_SCHEMA), ("counts", COUNTS_SCHEMA))}
        # a call change or a count must arrive (BLOCK); a queue is replaced in a second (DROP)
        for k, cc, pr in (("zones", zenoh.CongestionControl.BLOCK, zenoh.Priority.REAL_TIME),
                          ("queues", zenoh.CongestionControl.DROP, zenoh.Priority.DATA),
                          ("counts", zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA)):
            self._pubs[k] = session.declare_publisher(self.keys[k], encoding=enc[k],
                                                      congestion_control=cc, priority=pr,
                                                      express=(k == "zones"))
        self._enc = enc
        self._queryable = session.declare_queryable(self.keys["zones"], self._on_query)
        log.info("analytics: %d zones, %d approaches, %d lanes; publishing on %s, %s, %s",
                 len(self.zone_info), len(self.engine.layout.approaches),
                 len(self.engine.layout.lanes), *self.keys.values())

    def _on_query(self, query: zenoh.Query) -> None:  # a Zenoh thread: reads prepared bytes
        with self._lock:
            items = list(self._states.values())
        try:
            for data in items:
                query.reply(self.keys["zones"], data, encoding=self._enc["zones"])
        except zenoh.ZError as e:
            log.debug("zones reply failed: %s", e)

    def _put(self, key: str, data: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is not None:
            pub.put(data)
            self.published[key] += 1

    # ------------------------------------------------------------------ data path (loop)
    def on_batch(self, batch: TrackBatch) -> None:
        ev = self.engine.update(batch.capture_ns / 1e9, from_batch(batch))
        self._emit(ev, batch.capture_ns)
        self._dirty = True

    def tick(self, now: float | None = None) -> None:
        """About once a second: failsafe without data, bins that close, test calls that end,
        the running state saved."""
        now = time.time() if now is None else now
        self._emit(self.engine.tick(now), int(now * 1e9))
        if self._dirty and time.monotonic() - self._last_save >= SAVE_EVERY_S:
            self._save(closed_too=False)

    def test_call(self, zone: str) -> ZoneState:
        """The operator's test call (KeyError: no such zone)."""
        if zone not in self.zone_info:
            raise KeyError(zone)
        ch = self.engine.test_call(zone, time.time())
        if ch is not None:
            self._emit(Events(changes=[ch]), int(time.time() * 1e9))
        log.info("analytics: test call on zone %s for %.0f s", zone, self.cfg.analytics.test_call_s)
        return self.state_of(zone)

    def _remember(self, zone: str, state: str, since: float, ids: list[int], reason: str
                  ) -> bytes:
        z = self.zone_info[zone]
        msg = ZoneState(site=self.site, zone=zone, state=state, call=state != "free",
                        since_ns=int(since * 1e9) if math.isfinite(since) else 0,
                        vehicle_ids=list(ids), reason=reason, approach=z.approach, lane=z.lane)
        data = analytics_to_msgpack(msg)
        with self._lock:
            self._states[zone] = data
        return data

    def state_of(self, zone: str) -> ZoneState:
        zc = self.engine.presence.calls[zone]
        z = self.zone_info[zone]
        return ZoneState(site=self.site, zone=zone, state=zc.state, call=zc.call,
                         since_ns=int(zc.since * 1e9) if math.isfinite(zc.since) else 0,
                         vehicle_ids=list(zc.ids), reason=zc.reason, approach=z.approach,
                         lane=z.lane)

    def _emit(self, ev: Events, t_ns: int) -> None:
        m = self.m
        for ch in ev.changes:
            data = self._remember(ch.zone, ch.state, ch.since, ch.vehicle_ids, ch.reason)
            self._put("zones", data)
            was = self._calling.get(ch.zone, False)
            self._calling[ch.zone] = ch.state != "free"
            m.zone_occupied.labels(zone=ch.zone).set(1 if ch.state != "free" else 0)
            m.zone_failsafe.labels(zone=ch.zone).set(1 if ch.state == "failsafe" else 0)
            if ch.state != "free" and not was:
                m.zone_calls.labels(zone=ch.zone).inc()
        if ev.queues is not None:
            lanes = []
            for q in ev.queues:
                lanes.append(LaneQueueMsg(approach=q.approach, lane=q.lane, zone=q.zone,
                                          vehicles=q.vehicles, length_m=round(q.length_m, 2)))
                m.queue_vehicles.labels(approach=q.approach, lane=str(q.lane)).set(q.vehicles)
                m.queue_length.labels(approach=q.approach, lane=str(q.lane)).set(q.length_m)
            if lanes:
                self._put("queues", analytics_to_msgpack(QueueReport(site=self.site, t_ns=t_ns,
                                                                     lanes=lanes)))
        for b in ev.bins:
            msg = CountBinMsg(site=self.site, start_ns=int(round(b.start_s * 1e9)),
                              end_ns=int(round(b.end_s * 1e9)), movements=b.movements,
                              turns={mv: self.turns.get(mv, "") for mv in b.movements},
                              incomplete=b.incomplete)
            self._put("counts", analytics_to_msgpack(msg))
            m.count_bins.inc()
            for mv, by_cls in b.movements.items():
                frm, to = mv.split("->")
                for cls, n in by_cls.items():
                    m.movements.labels(from_approach=frm, to_approach=to,
                                       turn=self.turns.get(mv, ""), vehicle_class=cls).inc(n)
        if ev.bins:
            self._save(closed_too=True)

    # ------------------------------------------------------------------ the live view
    def snapshot(self) -> dict:
        """Zones with their polygons and states, queues per lane and approach, the current bin."""
        from ..analytics.queues import by_approach

        zones = []
        for name, zc in self.engine.presence.calls.items():
            z = self.zone_info[name]
            zones.append({"name": name, "kind": z.kind, "approach": z.approach, "lane": z.lane,
                          "state": zc.state, "reason": zc.reason,
                          "polygon": [[round(float(x), 2), round(float(y), 2)]
                                      for x, y in z.poly.pts]})
        qs = self.engine.last_queues
        cur = self.engine.counter.current()
        return {"zones": zones,
                "approaches": [{"name": a.name, "bearing_in": round(a.bearing_in, 1),
                                "entry": a.entry.pts.round(2).tolist(),
                                "exit": a.exit.pts.round(2).tolist()}
                               for a in self.engine.layout.approaches],
                "queues": [{"approach": q.approach, "lane": q.lane, "zone": q.zone,
                            "vehicles": q.vehicles, "length_m": round(q.length_m, 1)} for q in qs],
                "queues_by_approach": by_approach(qs),
                "bin": {"start_s": cur.start_s, "end_s": cur.end_s, "movements": cur.movements,
                        "turns": {mv: self.turns.get(mv, "") for mv in cur.movements}},
                "test_call_s": self.cfg.analytics.test_call_s}

    # ------------------------------------------------------------------ shutdown
    def close(self) -> None:
        """Undeclare, then store the counts (waits for the save thread)."""
        for p in self._pubs.values():
            try:
                p.undeclare()
            except zenoh.ZError:
                pass
        self._pubs = {}
        if self._queryable is not None:
            try:
                self._queryable.undeclare()
            except zenoh.ZError:
                pass
            self._queryable = None
        self._save(closed_too=True)
        self._pool.shutdown(wait=True)
