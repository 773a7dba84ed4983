"""The wire schema ``rspu.tracks/1``: one batch per processed frame.

The same Struct is written as JSON lines by ``rspu replay`` and as msgpack on Zenoh by ``rspu
run``, so a consumer decodes either into identical fields. SI units, UTC nanoseconds, WGS84.
Add fields only at the end with defaults; anything else is a new schema version.
"""

from __future__ import annotations

import msgspec
from msgspec import Struct

SCHEMA = "rspu.tracks/1"


class TrackObject(Struct, kw_only=True):
    track_id: int  # stable while the vehicle is tracked (0..2^31)
    lat: float  # WGS84 degrees of the footprint centre
    lon: float
    x_m: float  # local ENU east / north of the site origin (road under the camera)
    y_m: float
    speed_mps: float
    heading_deg: float  # clockwise from true north, [0, 360)
    length_m: float
    width_m: float
    stopped: bool
    age_s: float  # time since the track was first seen
    pos_sigma_m: float  # 1-sigma horizontal position uncertainty
    bbox_px: list[int]  # [x, y, w, h] in the image
    # detected frames / (frames since the first detection + 1): a new track is never certain
    confidence: float | None = None
    vel_sigma_mps: float | None = None  # 1-sigma velocity uncertainty per axis
    # where heading_deg comes from: "velocity" (direction of travel), "footprint" (the long axis
    # of a vehicle that never moved: front and back unknown), "none" (no heading yet)
    heading_from: str = "none"


class TrackBatch(Struct, kw_only=True):
    schema: str = SCHEMA
    site: str
    seq: int  # 0-based index of the frame in the stream
    capture_ns: int  # UTC ns when the frame arrived (files: when it was read)
    publish_ns: int  # UTC ns when the batch was handed to the publisher / writer
    objects: list[TrackObject]


_json_enc = msgspec.json.Encoder()
_mp_enc = msgspec.msgpack.Encoder()
_json_dec = msgspec.json.Decoder(TrackBatch)
_mp_dec = msgspec.msgpack.Decoder(TrackBatch)


def to_json(b: TrackBatch) -> bytes:
    return _json_enc.encode(b)


def to_msgpack(b: TrackBatch) -> bytes:
    return _mp_enc.encode(b)


def from_json(data: bytes | str) -> TrackBatch:
    return _json_dec.decode(data)


def from_msgpack(data: bytes) -> TrackBatch:
    return _mp_dec.decode(data)


# ------------------------------------------------------------------ analytics (rspu.analytics)
# Separate schemas on their own keys; the same rules (add fields only at the end with defaults).
ZONES_SCHEMA = "rspu.zones/1"
QUEUES_SCHEMA = "rspu.queues/1"
COUNTS_SCHEMA = "rspu.counts/1"


class ZoneState(Struct, kw_only=True):
    """One presence zone's call changed (``rspu/<site>/zones``, put at once): like a loop
    detector card's output. ``state``: free | occupied | failsafe | test; every state but free
    is a call."""

    schema: str = ZONES_SCHEMA
    site: str
    zone: str
    state: str
    call: bool
    since_ns: int  # UTC ns the state began
    vehicle_ids: list[int]  # the tracks on the zone now
    reason: str = ""  # failsafe: max_presence | no_data; test: operator
    approach: str = ""
    lane: int = 0


class LaneQueueMsg(Struct, kw_only=True):
    approach: str
    lane: int
    zone: str
    vehicles: int
    length_m: float


class QueueReport(Struct, kw_only=True):
    """Every lane's queue back from its stop bar (``rspu/<site>/queues``, once a second)."""

    schema: str = QUEUES_SCHEMA
    site: str
    t_ns: int  # UTC ns of the batch they were measured on
    lanes: list[LaneQueueMsg]


class CountBinMsg(Struct, kw_only=True):
    """A closed turning-movement count bin (``rspu/<site>/counts``, at each bin end):
    movements "<from>-><to>" -> class -> vehicles."""

    schema: str = COUNTS_SCHEMA
    site: str
    start_ns: int
    end_ns: int
    movements: dict[str, dict[str, int]]
    turns: dict[str, str]  # movement -> left | through | right | uturn
    incomplete: int = 0


def analytics_to_msgpack(m: ZoneState | QueueReport | CountBinMsg) -> bytes:
    return _mp_enc.encode(m)


def zone_from_msgpack(data: bytes) -> ZoneState:
    return msgspec.msgpack.decode(data, type=ZoneState)


def queues_from_msgpack(data: bytes) -> QueueReport:
    return msgspec.msgpack.decode(data, type=QueueReport)


def counts_from_msgpack(data: bytes) -> CountBinMsg:
    return msgspec.msgpack.decode(data, type=CountBinMsg)
