"""The site router's access rules as ``rspu router-acl`` writes them (rspu.service.access): which
keys each unit may write, checked with Zenoh's own key-expression inclusion against the keys the
unit really uses (``publish.keys``, ``Ros2Names``: its topic and its liveliness tokens). The rules
at work on a real router: tests/test_security.py."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest
from zenoh import KeyExpr

from rspu import config
from rspu.ros2.publisher import Ros2Names
from rspu.service import access
from rspu.service.publish import keys

ROOT = Path(__file__).resolve().parent.parent
ZID = "4f1c2a9be0d3478a9a61c2f0d5e7b3a1"  # any Zenoh session id


def rules_of(acl: dict, subject: str) -> list[dict]:
    pol = next(p for p in acl["policies"] if p["subjects"] == [subject])
    return [r for r in acl["rules"] if r["id"] in pol["rules"]]


def allowed(acl: dict, subject: str, flow: str, message: str, key: str) -> bool:
    """Zenoh's decision for a default-deny ACL of allow rules: some rule includes the key."""
    return any(flow in r["flows"] and message in r["messages"]
               and any(KeyExpr(k).includes(KeyExpr(key)) for k in r["key_exprs"])
               for r in rules_of(acl, subject))


def site_config(tmp_path: Path, site: str, ros2: dict) -> Path:
    raw = msgspec.to_builtins(config.Config())
    raw["site"]["id"] = site
    raw["ros2"].update(ros2)
    p = tmp_path / f"{site}.toml"
    p.write_text(config.to_toml(config.from_dict(raw)))
    return p


@pytest.mark.unit
def test_each_unit_writes_its_own_keys_only(tmp_path):
    east = site_config(tmp_path, "east-3", {"enabled": True, "domain_id": 7,
                                             "namespace": "/city", "node_name": "cam_e3",
                                             "topic": "objects"})
    units = access.units_from_args(["north", "south", str(east)])
    acl = access.access_control(units)
    names = {"north": Ros2Names.from_config(config.Ros2Config(), "north"),
             "south": Ros2Names.from_config(config.Ros2Config(), "south"),
             "east-3": Ros2Names.from_config(config.load(east).ros2, "east-3")}
    assert names["east-3"].topic == "/city/objects" and names["east-3"].key.startswith("7/city/")
    for site, n in names.items():
        data = [*keys(site).values(), f"rspu/{site}/cpm", n.key]
        graph = list(n.tokens(ZID))
        for me in names:
            subject = f"unit-{me}"
            for k in data:
                assert allowed(acl, subject, "ingress", "put", k) == (me == site), (me, k)
                assert allowed(acl, subject, "ingress", "reply", k) == (me == site), (me, k)
            for t in graph:
                assert allowed(acl, subject, "ingress", "liveliness_token", t) == (me == site)
                assert not allowed(acl, subject, "ingress", "put", t)
            # nobody reads through a unit certificate
            assert not allowed(acl, subject, "ingress", "declare_subscriber", data[0])
            assert not allowed(acl, subject, "ingress", "query", data[1])
        # vehicles: subscribe/query/watch everything units publish, write nothing
        for k in data:
            assert allowed(acl, "vehicles", "ingress", "declare_subscriber", k)
            assert allowed(acl, "vehicles", "egress", "put", k)
            assert not allowed(acl, "vehicles", "ingress", "put", k)
            assert not allowed(acl, "vehicles", "ingress", "declare_queryable", k)
        for t in graph:
            assert allowed(acl, "vehicles", "egress", "liveliness_token", t)
            assert not allowed(acl, "vehicles", "ingress", "liveliness_token", t)
    # the wildcards vehicles subscribe with
    for k in ("rspu/**", "0/rspu/**", "@ros2_lv/0/**", "@ros2_lv/7/**", "7/city/objects/**"):
        assert allowed(acl, "vehicles", "ingress", "declare_subscriber", k), k
    assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]}["unit-east-3"] == \
        ["rspu-unit-east-3"]


@pytest.mark.unit
@pytest.mark.parametrize("items, why", [
    (["north", "north"], "north and north"),
    (["north-1", "north_1"], "north-1 and north_1"),  # the same ROS names (rspu_north_1)
    (["south", {"site": "north", "topic": "/rspu/south/objects"}], "0/rspu/south"),
    (["north", {"site": "west", "node_name": "rspu_north"}], "rspu_north"),
])
def test_units_whose_keys_overlap_are_refused(tmp_path, items, why):
    args = [it if isinstance(it, str) else
            str(site_config(tmp_path, it.pop("site"), {"enabled": True, **it})) for it in items]
    with pytest.raises(access.AccessError, match="could not keep them apart") as e:
        access.access_control(access.units_from_args(args))
    assert why in str(e.value)


@pytest.mark.unit
def test_site_ids_that_cannot_name_a_certificate_are_refused():
    assert access.units_from_args(["n" * access.MAX_SITE])
    for bad in ("n" * (access.MAX_SITE + 1), "a b", "a/b", "x*"):
        with pytest.raises(access.AccessError):
            access.units_from_args([bad])
    with pytest.raises(access.AccessError):
        access.access_control([])


@pytest.mark.service
def test_shipped_example_is_what_the_generator_writes():
    """deploy/zenoh/acl.json5 is `rspu router-acl north south`, byte for byte (no drift)."""
    r = subprocess.run([sys.executable, "-m", "rspu", "router-acl", "north", "south"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout == (ROOT / "deploy" / "zenoh" / "acl.json5").read_text()
    body = r.stdout[r.stdout.index("\n{") + 1:]  # after the comment lines: plain JSON
    assert json.loads(body) == access.access_control(
        access.units_from_args(["north", "south"]))


@pytest.mark.service
def test_cli_errors_exit_2_and_never_overwrite_an_input(tmp_path):
    cfg = site_config(tmp_path, "north", {})
    before = cfg.read_bytes()
    for argv, text in ((["north", "north_"], None),
                       (["bad id"], "not a site id"),
                       (["north-1", "north_1"], "could not keep them apart"),
                       ([str(cfg), "-o", str(cfg)], "one of the inputs"),
                       ([str(tmp_path / "missing.toml")], "file not found")):
        r = subprocess.run([sys.executable, "-m", "rspu", "router-acl", *argv],
                           capture_output=True, text=True, timeout=60, cwd=ROOT)
        if text is None:  # north and north_ do not overlap
            assert r.returncode == 0, r.stderr
            continue
        assert r.returncode == 2 and text in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert cfg.read_bytes() == before
    out = tmp_path / "acl.json5"
    r = subprocess.run([sys.executable, "-m", "rspu", "router-acl", str(cfg), "south", "-o",
                        str(out)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0 and '"rspu-unit-north"' in out.read_text(), r.stderr
