"""Zenoh TLS with mutual authentication and access control, with the shipped example configs
(deploy/zenoh/*.json5), certificates made by the shipped script (openssl) in the test and the
access rules written by ``rspu router-acl``.

A real ``rspu router --config deploy/zenoh/router.json5 --acl ACL`` subprocess; units and
vehicles are Zenoh client sessions opened from deploy/zenoh/unit.json5 (each unit with its own
site's certificate) and vehicle.json5. The rules are made for the sites ``north`` and ``south``;
``east`` has a certificate from the same CA but is not in the rules."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
import zenoh

from tests.helpers.net import free_port, wait_for

ROOT = Path(__file__).resolve().parent.parent
ZDIR = ROOT / "deploy" / "zenoh"
CERTS_IN_EXAMPLES = "/etc/rspu/zenoh/certs/"

pytestmark = [pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not installed"),
              pytest.mark.service]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                PYTHONUNBUFFERED="1")


SITES = ("north", "south")  # in the router's rules
NOT_IN_RULES = "east"  # certified by the same CA, no rule


def make_certs(out: Path, *sites: str) -> subprocess.CompletedProcess:
    return subprocess.run(["sh", str(ZDIR / "make-certs.sh"), "-H", "localhost", str(out), *sites],
                          capture_output=True, text=True, timeout=60)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    r = make_certs(d / "good", *SITES, NOT_IN_RULES)
    assert r.returncode == 0, r.stderr
    # an intruder: same CNs, but its own CA (not ca.pem)
    r = make_certs(d / "evil", *SITES)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "rspu", "router-acl", *SITES, "-o",
                        str(d / "acl.json5")], capture_output=True, text=True, timeout=60,
                       env=_env(), cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return d


def unit_certs(pki: Path, site: str, ca: str = "good") -> Path:
    """The directory make-certs.sh writes for one unit (ca.pem, unit.pem, unit.key)."""
    return pki / ca / "units" / site


def local_copy(name: str, certs: Path, tmp: Path) -> Path:
    """The shipped example with its certificate paths pointed at ``certs``."""
    text = (ZDIR / name).read_text().replace(CERTS_IN_EXAMPLES, f"{certs}/")
    p = tmp / f"{uuid.uuid4().hex[:8]}-{name}"
    p.write_text(text)
    return p


def client_conf(name: str, certs: Path, tmp: Path, endpoint: str, *,
                ca: Path | None = None) -> zenoh.Config:
    c = zenoh.Config.from_file(str(local_copy(name, certs, tmp)))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if ca is not None:
        c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
    return c


def start_router(cfg: Path, port: int, log_path: Path, *extra: str) -> subprocess.Popen:
    log = open(log_path, "wb")
    proc = subprocess.Popen([sys.executable, "-m", "rspu", "router", "--config", str(cfg),
                             "--listen", f"tls/127.0.0.1:{port}", *extra], stdout=log,
                            stderr=subprocess.STDOUT, env=_env(), cwd=ROOT)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if b"listening on" in log_path.read_bytes():
            break
        assert proc.poll() is None, log_path.read_text()
        time.sleep(0.1)
    return proc


@pytest.fixture(scope="module")
def router(pki, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("router")
    port = free_port()
    cfg = local_copy("router.json5", pki / "good", tmp)
    proc = start_router(cfg, port, tmp / "router.log", "--acl", str(pki / "acl.json5"))
    yield {"ep": f"tls/localhost:{port}", "port": port, "tmp": tmp, "proc": proc}
    proc.terminate()
    proc.wait(timeout=10)


def _open(conf):
    return zenoh.open(conf)


def open_unit(pki: Path, router: dict, site: str, ca: str = "good"):
    return _open(client_conf("unit.json5", unit_certs(pki, site, ca), router["tmp"], router["ep"]))


def open_vehicle(pki: Path, router: dict):
    return _open(client_conf("vehicle.json5", pki / "good", router["tmp"], router["ep"]))


def listen(session, key: str = "rspu/**") -> tuple[list[bytes], list[str]]:
    """The payloads put on ``key`` and the liveliness tokens there, as ``session`` receives them."""
    got: list[bytes] = []
    alive: list[str] = []
    session.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
    session.liveliness().declare_subscriber(key, lambda s: alive.append(str(s.key_expr)),
                                            history=True)
    return got, alive


def test_certified_unit_and_vehicle_connect_and_exchange(pki, router):
    unit = open_unit(pki, router, "north")
    veh = open_vehicle(pki, router)
    try:
        got, alive = listen(veh)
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
    unit = open_unit(pki, router, "north")
    veh = open_vehicle(pki, router)
    other = open_vehicle(pki, router)
    at_unit, at_other = [], []
    try:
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


def test_ros2_topic_and_graph_tokens_pass_for_units_and_not_from_vehicles(pki, router):
    """What [ros2] puts on the wire (rmw_zenoh keys) crosses the secured router like the tracks:
    a unit's TrackedObjects and its ROS graph tokens reach a vehicle; a vehicle's put on the
    same topic key is dropped."""
    names = ros2_names("north")
    unit = open_unit(pki, router, "north")
    veh = open_vehicle(pki, router)
    other = open_vehicle(pki, router)
    try:
        got, tokens, at_other = [], [], []
        veh.declare_subscriber(names.key, lambda s: got.append(s.payload.to_bytes()))
        veh.liveliness().declare_subscriber("@ros2_lv/0/**", lambda s: tokens.append(
            str(s.key_expr)), history=True)
        other.declare_subscriber(names.key, lambda s: at_other.append(s.payload.to_bytes()))
        held = [unit.liveliness().declare_token(t) for t in names.tokens(str(unit.zid()))]
        time.sleep(0.5)
        veh.put(names.key, b"spoofed")
        for i in range(3):
            unit.put(names.key, b"msg%d" % i, attachment=b"\x00" * 33)
        wait_for(lambda: len(got) >= 3 and len(tokens) >= 2, 5)
        time.sleep(0.3)
        # (the spoofing session hears its own put locally; nobody behind the router does)
        want = [b"msg0", b"msg1", b"msg2"]
        assert [g for g in got if g != b"spoofed"] == want and at_other == want, (got, at_other)
        assert sorted(tokens) == sorted(names.tokens(str(unit.zid()))), tokens
        # rmw_zenoh's startup query; a query through the TLS router can come back empty when it
        # races the router's own token table on a busy machine, so it is asked up to three times
        answered: list[str] = []
        for _ in range(3):
            answered = [str(r.ok.key_expr) for r in veh.liveliness().get("@ros2_lv/0/**", timeout=3)
                        if r.ok is not None]
            if len(answered) == 2:
                break
        assert sorted(answered) == sorted(names.tokens(str(unit.zid()))), answered
        for t in held:
            t.undeclare()
    finally:
        other.close()
        veh.close()
        unit.close()


def ros2_names(site: str):
    from rspu import config
    from rspu.ros2.publisher import Ros2Names

    return Ros2Names.from_config(config.Ros2Config(enabled=True), site)


def publisher(session, key: str):
    """A publisher declared as the daemon declares its own."""
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP,
                                     priority=zenoh.Priority.REAL_TIME, express=True)


def test_unit_put_on_another_sites_keys_is_dropped(pki, router):
    """Each unit writes only its own site: north, with its own certificate, puts and deletes on
    south's tracks, CPM and ROS 2 topic, answers south's status queries and holds south's
    liveliness tokens (rspu/south/alive, the ROS node /rspu_south): none of it passes the
    router, while north's and south's own data, replies and tokens arrive."""
    north, south = ros2_names("north"), ros2_names("south")
    un, us = open_unit(pki, router, "north"), open_unit(pki, router, "south")
    # publishers declared before the vehicle subscribes, as a unit that runs before vehicles come
    pubs = {(u, k): publisher(u, k) for u, k in ((un, "rspu/south/tracks"), (un, south.key),
                                                 (un, "rspu/north/tracks"), (un, north.key),
                                                 (us, "rspu/south/tracks"))}
    veh = open_vehicle(pki, router)
    try:
        got, ros, alive = [], [], set()
        veh.declare_subscriber("rspu/**", lambda s: got.append(
            (str(s.key_expr), s.kind == zenoh.SampleKind.PUT, s.payload.to_bytes())))
        veh.declare_subscriber("0/rspu/**", lambda s: ros.append(
            (str(s.key_expr), s.payload.to_bytes())))
        for ke in ("rspu/**", "@ros2_lv/0/**"):
            veh.liveliness().declare_subscriber(ke, lambda s: alive.add(str(s.key_expr)),
                                                history=True)
        for u, site, body in ((un, "north", b"N"), (us, "south", b"S")):
            u.declare_queryable(f"rspu/{site}/status",
                                lambda q, site=site, body=body: q.reply(f"rspu/{site}/status", body))
        un.declare_queryable("rspu/south/status", lambda q: q.reply("rspu/south/status", b"fake"))
        own = {"rspu/north/alive", "rspu/south/alive", *north.tokens(str(un.zid())),
               *south.tokens(str(us.zid()))}
        forged = ["rspu/south/alive", *south.tokens(str(un.zid()))]  # south's, held by north
        held = [un.liveliness().declare_token("rspu/north/alive"),
                us.liveliness().declare_token("rspu/south/alive"),
                *[un.liveliness().declare_token(t) for t in north.tokens(str(un.zid()))],
                *[us.liveliness().declare_token(t) for t in south.tokens(str(us.zid()))],
                *[un.liveliness().declare_token(t) for t in forged]]
        time.sleep(0.5)
        # the own-site publishers know the vehicle's subscriptions (they arrive through the
        # router; before, a declared publisher drops its puts at the writer): not a sleep
        assert wait_for(lambda: all(pubs[k].matching_status.matching for k in (
            (un, "rspu/north/tracks"), (un, north.key), (us, "rspu/south/tracks"))), 10)
        att = b"\x00" * 33
        # puts on the session and on declared publishers (the daemon's way: one sends only while
        # it knows a subscriber, so the router must tell units about vehicles' subscriptions)
        un.put("rspu/south/tracks", b"forged")
        un.put("rspu/south/cpm", b"forged")
        un.delete("rspu/south/tracks")
        un.put(south.key, b"forged", attachment=att)
        pubs[un, "rspu/south/tracks"].put(b"forged")
        pubs[un, south.key].put(b"forged", attachment=att)
        pubs[un, "rspu/north/tracks"].put(b"north")
        pubs[un, north.key].put(b"north", attachment=att)
        pubs[us, "rspu/south/tracks"].put(b"south")
        us.put(south.key, b"south", attachment=att)
        wait_for(lambda: len(got) >= 2 and len(ros) >= 2 and len(alive) >= len(own), 5)
        time.sleep(0.5)
        assert sorted(got) == [("rspu/north/tracks", True, b"north"),
                               ("rspu/south/tracks", True, b"south")], got
        assert sorted(ros) == sorted([(north.key, b"north"), (south.key, b"south")]), ros
        assert alive == own, alive ^ own
        for ke in ("rspu/**", "@ros2_lv/0/**"):  # what a late joiner (rmw_zenoh's startup) gets
            got_tokens = {str(r.ok.key_expr) for r in veh.liveliness().get(ke, timeout=3) if r.ok}
            assert got_tokens == {k for k in own if k.startswith(ke[:-3])}, got_tokens
        replies = sorted(r.ok.payload.to_bytes() for r in veh.get("rspu/*/status", timeout=3)
                         if r.ok)
        assert replies == [b"N", b"S"], replies
        for t in held:
            t.undeclare()
    finally:
        veh.close()
        us.close()
        un.close()


def test_certificate_of_a_site_not_in_the_rules_does_nothing(pki, router):
    """A unit certificate from the site CA whose site is not in the rules connects (TLS) but
    nothing it puts or declares passes: leaving a site out of the rules revokes its unit."""
    ue, un = open_unit(pki, router, NOT_IN_RULES), open_unit(pki, router, "north")
    veh = open_vehicle(pki, router)
    try:
        got, alive = listen(veh)
        tok = ue.liveliness().declare_token(f"rspu/{NOT_IN_RULES}/alive")
        time.sleep(0.5)
        ue.put(f"rspu/{NOT_IN_RULES}/tracks", b"east")
        publisher(un, "rspu/north/tracks").put(b"north")  # the control
        wait_for(lambda: got, 5)
        time.sleep(0.5)
        assert got == [b"north"] and alive == [], (got, alive)
        tok.undeclare()
    finally:
        veh.close()
        un.close()
        ue.close()


def test_vehicle_router_linked_with_the_vehicle_certificate(pki, router, tmp_path):
    """A vehicle's own Zenoh router (what rmw_zenohd is) linked to the site router with the
    vehicle certificate: a client behind it receives a unit's tracks and ROS 2 topic, sees its
    liveliness and gets status replies; what that client puts stays on the vehicle's side."""
    names = ros2_names("north")
    vport = free_port()
    vc = client_conf("vehicle.json5", pki / "good", tmp_path, router["ep"])
    vc.insert_json5("mode", '"router"')
    vc.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{vport}"]))
    vc.insert_json5("transport/link/protocols", '["tls", "tcp"]')
    inside = zenoh.Config()
    inside.insert_json5("mode", '"client"')
    inside.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{vport}"]))
    inside.insert_json5("scouting/multicast/enabled", "false")
    unit = open_unit(pki, router, "north")
    other = open_vehicle(pki, router)  # a vehicle straight on the site router
    vrouter = _open(vc)
    node = _open(inside)
    try:
        ros, at_other = [], []
        got, alive = listen(node)
        node.declare_subscriber(names.key, lambda s: ros.append(s.payload.to_bytes()))
        other.declare_subscriber("rspu/**", lambda s: at_other.append(s.payload.to_bytes()))
        unit.declare_queryable("rspu/north/status", lambda q: q.reply("rspu/north/status", b"N"))
        tok = unit.liveliness().declare_token("rspu/north/alive")
        time.sleep(1.0)
        node.put("rspu/north/tracks", b"forged")
        unit.put("rspu/north/tracks", b"north")
        unit.put(names.key, b"north", attachment=b"\x00" * 33)
        wait_for(lambda: b"north" in got and ros and alive and at_other, 5)
        time.sleep(0.3)
        assert b"north" in got and ros == [b"north"] and alive == ["rspu/north/alive"], \
            (got, ros, alive)
        assert at_other == [b"north"], at_other
        replies = [r.ok.payload.to_bytes() for r in node.get("rspu/north/status", timeout=3) if r.ok]
        assert replies == [b"N"]
        tok.undeclare()
    finally:
        node.close()
        vrouter.close()
        other.close()
        unit.close()


