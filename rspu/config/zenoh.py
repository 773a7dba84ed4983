"""``[zenoh]``: how tracks leave the box (part of the operator's contract)."""

from __future__ import annotations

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
