"""Who may do what on a site router: the Zenoh access-control rules of a site network.

Each unit holds its own certificate (CN ``rspu-unit-<site>``, from ``deploy/zenoh/make-certs.sh
DIR SITE``). The router, matching that CN, lets the unit write only its own site's keys:

- data (put, delete, queryable, reply, liveliness token): ``rspu/<site>/**`` (tracks, status,
  alive, cpm) and its ROS 2 topic keys (``<domain>/rspu/<site>/**``, or ``<domain>/<topic>/**``
  for a ``[ros2] topic`` elsewhere);
- the ROS graph: liveliness tokens of its own node only (``@ros2_lv/<domain>/*/*/*/NN/%/<ns>/
  <node>``, ``.../MP/%/<ns>/<node>/<topic>/**``), so it cannot announce another site's node.

Vehicles (CN ``rspu-vehicle``) may subscribe, query and watch liveliness on what units publish,
and receive it; nothing they put or declare as a queryable or token passes. Other routers
(CN ``rspu-router``, chained with ``--connect``) carry everything on those keys. Any other
certificate of the CA, including a unit certificate whose site is not in the rules, may do
nothing (default deny): dropping a site from the rules revokes its unit.

The keys come from the code the unit publishes with (``publish.keys``, ``Ros2Names``), so the
rules follow its ``[ros2]`` names; two units whose keys overlap are refused, because the router
could then not keep them apart.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from ..config import ConfigError, Ros2Config, load
from ..ros2 import rmw
from ..ros2.publisher import Ros2Names

UNIT_CN_PREFIX = "rspu-unit-"
VEHICLE_CN = "rspu-vehicle"
ROUTER_CN = "rspu-router"
MAX_CN = 64  # X.509 upper bound of a common name
SITE_RE = re.compile(r"^[A-Za-z0-9_\-]+$")  # as [site] id
MAX_SITE = MAX_CN - len(UNIT_CN_PREFIX)

# what a unit sends on its data keys, what it sends for the ROS graph
UNIT_DATA = ["put", "delete", "declare_queryable", "reply", "liveliness_token"]
UNIT_GRAPH = ["liveliness_token"]
# what the router passes to a unit: others' subscriptions (a declared publisher sends only while
# it knows a matching subscriber), queries for its queryables (status, the latest tracks) and
# liveliness queries for its own tokens (a late vehicle's startup query may be routed to it;
# denied, Zenoh ends the vehicle's query with no reply at all)
UNIT_HEARS = ["declare_subscriber", "query", "liveliness_query"]
VEHICLE_ASKS = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
# what a vehicle receives; the queryables let a vehicle's own router route its queries to units
VEHICLE_RECEIVES = ["put", "delete", "reply", "liveliness_token", "declare_queryable"]
ALL = ["put", "delete", "declare_subscriber", "declare_queryable", "query", "reply",
       "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


class AccessError(ValueError):
    """Rules that cannot be written: a bad site id, two units with overlapping keys, no unit."""


def unit_cn(site_id: str) -> str:
    return UNIT_CN_PREFIX + site_id


def site_problem(site_id: str) -> str | None:
    """Why ``site_id`` cannot name a unit certificate (None if it can)."""
    if not SITE_RE.match(site_id):
        return f"{site_id!r} is not a site id (letters, digits, '_' and '-', as [site] id)"
    if len(site_id) > MAX_SITE:
        return (f"{site_id!r}: at most {MAX_SITE} characters (the certificate name "
                f"{UNIT_CN_PREFIX}<site> is limited to {MAX_CN})")
    return None


@dataclass(frozen=True)
class UnitKeys:
    """What one unit may write, and where that came from."""

    site: str
    source: str  # the config file, or "" for a bare site id (default [ros2] names)
    data: tuple[str, ...]
    graph: tuple[str, ...]
    ros: Ros2Names

    @property
    def cn(self) -> str:
        return unit_cn(self.site)

    @classmethod
    def of(cls, site_id: str, ros: Ros2Config | None = None, source: str = "") -> "UnitKeys":
        from zenoh import KeyExpr

        if p := site_problem(site_id):
            raise (ConfigError("site.id", p, source) if source else AccessError(p))
        names = Ros2Names.from_config(ros or Ros2Config(), site_id)
        site_ns = f"{names.domain_id}/rspu/{rmw.ros_token(site_id)}/**"
        data = [f"rspu/{site_id}/**", site_ns]
        if not KeyExpr(site_ns).includes(KeyExpr(names.key)):
            data[1] = f"{names.domain_id}/{names.topic.strip('/')}/**"
        return cls(site=site_id, source=source, data=tuple(data),
                   graph=names.token_patterns(), ros=names)

    def published(self) -> tuple[str, ...]:
        return self.data + self.graph


def units_from_args(items: list[str]) -> list[UnitKeys]:
    """Each item a unit config file (its [site] id and [ros2] names) or a bare site id."""
    out = []
    for it in items:
        p = Path(it)
        if it.endswith(".toml") or p.is_file():
            cfg = load(p)
            out.append(UnitKeys.of(cfg.site.id, cfg.ros2, str(p)))
        else:
            out.append(UnitKeys.of(it))
    return out


def overlap_problem(units: list[UnitKeys]) -> str | None:
    """Two units whose writable keys intersect (the same site twice, sites that differ only in
    '-' vs '_' and so share ROS names, a [ros2] topic inside another site's): why, or None."""
    from zenoh import KeyExpr

    for i, a in enumerate(units):
        for b in units[i + 1:]:
            for ka in a.published():
                for kb in b.published():
                    if KeyExpr(ka).intersects(KeyExpr(kb)):
                        where = lambda u: f"{u.site} ({u.source})" if u.source else u.site  # noqa: E731
                        return (f"units {where(a)} and {where(b)} would both write {ka} / {kb}: "
                                "the router could not keep them apart (give one of them another "
                                "[site] id or [ros2] topic/node_name)")
    return None


def read_keys(units: list[UnitKeys]) -> list[str]:
    """What vehicles may subscribe to / query and routers carry: everything units publish, with
    the wildcards vehicles use (``rspu/**``, ``<domain>/rspu/**``, the whole ROS graph)."""
    from zenoh import KeyExpr

    keys = ["rspu/**"]
    for d in sorted({u.ros.domain_id for u in units}):
        keys += [f"{d}/rspu/**", f"@ros2_lv/{d}/**"]
    for u in units:
        for k in u.data:
            if not any(KeyExpr(have).includes(KeyExpr(k)) for have in keys):
                keys.append(k)
    return keys


def _rule(rid: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict:
    return {"id": rid, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": list(key_exprs)}


def access_control(units: list[UnitKeys]) -> dict:
    """The ``access_control`` value of the router's Zenoh config for these units."""
    if not units:
        raise AccessError("no unit: name at least one site id or unit config file")
    if p := overlap_problem(units):
        raise AccessError(p)
    read = read_keys(units)
    rules = [_rule("vehicle-ask", ["ingress"], VEHICLE_ASKS, read),
             _rule("vehicle-receive", ["egress"], VEHICLE_RECEIVES, read),
             _rule("router-all", ["ingress", "egress"], ALL, read)]
    subjects = [{"id": "vehicles", "cert_common_names": [VEHICLE_CN]},
                {"id": "routers", "cert_common_names": [ROUTER_CN]}]
    policies = [{"id": "vehicles", "rules": ["vehicle-ask", "vehicle-receive"],
                 "subjects": ["vehicles"]},
                {"id": "routers", "rules": ["router-all"], "subjects": ["routers"]}]
    for u in units:
        sid = f"unit-{u.site}"
        rules += [_rule(f"{sid}-data", ["ingress"], UNIT_DATA, u.data),
                  _rule(f"{sid}-graph", ["ingress"], UNIT_GRAPH, u.graph),
                  _rule(f"{sid}-hears", ["egress"], UNIT_HEARS, read)]
        subjects.append({"id": sid, "cert_common_names": [u.cn]})
        policies.append({"id": sid, "rules": [f"{sid}-data", f"{sid}-graph", f"{sid}-hears"],
                         "subjects": [sid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def render(units: list[UnitKeys], command: str) -> str:
    """The rules as a JSON5 file: a header saying what each unit may write, then the value."""
    acl = access_control(units)
    head = ["// Zenoh access control of a site router, generated by:",
            f"//   {command}",
            "// Regenerate (do not edit) when a site is added or its [ros2] names change; load with",
            "//   rspu router --config router.json5 --acl THIS_FILE",
            "// Default deny. Vehicles (CN " + VEHICLE_CN + ") subscribe, query and watch "
            "liveliness only;",
            "// routers (CN " + ROUTER_CN + ") carry everything; each unit writes only:"]
    for u in units:
        head.append(f"//   {u.cn}: {', '.join(u.data)}; ROS 2 node "
                    f"{u.ros.namespace.rstrip('/')}/{u.ros.node} on {u.ros.topic} "
                    f"(domain {u.ros.domain_id})")
    items = []
    for k, v in acl.items():  # plain JSON (valid JSON5), one rule, subject or policy a line
        if isinstance(v, list):
            items.append(f'  "{k}": [\n' + ",\n".join(f"    {json.dumps(x)}" for x in v) + "\n  ]")
        else:
            items.append(f'  "{k}": {json.dumps(v)}')
    return "\n".join(head) + "\n{\n" + ",\n".join(items) + "\n}\n"
