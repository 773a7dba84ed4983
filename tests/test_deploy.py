"""Ops files: the dashboard and alerts query only exported metrics; Prometheus really scrapes us."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

from rspu import config
from rspu.service.metrics import Metrics, exported_names
from tests.helpers.net import free_port

ROOT = Path(__file__).resolve().parent.parent
DEPLOY = ROOT / "deploy"
NEED = os.environ.get("CI") == "true"


def _metric_names(text: str) -> set[str]:
    return set(re.findall(r"\b(rspu_[a-z0-9_]+)", text))


@pytest.mark.unit
def test_dashboard_and_alerts_use_exported_metrics():
    dash = json.loads((DEPLOY / "grafana-dashboard.json").read_text())
    exprs = [t["expr"] for p in dash["panels"] for t in p.get("targets", [])]
    assert len(exprs) >= 10
    used = _metric_names("\n".join(exprs)) | _metric_names((DEPLOY / "rspu-alerts.yml").read_text())
    missing = used - exported_names()
    assert not missing, f"dashboard/alerts query metrics the service does not export: {missing}"
    # the panels that matter to ops are there
    assert {"rspu_frame_latency_seconds_bucket", "rspu_source_up", "rspu_frames_total"} <= used


@pytest.mark.unit
def test_example_config_is_valid():
    cfg = config.load(ROOT / "configs" / "site.example.toml")
    assert cfg.site.id == "univ-iowa"


def _tool(name: str) -> str:
    p = shutil.which(name)
    if p is None:
        if NEED:
            pytest.fail(f"{name} missing: .ci/install-system-deps.sh installs Debian's prometheus")
        pytest.skip(f"{name} not installed (Debian package prometheus)")
    return p


@pytest.mark.unit
def test_promtool_accepts_scrape_config_and_rules():
    promtool = _tool("promtool")
    r = subprocess.run([promtool, "check", "config", str(DEPLOY / "prometheus.yml")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    r = subprocess.run([promtool, "check", "rules", str(DEPLOY / "rspu-alerts.yml")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.service
def test_real_prometheus_scrapes_the_endpoint(tmp_path):
    prom = _tool("prometheus")
    m = Metrics()
    host, port = m.serve(f"127.0.0.1:{free_port()}")
    for v in (0.01, 0.02, 0.12):
        m.frame_latency.observe(v)
    m.frames.labels(outcome="processed").inc(3)
    ppath = free_port()
    (tmp_path / "prom.yml").write_text(
        "global:\n  scrape_interval: 1s\nscrape_configs:\n  - job_name: rspu\n"
        f"    static_configs:\n      - targets: ['127.0.0.1:{port}']\n")
    proc = subprocess.Popen([prom, f"--config.file={tmp_path / 'prom.yml'}",
                             f"--storage.tsdb.path={tmp_path / 'data'}",
                             f"--web.listen-address=127.0.0.1:{ppath}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        q = urllib.parse.quote('rspu_frames_total{outcome="processed"}')
        url = f"http://127.0.0.1:{ppath}/api/v1/query?query={q}"
        deadline, val = time.time() + 40, None
        while time.time() < deadline and val is None:
            try:
                res = json.loads(urllib.request.urlopen(url, timeout=2).read())["data"]["result"]
                if res:
                    val = float(res[0]["value"][1])
            except OSError:
                pass
            time.sleep(0.5)
        assert val == 3.0, "Prometheus did not scrape rspu_frames_total"
        q2 = urllib.parse.quote("rspu_frame_latency_seconds_count")
        res = json.loads(urllib.request.urlopen(
            f"http://127.0.0.1:{ppath}/api/v1/query?query={q2}", timeout=2).read())["data"]["result"]
        assert float(res[0]["value"][1]) == 3.0
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        m.close()
