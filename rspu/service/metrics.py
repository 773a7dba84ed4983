"""Prometheus metrics of the live service: one table, a private registry, an HTTP endpoint.

Every metric the service exports is a row of ``TABLE`` (the dashboard test checks its queries
against it). Names follow the Prometheus conventions: ``rspu_`` prefix, base units, ``_total``
on counters, no per-track labels. The latency buckets straddle the 90 ms budget.

Two different conditions are kept apart on purpose: a *camera stall* (no frames from the source:
``rspu_source_stalls_total``, ``rspu_source_up``) and a *pipeline behind* (frames skipped because
the worker was still busy: ``rspu_frames_total{outcome="dropped"}``).
"""

from __future__ import annotations

import socket
import threading
from dataclasses import dataclass
from http.server import ThreadingHTTPServer
from typing import Literal

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from prometheus_client.exposition import MetricsHandler

from .. import __version__

LATENCY_BUCKETS = (0.005, 0.01, 0.02, 0.03, 0.05, 0.07, 0.09, 0.1, 0.15, 0.25, 0.5, 1.0)
STAGE_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.03, 0.05, 0.07, 0.09, 0.15, 0.25, 0.5, 1.0)
BUDGET_S = 0.09  # capture -> publish budget; a frame above it counts in rspu_budget_overruns_total

STAGES = ("read", "queue", "ipc", "background", "detection", "interpret", "tracking", "geo",
          "encode", "publish", "learn")
OUTCOMES = ("processed", "dropped", "failed")


@dataclass(frozen=True)
class MetricDef:
    attr: str  # attribute on Metrics
    kind: Literal["counter", "gauge", "histogram"]
    name: str  # full exported name (counters: without the _total suffix prometheus_client adds)
    help: str
    labels: tuple[str, ...] = ()
    buckets: tuple[float, ...] = ()


TABLE: tuple[MetricDef, ...] = (
    MetricDef("frame_latency", "histogram", "rspu_frame_latency_seconds",
              "Capture to publish latency of each published batch", buckets=LATENCY_BUCKETS),
    MetricDef("stage", "histogram", "rspu_stage_seconds",
              "Time per stage: read (decoded -> daemon), queue (waiting for an idle worker), ipc "
              "(to the worker and back), background, detection, tracking, geo (in the worker), "
              "encode, publish; learn: the worker's background update, run after the result "
              "went out (not part of the latency)", labels=("stage",), buckets=STAGE_BUCKETS),
    MetricDef("frames", "counter", "rspu_frames",
              "Frames by outcome: processed (published), dropped (pipeline behind: the worker was "
              "busy and a newer frame replaced this one), failed (worker error or crash), rejected "
              "(bad input: frame size/format unlike [camera], counted and skipped)",
              labels=("outcome",)),
    MetricDef("budget_overruns", "counter", "rspu_budget_overruns",
              f"Published batches whose capture to publish latency exceeded {BUDGET_S} s"),
    MetricDef("source_up", "gauge", "rspu_source_up",
              "1 while the camera delivers frames, 0 while connecting, stalled, down or at end"),
    MetricDef("source_reconnects", "counter", "rspu_source_reconnects",
              "Times the source re-opened the camera"),
    MetricDef("source_stalls", "counter", "rspu_source_stalls",
              "Times the camera stopped delivering frames (camera stalled, not pipeline behind)"),
    MetricDef("worker_restarts", "counter", "rspu_worker_restarts",
              "Times the vision worker process was restarted after a crash or hang"),
    MetricDef("worker_healthy", "gauge", "rspu_worker_healthy",
              "1 while the vision worker runs, 0 while restarting or when the restart budget is spent"),
    MetricDef("tracks_active", "gauge", "rspu_tracks_active",
              "Objects in the last published batch"),
    MetricDef("build_info", "gauge", "rspu_build_info", "Build information (value 1)",
              labels=("version",)),
    MetricDef("cpm_messages", "counter", "rspu_cpm_messages",
              "ETSI CPMs put on rspu/<site>/cpm (segments counted one each); [v2x] cpm = true"),
    MetricDef("cpm_objects", "counter", "rspu_cpm_objects",
              "Perceived objects carried by the published CPMs"),
    MetricDef("cpm_bytes", "counter", "rspu_cpm_bytes",
              "UPER bytes of the published CPMs"),
    MetricDef("cpm_dropped", "counter", "rspu_cpm_dropped",
              "Track batches the CPM thread skipped because it was behind (none expected)"),
    MetricDef("cpm_encode", "histogram", "rspu_cpm_encode_seconds",
              "Generation rules + encoding of one CPM event on the CPM thread (off the tracks path)",
              buckets=STAGE_BUCKETS),
    MetricDef("ros2_messages", "counter", "rspu_ros2_messages",
              "ROS 2 TrackedObjects messages put on the rmw_zenoh topic key; [ros2] enabled = true"),
    MetricDef("ros2_bytes", "counter", "rspu_ros2_bytes",
              "CDR bytes of the published ROS 2 messages"),
    MetricDef("ros2_dropped", "counter", "rspu_ros2_dropped",
              "Track batches the ROS 2 thread skipped because it was behind (none expected)"),
    MetricDef("ros2_encode", "histogram", "rspu_ros2_encode_seconds",
              "Mapping + CDR encoding of one batch on the ROS 2 thread (off the tracks path)",
              buckets=STAGE_BUCKETS),
    MetricDef("zenoh_peers", "gauge", "rspu_zenoh_peers",
              "Zenoh peers and routers the session is connected to"),
    MetricDef("zenoh_subscribers", "gauge", "rspu_zenoh_subscribers",
              "1 while at least one subscriber matches rspu/<site>/tracks, else 0"),
    MetricDef("view_clients", "gauge", "rspu_view_clients",
              "Open connections to the live view page by kind (stream: MJPEG, websocket)",
              labels=("kind",)),
    MetricDef("view_frames_encoded", "counter", "rspu_view_frames_encoded",
              "Annotated frames the live view encoded (one per frame and overlay set, only while "
              "a stream is open)"),
    MetricDef("view_encode", "histogram", "rspu_view_encode_seconds",
              "Drawing + JPEG encoding of one live-view frame, on the view's thread",
              buckets=STAGE_BUCKETS),
    MetricDef("view_clients_dropped", "counter", "rspu_view_clients_dropped",
              "Live-view clients dropped because their socket took nothing for 3 s"),
    # analytics ([[zones]], [[approaches]]): labels are the configured names, never a track id
    MetricDef("zone_occupied", "gauge", "rspu_zone_occupied",
              "1 while the zone calls (occupied, failsafe or test), else 0", labels=("zone",)),
    MetricDef("zone_calls", "counter", "rspu_zone_calls",
              "Calls of the zone (free -> calling)", labels=("zone",)),
    MetricDef("zone_failsafe", "gauge", "rspu_zone_failsafe",
              "1 while the zone is in failsafe (max presence exceeded or no data), else 0",
              labels=("zone",)),
    MetricDef("queue_vehicles", "gauge", "rspu_queue_vehicles",
              "Vehicles queued back from the lane's stop bar (updated each second)",
              labels=("approach", "lane")),
    MetricDef("queue_length", "gauge", "rspu_queue_length_meters",
              "Queue length from the lane's stop bar to its last queued vehicle (m)",
              labels=("approach", "lane")),
    MetricDef("movements", "counter", "rspu_turning_movements",
              "Vehicles counted per movement and class, added at each bin end",
              labels=("from_approach", "to_approach", "turn", "vehicle_class")),
    MetricDef("count_bins", "counter", "rspu_count_bins",
              "Turning-movement count bins closed and published"),
    # the live calibration check ([calibration] drift_check)
    MetricDef("calib_drift", "gauge", "rspu_calibration_drift",
              "Change of the camera estimated from the live tracks since the first estimate "
              "after the start: tilt_deg (angle of the optical axis), height_m (NaN: no scale "
              "yet)", labels=("quantity",)),
    MetricDef("calib_drift_sigma", "gauge", "rspu_calibration_drift_sigma",
              "1-sigma uncertainty of rspu_calibration_drift", labels=("quantity",)),
    MetricDef("calib_moved", "gauge", "rspu_calibration_moved",
              "1 while the drift is beyond its limit ([calibration] drift_sigma, at least 0.3 deg "
              "or 2 % of the height): the camera moved since the start"),
    MetricDef("calib_estimates", "counter", "rspu_calibration_estimates",
              "Live camera estimates by outcome: ok, failed (too little straight evidence in "
              "the window), skipped (two windows already waiting for the estimate: a slow box)",
              labels=("outcome",)),
)


