"""``[site]``: where the camera is (part of the operator's contract: names and meaning are fixed)."""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta

from .base import Lat, Lon, Section, doc

# a site id is one Zenoh key chunk: no "/", and none of Zenoh's wildcards and specials (* $ ? #)
SITE_ID_PATTERN = r"^[A-Za-z0-9_\-]+$"
SITE_ID_MAX = 64


class SiteConfig(Section):
    """Where the camera is: the local ENU origin on the road surface under it."""

    id: Annotated[str, Meta(pattern=SITE_ID_PATTERN, min_length=1, max_length=SITE_ID_MAX),
                  doc("site name, used in topic names rspu/<id>/tracks, /status, /alive")] = "demo"
    latitude: Annotated[Lat, doc("WGS84 latitude of the local origin (deg)")] = 33.97562
    longitude: Annotated[Lon, doc("WGS84 longitude of the local origin (deg)")] = -117.32797
    altitude_m: Annotated[float, Meta(ge=-500.0, le=9000.0),
                          doc("ellipsoidal height of the local origin (m)")] = 300.0
