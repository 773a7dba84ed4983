"""The ROS 2 message definitions the unit publishes and their RIHS01 type hashes (REP 2011).

A ROS 2 subscriber on rmw_zenoh only matches a publisher whose key expression carries the same
type hash, so the hash must be exactly what ``rosidl_generator_type_description`` computes from
the ``.msg`` files. Only the fields enter it (names, type ids, capacities, nested type names;
constants, comments and default values do not), so the definitions below list the fields of
each type in declaration order, in ``.msg`` notation with nested types fully qualified.

The hash (``type_hash``) follows ``rosidl_generator_type_description.calculate_type_hash``: the
type's description and every type it references (sorted by name) as a TypeDescription dict,
serialised as JSON with ``", "`` / ``": "`` separators, no indentation, ASCII only; SHA-256 of
that text, as ``RIHS01_<hex>``. A test checks every hash against the official generator run on
the original ``.msg`` files.

Sources of the definitions: autoware_perception_msgs 1.12.0 (Apache-2.0), common_interfaces
(std_msgs, geometry_msgs), unique_identifier_msgs and rcl_interfaces' builtin_interfaces as
shipped with ROS 2 Jazzy.
"""

from __future__ import annotations

import functools
import hashlib
import json
import re

# type name -> [(field name, field type)], in declaration order
MESSAGES: dict[str, list[tuple[str, str]]] = {
    "builtin_interfaces/msg/Time": [("sec", "int32"), ("nanosec", "uint32")],
    "std_msgs/msg/Header": [("stamp", "builtin_interfaces/msg/Time"), ("frame_id", "string")],
    "unique_identifier_msgs/msg/UUID": [("uuid", "uint8[16]")],
    "geometry_msgs/msg/Point": [("x", "float64"), ("y", "float64"), ("z", "float64")],
    "geometry_msgs/msg/Point32": [("x", "float32"), ("y", "float32"), ("z", "float32")],
    "geometry_msgs/msg/Vector3": [("x", "float64"), ("y", "float64"), ("z", "float64")],
    "geometry_msgs/msg/Quaternion": [("x", "float64"), ("y", "float64"), ("z", "float64"),
                                     ("w", "float64")],
    "geometry_msgs/msg/Polygon": [("points", "geometry_msgs/msg/Point32[]")],
    "geometry_msgs/msg/Pose": [("position", "geometry_msgs/msg/Point"),
                               ("orientation", "geometry_msgs/msg/Quaternion")],
    "geometry_msgs/msg/PoseWithCovariance": [("pose", "geometry_msgs/msg/Pose"),
                                             ("covariance", "float64[36]")],
    "geometry_msgs/msg/Twist": [("linear", "geometry_msgs/msg/Vector3"),
                                ("angular", "geometry_msgs/msg/Vector3")],
    "geometry_msgs/msg/TwistWithCovariance": [("twist", "geometry_msgs/msg/Twist"),
                                              ("covariance", "float64[36]")],
    "geometry_msgs/msg/Accel": [("linear", "geometry_msgs/msg/Vector3"),
                                ("angular", "geometry_msgs/msg/Vector3")],
    "geometry_msgs/msg/AccelWithCovariance": [("accel", "geometry_msgs/msg/Accel"),
                                              ("covariance", "float64[36]")],
    "autoware_perception_msgs/msg/ObjectClassification": [("label", "uint8"),
                                                          ("probability", "float32")],
    "autoware_perception_msgs/msg/Shape": [("type", "uint8"),
                                           ("footprint", "geometry_msgs/msg/Polygon"),
                                           ("dimensions", "geometry_msgs/msg/Vector3")],
    "autoware_perception_msgs/msg/TrackedObjectKinematics": [
        ("pose_with_covariance", "geometry_msgs/msg/PoseWithCovariance"),
        ("twist_with_covariance", "geometry_msgs/msg/TwistWithCovariance"),
        ("acceleration_with_covariance", "geometry_msgs/msg/AccelWithCovariance"),
        ("orientation_availability", "uint8"),
        ("is_stationary", "bool")],
    "autoware_perception_msgs/msg/TrackedObject": [
        ("object_id", "unique_identifier_msgs/msg/UUID"),
        ("existence_probability", "float32"),
        ("classification", "autoware_perception_msgs/msg/ObjectClassification[]"),
        ("kinematics", "autoware_perception_msgs/msg/TrackedObjectKinematics"),
        ("shape", "autoware_perception_msgs/msg/Shape")],
    "autoware_perception_msgs/msg/TrackedObjects": [
        ("header", "std_msgs/msg/Header"),
        ("objects", "autoware_perception_msgs/msg/TrackedObject[]")],
}

