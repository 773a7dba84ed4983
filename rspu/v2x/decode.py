"""Decode CPMs back into SI units and WGS84 (what a receiving vehicle sees)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .cpm import PERCEIVED_OBJECTS, SENSOR_INFORMATION, unix_ns_from_its
from .spec import spec


@dataclass
class DecodedObject:
    object_id: int
    x_m: float  # East of the reference position
    y_m: float  # North of the reference position
    x_conf_m: float | None  # 95 % confidence, None = unavailable
    y_conf_m: float | None
    speed_mps: float | None
    heading_deg: float | None  # clockwise from north (from zAngle, else from the velocity)
    length_m: float | None
    width_m: float | None
    age_s: float | None
    quality: int | None
    classes: list[tuple[int, int]] = field(default_factory=list)
    lat: float = math.nan
    lon: float = math.nan


@dataclass
class DecodedCpm:
    station_id: int
    reference_time: int  # TimestampIts
    capture_ns: int  # the same as UTC Unix ns (ms resolution)
    latitude: float
    longitude: float
    altitude_m: float | None
    segment: tuple[int, int] | None  # (thisMsgNo, totalMsgNo)
    total_objects: int | None
    sensors: list[dict]
    objects: list[DecodedObject]
    raw: dict


def _conf(v: int, scale: float, oor: int, na: int) -> float | None:
    return None if v in (oor, na) else v * scale


def _obj(o: dict) -> DecodedObject:
    pos = o["position"]
    x, y = pos["xCoordinate"], pos["yCoordinate"]
    speed = heading = None
    vel = o.get("velocity")
    if vel is not None and vel[0] == "cartesianVelocity":
        vx, vy = vel[1]["xVelocity"]["value"], vel[1]["yVelocity"]["value"]
        if abs(vx) < 16382 and abs(vy) < 16382:
            speed = math.hypot(vx, vy) / 100.0
            if speed > 0:
                heading = math.degrees(math.atan2(vx, vy)) % 360.0
    elif vel is not None:
        mag = vel[1]["velocityMagnitude"]["speedValue"]
        speed = None if mag >= 16382 else mag / 100.0
        d = vel[1]["velocityDirection"]["value"]
        heading = None if d >= 3600 else (90.0 - d / 10.0) % 360.0
    ang = o.get("angles")
    if ang is not None and ang["zAngle"]["value"] < 3600:
        heading = (90.0 - ang["zAngle"]["value"] / 10.0) % 360.0
    dim = lambda k: (None if k not in o or o[k]["value"] >= 255 else o[k]["value"] / 10.0)  # noqa: E731
    age = o.get("objectAge")
    cls = [(c["objectClass"][1] if c["objectClass"][0] == "vehicleSubClass" else -1,
            c["confidence"]) for c in o.get("classification", [])]
    return DecodedObject(
        object_id=o.get("objectId", -1), x_m=x["value"] / 100.0, y_m=y["value"] / 100.0,
        x_conf_m=_conf(x["confidence"], 0.01, 4095, 4096),
        y_conf_m=_conf(y["confidence"], 0.01, 4095, 4096), speed_mps=speed, heading_deg=heading,
        length_m=dim("objectDimensionX"), width_m=dim("objectDimensionY"),
        age_s=None if age is None else age / 1000.0, quality=o.get("objectPerceptionQuality"),
        classes=cls)


def decode(data: bytes, wgs84: bool = False) -> DecodedCpm:
    """UPER bytes -> DecodedCpm (asn1tools; the containers' open types decoded too)."""
    s = spec()
    m = s.decode("CollectivePerceptionMessage", bytes(data))
    mc = m["payload"]["managementContainer"]
    rp = mc["referencePosition"]
    sensors, objects, total = [], [], None
    for c in m["payload"]["cpmContainers"]:
        if c["containerId"] == PERCEIVED_OBJECTS:
            poc = s.decode("PerceivedObjectContainer", c["containerData"])
            c["decoded"] = poc
            total = poc["numberOfPerceivedObjects"]
            objects = [_obj(o) for o in poc["perceivedObjects"]]
        elif c["containerId"] == SENSOR_INFORMATION:
            sensors = s.decode("SensorInformationContainer", c["containerData"])
            c["decoded"] = sensors
    seg = mc.get("segmentationInfo")
    alt = rp["altitude"]["altitudeValue"]
    out = DecodedCpm(
        station_id=m["header"]["stationId"], reference_time=mc["referenceTime"],
        capture_ns=unix_ns_from_its(mc["referenceTime"]), latitude=rp["latitude"] / 1e7,
        longitude=rp["longitude"] / 1e7, altitude_m=None if alt == 800001 else alt / 100.0,
        segment=None if seg is None else (seg["thisMsgNo"], seg["totalMsgNo"]),
        total_objects=total, sensors=sensors, objects=objects, raw=m)
    if wgs84 and objects:
        add_wgs84(out)
    return out


def add_wgs84(cpm: DecodedCpm) -> None:
    """Fill each object's lat/lon: the reference position + its East/North offsets."""
    import numpy as np

    from ..geometry.geo import LocalFrame

    frame = LocalFrame(cpm.latitude, cpm.longitude, cpm.altitude_m or 0.0)
    e = np.array([o.x_m for o in cpm.objects])
    n = np.array([o.y_m for o in cpm.objects])
    lat, lon, _ = frame.to_wgs84(e, n, np.zeros_like(e))
    for o, la, lo in zip(cpm.objects, np.atleast_1d(lat), np.atleast_1d(lon)):
        o.lat, o.lon = float(la), float(lo)


CLASS_NAMES = {0: "unknown", 5: "car", 6: "bus", 7: "lightTruck", 8: "heavyTruck", -1: "other"}


def format_cpm(d: DecodedCpm, latency_ms: float | None = None, quiet: bool = False) -> str:
    """Human-readable lines: one per message, one per object (WGS84 = reference + offsets)."""
    seg = f"  segment {d.segment[0]}/{d.segment[1]}" if d.segment else ""
    lat = f"  latency {latency_ms:7.1f} ms" if latency_ms is not None else ""
    sic = "  +sensor" if d.sensors else ""
    lines = [f"cpm station {d.station_id}  time {d.reference_time}  objects {len(d.objects):3d}"
             f"/{d.total_objects if d.total_objects is not None else 0}{seg}{sic}{lat}"]
    if not quiet:
        for o in d.objects:
            sp = "  n/a" if o.speed_mps is None else f"{o.speed_mps:5.1f}"
            hd = "  n/a" if o.heading_deg is None else f"{o.heading_deg:5.1f}"
            cls = "/".join(CLASS_NAMES.get(c, str(c)) for c, _ in o.classes)
            lines.append(f"  id {o.object_id:5d}  lat {o.lat:.7f}  lon {o.lon:.7f}  "
                         f"x {o.x_m:8.2f} y {o.y_m:8.2f} m  speed {sp} m/s  heading {hd} deg  "
                         f"{cls}")
    return "\n".join(lines)


def to_dict(d: DecodedCpm) -> dict:
    """JSON-friendly view (for ``rspu echo --cpm --json``)."""
    from dataclasses import asdict

    out = asdict(d)
    out.pop("raw")
    for o in out["objects"]:
        o["classes"] = [list(c) for c in o["classes"]]
    return out
