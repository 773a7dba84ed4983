"""The metric table follows the naming rules and the HTTP endpoint serves it."""

from __future__ import annotations

import urllib.request

import pytest

from rspu import __version__
from rspu.service.metrics import (
    BUDGET_S,
    LATENCY_BUCKETS,
    TABLE,
    Metrics,
    MetricsError,
    exported_names,
)


@pytest.mark.unit
def test_table_naming_rules() -> None:
    names = [d.name for d in TABLE]
    assert len(names) == len(set(names))
    assert len({d.attr for d in TABLE}) == len(TABLE)
    for d in TABLE:
        assert d.name.startswith("rspu_"), d.name
        assert not d.name.endswith("_total"), "prometheus_client adds _total to counters"
        if d.kind == "histogram":
            assert d.name.endswith("_seconds")
        assert not {"track", "track_id", "id"} & set(d.labels), "no per-track labels"
    # the buckets straddle the 90 ms budget
    assert BUDGET_S in LATENCY_BUCKETS
    assert min(LATENCY_BUCKETS) < BUDGET_S < max(LATENCY_BUCKETS)


@pytest.mark.unit
def test_required_metrics_present() -> None:
    need = {"rspu_frame_latency_seconds_bucket", "rspu_stage_seconds_bucket", "rspu_frames_total",
            "rspu_budget_overruns_total", "rspu_source_up", "rspu_source_reconnects_total",
            "rspu_source_stalls_total", "rspu_worker_restarts_total", "rspu_tracks_active",
            "rspu_build_info"}
    assert need <= exported_names()


@pytest.mark.unit
def test_http_endpoint_and_port_in_use() -> None:
    m = Metrics()
    addr = m.serve("127.0.0.1:0")
    assert addr is not None
    try:
        m.frames.labels(outcome="processed").inc(3)
        m.frame_latency.observe(0.05)
        m.frame_latency.observe(0.2)
        text = urllib.request.urlopen(f"http://127.0.0.1:{addr[1]}/metrics", timeout=2).read().decode()
        assert 'rspu_frames_total{outcome="processed"} 3.0' in text
        assert 'rspu_frames_total{outcome="dropped"} 0.0' in text  # pre-created series
        assert 'rspu_frame_latency_seconds_bucket{le="0.09"} 1.0' in text
        assert "rspu_frame_latency_seconds_count 2.0" in text
        assert f'rspu_build_info{{version="{__version__}"}} 1.0' in text
        assert "python_gc" not in text and "process_cpu" not in text  # private registry
        families = {ln.split("{")[0].split(" ")[0] for ln in text.splitlines()
                    if ln and not ln.startswith("#") and "_created" not in ln}
        assert families <= exported_names()
        m2 = Metrics()
        with pytest.raises(MetricsError, match=f"127.0.0.1:{addr[1]}.*cannot bind"):
            m2.serve(f"127.0.0.1:{addr[1]}")
    finally:
        m.close()


@pytest.mark.unit
def test_disabled_and_bad_address() -> None:
    m = Metrics()
    assert m.serve("") is None
    with pytest.raises(MetricsError, match="not a number"):
        m.serve("127.0.0.1:http")
