"""``[zenoh]``: how tracks leave the box (part of the operator's contract)."""

from __future__ import annotations

import re
from typing import Annotated, Literal

from msgspec import field

from .base import Section, doc


class ZenohConfig(Section):
    """How tracks leave the box (rspu.service.publish)."""

    mode: Annotated[Literal["peer", "client"], doc("peer, or client (then connect to a "
                                                    "router)")] = "peer"
    listen: Annotated[list[str], doc("endpoints to listen on")] = field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: Annotated[list[str], doc("endpoints to connect to (routers, peers)")] = []
    config_file: Annotated[str, doc("optional Zenoh JSON5 file applied first")] = ""
    multicast_scouting: Annotated[bool, doc("find peers by multicast")] = False

    def __post_init__(self) -> None:
        for key, eps in (("listen", self.listen), ("connect", self.connect)):
            for i, ep in enumerate(eps):
                why = endpoint_problem(ep)
                if why:
                    raise ValueError(f"{key}: [{i}] {ep!r}: {why}")


# Zenoh locators: PROTOCOL/ADDRESS[?config][#metadata]; IP transports carry HOST:PORT
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_ENDPOINT_RE = re.compile(r"(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>[^?#]+)(?:[?#].*)?")
_HOSTPORT_RE = re.compile(r"(?P<host>\[[0-9A-Fa-f:.]+\]|[^:\[\]/]+):(?P<port>\d{1,5})")


def endpoint_problem(ep: str) -> str:
    """Why ``ep`` is not a usable Zenoh endpoint ("" if it is), before Zenoh says it deep in
    a session with a Rust source location."""
    m = _ENDPOINT_RE.fullmatch(ep.strip())
    if not m:
        return "expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
    if m.group("proto") in _IP_PROTOCOLS:
        hp = _HOSTPORT_RE.fullmatch(m.group("addr"))
        if not hp:
            return f"expected {m.group('proto')}/HOST:PORT"
        if not 1 <= int(hp.group("port")) <= 65535:
            return f"port {hp.group('port')} is not in 1-65535"
    return ""
