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
