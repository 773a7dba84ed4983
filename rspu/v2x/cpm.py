"""ETSI Collective Perception Messages (TS 103 324 V2.1.1) from one frame's tracks.

A CPM from a roadside unit: ``ItsPduHeader`` (protocolVersion 2, messageId cpm(14), stationId),
management container (referenceTime = the frame's capture time as TimestampIts, referencePosition
= the site origin), then wrapped containers: originating RSU (2), sensor information (3, when the
generation rules ask for it) and perceived objects (5). UPER, as the standard requires.

Field mapping (every value is quantised as the ETSI-ITS-CDD defines it; a value that cannot be
represented is set to the type's ``outOfRange`` / ``unavailable`` code, never an exception):

- ``objectId`` = ``track_id mod 65536`` (Identifier2B). Stable while the track lives. The
  tracker's ids increase and are never reused in a run, so two live tracks share an objectId
  only if one of them is still tracked after 65536 newer tracks were created (a vehicle parked
  in view for hours at a busy junction); a receiver then sees two objects with one id.
- ``measurementDeltaTime`` = 0 ms: every object is the tracker's state at the frame's capture time,
  which is the referenceTime.
- ``position`` x/y = East/North of the *transmitted* reference position, in cm, rounded to the
  nearest cm (the CDD text describes a ceiling; nearest halves the worst error to 0.5 cm). The
  tracks' ENU frame is centred on the site origin; the reference position is that origin
  quantised to 1e-7 degree, and the (sub-centimetre) difference is added, so reference + offset is
  the object's WGS84 position. Confidence = 95 % = 1.96 x ``pos_sigma_m`` (per axis), rounded up.
  An object whose x or y is not finite cannot be described and is left out of the message.
- ``velocity`` = cartesianVelocity (East, North components of speed along heading), 0.01 m/s;
  confidence ``unavailable`` (the wire schema carries no speed uncertainty).
- ``angles.zAngle`` = the heading as a CartesianAngle: counted counter-clockwise from the x
  (East) axis, i.e. ``(90 - heading_deg) mod 360``, 0.1 degree; confidence ``unavailable``.
- ``objectDimensionX`` = length, ``objectDimensionY`` = width (X is along the heading once the
  zAngle rotation is applied), 0.1 m; confidence ``unavailable``. No height (not measured).
- ``objectAge`` = ``age_s`` in ms, capped at 2047 (the type's ">2.046 s" value).
- ``objectPerceptionQuality`` 0..15 = 15 x min(age, 1 s)/1 s x clip(1 - sigma/2 m, 0, 1).
- ``sensorIdList`` = [the camera's sensor id].
- ``classification`` from the size class of the footprint length (the localiser's classes):
  <= 5.0 m passengerCar (70 %), <= 6.5 m lightTruck (60 %), longer heavyTruck 50 % + bus 50 %;
  shorter than 2.5 m or unknown: unknown (confidence unavailable).

Speed: asn1tools encodes a 50-object container in ~2-4 ms, above the 1 ms budget, so the perceived
object container (the only part that grows with the object count) is packed by a small UPER bit
writer below, written for exactly the fields above; the tests check it byte-for-byte against
asn1tools and decode it with pycrate. The constant containers (RSU, sensor information) are
encoded once; the outer message goes through asn1tools (tens of microseconds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Sequence

from ..messages import TrackObject
from .spec import spec

# ------------------------------------------------------------------ time

ITS_EPOCH_UNIX_S = 1072915200  # 2004-01-01T00:00:00 UTC
# UTC instants (Unix seconds) at which a positive leap second had been inserted since the ITS
# epoch (IERS Bulletin C): end of 2005-12-31, 2008-12-31, 2012-06-30, 2015-06-30, 2016-12-31.
# None announced since (checked against Bulletin C up to the 2026 issues); append new ones here.
LEAP_SECONDS_UNIX_S = (1136073600, 1230768000, 1341100800, 1435708800, 1483228800)
TIMESTAMP_ITS_MAX = 4398046511103


def timestamp_its(unix_ns: int) -> int:
    """UTC Unix nanoseconds -> TimestampIts (TAI ms since the ITS epoch, leap seconds counted)."""
    try:
        ms = int(unix_ns) // 1_000_000
    except (TypeError, ValueError, OverflowError):
        return 0
    s = ms // 1000
    leaps = sum(1 for t in LEAP_SECONDS_UNIX_S if s >= t)
    v = ms - ITS_EPOCH_UNIX_S * 1000 + leaps * 1000
    return min(max(v, 0), TIMESTAMP_ITS_MAX)


def unix_ns_from_its(ts: int) -> int:
    """Inverse of :func:`timestamp_its` (ms resolution)."""
    ms = int(ts) + ITS_EPOCH_UNIX_S * 1000
    for t in LEAP_SECONDS_UNIX_S:
        if ms - 1000 >= t * 1000:
            ms -= 1000
    return ms * 1_000_000


# ------------------------------------------------------------------ quantisation (CDD codes)


def _fin(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError, OverflowError):
        return None
    return f if math.isfinite(f) else None


def q_coordinate(m: float) -> int:
    """CartesianCoordinateLarge, 0.01 m, -131072 / 131071 = negative/positive out of range."""
    v = m * 100.0
    if v <= -131071.5:
        return -131072
    if v >= 131070.5:
        return 131071
    return int(round(v))


def q_coord_conf(sigma_m) -> int:
    """CoordinateConfidence (95 %): 1..4094 in 0.01 m rounded up, 4095 out of range, 4096 n/a."""
    s = _fin(sigma_m)
    if s is None or s < 0.0:
        return 4096
    c = 1.96 * s * 100.0
    if c > 4094.0:
        return 4095
    return max(1, math.ceil(c - 1e-9))


def q_velocity(mps: float | None) -> int:
    """VelocityComponentValue, 0.01 m/s: -16383 / 16382 out of range, 16383 unavailable."""
    if mps is None:
        return 16383
    v = mps * 100.0
    if v <= -16382.5:
        return -16383
    if v >= 16381.5:
        return 16382
    return int(round(v))


def q_cartesian_angle(deg: float | None) -> int:
    """CartesianAngleValue 0..3599 (0.1 deg), 3601 unavailable; 3600 is not used."""
    if deg is None:
        return 3601
    return int(round((deg % 360.0) * 10.0)) % 3600


def q_dimension(m) -> int:
    """ObjectDimensionValue 1..254 (0.1 m), 255 out of range (> 25.4 m), 256 unavailable."""
    v = _fin(m)
    if v is None or v <= 0.0:
        return 256
    n = int(round(v * 10.0)) if v < 1e6 else 255
    return 255 if n >= 255 else max(1, n)


def q_age_ms(age_s) -> int | None:
    """objectAge: DeltaTimeMilliSecondSigned (0..2047); None (absent) when unknown."""
    v = _fin(age_s)
    if v is None:
        return None
    if v <= 0.0:
        return 0
    return 2047 if v >= 2.0465 else int(round(v * 1000.0))


def perception_quality(age_s, sigma_m) -> int:
    a, s = _fin(age_s), _fin(sigma_m)
    if a is None or s is None or s < 0.0:
        return 0
    q = 15.0 * min(max(a, 0.0), 1.0) * min(max(1.0 - s / 2.0, 0.0), 1.0)
    return int(round(q))


# TrafficParticipantType codes (vehicleSubClass allows unknown | passengerCar..tram | agricultural)
UNKNOWN, PASSENGER_CAR, BUS, LIGHT_TRUCK, HEAVY_TRUCK = 0, 5, 6, 7, 8
CONFIDENCE_UNAVAILABLE = 101


def classify(length_m) -> list[tuple[int, int]]:
    """(TrafficParticipantType, ConfidenceLevel %) pairs from the footprint's size class."""
    v = _fin(length_m)
    if v is None or v < 2.5:
        return [(UNKNOWN, CONFIDENCE_UNAVAILABLE)]
    if v <= 5.0:
        return [(PASSENGER_CAR, 70)]
    if v <= 6.5:
        return [(LIGHT_TRUCK, 60)]
    return [(HEAVY_TRUCK, 50), (BUS, 50)]


