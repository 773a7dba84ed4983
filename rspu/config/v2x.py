"""``[v2x]``: ETSI Collective Perception Messages."""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta

from .base import NonNeg, Pos, Section, doc


class V2xConfig(Section):
    """ETSI Collective Perception Messages (TS 103 324 V2.1.1, UPER) on rspu/<id>/cpm (rspu.v2x)."""

    cpm: Annotated[bool, doc("publish CPMs beside the tracks (key rspu/<site.id>/cpm)")] = False
    station_id: Annotated[int, Meta(ge=0, le=4294967295),
                          doc("ITS station id of this roadside unit (CPM header stationId)")] = 0
    max_message_bytes: Annotated[int, Meta(ge=64, le=65535),
                                 doc("larger CPMs are segmented (at most 8 segments)")] = 1100
    region_radius_m: Annotated[Pos, Meta(le=409.5),
                               doc("perception region announced in the sensor information: a "
                                   "circle of this radius around the pole (m)")] = 60.0
    reference_confidence_m: Annotated[NonNeg, Meta(le=1000.0),
                                      doc("95 % horizontal accuracy of the site origin "
                                          "(m); 0 = unknown (sent as unavailable)")] = 0.0
    classification: Annotated[bool, doc("send each object's vehicle class (from its length); "
                                        "false for receivers on asn1tools <= 0.169, which "
                                        "misdecodes it")] = True
