"""How the service is doing: frame counters, the latency window, the health JSON (Zenoh status
queryable) and the one-line status. Counts go to Prometheus at the same time; the Prometheus
objects are the source of truth for scrapes, these mirrors feed the status."""

from __future__ import annotations

import logging
import sys
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from .. import __version__
from .logs import RateLimit
from .redact import redact_text as redact
from .metrics import BUDGET_S, Metrics
from .source import SourceStats

log = logging.getLogger("rspu.daemon")

LATENCY_WINDOW = 300  # frames in the status p50/p99
FPS_WINDOW_S = 5.0  # published frames of this recent span give the status fps
FAILED_UNHEALTHY = 10  # this many consecutive failed frames make the service unhealthy
SUMMARY_S = 60.0  # a continuing problem is summarised in the log at most this often


@dataclass
class Counts:
    processed: int = 0
    dropped: int = 0
    failed: int = 0
    rejected: int = 0  # bad input from the camera (wrong size): counted and skipped
    stalls: int = 0
    overruns: int = 0


@dataclass
class WorkerView:
    """What the status says about the vision worker."""

    state: str  # starting | ready | restarting | unhealthy | stopped
    restarts: int
    pid: int | None
    error: str


def _pct(vals: list[float], q: float) -> float:
    return float(np.percentile(vals, q))