# ------------------------------------------------------------------ UPER bit writer


@dataclass(slots=True)
class ObjectFields:
    """One PerceivedObject, already quantised (integers in their ASN.1 ranges)."""

    object_id: int
    x: int
    y: int
    x_conf: int
    y_conf: int
    vx: int
    vy: int
    speed_conf: int
    angle: int
    angle_conf: int
    length: int
    width: int
    dim_conf: int
    age_ms: int | None
    quality: int
    sensor_id: int
    classes: list[tuple[int, int]]
    track_id: int = 0


_CAR, _VAN, _LONG = [(PASSENGER_CAR, 70)], [(LIGHT_TRUCK, 60)], [(HEAVY_TRUCK, 50), (BUS, 50)]


def quantise(o: TrackObject, sensor_id: int, dx_m: float = 0.0, dy_m: float = 0.0
             ) -> ObjectFields | None:
    """Track -> quantised CPM fields; None when its position is not finite.

    Fast path for ordinary tracks (every value inside its type's range, nothing to clamp); any
    other track goes through :func:`quantise_checked`, which handles NaN, inf, huge, negative and
    wrongly typed values. The tests check both paths give the same fields.
    """
    try:
        x, y, sg, age = o.x_m + dx_m, o.y_m + dy_m, o.pos_sigma_m, o.age_s
        sp, hd, ln, wd, tid = o.speed_mps, o.heading_deg, o.length_m, o.width_m, o.track_id
        if not (-1310.0 < x < 1310.0 and -1310.0 < y < 1310.0 and 0.0 <= sg < 20.0
                and 0.0 <= age < 1e6 and 0.0 <= sp < 150.0 and -1e4 < hd < 1e4
                and 2.5 <= ln < 25.0 and 0.0 < wd < 25.0 and type(tid) is int):
            raise ValueError
    except (AttributeError, TypeError, ValueError):
        return quantise_checked(o, sensor_id, dx_m, dy_m)
    conf = max(1, math.ceil(196.0 * sg - 1e-9))
    h = math.radians(hd)
    q = 15.0 * (age if age < 1.0 else 1.0) * (1.0 - sg / 2.0 if sg < 2.0 else 0.0)
    return ObjectFields(
        tid % 65536, int(round(x * 100.0)), int(round(y * 100.0)), conf, conf,
        int(round(sp * math.sin(h) * 100.0)), int(round(sp * math.cos(h) * 100.0)), 127,
        int(round(((90.0 - hd) % 360.0) * 10.0)) % 3600, 127,
        int(round(ln * 10.0)), max(1, int(round(wd * 10.0))), 32,
        2047 if age >= 2.0465 else int(round(age * 1000.0)), int(round(q)), sensor_id & 0xFF,
        _CAR if ln <= 5.0 else (_VAN if ln <= 6.5 else _LONG), tid)


