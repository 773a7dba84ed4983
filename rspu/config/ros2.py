"""``[ros2]``: the tracks as ROS 2 ``autoware_perception_msgs/msg/TrackedObjects`` over rmw_zenoh."""

from __future__ import annotations

import re
from typing import Annotated, Literal

from msgspec import Meta

from .base import Section, doc

_TOKEN = r"[A-Za-z_][A-Za-z0-9_]*"
_NAME_RE = re.compile(rf"^/?(?:{_TOKEN})(?:/{_TOKEN})*$")
_NODE_RE = re.compile(rf"^{_TOKEN}$")


def name_problem(name: str, what: str = "topic") -> str | None:
    """Why ``name`` is not a valid ROS 2 topic/namespace name (None if it is): tokens of letters,
    digits and ``_`` that do not start with a digit, separated by single ``/``, no ``__``."""
    if what == "namespace" and name in ("", "/"):
        return None
    if not _NAME_RE.match(name):
        return (f"{name!r} is not a ROS 2 {what} name: '/'-separated tokens of letters, digits "
                "and '_', none starting with a digit, no empty token, no trailing '/'")
    if "__" in name:
        return f"{name!r}: ROS 2 names may not contain '__'"
    return None


def node_name_problem(name: str) -> str | None:
    if not _NODE_RE.match(name) or "__" in name:
        return (f"{name!r} is not a ROS 2 node name: letters, digits and single '_', not "
                "starting with a digit")
    return None


class Ros2Config(Section):
    """ROS 2 publisher for vehicles on rmw_zenoh_cpp (Jazzy): no bridge, no ROS install (rspu.ros2)."""

    enabled: Annotated[bool, doc("publish every batch as autoware_perception_msgs/msg/"
                                 "TrackedObjects on the ROS 2 topic below")] = False
    domain_id: Annotated[int, Meta(ge=0, le=232),
                         doc("ROS_DOMAIN_ID of the vehicles (first chunk of every ROS key)")] = 0
    namespace: Annotated[str, Meta(max_length=200),
                         doc('node namespace ("" = root); a relative topic resolves under it')] = ""
    node_name: Annotated[str, Meta(max_length=100),
                         doc('ROS 2 node name ("" = rspu_<site.id>, with - as _)')] = ""
    topic: Annotated[str, Meta(max_length=200),
                     doc('topic ("" = /rspu/<site.id>/objects, with - as _)')] = ""
    frame_id: Annotated[str, Meta(min_length=1, max_length=100, pattern=r"^[^\x00]+$"),
                        doc("header.frame_id: positions are metres east/north of the [site] "
                            "origin (ENU), z up")] = "map"
    reliability: Annotated[Literal["reliable", "best_effort"],
                           doc("QoS reliability (Zenoh reliable or best-effort transport)")] = \
        "reliable"
    durability: Annotated[Literal["volatile"],
                          doc("QoS durability (only volatile: late joiners get no history)")] = \
        "volatile"
    depth: Annotated[int, Meta(ge=1, le=1000), doc("QoS history depth (keep last N), announced "
                                                   "in the publisher's liveliness token")] = 10

    def __post_init__(self) -> None:
        for key, value, what in (("namespace", self.namespace, "namespace"),
                                 ("topic", self.topic, "topic")):
            if value and (p := name_problem(value, what)):
                raise ValueError(f"{key}: {p}")
        if self.node_name and (p := node_name_problem(self.node_name)):
            raise ValueError(f"node_name: {p}")
