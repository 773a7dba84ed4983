"""Local ENU metres <-> WGS84 latitude/longitude through a PROJ geodetic pipeline.

The thesis used haversine on a sphere (eq. 3.7); here the origin's topocentric frame on the WGS84
ellipsoid is exact: ENU -> ECEF (inverse topocentric) -> geodetic (inverse cart).
"""

from __future__ import annotations

import numpy as np
from pyproj import Transformer


class LocalFrame:
    """ENU frame whose origin is (lat0, lon0, h0): the road surface under the camera."""

    def __init__(self, lat0: float, lon0: float, h0: float) -> None:
        self.lat0, self.lon0, self.h0 = float(lat0), float(lon0), float(h0)
        self._t = Transformer.from_pipeline(
            "+proj=pipeline "
            f"+step +inv +proj=topocentric +lat_0={self.lat0!r} +lon_0={self.lon0!r} "
            f"+h_0={self.h0!r} +ellps=WGS84 "
            "+step +inv +proj=cart +ellps=WGS84"
        )

    @classmethod
    def from_site(cls, site) -> "LocalFrame":
        return cls(site.latitude, site.longitude, site.altitude_m)

    def to_wgs84(self, e, n, u=0.0):
        """ENU metres -> (lat, lon, h). Scalars or arrays."""
        lon, lat, h = self._t.transform(e, n, u)
        return lat, lon, h

    def to_enu(self, lat, lon, h=None):
        """(lat, lon[, h]) -> ENU metres (e, n, u). Missing h = origin height."""
        if h is None:
            h = np.full_like(np.asarray(lat, dtype=float), self.h0)
            if np.ndim(lat) == 0:
                h = float(self.h0)
        return self._t.transform(lon, lat, h, direction="INVERSE")