def quantise_checked(o: TrackObject, sensor_id: int, dx_m: float = 0.0, dy_m: float = 0.0
                     ) -> ObjectFields | None:
    """:func:`quantise` for any track: every value checked, clamped or set to its CDD code."""
    x, y = _fin(getattr(o, "x_m", None)), _fin(getattr(o, "y_m", None))
    if x is None or y is None:
        return None
    x, y = x + dx_m, y + dy_m
    sigma = getattr(o, "pos_sigma_m", None)
    conf = q_coord_conf(sigma)
    speed, heading = _fin(getattr(o, "speed_mps", None)), _fin(getattr(o, "heading_deg", None))
    if speed is None or heading is None:
        vx = vy = None
    else:
        h = math.radians(heading)
        vx, vy = speed * math.sin(h), speed * math.cos(h)
    try:
        tid = int(getattr(o, "track_id", 0))
    except (TypeError, ValueError, OverflowError):
        tid = 0
    length = getattr(o, "length_m", None)
    return ObjectFields(
        object_id=tid % 65536, x=q_coordinate(x), y=q_coordinate(y), x_conf=conf, y_conf=conf,
        vx=q_velocity(vx), vy=q_velocity(vy), speed_conf=127,
        angle=q_cartesian_angle(None if heading is None else 90.0 - heading), angle_conf=127,
        length=q_dimension(length), width=q_dimension(getattr(o, "width_m", None)), dim_conf=32,
        age_ms=q_age_ms(getattr(o, "age_s", None)),
        quality=perception_quality(getattr(o, "age_s", None), sigma), sensor_id=sensor_id & 0xFF,
        classes=classify(length), track_id=tid)


