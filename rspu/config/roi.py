"""``[roi]``: where vehicles can be (part of the operator's contract)."""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta

from .base import Point2, Pos, Section, doc


class RoiConfig(Section):
    """Where vehicles can be. Empty = the whole image inside the fisheye circle."""

    polygons_px: Annotated[list[list[Point2]], doc("image polygons [[[u, v], ...], ...] (px)")] = []
    polygons_enu: Annotated[list[list[Point2]],
                            doc("road-plane polygons [[[x, y], ...], ...] (ENU m)")] = []
    png: Annotated[str, doc("0/255 mask image, camera size; combined (AND) with the polygons")] = ""
    max_range_m: Annotated[Pos, Meta(le=1000.0),
                           doc("ground distance from the pole beyond which nothing is "
                               "detected (m)")] = 80.0
