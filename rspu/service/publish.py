"""Zenoh side of the live service: session, track publisher, liveliness token, queryables.

Key expressions for site ``S``:
  ``rspu/S/tracks``  put: one msgpack TrackBatch per processed frame; get: the latest batch
  ``rspu/S/status``  get: health JSON (source state, fps, latency p50/p99, counters, version)
  ``rspu/S/alive``   liveliness token held while the service runs

zenoh-python 1.x has no asyncio API. Queryable callbacks run on Zenoh threads: they only read
bytes the daemon prepared (``set_latest``, the ``status`` callable must be thread-safe and cheap)
and reply; they never declare or put.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import Callable

import zenoh

from ..config import ZenohConfig
from ..messages import SCHEMA, TrackBatch, to_msgpack

log = logging.getLogger("rspu.publish")

# Zenoh has no predefined msgpack encoding: a custom MIME type with the schema as its suffix
TRACKS_ENCODING = zenoh.Encoding("application/msgpack").with_schema(SCHEMA)


def keys(site_id: str) -> dict[str, str]:
    base = f"rspu/{site_id}"
    return {"tracks": f"{base}/tracks", "status": f"{base}/status", "alive": f"{base}/alive"}


ROUTER_SUMMARY_S = 60.0  # a router that stays away is summarised in the log at most this often
RECONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


def zenoh_config(zc: ZenohConfig, *, listen: bool = True) -> zenoh.Config:
    """Our section on top of an optional Zenoh config file (the file is applied first)."""
    conf = zenoh.Config.from_file(zc.config_file) if zc.config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(zc.mode))
    if listen and zc.mode == "peer" and zc.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(zc.listen)))
    if zc.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(zc.connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(zc.multicast_scouting)))
    # Zenoh's default reconnect backoff grows to 4 s: after a router restart (or a cut link) the
    # unit would publish into the void for up to 4 s. Retry every <= 1 s unless the config file
    # chose its own backoff.
    try:
        unset = json.loads(conf.get_json("connect/retry")) is None
    except Exception:  # noqa: BLE001 - key unknown to this Zenoh version
        unset = False
    if unset:
        conf.insert_json5("connect/retry", json.dumps(RECONNECT_RETRY))
    disable_shared_memory(conf, zc.config_file)
    return conf


def disable_shared_memory(conf: zenoh.Config, config_file: str = "") -> None:
    """Zenoh's shared-memory transport creates a ``/dev/shm/<n>.zenoh`` file per session that is
    never removed (not on close, not at exit). Our batches are a few KB over the network anyway:
    off, unless the operator's Zenoh config file configures ``shared_memory`` itself."""
    if config_file:
        try:
            if "shared_memory" in open(config_file, encoding="utf-8", errors="replace").read():
                return
        except OSError:
            pass
    conf.insert_json5("transport/shared_memory/enabled", "false")


def zenoh_error_text(e: Exception) -> str:
    """A ZError's text without the Rust source locations (`at /root/.cargo/...rs:61.`)."""
    import re

    return re.sub(r"\s*at /\S+?\.rs:\d+\.?", "", str(e)).strip()


class PublishError(Exception):
    """The Zenoh session cannot be opened (bad endpoint, port in use, bad config file)."""


