"""``autoware_perception_msgs/msg/TrackedObjects`` as CDR bytes, and back.

What rmw_zenoh_cpp sends is Fast-CDR's ``DDS_CDR`` (classic CDR, XCDR1) behind a 4-byte
encapsulation header ``00 01 00 00`` (CDR, little endian). Every primitive is aligned to its own
size (8 for float64) counted from the end of that header; strings are a uint32 length that
includes the terminating NUL, the bytes, the NUL; sequences a uint32 count, then the elements;
fixed arrays (``uint8[16]``, ``float64[36]``) the elements only.

The encoder is written out for exactly this message (no schema interpretation per field), so 50
objects take well under a millisecond; the tests decode its output with ``rosbags`` and compare
it byte for byte with rosbags' own serialiser.
"""

from __future__ import annotations

import struct
from typing import NamedTuple, Sequence

from msgspec import Struct

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE, options 0

# orientation_availability (TrackedObjectKinematics)
UNAVAILABLE, SIGN_UNKNOWN, AVAILABLE = 0, 1, 2
# Shape.type
BOUNDING_BOX, CYLINDER, POLYGON = 0, 1, 2
# ObjectClassification.label
UNKNOWN, CAR, TRUCK, BUS, TRAILER, MOTORCYCLE, BICYCLE, PEDESTRIAN = range(8)


class TrackedObjectMsg(Struct, kw_only=True):
    """One TrackedObject, flattened: geometry_msgs vectors as tuples, covariances row-major 6x6."""

    object_id: bytes  # unique_identifier_msgs/UUID, 16 bytes
    existence_probability: float
    classification: list[tuple[int, float]]  # (label, probability)
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # quaternion x, y, z, w
    pose_covariance: list[float]  # 36
    twist: tuple[float, float, float, float, float, float]  # linear xyz, angular xyz
    twist_covariance: list[float]
    acceleration: tuple[float, float, float, float, float, float]
    acceleration_covariance: list[float]
    orientation_availability: int
    is_stationary: bool
    shape_type: int
    footprint: list[tuple[float, float, float]]  # geometry_msgs/Point32
    dimensions: tuple[float, float, float]


class TrackedObjectsMsg(Struct, kw_only=True):
    stamp_ns: int  # header.stamp (sec, nanosec) as one UTC nanosecond count
    frame_id: str
    objects: list[TrackedObjectMsg]


_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_F32 = struct.Struct("<f")
_CLASS = struct.Struct("<B3xf")  # label, 3 pad bytes (probability is 4-aligned), probability
# from the (8-aligned) pose to Shape.type: pose 7 d, cov 36 d, twist 6 d, cov 36 d, accel 6 d,
# cov 36 d, orientation_availability, is_stationary, shape type
_KIN = struct.Struct("<7d36d6d36d6d36dBBB")
_POINT32 = struct.Struct("<3f")
_VEC3 = struct.Struct("<3d")
_ZERO8 = bytes(8)


def encode(msg: TrackedObjectsMsg) -> bytes:
    """CDR (with encapsulation header) of one TrackedObjects message."""
    out = bytearray(ENCAPSULATION)

    def pad(n: int) -> None:  # align to n, counted after the 4-byte header
        k = -(len(out) - 4) % n
        if k:
            out.extend(_ZERO8[:k])

    sec, nsec = divmod(int(msg.stamp_ns), 1_000_000_000)
    out += _TIME.pack(sec, nsec)
    fid = msg.frame_id.encode("utf-8")
    out += _U32.pack(len(fid) + 1)
    out += fid
    out.append(0)
    pad(4)
    out += _U32.pack(len(msg.objects))
    for o in msg.objects:
        if len(o.object_id) != 16:
            raise ValueError("object_id must be 16 bytes")
        out += o.object_id  # uint8[16]: no alignment
        out += _F32.pack(o.existence_probability)  # offset stays 4-aligned (16 bytes above)
        out += _U32.pack(len(o.classification))
        for label, p in o.classification:
            out += _CLASS.pack(label, p)
        pad(8)
        out += _KIN.pack(*o.position, *o.orientation, *o.pose_covariance, *o.twist,
                         *o.twist_covariance, *o.acceleration, *o.acceleration_covariance,
                         o.orientation_availability, 1 if o.is_stationary else 0, o.shape_type)
        pad(4)
        out += _U32.pack(len(o.footprint))
        for p3 in o.footprint:
            out += _POINT32.pack(*p3)
        pad(8)
        out += _VEC3.pack(*o.dimensions)
    return bytes(out)


