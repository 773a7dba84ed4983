"""Zenoh TLS with mutual authentication and access control, with the shipped example configs
(deploy/zenoh/*.json5) and certificates made by the shipped script (openssl) in the test.

A real ``rspu router --config deploy/zenoh/router.json5`` subprocess; units and vehicles are
Zenoh client sessions opened from deploy/zenoh/unit.json5 and vehicle.json5."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from tests.helpers.net import free_port

ROOT = Path(__file__).resolve().parent.parent
ZDIR = ROOT / "deploy" / "zenoh"
CERTS_IN_EXAMPLES = "/etc/rspu/zenoh/certs/"

pytestmark = [pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not installed"), pytest.mark.service]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                PYTHONUNBUFFERED="1")


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    r = subprocess.run(["sh", str(ZDIR / "make-certs.sh"), str(d / "good"), "localhost"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    # an intruder: same CNs, but its own CA (not ca.pem)
    r = subprocess.run(["sh", str(ZDIR / "make-certs.sh"), str(d / "evil"), "localhost"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return d


def local_copy(name: str, certs: Path, tmp: Path) -> Path:
    """The shipped example with its certificate paths pointed at ``certs``."""
    text = (ZDIR / name).read_text().replace(CERTS_IN_EXAMPLES, f"{certs}/")
    p = tmp / f"{certs.name}-{name}"
    p.write_text(text)
    return p


def client_conf(name: str, certs: Path, tmp: Path, endpoint: str, *,
                ca: Path | None = None) -> zenoh.Config:
    c = zenoh.Config.from_file(str(local_copy(name, certs, tmp)))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if ca is not None:
        c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
    return c


@pytest.fixture(scope="module")
def router(pki, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("router")
    port = free_port()
    ep = f"tls/localhost:{port}"
    cfg = local_copy("router.json5", pki / "good", tmp)
    log = open(tmp / "router.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "rspu", "router", "--config", str(cfg),
                             "--listen", f"tls/127.0.0.1:{port}"], stdout=log,
                            stderr=subprocess.STDOUT, env=_env(), cwd=ROOT)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if b"listening on" in (tmp / "router.log").read_bytes():
            break
        assert proc.poll() is None, (tmp / "router.log").read_text()
        time.sleep(0.1)
    yield {"ep": ep, "port": port, "tmp": tmp, "proc": proc}
    proc.terminate()
    proc.wait(timeout=10)


def _open(conf):
    return zenoh.open(conf)


def test_certified_unit_and_vehicle_connect_and_exchange(pki, router):
    tmp, ep = router["tmp"], router["ep"]
    unit = _open(client_conf("unit.json5", pki / "good", tmp, ep))
    veh = _open(client_conf("vehicle.json5", pki / "good", tmp, ep))
    try:
        got, alive = [], []
        veh.declare_subscriber("rspu/**", lambda s: got.append(s.payload.to_bytes()))
        veh.liveliness().declare_subscriber("rspu/**", lambda s: alive.append(str(s.key_expr)),
                                            history=True)
        unit.declare_queryable("rspu/north/status", lambda q: q.reply("rspu/north/status", b"{}"))
        tok = unit.liveliness().declare_token("rspu/north/alive")
        time.sleep(0.5)
        for i in range(5):
            unit.put("rspu/north/tracks", b"batch%d" % i)
        deadline = time.monotonic() + 5
        while len(got) < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert got == [b"batch%d" % i for i in range(5)]
        assert alive == ["rspu/north/alive"]
        replies = [r.ok.payload.to_bytes() for r in veh.get("rspu/north/status", timeout=3) if r.ok]
        assert replies == [b"{}"]  # vehicles may query
        tok.undeclare()
    finally:
        veh.close()
        unit.close()


def test_vehicle_put_on_unit_keys_is_refused(pki, router):
    tmp, ep = router["tmp"], router["ep"]
    unit = _open(client_conf("unit.json5", pki / "good", tmp, ep))
    veh = _open(client_conf("vehicle.json5", pki / "good", tmp, ep))
    other = _open(client_conf("vehicle.json5", pki / "good", tmp, ep))
    try:
        at_unit, at_other = [], []
        unit.declare_subscriber("rspu/**", lambda s: at_unit.append(s.payload.to_bytes()))
        other.declare_subscriber("rspu/**", lambda s: at_other.append(s.payload.to_bytes()))
        # a vehicle's fake queryable must not answer other vehicles' status queries either
        veh.declare_queryable("rspu/north/status", lambda q: q.reply("rspu/north/status", b"fake"))
        time.sleep(0.5)
        veh.put("rspu/north/tracks", b"spoofed")
        veh.delete("rspu/north/tracks")
        unit.put("rspu/north/tracks", b"real")  # the control: the same path carries unit data
        time.sleep(1.0)
        assert at_unit == [b"real"] and at_other == [b"real"], (at_unit, at_other)
        replies = [r.ok.payload.to_bytes() for r in other.get("rspu/north/status", timeout=2) if r.ok]
        assert b"fake" not in replies
    finally:
        other.close()
        veh.close()
        unit.close()


@pytest.mark.parametrize("who", ["other-ca", "no-certificate", "plaintext-tcp"])
def test_uncertified_client_cannot_connect(pki, router, who):
    tmp, ep = router["tmp"], router["ep"]
    if who == "other-ca":  # a client certificate signed by another CA (it trusts our router)
        conf = client_conf("vehicle.json5", pki / "evil", tmp, ep, ca=pki / "good" / "ca.pem")
    elif who == "no-certificate":
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([ep]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("transport/link/tls/root_ca_certificate",
                          json.dumps(str(pki / "good" / "ca.pem")))
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{router['port']}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError):
        s = zenoh.open(conf)
        s.close()
    assert time.monotonic() - t0 < 15
    assert router["proc"].poll() is None  # the router survives the attempt


def test_client_refuses_a_router_of_another_ca(pki, tmp_path):
    """The unit checks the router too: a rogue router (other CA) gets no tracks."""
    port = free_port()
    cfg = local_copy("router.json5", pki / "evil", tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "rspu", "router", "--config", str(cfg),
                             "--listen", f"tls/127.0.0.1:{port}"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=_env(), cwd=ROOT)
    try:
        time.sleep(2.0)
        with pytest.raises(zenoh.ZError):
            zenoh.open(client_conf("unit.json5", pki / "good", tmp_path, f"tls/localhost:{port}")).close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_acl_rejects_unknown_message_names(pki, tmp_path):
    """Guard against a silently ignored ACL: a misspelt message kind fails at start (exit 2)."""
    text = local_copy("router.json5", pki / "good", tmp_path).read_text().replace(
        '"liveliness_query"]', '"liveliness_queryy"]', 1)
    bad = tmp_path / "bad-router.json5"
    bad.write_text(text)
    r = subprocess.run([sys.executable, "-m", "rspu", "router", "--config", str(bad), "--listen",
                        f"tls/127.0.0.1:{free_port()}"], capture_output=True, text=True, timeout=30,
                       env=_env(), cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr


def test_real_unit_and_echo_over_tls_through_rspu_router(pki, router, tmp_path):
    """The shipped files with the real programs: `rspu run` (config_file = unit.json5) publishes
    through the TLS router, `rspu echo --zenoh-config vehicle.json5` receives; echo with the
    intruder's certificate cannot even open its session."""
    from tests.helpers.daemon import write_config
    from tests.helpers.video import make_video

    video = make_video(tmp_path / "v.mp4", 160, 3.0)
    unit_file = local_copy("unit.json5", pki / "good", tmp_path)
    cfg = write_config(tmp_path, video, 160, metrics="", site="tls", source={"loop": True},
                       zenoh_sec={"mode": "client", "listen": [], "connect": [router["ep"]],
                                  "config_file": str(unit_file)},
                       extra={"background": {"bootstrap_frames": 3}})
    proc = subprocess.Popen([sys.executable, "-m", "rspu", "run", "--config", str(cfg)],
                            stdout=open(tmp_path / "daemon.log", "wb"), stderr=subprocess.STDOUT,
                            env=_env(), cwd=ROOT)
    try:
        veh = local_copy("vehicle.json5", pki / "good", tmp_path)
        r = subprocess.run([sys.executable, "-m", "rspu", "echo", "tls", "--zenoh-config", str(veh),
                            "-e", router["ep"], "-n", "5", "--quiet", "--timeout", "60"],
                           capture_output=True, text=True, timeout=90, env=_env(), cwd=ROOT)
        assert r.returncode == 0, r.stderr + (tmp_path / "daemon.log").read_text()
        assert r.stdout.count("seq ") == 5
        evil = local_copy("vehicle.json5", pki / "evil", tmp_path).read_text().replace(
            str(pki / "evil" / "ca.pem"), str(pki / "good" / "ca.pem"))
        (tmp_path / "evil-vehicle.json5").write_text(evil)
        r = subprocess.run([sys.executable, "-m", "rspu", "echo", "tls", "--zenoh-config",
                            str(tmp_path / "evil-vehicle.json5"), "-e", router["ep"], "-n", "1",
                            "--timeout", "10"], capture_output=True, text=True, timeout=60,
                           env=_env(), cwd=ROOT)
        assert r.returncode == 1 and "cannot open a Zenoh" in r.stderr, r.stderr
    finally:
        proc.terminate()
        proc.wait(timeout=10)