TRACKED_OBJECTS = "autoware_perception_msgs/msg/TrackedObjects"

# type_description_interfaces/msg/FieldType: base ids; arrays +48, bounded sequences +96,
# unbounded sequences +144
_BASE_IDS = {
    "nested": 1, "int8": 2, "uint8": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7,
    "int64": 8, "uint64": 9, "float32": 10, "float64": 11, "char": 3, "bool": 15, "byte": 16,
    "string": 17, "wstring": 18, "bounded_string": 21, "bounded_wstring": 22,
}  # (.msg ``char`` is uint8 in the IDL the generator reads)
_ARRAY, _BOUNDED_SEQ, _UNBOUNDED_SEQ = 48, 96, 144
_FIELD_RE = re.compile(r"^(?P<base>[A-Za-z0-9_/]+?)(?:<=(?P<slen>\d+))?"
                       r"(?:\[(?P<arr>(?:<=)?\d*)\])?$")


def field_type(t: str) -> dict:
    """The FieldType dict of a ``.msg`` field type (``float64[36]``, ``pkg/msg/T[]``, ...)."""
    m = _FIELD_RE.match(t)
    if not m:
        raise ValueError(f"unsupported field type {t!r}")
    base, slen, arr = m.group("base"), m.group("slen"), m.group("arr")
    nested = "/" in base
    if nested:
        tid, name = _BASE_IDS["nested"], base
    elif slen is not None:
        tid, name = _BASE_IDS["bounded_" + base], ""
    else:
        tid, name = _BASE_IDS[base], ""
    capacity = 0
    if arr is not None:
        if arr == "":
            tid += _UNBOUNDED_SEQ
        elif arr.startswith("<="):
            tid += _BOUNDED_SEQ
            capacity = int(arr[2:])
        else:
            tid += _ARRAY
            capacity = int(arr)
    return {"type_id": tid, "capacity": capacity, "string_capacity": int(slen or 0),
            "nested_type_name": name}


def individual_description(type_name: str) -> dict:
    return {"type_name": type_name,
            "fields": [{"name": n, "type": field_type(t)} for n, t in MESSAGES[type_name]]}


def referenced_types(type_name: str) -> list[str]:
    """Every type ``type_name`` refers to, directly or not, sorted by name."""
    seen: set[str] = set()
    todo = [field_type(t)["nested_type_name"] for _, t in MESSAGES[type_name]]
    while todo:
        t = todo.pop()
        if t and t not in seen:
            seen.add(t)
            todo += [field_type(ft)["nested_type_name"] for _, ft in MESSAGES[t]]
    return sorted(seen)


def type_description(type_name: str) -> dict:
    """The full TypeDescription (without default values, which the hash leaves out)."""
    return {"type_description": individual_description(type_name),
            "referenced_type_descriptions": [individual_description(t)
                                             for t in referenced_types(type_name)]}


@functools.cache
def type_hash(type_name: str) -> str:
    """``RIHS01_<sha256 hex>`` of the type, as rosidl computes it."""
    text = json.dumps(type_description(type_name), ensure_ascii=True, allow_nan=False,
                      indent=None, separators=(", ", ": "), sort_keys=False)
    return "RIHS01_" + hashlib.sha256(text.encode("utf-8")).hexdigest()


def dds_type_name(type_name: str) -> str:
    """``pkg/msg/Type`` -> ``pkg::msg::dds_::Type_``: the name rmw_zenoh puts in key expressions
    (the DDS convention of rmw_fastrtps' type support, which rmw_zenoh reuses)."""
    pkg, kind, name = type_name.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"