class CompactObject(NamedTuple):
    """A TrackedObject of the shape the unit publishes: diagonal covariances, twist along the
    object's x axis only, no acceleration, no footprint polygon. :func:`encode_compact` packs it
    with one ``struct`` call (the zero blocks are pad bytes), 4-5x faster than :func:`encode`."""

    object_id: bytes
    existence_probability: float
    classification: list[tuple[int, float]]
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    pose_variances: tuple[float, float, float, float, float, float]
    speed: float  # twist.linear.x
    twist_variances: tuple[float, float, float, float, float, float]
    orientation_availability: int
    is_stationary: bool
    shape_type: int
    dimensions: tuple[float, float, float]

    def expand(self) -> TrackedObjectMsg:
        return TrackedObjectMsg(
            object_id=self.object_id, existence_probability=self.existence_probability,
            classification=list(self.classification), position=self.position,
            orientation=self.orientation, pose_covariance=covariance(self.pose_variances),
            twist=(self.speed, 0.0, 0.0, 0.0, 0.0, 0.0),
            twist_covariance=covariance(self.twist_variances), acceleration=(0.0,) * 6,
            acceleration_covariance=[0.0] * 36,
            orientation_availability=self.orientation_availability,
            is_stationary=self.is_stationary, shape_type=self.shape_type, footprint=[],
            dimensions=self.dimensions)


_DIAG = "d48xd48xd48xd48xd48xd"  # a 6x6 matrix with only its diagonal: 6 doubles, zeros between
# from the 8-aligned pose to the end of the object (the kinematics start 8-aligned; after the
# three uint8 the offset is 3 mod 8: 1 pad byte, a zero footprint count, dims 8-aligned again)
_COMPACT_TAIL = struct.Struct("<7d" + _DIAG + "d40x" + _DIAG + "48x288x" + "BBB" + "x4x" + "3d")
_HEAD = {n: struct.Struct("<16sfI" + "B3xf" * n) for n in range(4)}


def encode_compact(stamp_ns: int, frame_id: str, objects: Sequence[CompactObject]) -> bytes:
    """The same bytes as ``encode(TrackedObjectsMsg(..., [o.expand() for o in objects]))``."""
    out = bytearray(ENCAPSULATION)
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    fid = frame_id.encode("utf-8")
    out += _TIME.pack(sec, nsec)
    out += _U32.pack(len(fid) + 1)
    out += fid
    out.append(0)
    out.extend(_ZERO8[:-(len(out) - 4) % 4])
    out += _U32.pack(len(objects))
    tail = _COMPACT_TAIL.pack
    for o in objects:
        cl = o.classification
        n = len(cl)
        head = _HEAD.get(n) or struct.Struct("<16sfI" + "B3xf" * n)
        if n == 1:
            out += head.pack(o.object_id, o.existence_probability, 1, cl[0][0], cl[0][1])
        else:
            out += head.pack(o.object_id, o.existence_probability, n,
                             *[v for c in cl for v in c])
        k = -(len(out) - 4) % 8
        if k:
            out.extend(_ZERO8[:k])
        out += tail(*o.position, *o.orientation, *o.pose_variances, o.speed,
                    *o.twist_variances, o.orientation_availability, 1 if o.is_stationary else 0,
                    o.shape_type, *o.dimensions)
    return bytes(out)


class CdrError(ValueError):
    """Bytes that are not a little-endian CDR TrackedObjects message."""


def decode(data: bytes) -> TrackedObjectsMsg:
    """The inverse of :func:`encode` (for ``rspu echo --ros2``)."""
    if len(data) < 4 or data[:2] != ENCAPSULATION[:2]:
        raise CdrError(f"not little-endian CDR (encapsulation {data[:4].hex() or 'missing'})")
    mv = memoryview(data)
    pos = 4

    def align(n: int) -> None:
        nonlocal pos
        pos += -(pos - 4) % n

    def take(s: struct.Struct) -> tuple:
        nonlocal pos
        v = s.unpack_from(mv, pos)
        pos += s.size
        return v

    try:
        sec, nsec = take(_TIME)
        (n,) = take(_U32)
        frame_id = bytes(mv[pos:pos + n - 1]).decode("utf-8")
        pos += n
        align(4)
        (count,) = take(_U32)
        objs = []
        for _ in range(count):
            uid = bytes(mv[pos:pos + 16])
            pos += 16
            (ep,) = take(_F32)
            (nc,) = take(_U32)
            classes = [take(_CLASS) for _ in range(nc)]
            align(8)
            k = take(_KIN)
            align(4)
            (npts,) = take(_U32)
            pts = [take(_POINT32) for _ in range(npts)]
            align(8)
            dims = take(_VEC3)
            objs.append(TrackedObjectMsg(
                object_id=uid, existence_probability=ep,
                classification=[(int(a), float(b)) for a, b in classes],
                position=k[0:3], orientation=k[3:7], pose_covariance=list(k[7:43]),
                twist=k[43:49], twist_covariance=list(k[49:85]), acceleration=k[85:91],
                acceleration_covariance=list(k[91:127]), orientation_availability=k[127],
                is_stationary=bool(k[128]), shape_type=k[129], footprint=pts, dimensions=dims))
    except (struct.error, UnicodeDecodeError) as e:
        raise CdrError(f"truncated or malformed TrackedObjects at byte {pos}: {e}") from None
    return TrackedObjectsMsg(stamp_ns=sec * 1_000_000_000 + nsec, frame_id=frame_id,
                             objects=objs)


def covariance(diagonal: Sequence[float]) -> list[float]:
    """A row-major 6x6 covariance with the given diagonal (x, y, z, rot x, rot y, rot z)."""
    c = [0.0] * 36
    for i, v in enumerate(diagonal):
        c[7 * i] = float(v)
    return c
