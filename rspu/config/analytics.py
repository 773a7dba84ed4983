"""``[[zones]]``, ``[[approaches]]`` and ``[analytics]``: what a traffic engineer configures.

``[[approaches]]`` (``name``, ``entry``, ``exit`` polygons as lists of ``[east, north]`` metres
from the site origin) is a contract other tools write and read: a vehicle's movement is the
approach whose entry it was first seen in -> the approach whose exit it was last seen in. Zones
are presence detectors (a loop per lane for the signal controller), stop bars (where a lane's
queue is measured from) or count zones, given on the road plane in metres or in image pixels
(converted with the camera). Cross-key rules (names, the image and the disc, bins that divide
an hour) are in :mod:`rspu.config.checks`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from msgspec import Meta

from .base import NonNeg, Point2, Section, doc

ZONE_KINDS = ("presence", "stopbar", "count")

Polygon = list[Point2]
Name = Annotated[str, Meta(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")]


class ZoneConfig(Section):
    """One zone: a presence detector, a stop bar (a lane's queue is measured back from it) or
    a count zone."""

    name: Annotated[Name, doc("unique name (letters, digits, _ . -): the zone's label in "
                              "messages and metrics")]
    kind: Annotated[Literal["presence", "stopbar", "count"],
                    doc("presence (a detector call), stopbar (a presence call and the line a "
                        "lane's queue is measured from) or count")] = "presence"
    polygon: Annotated[Polygon, doc("road-plane polygon [[east, north], ...] in m from the site "
                                    "origin (or give polygon_px)")] = []
    polygon_px: Annotated[Polygon, doc("image polygon [[u, v], ...] in px, converted to the road "
                                       "plane with the camera (instead of polygon)")] = []
    approach: Annotated[str, doc("the approach it belongs to (its name; \"\" = none)")] = ""
    lane: Annotated[Annotated[int, Meta(ge=0, le=16)],
                    doc("lane number on the approach, 1 = next to the median (0 = unknown)")] = 0


class ApproachConfig(Section):
    """One leg of the intersection: where vehicles enter from it and where they leave by it."""

    name: Annotated[Name, doc("unique name (e.g. N, S, E, W or a street name)")]
    entry: Annotated[Polygon, doc("polygon [[east, north], ...] in m where vehicles of this "
                                  "approach drive towards the intersection (the movement's "
                                  "from: the entry a track was first seen in)")] = []
    exit: Annotated[Polygon, doc("polygon [[east, north], ...] in m where vehicles leave by "
                                 "this approach (the movement's to: the exit a track was last "
                                 "seen in)")] = []
    bearing_deg: Annotated[float, Meta(ge=-1.0, lt=360.0),
                           doc("direction of travel into the intersection, clockwise from "
                               "north (-1: along the entry polygon's long axis, towards the centre "
                               "of all entries and exits)")] = -1.0


class AnalyticsConfig(Section):
    """Presence calls, queues and turning-movement counts (rspu.analytics)."""

    bin_s: Annotated[Annotated[int, Meta(ge=1, le=3600)],
                     doc("turning-movement count interval (s); must divide an hour (900 = "
                         "15 min)")] = 900
    on_delay_s: Annotated[NonNeg, Meta(le=60.0),
                          doc("a zone must be occupied this long before it calls (loop card "
                              "delay)")] = 0.0
    off_delay_s: Annotated[NonNeg, Meta(le=60.0),
                           doc("a call is held this long after the zone frees (extension)")] = 0.0
    max_presence_s: Annotated[NonNeg, Meta(le=86400.0),
                              doc("a call longer than this is a fault: the zone goes to "
                                  "failsafe (the call stays on, flagged) until it frees; 0 = "
                                  "off")] = 300.0
    failsafe_after_s: Annotated[NonNeg, Meta(le=3600.0),
                                doc("no track batch this long (camera or pipeline down): every "
                                    "zone goes to failsafe and calls; 0 = off")] = 2.0
    test_call_s: Annotated[Annotated[float, Meta(gt=0.0, le=600.0)],
                           doc("how long an operator's test call holds a zone on (s)")] = 5.0
    min_overlap_m2: Annotated[NonNeg, Meta(le=20.0),
                              doc("a footprint occupies a zone when their overlap is at least "
                                  "this area (m2)")] = 0.1
    queue_speed_mps: Annotated[NonNeg, Meta(le=20.0),
                               doc("a vehicle at most this fast can be queued (m/s)")] = 2.0
    queue_gap_m: Annotated[NonNeg, Meta(le=50.0),
                           doc("largest bumper gap inside a queue, and from the stop bar to "
                               "its first vehicle (m)")] = 8.0
    queue_max_m: Annotated[Annotated[float, Meta(gt=0.0, le=1000.0)],
                           doc("how far back from the stop bar a queue is followed (m)")] = 120.0
    queue_hold_s: Annotated[NonNeg, Meta(le=600.0),
                            doc("a vehicle whose track was lost while stopped keeps its place in "
                                "the queue this long, until a track is seen on its spot (s; 0 = "
                                "off)")] = 30.0
    track_end_s: Annotated[Annotated[float, Meta(gt=0.0, le=600.0)],
                           doc("a track not seen for this long is finished and counted (s)")] = 3.0
    stitch_s: Annotated[NonNeg, Meta(le=60.0),
                        doc("a track broken in two keeps one movement: a track that ended "
                            "without an exit (seen in an entry) is joined to one that began "
                            "outside every entry at most this long after it ended and reached an "
                            "exit, if the gap fits the two speeds (one to one, Hungarian; s; 0 = "
                            "off)")] = 4.0
    stitch_m: Annotated[NonNeg, Meta(le=50.0),
                        doc("how far the tail's first position may be from where the mean of the "
                            "two speeds puts it (m; + 1 m per second of the gap)")] = 5.0
    extrapolate_s: Annotated[NonNeg, Meta(le=10.0),
                             doc("a track first seen just past an entry (or last seen just short "
                                 "of an exit), moving along that approach, counts from (to) it if "
                                 "its velocity puts it there within this time (s; 0 = off)")
                             ] = 1.0
    min_track_points: Annotated[Annotated[int, Meta(ge=1, le=10000)],
                                doc("a track seen in fewer batches is not counted (a flicker)")
                                ] = 3