@pytest.mark.parametrize("who", ["other-ca", "no-certificate", "plaintext-tcp"])
def test_uncertified_client_cannot_connect(pki, router, who):
    tmp, ep = router["tmp"], router["ep"]
    if who == "other-ca":  # a client certificate signed by another CA (it trusts our router)
        conf = client_conf("unit.json5", unit_certs(pki, "north", "evil"), tmp, ep,
                           ca=pki / "good" / "ca.pem")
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
    proc = start_router(cfg, port, tmp_path / "router.log")
    try:
        with pytest.raises(zenoh.ZError):
            zenoh.open(client_conf("unit.json5", unit_certs(pki, "north"), tmp_path,
                                   f"tls/localhost:{port}")).close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_router_without_its_rules_passes_nothing(pki, tmp_path):
    """router.json5 alone (``--acl`` forgotten) denies everything, and says so when it starts."""
    port = free_port()
    cfg = local_copy("router.json5", pki / "good", tmp_path)
    proc = start_router(cfg, port, tmp_path / "router.log")
    ep = f"tls/localhost:{port}"
    try:
        assert "access control on (default deny, 0 rules" in (tmp_path / "router.log").read_text()
        unit = _open(client_conf("unit.json5", unit_certs(pki, "north"), tmp_path, ep))
        veh = _open(client_conf("vehicle.json5", pki / "good", tmp_path, ep))
        try:
            got = []
            veh.declare_subscriber("rspu/**", lambda s: got.append(s.payload.to_bytes()))
            time.sleep(0.5)
            unit.put("rspu/north/tracks", b"north")
            time.sleep(1.0)
            assert got == []
        finally:
            veh.close()
            unit.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_acl_rejects_unknown_message_names(pki, tmp_path):
    """Guard against a silently ignored ACL: a misspelt message kind fails at start (exit 2)."""
    text = (pki / "acl.json5").read_text()
    assert '"liveliness_query"]' in text
    bad = tmp_path / "bad-acl.json5"
    bad.write_text(text.replace('"liveliness_query"]', '"liveliness_queryy"]', 1))
    cfg = local_copy("router.json5", pki / "good", tmp_path)
    r = subprocess.run([sys.executable, "-m", "rspu", "router", "--config", str(cfg), "--acl",
                        str(bad), "--listen", f"tls/127.0.0.1:{free_port()}"],
                       capture_output=True, text=True, timeout=30, env=_env(), cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert str(bad) in r.stderr, r.stderr


def test_make_certs_refuses_a_bad_site_id(tmp_path):
    for bad in ("a b", "x/../y", "n" * 55):
        r = make_certs(tmp_path / "pki", bad)
        assert r.returncode == 2 and "site" in r.stderr, (bad, r.stderr)
    assert not (tmp_path / "pki").exists()  # refused before writing anything


def test_real_units_and_echo_over_tls_through_rspu_router(pki, router, tmp_path):
    """The shipped files with the real programs: two `rspu run` units (north and south, each
    with config_file = unit.json5 pointing at its own certificate, [ros2] on) publish through
    the TLS router; `rspu echo --zenoh-config vehicle.json5` receives each site's tracks and
    north's ROS 2 messages; echo with the intruder's certificate cannot even open its session."""
    from tests.helpers.daemon import write_config
    from tests.helpers.video import make_video

    video = make_video(tmp_path / "v.mp4", 160, 3.0)
    procs = []
    try:
        for site in SITES:
            d = tmp_path / site
            d.mkdir()
            unit_file = local_copy("unit.json5", unit_certs(pki, site), d)
            cfg = write_config(d, video, 160, metrics="", site=site, source={"loop": True},
                               zenoh_sec={"mode": "client", "listen": [],
                                          "connect": [router["ep"]], "config_file": str(unit_file)},
                               extra={"background": {"bootstrap_frames": 3},
                                      "ros2": {"enabled": True}})
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "rspu", "run", "--config", str(cfg)],
                stdout=open(d / "daemon.log", "wb"), stderr=subprocess.STDOUT, env=_env(),
                cwd=ROOT))
        veh = local_copy("vehicle.json5", pki / "good", tmp_path)

        def echo(*extra: str, n: int = 5, cfg: Path = veh) -> subprocess.CompletedProcess:
            return subprocess.run([sys.executable, "-m", "rspu", "echo", *extra, "--zenoh-config",
                                   str(cfg), "-e", router["ep"], "-n", str(n), "--quiet",
                                   "--timeout", "60"],
                                  capture_output=True, text=True, timeout=90, env=_env(), cwd=ROOT)
        logs = lambda: "".join((tmp_path / s / "daemon.log").read_text() for s in SITES)  # noqa: E731
        for site in SITES:
            r = echo(site)
            assert r.returncode == 0, r.stderr + logs()
            assert r.stdout.count("seq ") == 5
        r = echo("north", "--ros2", n=3)
        assert r.returncode == 0, r.stderr + logs()
        assert len([x for x in r.stdout.splitlines() if x.startswith("ros2 seq")]) == 3, r.stdout
        assert "ROS 2 node /rspu_north" in r.stderr, r.stderr
        evil = local_copy("vehicle.json5", pki / "evil", tmp_path).read_text().replace(
            str(pki / "evil" / "ca.pem"), str(pki / "good" / "ca.pem"))
        (tmp_path / "evil-vehicle.json5").write_text(evil)
        r = subprocess.run([sys.executable, "-m", "rspu", "echo", "north", "--zenoh-config",
                            str(tmp_path / "evil-vehicle.json5"), "-e", router["ep"], "-n", "1",
                            "--timeout", "10"], capture_output=True, text=True, timeout=60,
                           env=_env(), cwd=ROOT)
        assert r.returncode == 1 and "cannot open a Zenoh" in r.stderr, r.stderr
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=10)