class TrackPublisher:
    """Owns the Zenoh session and everything declared on it; ``close`` undoes it in order."""

    def __init__(self, zc: ZenohConfig, site_id: str, status: Callable[[], dict]) -> None:
        self.zc, self.site_id, self._status = zc, site_id, status
        self.keys = keys(site_id)
        self.session: zenoh.Session | None = None
        self._pub: zenoh.Publisher | None = None
        self._token: zenoh.LivelinessToken | None = None
        self._queryables: list[zenoh.Queryable] = []
        self._latest: bytes | None = None
        self._lock = threading.Lock()
        self.published = 0
        self._router_down_since: float | None = None  # client mode: no router connected
        self._router_summary = 0.0

    def open(self) -> None:
        try:
            conf = zenoh_config(self.zc)
            self.session = zenoh.open(conf)
        except zenoh.ZError as e:
            msg = zenoh_error_text(e)
            if "Address already in use" in msg:
                msg += " (another rspu or Zenoh router already listens there: stop it or change " \
                       "[zenoh] listen)"
            raise PublishError(f"zenoh: cannot open session (mode {self.zc.mode}, listen "
                               f"{list(self.zc.listen)}, connect {list(self.zc.connect)}): {msg}") from None
        s = self.session
        self._pub = s.declare_publisher(
            self.keys["tracks"], encoding=TRACKS_ENCODING,
            congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME,
            express=True)
        self._queryables = [
            s.declare_queryable(self.keys["tracks"], self._on_tracks_query),
            s.declare_queryable(self.keys["status"], self._on_status_query),
        ]
        self._token = s.liveliness().declare_token(self.keys["alive"])
        log.info("zenoh session %s (%s) publishing on %s", s.zid(), self.zc.mode, self.keys["tracks"])

    # -- data path (event loop thread) ---------------------------------------------------------
    def publish(self, batch: TrackBatch) -> tuple[int, float, float]:
        """Stamp ``publish_ns``, encode and put. Returns (publish_ns, encode_s, put_s)."""
        t0 = time.perf_counter()
        batch.publish_ns = time.time_ns()
        data = to_msgpack(batch)
        t1 = time.perf_counter()
        if self._pub is not None:
            self._pub.put(data)
        t2 = time.perf_counter()
        with self._lock:
            self._latest = data
        self.published += 1
        return batch.publish_ns, t1 - t0, t2 - t1

    def links(self) -> tuple[int, bool]:
        """(peers + routers connected, whether a subscriber matches the tracks key); on the
        loop, once a second: both are quick reads of the session's state."""
        s, pub = self.session, self._pub
        if s is None or pub is None:
            return 0, False
        try:
            n = sum(1 for _ in s.info.peers_zid()) + sum(1 for _ in s.info.routers_zid())
            return n, bool(pub.matching_status.matching)
        except zenoh.ZError:
            return 0, False

    def check_router(self, now: float) -> bool | None:
        """Client mode, about once a second: is a router connected? A router that goes away is
        one WARNING (tracks are published into the void meanwhile), a summary every
        ROUTER_SUMMARY_S while it stays away, and an INFO when it is back; the same policy as a
        camera outage. None in peer mode."""
        if self.zc.mode != "client" or self.session is None:
            return None
        try:
            up = any(True for _ in self.session.info.routers_zid())
        except zenoh.ZError:
            return None
        where = ", ".join(self.zc.connect) or "the config file's endpoints"
        if up:
            if self._router_down_since is not None:
                log.info("zenoh: router connected again (%s) after %.1f s without one", where,
                         now - self._router_down_since)
            self._router_down_since = None
        elif self._router_down_since is None:
            self._router_down_since = self._router_summary = now
            log.warning("zenoh: no router connected (%s): tracks reach no one until it is back; "
                        "reconnecting every <= %.0f s (summary every %.0f s)", where,
                        RECONNECT_RETRY["period_max_ms"] / 1000, ROUTER_SUMMARY_S)
        elif now - self._router_summary >= ROUTER_SUMMARY_S:
            self._router_summary = now
            log.warning("zenoh: still no router (%s) after %.0f s", where,
                        now - self._router_down_since)
        return up

    # -- queryables (Zenoh threads) ------------------------------------------------------------
    def _on_tracks_query(self, query: zenoh.Query) -> None:
        with self._lock:
            data = self._latest
        try:
            if data is None:
                query.reply_err(b"no batch published yet")
            else:
                query.reply(self.keys["tracks"], data, encoding=TRACKS_ENCODING)
        except zenoh.ZError as e:  # the querier went away
            log.debug("tracks reply failed: %s", e)

    def _on_status_query(self, query: zenoh.Query) -> None:
        try:
            body = json.dumps(self._status()).encode()
            query.reply(self.keys["status"], body, encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as e:  # noqa: BLE001 - never raise into Zenoh's thread
            log.debug("status reply failed: %s", e)

    # -- shutdown -------------------------------------------------------------------------------
    def undeclare_token(self) -> None:
        _quietly(self._token, "undeclare")
        self._token = None

    def close(self) -> None:
        """Liveliness first (vehicles see 'gone' at once), then queryables, publisher, session."""
        self.undeclare_token()
        for q in self._queryables:
            _quietly(q, "undeclare")
        self._queryables = []
        _quietly(self._pub, "undeclare")
        self._pub = None
        _quietly(self.session, "close")
        self.session = None


def _quietly(obj: object | None, method: str) -> None:
    """Call ``obj.method()`` if there is an object; a Zenoh error while shutting down is moot."""
    if obj is not None:
        try:
            getattr(obj, method)()
        except zenoh.ZError:
            pass
