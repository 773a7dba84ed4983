"""A ``rspu.tracks/1`` batch as ``autoware_perception_msgs/msg/TrackedObjects``, field by field.

Every object of the batch is sent, exactly as the tracks topic sends it (same filter, same
vehicles, same order); nothing is smoothed, dropped or added here.

- ``header.stamp`` = the frame's capture time (``capture_ns``); ``header.frame_id`` = ``[ros2]
  frame_id`` ("map"): x east, y north of the ``[site]`` origin in metres, z up (ENU).
- ``object_id`` = UUID version 5 (SHA-1, RFC 4122) in the namespace :data:`UUID_NAMESPACE` of the
  name ``"<site id>/<track id>/<start ms>"``, where start ms = the track's first detection as UTC
  milliseconds (``capture_ns - age_s``, taken the first time this publisher sees the track and
  kept for its life). Stable for the life of a track; the site makes it unique across units, the
  start time across restarts (track ids start again at 1). A track id that comes back younger
  than it was (the worker restarted and reuses ids) is a new vehicle and gets a new UUID.
- ``existence_probability`` = the track's ``confidence`` (detected frames / (frames since the
  first detection + 1)).
- ``classification`` from the footprint's size class, as in the CPM (``rspu.v2x.cpm.classify``):
  <= 5.0 m CAR 0.7, <= 6.5 m TRUCK 0.6 (vans, light trucks), longer TRUCK 0.5 + BUS 0.5; shorter
  than 2.5 m or unknown: UNKNOWN 1.0.
- ``pose``: position (x_m, y_m, height / 2: the box centre, the road being the z = 0 plane);
  orientation = the heading as a yaw about z, counter-clockwise from east (yaw = 90 deg -
  heading_deg), identity when the heading is unavailable. Covariance (row-major 6x6, x y z roll
  pitch yaw): x, y = pos_sigma_m^2; z = (0.25 m)^2 (height from the size class); roll, pitch =
  (0.05 rad)^2 (vehicles on a flat road); yaw = (vel_sigma / speed)^2 for a heading from the
  velocity, (10 deg)^2 for a footprint axis, pi^2 when unavailable.
- ``orientation_availability``: heading_from "velocity" -> AVAILABLE, "footprint" (a vehicle that
  never moved: its long axis, front and back unknown) -> SIGN_UNKNOWN, "none" -> UNAVAILABLE.
- ``twist`` in the object's own frame, as Autoware's trackers publish it: linear.x = speed along
  the heading, everything else 0 (no lateral speed or yaw rate is estimated). Covariance: linear
  x, y = vel_sigma_mps^2, the rest (0.1)^2 as Autoware's trackers do for unestimated terms.
- ``acceleration``: not estimated; zeros with zero covariance.
- ``is_stationary`` = ``stopped``.
- ``shape``: BOUNDING_BOX, dimensions x = length, y = width, z = the typical height of the size
  class (``rspu.vision.localise.height_for_length``); no footprint polygon.
"""

from __future__ import annotations

import math
import uuid
from ..config import LocalisationConfig
from ..messages import TrackBatch, TrackObject
from ..v2x import cpm as etsi
from ..vision.localise import height_for_length
from . import cdr

# the rspu namespace for object UUIDs: uuid5(NAMESPACE_URL, "urn:rspu:object") (fixed forever)
UUID_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "urn:rspu:object")
AGE_SLACK_S = 0.05  # age_s is rounded to 10 ms: a living track never gets younger than that
FORGET_AFTER_S = 60.0  # a track id unseen this long is forgotten (tracks are lost after <= 10 s)

_ETSI_TO_AUTOWARE = {etsi.PASSENGER_CAR: cdr.CAR, etsi.LIGHT_TRUCK: cdr.TRUCK,
                     etsi.HEAVY_TRUCK: cdr.TRUCK, etsi.BUS: cdr.BUS}
Z_SIGMA_M = 0.25
TILT_SIGMA_RAD = 0.05
FOOTPRINT_YAW_SIGMA_RAD = math.radians(10.0)
UNESTIMATED_TWIST_VAR = 0.1 ** 2
UNKNOWN_VEL_VAR = 1e4  # a batch from a producer without vel_sigma_mps
UNKNOWN_CONFIDENCE = 0.5  # ... or without confidence
_PI2 = math.pi ** 2
_Z_VAR, _TILT_VAR, _U = Z_SIGMA_M ** 2, TILT_SIGMA_RAD ** 2, UNESTIMATED_TWIST_VAR


def object_uuid(site: str, track_id: int, start_ms: int) -> uuid.UUID:
    return uuid.uuid5(UUID_NAMESPACE, f"{site}/{track_id}/{start_ms}")