def exported_names() -> set[str]:
    """Every sample family name a scrape shows (for the dashboard check)."""
    out: set[str] = set()
    for d in TABLE:
        if d.kind == "counter":
            out.add(d.name + "_total")
        elif d.kind == "histogram":
            out |= {d.name + s for s in ("_bucket", "_sum", "_count")}
        else:
            out.add(d.name)
    return out


class MetricsError(Exception):
    """The metrics endpoint cannot start (address in use, bad address)."""


class Metrics:
    """The service's metrics in a private registry (no default process/platform collectors)."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        for d in TABLE:
            if d.kind == "histogram":
                m = Histogram(d.name, d.help, d.labels, registry=self.registry, buckets=d.buckets)
            elif d.kind == "counter":
                m = Counter(d.name, d.help, d.labels, registry=self.registry)
            else:
                m = Gauge(d.name, d.help, d.labels, registry=self.registry)
            setattr(self, d.attr, m)
        # Pre-create label children so every series is visible (as 0) from the first scrape.
        for o in OUTCOMES:
            self.frames.labels(outcome=o)
        for s in STAGES:
            self.stage.labels(stage=s)
        for k in ("stream", "websocket"):
            self.view_clients.labels(kind=k)
        for q in ("tilt_deg", "height_m"):
            self.calib_drift.labels(quantity=q).set(float("nan"))
            self.calib_drift_sigma.labels(quantity=q).set(float("nan"))
        for o in ("ok", "failed", "skipped"):
            self.calib_estimates.labels(outcome=o)
        self.build_info.labels(version=__version__).set(1)
        self.worker_healthy.set(0)
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    # -- HTTP endpoint --------------------------------------------------------------------------
    def serve(self, listen: str) -> tuple[str, int] | None:
        """Start the /metrics endpoint on ``HOST:PORT`` (empty = disabled). Returns the bound address."""
        if not listen:
            return None
        host, _, port_s = listen.rpartition(":")
        host = host.strip("[]") or "0.0.0.0"
        try:
            port = int(port_s)
        except ValueError:
            raise MetricsError(f"metrics.listen {listen!r}: port is not a number") from None
        handler = MetricsHandler.factory(self.registry)
        server_cls = ThreadingHTTPServer
        if ":" in host:
            server_cls = type("V6Server", (ThreadingHTTPServer,), {"address_family": socket.AF_INET6})
        try:
            server = server_cls((host, port), handler)
        except OSError as e:
            raise MetricsError(f"metrics.listen {listen}: cannot bind ({e.strerror or e}); "
                               f"is another rspu already running? set [metrics] listen to a free "
                               f"port or \"\" to disable") from None
        server.daemon_threads = True
        self._server = server
        self._thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="rspu-metrics-http", daemon=True)
        self._thread.start()
        return server.server_address[:2]

    def close(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
