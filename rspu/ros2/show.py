"""What a ROS 2 vehicle receives, for ``rspu echo SITE --ros2``: one sample (CDR payload + rmw
attachment) decoded and printed the way ``ros2 topic echo`` would show its essentials."""

from __future__ import annotations

import math
import uuid
from dataclasses import dataclass

from . import cdr, rmw

LABELS = {cdr.UNKNOWN: "UNKNOWN", cdr.CAR: "CAR", cdr.TRUCK: "TRUCK", cdr.BUS: "BUS",
          cdr.TRAILER: "TRAILER", cdr.MOTORCYCLE: "MOTORCYCLE", cdr.BICYCLE: "BICYCLE",
          cdr.PEDESTRIAN: "PEDESTRIAN"}
AVAILABILITY = {cdr.UNAVAILABLE: "UNAVAILABLE", cdr.SIGN_UNKNOWN: "SIGN_UNKNOWN",
                cdr.AVAILABLE: "AVAILABLE"}


@dataclass
class Received:
    msg: cdr.TrackedObjectsMsg
    sequence_number: int
    source_timestamp_ns: int
    gid: bytes

    @property
    def capture_ns(self) -> int:  # header.stamp is the capture time
        return self.msg.stamp_ns


def decode(payload: bytes, attachment: bytes | None) -> Received:
    if attachment is None:
        raise ValueError("sample without attachment (rmw_zenoh requires one)")
    seq, ts, gid = rmw.parse_attachment(attachment)
    return Received(cdr.decode(payload), seq, ts, gid)


def yaw_deg(q: tuple[float, float, float, float]) -> float:
    x, y, z, w = q
    return math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def object_dict(o: cdr.TrackedObjectMsg) -> dict:
    return {
        "object_id": str(uuid.UUID(bytes=o.object_id)),
        "existence_probability": round(o.existence_probability, 4),
        "classification": [{"label": LABELS.get(a, str(a)), "probability": round(p, 4)}
                           for a, p in o.classification],
        "position": [round(v, 3) for v in o.position],
        "yaw_deg": round(yaw_deg(o.orientation), 2),
        "orientation_availability": AVAILABILITY.get(o.orientation_availability,
                                                     str(o.orientation_availability)),
        "speed_mps": round(o.twist[0], 3),
        "position_sigma_m": round(math.sqrt(max(o.pose_covariance[0], 0.0)), 3),
        "is_stationary": o.is_stationary,
        "dimensions": [round(v, 3) for v in o.dimensions],
    }


def to_dict(r: Received) -> dict:
    return {"sequence_number": r.sequence_number, "source_timestamp_ns": r.source_timestamp_ns,
            "gid": r.gid.hex(), "stamp_ns": r.msg.stamp_ns, "frame_id": r.msg.frame_id,
            "objects": [object_dict(o) for o in r.msg.objects]}


def format_received(r: Received, lat_ms: float, quiet: bool) -> str:
    lines = [f"ros2 seq {r.sequence_number:6d}  objects {len(r.msg.objects):3d}  frame "
             f"{r.msg.frame_id}  latency {lat_ms:7.1f} ms"]
    if not quiet:
        for o in r.msg.objects:
            d = object_dict(o)
            cls = d["classification"][0] if d["classification"] else {"label": "-",
                                                                       "probability": 0.0}
            lines.append(f"  {d['object_id'][:8]}  x {o.position[0]:8.2f}  y {o.position[1]:8.2f}"
                         f"  {cls['label']:<7} {cls['probability']:.2f}  p "
                         f"{o.existence_probability:.2f}  speed {o.twist[0]:5.1f} m/s  yaw "
                         f"{d['yaw_deg']:7.1f} ({d['orientation_availability']})"
                         f"{'  stationary' if o.is_stationary else ''}")
    return "\n".join(lines)