def _autoware(etsi_classes: tuple[tuple[int, int], ...]) -> list[tuple[int, float]]:
    out = []
    for code, conf in etsi_classes:
        label = _ETSI_TO_AUTOWARE.get(code, cdr.UNKNOWN)
        out.append((label, 1.0 if label == cdr.UNKNOWN else conf / 100.0))
    return out


_CLASSES: dict[tuple, list[tuple[int, float]]] = {}


def classify(length_m: float) -> list[tuple[int, float]]:
    """Autoware (label, probability) pairs of the footprint's size class (shared, do not modify)."""
    key = tuple(etsi.classify(length_m))
    got = _CLASSES.get(key)
    if got is None:
        got = _CLASSES[key] = _autoware(key)
    return got


class ObjectIds:
    """Track id -> UUID for one site, kept while the track lives (see the module docstring)."""

    def __init__(self, site: str) -> None:
        self.site = site
        self._ids: dict[int, tuple[bytes, float, int]] = {}  # id -> (uuid, age_s, seen ns)

    def get(self, o: TrackObject, capture_ns: int) -> bytes:
        """The 16 bytes of the object's UUID."""
        tid, age = int(o.track_id), float(o.age_s)
        known = self._ids.get(tid)
        if known is None or age < known[1] - AGE_SLACK_S:  # new, or a younger track, same id
            start_ms = round((capture_ns - age * 1e9) / 1e6)
            u = object_uuid(self.site, tid, start_ms).bytes
        else:
            u = known[0]
        self._ids[tid] = (u, age, capture_ns)
        return u

    def forget_old(self, now_ns: int) -> None:
        limit = now_ns - FORGET_AFTER_S * 1e9
        for tid in [t for t, v in self._ids.items() if v[2] < limit]:
            del self._ids[tid]

    def __len__(self) -> int:
        return len(self._ids)


class TrackedObjectsMapper:
    """Batches -> TrackedObjects for one site (holds the UUID memory)."""

    def __init__(self, site: str, frame_id: str = "map",
                 localisation: LocalisationConfig | None = None) -> None:
        self.frame_id = frame_id
        self.ids = ObjectIds(site)
        self._loc = localisation or LocalisationConfig()
        self._n = 0

    def objects(self, batch: TrackBatch) -> list[cdr.CompactObject]:
        out = [self.object(o, batch.capture_ns) for o in batch.objects]
        self._n += 1
        if self._n % 100 == 0:
            self.ids.forget_old(batch.capture_ns)
        return out

    def encode(self, batch: TrackBatch) -> bytes:
        """The CDR payload of the batch (what goes on the wire)."""
        return cdr.encode_compact(batch.capture_ns, self.frame_id, self.objects(batch))

    def message(self, batch: TrackBatch) -> cdr.TrackedObjectsMsg:
        """The same message as a plain structure (tests, printing)."""
        return cdr.TrackedObjectsMsg(stamp_ns=batch.capture_ns, frame_id=self.frame_id,
                                     objects=[c.expand() for c in self.objects(batch)])

    def object(self, o: TrackObject, capture_ns: int) -> cdr.CompactObject:
        length = o.length_m
        height = height_for_length(length, self._loc)
        speed = o.speed_mps
        vsig = o.vel_sigma_mps
        vs2 = vsig * vsig if vsig is not None else UNKNOWN_VEL_VAR
        src = o.heading_from
        if src == "velocity":
            avail = cdr.AVAILABLE
            yaw = math.radians(90.0 - o.heading_deg)
            quat = (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))
            yaw_var = min(vs2 / (speed * speed), _PI2) if speed > 0.0 else _PI2
        elif src == "footprint":
            avail = cdr.SIGN_UNKNOWN
            yaw = math.radians(90.0 - o.heading_deg)
            quat = (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))
            yaw_var = FOOTPRINT_YAW_SIGMA_RAD ** 2
        else:
            avail, quat, yaw_var = cdr.UNAVAILABLE, (0.0, 0.0, 0.0, 1.0), _PI2
        ps2 = o.pos_sigma_m * o.pos_sigma_m
        return cdr.CompactObject(
            self.ids.get(o, capture_ns),
            o.confidence if o.confidence is not None else UNKNOWN_CONFIDENCE,
            classify(length),
            (o.x_m, o.y_m, 0.5 * height),
            quat,
            (ps2, ps2, _Z_VAR, _TILT_VAR, _TILT_VAR, yaw_var),
            speed,
            (vs2, vs2, _U, _U, _U, _U),
            avail,
            o.stopped,
            cdr.BOUNDING_BOX,
            (length, o.width_m, height),
        )