class Health:
    def __init__(self, site_id: str, source_url: str, metrics: Metrics,
                 status_line: bool = False) -> None:
        self.site_id, self.source_url = site_id, source_url
        self.metrics = metrics
        self.status_line = status_line
        self.t0 = time.monotonic()
        self.n = Counts()
        self.latencies: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._pub_times: deque[float] = deque(maxlen=200)
        self.tracks_active = 0
        self.consecutive_failed = 0
        self._snapshot: dict = {}
        self._behind_rl = RateLimit(10.0)
        self._failed_rl = RateLimit(10.0)
        self._src_dropped_seen = 0
        self._src_reconnects_seen = 0
        self._eof_logged = False
        self.bad_input = ""  # why frames are being rejected now ("" = they are not)
        self._bad_since = 0.0
        self._bad_n = 0
        self._bad_summary = 0.0

    # ------------------------------------------------------------------ frames
    def dropped(self, worker_state: str, k: int = 1) -> None:
        self.n.dropped += k
        self.metrics.frames.labels(outcome="dropped").inc(k)
        n = self._behind_rl.hit(k)
        if n is not None:
            if worker_state == "ready":
                log.warning("pipeline behind: %d frame(s) dropped since last report because the "
                            "worker was busy (camera is fine; processing slower than frame rate)", n)
            else:
                log.warning("%d frame(s) dropped since last report: worker %s", n, worker_state)

    def failed(self, why: str) -> None:
        self.n.failed += 1
        self.metrics.frames.labels(outcome="failed").inc()
        n = self._failed_rl.hit()
        if n is not None:
            log.error("frame failed (%d since last report): %s", n, why)

    def rejected(self, why: str) -> None:
        """A frame the camera sent that cannot be processed (size/format unlike the camera
        config): counted, skipped, reported as a source problem; never fatal."""
        self.n.rejected += 1
        self.metrics.frames.labels(outcome="rejected").inc()
        self.metrics.source_up.set(0)
        now = time.monotonic()
        self._bad_n += 1
        if not self.bad_input:
            self._bad_since = self._bad_summary = now
            self._bad_n = 1
            log.warning("camera frames rejected: %s; skipping them (counted in "
                        "rspu_frames_total{outcome=\"rejected\"}; summary every %.0f s)", why,
                        SUMMARY_S)
        elif now - self._bad_summary >= SUMMARY_S:
            self._bad_summary = now
            log.warning("camera frames still rejected for %.0f s (%d frames): %s",
                        now - self._bad_since, self._bad_n, why)
        self.bad_input = why

    def accepted(self) -> None:
        """A frame of the right kind arrived (clears a bad-input episode)."""
        if self.bad_input:
            log.info("camera frames usable again after %.1f s (%d rejected)",
                     time.monotonic() - self._bad_since, self._bad_n)
            self.bad_input = ""

    def result_failed(self, why: str) -> None:
        """The worker returned no batch for a frame."""
        self.consecutive_failed += 1
        self.failed(why)

    def published(self, latency_s: float, n_objects: int) -> None:
        m = self.metrics
        self.consecutive_failed = 0
        m.frame_latency.observe(latency_s)
        if latency_s > BUDGET_S:
            self.n.overruns += 1
            m.budget_overruns.inc()
        self.latencies.append(latency_s)
        self._pub_times.append(time.monotonic())
        self.tracks_active = n_objects
        m.tracks_active.set(n_objects)
        self.n.processed += 1
        m.frames.labels(outcome="processed").inc()

    # ------------------------------------------------------------------ source
    def on_source_event(self, kind: str, info: dict) -> None:
        """Called on the source's thread: metrics and logs are thread-safe."""
        info_s = redact(", ".join(f"{k}={v}" for k, v in (info or {}).items()))
        m = self.metrics
        if kind == "connected":
            m.source_up.set(1)
            log.info("camera connected %s", info_s)
        elif kind == "stalled":
            self.n.stalls += 1
            m.source_stalls.inc()
            m.source_up.set(0)
            log.warning("camera stalled (no frames from the source; not a pipeline problem) %s", info_s)
        elif kind == "disconnected":
            m.source_up.set(0)
            log.warning("camera disconnected %s", info_s)
        elif kind == "down":  # the camera cannot be opened; the source logged why
            m.source_up.set(0)
        elif kind == "reconnecting":
            m.source_up.set(0)
            log.debug("camera reconnecting %s", info_s)  # the source logs each attempt itself
        elif kind == "eof":
            m.source_up.set(0)
            log.info("source end of stream %s", info_s)
        else:
            log.info("source event %s %s", kind, info_s)

    def _source_counters(self, st: SourceStats, worker_state: str) -> None:
        if st.frames_dropped > self._src_dropped_seen:  # the source skipped frames we were slow to take
            self.dropped(worker_state, st.frames_dropped - self._src_dropped_seen)
            self._src_dropped_seen = st.frames_dropped
        if st.reconnects > self._src_reconnects_seen:
            self.metrics.source_reconnects.inc(st.reconnects - self._src_reconnects_seen)
            self._src_reconnects_seen = st.reconnects
        self.metrics.source_up.set(1 if st.state == "up" and not self.bad_input else 0)
        if st.state == "eof" and not self._eof_logged:
            self._eof_logged = True
            log.info("source reached end of file; serving status until stopped")

    # ------------------------------------------------------------------ status
    def refresh(self, source: SourceStats | None, worker: WorkerView) -> None:
        """Once a second on the loop: percentiles, fps, source counters -> snapshot + metrics."""
        lat = list(self.latencies)
        now = time.monotonic()
        recent = [t for t in self._pub_times if now - t <= FPS_WINDOW_S]
        fps = (len(recent) - 1) / (recent[-1] - recent[0]) \
            if len(recent) >= 2 and recent[-1] > recent[0] else 0.0
        self._snapshot = {
            "fps": round(fps, 2),
            "latency_ms": {"p50": None if not lat else round(_pct(lat, 50) * 1e3, 2),
                           "p99": None if not lat else round(_pct(lat, 99) * 1e3, 2),
                           "n": len(lat)},
        }
        if source is not None:
            self._source_counters(source, worker.state)
        if self.status_line:
            print(self.line(self.status(source, worker)), file=sys.stderr, flush=True)

    def status(self, source: SourceStats | None, worker: WorkerView) -> dict:
        """Health JSON for the status queryable and the status line (thread-safe: reads only)."""
        snap = dict(self._snapshot)
        n = self.n
        snap.update({
            "site": self.site_id,
            "version": __version__,
            "uptime_s": round(time.monotonic() - self.t0, 3),
            "frames": {"processed": n.processed, "dropped": n.dropped, "failed": n.failed,
                       "rejected": n.rejected},
            "budget_overruns": n.overruns,
            "worker": {"state": worker.state, "restarts": worker.restarts, "pid": worker.pid,
                       "error": worker.error},
            "tracks_active": self.tracks_active,
        })
        if source is not None:
            snap["source"] = {
                "state": source.state, "fps": round(source.fps, 2), "url": redact(source.url),
                "frames_read": source.frames_read, "frames_dropped": source.frames_dropped,
                "reconnects": source.reconnects, "stalls": n.stalls,
            }
            if source.problem and source.state != "up":
                snap["source"]["problem"] = source.problem
            if source.rate_problem:
                snap["source"]["rate_problem"] = source.rate_problem
        else:
            snap["source"] = {"state": "connecting", "url": redact(self.source_url)}
        if self.bad_input and snap["source"]["state"] == "up":
            snap["source"]["state"] = "bad_input"
            snap["source"]["problem"] = self.bad_input
        problems = []
        if worker.state != "ready":
            problems.append(f"worker {worker.state}")
        if snap["source"]["state"] != "up":
            why = snap["source"].get("problem", "")
            problems.append(f"source {snap['source']['state']}" + (f": {why}" if why else ""))
        if snap["source"].get("rate_problem"):  # every speed and age published is off
            problems.append(f"source rate: {snap['source']['rate_problem']}")
        if self.consecutive_failed >= FAILED_UNHEALTHY:
            problems.append(f"last {self.consecutive_failed} frames failed")
        snap["healthy"] = not problems
        snap["problems"] = problems
        # not a fault (the unit works, `healthy` stays true), but not what the unit promises
        # either: the live view shows it instead of a green "healthy"
        warnings = []
        p99 = (snap.get("latency_ms") or {}).get("p99")
        if p99 is not None and p99 > BUDGET_S * 1e3:
            warnings.append(f"latency p99 {p99:.0f} ms over the {BUDGET_S * 1e3:.0f} ms budget")
        snap["warnings"] = warnings
        return snap

    @staticmethod
    def line(s: dict) -> str:
        """The one-line status (``rspu run --status-line``)."""
        p50, p99 = s.get("latency_ms", {}).get("p50"), s.get("latency_ms", {}).get("p99")
        return (f"[rspu {s['site']}] fps {s.get('fps', 0.0):5.1f} | latency p50 "
                f"{'-' if p50 is None else f'{p50:.1f}'} ms p99 "
                f"{'-' if p99 is None else f'{p99:.1f}'} ms"
                f" | tracks {s['tracks_active']:3d} | processed {s['frames']['processed']} dropped "
                f"{s['frames']['dropped']} failed {s['frames']['failed']} | source "
                f"{s['source'].get('state')} | worker {s['worker']['state']}"
                + "".join(f" | {p}" for p in s.get("problems", []) + s.get("warnings", [])))