def pack_object(f: ObjectFields) -> tuple[int, int]:
    """UPER bits of one PerceivedObject as (value, bit count)."""
    has_age = f.age_ms is not None
    # extension bit, then the 14 OPTIONAL-presence bits in declaration order: objectId, velocity,
    # acceleration, angles, zAngularVelocity, lowerTriangularCorrelationMatrices, dimZ, dimY,
    # dimX, objectAge, objectPerceptionQuality, sensorIdList, classification, mapPosition
    cls = f.classes[:8]
    pre = 0b0_1_1_0_1_0_0_0_1_1_0_1_1_0_0 | (has_age << 4) | (bool(cls) << 1)
    v, n = pre, 15
    v = (v << 16) | f.object_id
    v = (v << 12) | 2048  # measurementDeltaTime 0 (offset from -2048)
    # position: zCoordinate absent; x, y: value (18 bits, offset 131072), confidence (12 bits)
    v = (v << 1)
    v = (v << 18) | (f.x + 131072)
    v = (v << 12) | (f.x_conf - 1)
    v = (v << 18) | (f.y + 131072)
    v = (v << 12) | (f.y_conf - 1)
    n += 16 + 12 + 1 + 60
    # velocity CHOICE index 1 = cartesianVelocity; zVelocity absent; x, y: 15 + 7 bits
    v = (v << 2) | 0b10
    v = (v << 15) | (f.vx + 16383)
    v = (v << 7) | (f.speed_conf - 1)
    v = (v << 15) | (f.vy + 16383)
    v = (v << 7) | (f.speed_conf - 1)
    # angles: yAngle, xAngle absent; zAngle value 12 bits, confidence 7 bits
    v = (v << 2)
    v = (v << 12) | f.angle
    v = (v << 7) | (f.angle_conf - 1)
    # objectDimensionY (width), objectDimensionX (length): 8 + 5 bits each
    v = (v << 8) | (f.width - 1)
    v = (v << 5) | (f.dim_conf - 1)
    v = (v << 8) | (f.length - 1)
    v = (v << 5) | (f.dim_conf - 1)
    n += 2 + 44 + 2 + 19 + 26
    if has_age:
        v = (v << 11) | f.age_ms
        n += 11
    v = (v << 4) | f.quality
    # sensorIdList: extension bit, size-1 in 7 bits, one Identifier1B
    v = (v << 16) | f.sensor_id
    n += 4 + 16
    # classification: size-1 in 3 bits; each: ObjectClass CHOICE (ext bit + 2-bit index 0 =
    # vehicleSubClass, TrafficParticipantType constrained to 0..14 -> 4 bits), confidence 7 bits
    if cls:
        v = (v << 3) | (len(cls) - 1)
        n += 3
        for c, conf in cls:
            v = (v << 14) | (c << 7) | (conf - 1)
            n += 14
    return v, n


