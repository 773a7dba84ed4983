"""deploy/docker-compose.yml without a Docker engine: it parses, and the images, ports, volumes and
config paths it names exist in the repo and agree with the defaults and with each other."""

from __future__ import annotations

import argparse
import importlib
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest
import yaml

from rspu import cli, config

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parent.parent
DEPLOY = ROOT / "deploy"
COMPOSE = yaml.safe_load((DEPLOY / "docker-compose.yml").read_text())
SVC = COMPOSE["services"]


def _mounts(svc: dict) -> dict[str, str]:
    """container path -> host path (or volume name)."""
    out = {}
    for v in svc.get("volumes", []):
        host, container = v.split(":")[:2]
        out[container] = host
    return out


def _ports(svc: dict) -> list[tuple[str, int, int]]:
    out = []
    for p in svc.get("ports", []):
        parts = str(p).split(":")
        host_ip = parts[0] if len(parts) == 3 else "0.0.0.0"
        out.append((host_ip, int(parts[-2]), int(parts[-1])))
    return out


def _arg(cmd: list[str], flag: str) -> str:
    return cmd[cmd.index(flag) + 1]


def _dockerfile() -> str:
    b = SVC["rspu"]["build"]
    return (DEPLOY / b["context"] / b["dockerfile"]).read_text()


def test_services_and_images():
    assert set(SVC) == {"router", "rspu", "prometheus"}
    for name in ("router", "rspu"):
        b = SVC[name]["build"]
        ctx = (DEPLOY / b["context"]).resolve()
        assert ctx == ROOT and (ctx / b["dockerfile"]).is_file()
        assert SVC[name]["image"] == SVC["rspu"]["image"]  # one image, two commands
    assert re.fullmatch(r"prom/prometheus:v\d+\.\d+\.\d+", SVC["prometheus"]["image"])
    for svc in SVC.values():
        for dep in svc.get("depends_on", []):
            assert dep in SVC


def test_host_paths_exist_and_named_volumes_are_declared():
    declared = set(COMPOSE.get("volumes", {}))
    for name, svc in SVC.items():
        for container, host in _mounts(svc).items():
            if host.startswith((".", "/")):
                assert (DEPLOY / host).exists(), f"{name}: {host} missing in the repo"
            else:
                assert host in declared, f"{name}: volume {host} not declared"


def test_commands_parse_with_the_real_cli():
    for name in ("router", "rspu"):
        cmd = SVC[name]["command"]
        mod = importlib.import_module(cli.COMMANDS[cmd[0]][0])
        p = argparse.ArgumentParser(prog=f"rspu {cmd[0]}", exit_on_error=False)
        mod.add_arguments(p)
        p.parse_args(cmd[1:])  # raises on an unknown option


def test_rspu_config_paths_and_state_volume():
    svc = SVC["rspu"]
    cmd, mounts = svc["command"], _mounts(svc)
    cfg_path = _arg(cmd, "--config")
    host_cfg = DEPLOY / mounts[cfg_path]
    cfg = config.load(host_cfg)  # the mounted file is a valid site config
    state = _arg(cmd, "--state")
    assert not mounts[state].startswith(".")  # a named volume: survives container re-creation
    assert cfg.background.save_path.startswith(state + "/")
    # the image's home/WORKDIR is that directory (the rspu user can write it)
    assert f"WORKDIR {state}" in _dockerfile()
    # the image default config path is the one mounted over
    assert f"/etc/rspu/site.toml" == cfg_path and "/etc/rspu/site.toml" in _dockerfile()


def test_ports_agree_with_configs_and_defaults():
    from rspu.cmd import echo
    from rspu.cmd import router as router_cmd

    cfg = config.load(DEPLOY / _mounts(SVC["rspu"])[_arg(SVC["rspu"]["command"], "--config")])
    # router: published port = its --listen port = the unit's connect endpoint = defaults
    listen = _arg(SVC["router"]["command"], "--listen")
    lport = int(listen.rsplit(":", 1)[1])
    assert listen == router_cmd.DEFAULT_LISTEN
    assert [(h, c) for _, h, c in _ports(SVC["router"])] == [(lport, lport)]
    assert cfg.zenoh.mode == "client" and cfg.zenoh.connect == [f"tcp/router:{lport}"]
    assert echo.DEFAULT_CONNECT.endswith(f":{lport}")
    # metrics: container port = the config's metrics port = the default port = prometheus target
    mport = int(cfg.metrics.listen.rsplit(":", 1)[1])
    assert mport == int(config.MetricsConfig().listen.rsplit(":", 1)[1])
    assert cfg.metrics.listen.startswith("0.0.0.0:")  # reachable from the prometheus container
    ((ip, host, cont),) = _ports(SVC["rspu"])
    assert ip == "127.0.0.1" and host == cont == mport  # host side stays on loopback
    prom = yaml.safe_load((DEPLOY / _mounts(SVC["prometheus"])["/etc/prometheus/prometheus.yml"]).read_text())
    targets = [t for sc in prom["scrape_configs"] for s in sc["static_configs"] for t in s["targets"]]
    assert targets == [f"rspu:{mport}"]
    expose = re.search(r"^EXPOSE (.*)$", _dockerfile(), re.M).group(1).split()
    assert {str(mport), str(lport)} <= set(expose)


def test_prometheus_mounts_and_rules():
    svc = SVC["prometheus"]
    mounts = _mounts(svc)
    conf_in = _arg([a for c in svc["command"] for a in c.split("=", 1)], "--config.file")
    assert conf_in in mounts
    prom = yaml.safe_load((DEPLOY / mounts[conf_in]).read_text())
    for rf in prom["rule_files"]:
        assert str(Path(conf_in).parent / rf) in mounts  # mounted next to the config


def test_promtool_accepts_the_compose_prometheus_config(tmp_path):
    promtool = shutil.which("promtool")
    if promtool is None:
        pytest.skip("promtool not installed (Debian package prometheus)")
    mounts = _mounts(SVC["prometheus"])
    for container, host in mounts.items():
        if container.startswith("/etc/prometheus/"):
            shutil.copy(DEPLOY / host, tmp_path / Path(container).name)
    r = subprocess.run([promtool, "check", "config", str(tmp_path / "prometheus.yml")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_compose_site_config_differs_from_the_example_only_where_it_must():
    ex = tomllib.loads((ROOT / "configs" / "site.example.toml").read_text())
    co = tomllib.loads((DEPLOY / "compose" / "site.toml").read_text())
    assert {k: v for k, v in ex.items() if k not in ("zenoh", "metrics")} == \
           {k: v for k, v in co.items() if k not in ("zenoh", "metrics")}
