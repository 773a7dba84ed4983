"""``[localisation]``: blob -> footprint on the road."""

from __future__ import annotations

from typing import Annotated, Literal

from msgspec import Meta, field

from .base import NonNeg, Pos, Section, doc


class LocalisationConfig(Section):
    """Blob -> footprint on the road (rspu.vision.localise)."""

    method: Annotated[Literal["centroid", "chassis", "box3d"],
                      doc("centroid ray-cast, the thesis' chassis correction, or a 3-D box "
                          "fit")] = "box3d"
    h_min_m: Annotated[NonNeg, Meta(le=10.0),
                       doc("eq. 3.6 smallest predefined vehicle height (m)")] = 1.2
    h_max_m: Annotated[NonNeg, Meta(le=10.0),
                       doc("eq. 3.6 largest predefined vehicle height (m)")] = 1.8
    default_height_m: Annotated[Pos, Meta(le=10.0),
                                doc("height assumed for a vehicle of unknown size (m)")] = 1.5
    heights_m: Annotated[list[Annotated[Pos, Meta(le=10.0)]], Meta(min_length=1, max_length=8),
                         doc("box3d: heights tried per blob (car, van, truck/bus); the best "
                             "silhouette fit wins")] = field(
        default_factory=lambda: [1.5, 2.2, 3.1])
    split_queues: Annotated[bool, doc("cut footprints too long/wide for one vehicle into "
                                      "car-sized pieces")] = False