def pack_container(objs: Sequence[ObjectFields], total: int) -> bytes:
    """UPER of a PerceivedObjectContainer with ``objs`` (numberOfPerceivedObjects = total)."""
    objs = objs[:255]
    v = (min(max(total, 0), 255) << 9) | len(objs)  # ext bit 0, count 8 bits, SIZE ext bit 0
    n = 18
    for f in objs:
        bv, bn = pack_object(f)
        v = (v << bn) | bv
        n += bn
    pad = -n % 8
    return (v << pad).to_bytes((n + pad) // 8, "big")


def object_dict(f: ObjectFields) -> dict:
    """The same object as an asn1tools value (the reference encoder for tests)."""
    d = {
        "objectId": f.object_id, "measurementDeltaTime": 0,
        "position": {"xCoordinate": {"value": f.x, "confidence": f.x_conf},
                     "yCoordinate": {"value": f.y, "confidence": f.y_conf}},
        "velocity": ("cartesianVelocity", {
            "xVelocity": {"value": f.vx, "confidence": f.speed_conf},
            "yVelocity": {"value": f.vy, "confidence": f.speed_conf}}),
        "angles": {"zAngle": {"value": f.angle, "confidence": f.angle_conf}},
        "objectDimensionY": {"value": f.width, "confidence": f.dim_conf},
        "objectDimensionX": {"value": f.length, "confidence": f.dim_conf},
        "objectPerceptionQuality": f.quality,
        "sensorIdList": [f.sensor_id],
    }
    if f.classes:
        d["classification"] = [{"objectClass": ("vehicleSubClass", c), "confidence": k}
                               for c, k in f.classes[:8]]
    if f.age_ms is not None:
        d["objectAge"] = f.age_ms
    return d


def container_dict(objs: Sequence[ObjectFields], total: int) -> dict:
    return {"numberOfPerceivedObjects": min(max(total, 0), 255),
            "perceivedObjects": [object_dict(f) for f in objs[:255]]}


# ------------------------------------------------------------------ the encoder

ORIGINATING_RSU, SENSOR_INFORMATION, PERCEIVED_OBJECTS = 2, 3, 5
MONOVIDEO = 3  # SensorType: a single (fisheye) video camera
MAX_SEGMENTS = 8  # MessageSegmentationInfo counts 1..8


def _ref_lat(v) -> int:
    f = _fin(v)
    if f is None or not -90.0 <= f <= 90.0:
        return 900000001
    return int(round(f * 1e7))


def _ref_lon(v) -> int:
    f = _fin(v)
    if f is None or not -180.0 <= f <= 180.0:
        return 1800000001
    n = int(round(f * 1e7))
    return 1799999999 if n >= 1800000000 else (-1799999999 if n <= -1800000000 else n)


def _ref_alt(v) -> int:
    f = _fin(v)
    if f is None:
        return 800001
    return min(max(int(round(f * 100.0)), -100000), 800000)


def _semi_axis(conf_m) -> int:
    c = _fin(conf_m)
    if c is None or c <= 0.0:
        return 4095
    n = math.ceil(c * 100.0 - 1e-9)
    return 4094 if n >= 4094 else max(1, n)


def _enu_shift(lat0: float, lon0: float, lat_q: int, lon_q: int) -> tuple[float, float]:
    """ENU metres of the site origin seen from the quantised reference position (< 1 cm)."""
    if lat_q == 900000001 or lon_q == 1800000001:
        return 0.0, 0.0
    a, e2 = 6378137.0, 6.69437999014e-3
    phi = math.radians(lat0)
    w = math.sqrt(1.0 - e2 * math.sin(phi) ** 2)
    n_rad, m_rad = a / w, a * (1.0 - e2) / w ** 3
    return (math.radians(lon0 - lon_q * 1e-7) * n_rad * math.cos(phi),
            math.radians(lat0 - lat_q * 1e-7) * m_rad)


@dataclass
class CpmMessage:
    data: bytes  # UPER bytes of one CollectivePerceptionMessage
    objects: int  # perceived objects in it
    segment: int = 1  # thisMsgNo
    segments: int = 1  # totalMsgNo


@dataclass
class CpmEncoder:
    """Builds the CPMs of one station. Cheap per message; the spec is compiled once per process."""

    station_id: int
    latitude: float
    longitude: float
    altitude_m: float = 0.0
    reference_confidence_m: float | None = None  # 95 % semi-axis of the site origin; None = n/a
    region_radius_m: float = 60.0  # perception region: circle around the pole
    sensor_id: int = 1
    classification: bool = True  # False: leave it out (for consumers on stock asn1tools, see spec)
    max_message_bytes: int = 1100
    dropped: int = field(default=0, init=False)  # objects left out (non-finite or > 8 segments)

    def __post_init__(self) -> None:
        self._spec = spec()
        self._lat_q, self._lon_q = _ref_lat(self.latitude), _ref_lon(self.longitude)
        self._dx, self._dy = _enu_shift(float(self.latitude), float(self.longitude),
                                        self._lat_q, self._lon_q) \
            if _fin(self.latitude) is not None and _fin(self.longitude) is not None else (0.0, 0.0)
        semi = _semi_axis(self.reference_confidence_m)
        self._ref = {"latitude": self._lat_q, "longitude": self._lon_q,
                     "positionConfidenceEllipse": {"semiMajorConfidence": semi,
                                                   "semiMinorConfidence": semi,
                                                   "semiMajorOrientation": 0},
                     "altitude": {"altitudeValue": _ref_alt(self.altitude_m),
                                  "altitudeConfidence": "unavailable"}}
        self._station = int(self.station_id) % (1 << 32)
        radius = _fin(self.region_radius_m) or 0.0
        self._rsu = self._spec.encode("OriginatingRsuContainer", {})
        self._sic = self._spec.encode("SensorInformationContainer", [{
            "sensorId": self.sensor_id & 0xFF, "sensorType": MONOVIDEO,
            "perceptionRegionShape": ("circular", {
                "radius": min(max(int(round(radius * 10.0)), 0), 4095)}),
            "shadowingApplies": True}])

    def quantise(self, objects: Iterable[TrackObject]) -> list[ObjectFields]:
        out = []
        for o in objects:
            f = quantise(o, self.sensor_id, self._dx, self._dy)
            if f is None:
                self.dropped += 1
            else:
                if not self.classification:
                    f.classes = []
                out.append(f)
        return out

    def _message(self, ref_time: int, payload: list[tuple[int, bytes]],
                 seg: tuple[int, int] | None) -> bytes:
        mc = {"referenceTime": ref_time, "referencePosition": self._ref}
        if seg is not None:
            mc["segmentationInfo"] = {"totalMsgNo": seg[1], "thisMsgNo": seg[0]}
        return self._spec.encode("CollectivePerceptionMessage", {
            "header": {"protocolVersion": 2, "messageId": 14, "stationId": self._station},
            "payload": {"managementContainer": mc, "cpmContainers": [
                {"containerId": cid, "containerData": data} for cid, data in payload]}})

    def encode_reference(self, ref_time: int, fields: list[ObjectFields], total: int) -> bytes:
        """One unsegmented CPM without sensor information whose perceived object container is
        encoded by asn1tools instead of the bit packer: the reference the packer is measured and
        tested against (``rspu cpm-bench``)."""
        poc = self._spec.encode("PerceivedObjectContainer", container_dict(fields, total))
        return self._message(ref_time, [(ORIGINATING_RSU, self._rsu), (PERCEIVED_OBJECTS, poc)],
                             None)

    def encode(self, capture_ns: int, objects: Sequence[TrackObject], *,
               total_objects: int | None = None, sensor_info: bool = True) -> list[CpmMessage]:
        """One generation event: the CPM(s) carrying ``objects`` (segmented to fit the limit).

        ``total_objects`` = numberOfPerceivedObjects (all objects perceived now, default
        len(objects)). The sensor information container goes into the first segment. An event with
        no objects and no sensor information produces no message.
        """
        fields = self.quantise(objects)
        total = len(objects) if total_objects is None else int(total_objects)
        return self.encode_fields(capture_ns, fields, total, sensor_info)

    def encode_fields(self, capture_ns: int, fields: list[ObjectFields], total: int,
                      sensor_info: bool) -> list[CpmMessage]:
        ref = timestamp_its(capture_ns)
        if not fields:
            if not sensor_info:
                return []
            data = self._message(ref, [(ORIGINATING_RSU, self._rsu),
                                       (SENSOR_INFORMATION, self._sic)], None)
            return [CpmMessage(data, 0)]
        sizes = [pack_object(f)[1] for f in fields]
        # fixed part: header 7 B, management ~14 B (+1 with segmentation), containers ~4 B + SIC
        base = 30 + (len(self._sic) + 2 if sensor_info else 0)
        limit = max(int(self.max_message_bytes), 1)
        groups: list[list[int]] = []
        i = 0
        while i < len(fields):
            head = base if not groups else 30
            bits, j = 18, i
            while j < len(fields) and j - i < 255:
                if j > i and head + 3 + (bits + sizes[j] + 7) // 8 > limit:
                    break
                bits += sizes[j]
                j += 1
            groups.append(list(range(i, j)))
            i = j
        out = self._emit(ref, fields, groups, total, sensor_info, limit)
        return out

    def _emit(self, ref, fields, groups, total, sensor_info, limit) -> list[CpmMessage]:
        # exact check: a segment that came out over the limit gives its last object to the next
        k = 0
        while True:
            if len(groups) > MAX_SEGMENTS:
                for g in groups[MAX_SEGMENTS:]:
                    self.dropped += len(g)
                groups = groups[:MAX_SEGMENTS]
            msgs = []
            redo = False
            nseg = len(groups)
            for s, g in enumerate(groups):
                payload = [(ORIGINATING_RSU, self._rsu)]
                if s == 0 and sensor_info:
                    payload.append((SENSOR_INFORMATION, self._sic))
                payload.append((PERCEIVED_OBJECTS, pack_container([fields[i] for i in g], total)))
                data = self._message(ref, payload, (s + 1, nseg) if nseg > 1 else None)
                if len(data) > limit and len(g) > 1 and k < 64:
                    nxt = groups[s + 1] if s + 1 < nseg else None
                    if nxt is None:
                        groups.append([g[-1]])
                    else:
                        nxt.insert(0, g[-1])
                    g.pop()
                    redo = True
                    k += 1
                    break
                msgs.append(CpmMessage(data, len(g), s + 1, nseg))
            if not redo:
                return msgs
