"""Geodetic WGS84 ↔ local ENU metres, through pymap3d (no flat-earth shortcut)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """Origin of a local ENU frame: WGS84 latitude/longitude (deg), altitude (m, MSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def as_list(self) -> list[float]:
        return [self.lat_deg, self.lon_deg, self.alt_m]

    def to_enu(self, lat_deg, lon_deg, alt_m=None):
        """WGS84 → local (east, north, up) metres; arrays broadcast."""
        alt = self.alt_m if alt_m is None else alt_m
        e, n, u = pymap3d.geodetic2enu(
            np.asarray(lat_deg, float), np.asarray(lon_deg, float), np.asarray(alt, float),
            self.lat_deg, self.lon_deg, self.alt_m,
        )
        return np.asarray(e), np.asarray(n), np.asarray(u)

    def to_geodetic(self, east_m, north_m, up_m=0.0):
        """Local (east, north, up) metres → WGS84 (lat deg, lon deg, alt m MSL)."""
        lat, lon, alt = pymap3d.enu2geodetic(
            np.asarray(east_m, float), np.asarray(north_m, float), np.asarray(up_m, float),
            self.lat_deg, self.lon_deg, self.alt_m,
        )
        return np.asarray(lat), np.asarray(lon), np.asarray(alt)
