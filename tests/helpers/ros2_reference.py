"""Independent references for the ROS 2 tests: rosbags' typestore (CDR) with the Autoware
messages registered from their original ``.msg`` files (tests/data/ros2, Apache-2.0), and the
official RIHS01 generator (``rosidl_generator_type_description``, PyPI
``ros-jazzy-rosidl-generator-type-description``) run on the same files."""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path

MSG_DIR = Path(__file__).resolve().parents[1] / "data" / "ros2" / "autoware_perception_msgs"
TRACKED_OBJECTS = "autoware_perception_msgs/msg/TrackedObjects"


@functools.cache
def typestore():
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    ts = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for f in sorted((MSG_DIR / "msg").glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"autoware_perception_msgs/msg/{f.stem}"))
    ts.register(types)
    return ts


def deserialize(data: bytes):
    return typestore().deserialize_cdr(data, TRACKED_OBJECTS)


def ros_share() -> Path:
    """Where the ros-jazzy-* wheels put the standard interfaces (their .idl and .json)."""
    return Path(sys.prefix) / "share"


def official_hashes(workdir: Path) -> dict[str, str]:
    """type name -> RIHS01 hash, as rosidl computes them when it builds the Autoware package:
    .msg -> .idl (rosidl_adapter), then rosidl_generator_type_description with the standard
    packages' generated .json files as includes."""
    from rosidl_adapter.msg import convert_msg_to_idl
    from rosidl_generator_type_description import generate_type_hash

    idl_dir = workdir / "idl"
    tuples = []
    for m in sorted((MSG_DIR / "msg").glob("*.msg")):
        p = convert_msg_to_idl(MSG_DIR, "autoware_perception_msgs", m.relative_to(MSG_DIR), idl_dir)
        tuples.append(f"{idl_dir}:{p.relative_to(idl_dir)}")
    share = ros_share()
    args = {"package_name": "autoware_perception_msgs", "output_dir": str(workdir / "json"),
            "idl_tuples": tuples,
            "include_paths": [f"{p}:{share / p}" for p in
                              ("std_msgs", "geometry_msgs", "unique_identifier_msgs",
                               "builtin_interfaces")]}
    (workdir / "args.json").write_text(json.dumps(args))
    out: dict[str, str] = {}
    for f in generate_type_hash(str(workdir / "args.json")):
        for h in json.loads(f.read_text())["type_hashes"]:
            out.setdefault(h["type_name"], h["hash_string"])
    return out
