"""An independent check of flown tracks: zones read straight from the config file.

The TOML is parsed here with ``tomllib`` and shapely, positions are converted
with pymap3d: nothing of ``cpgplan`` or ``companion`` is used, so a mistake
they share (in parsing, margins, frames) cannot hide from the check.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pymap3d
import shapely
from shapely.geometry import Point, Polygon

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@dataclass(frozen=True)
class Zones:
    lat0: float
    lon0: float
    alt0: float
    zones: object  # shapely geometry, the zones without their margin (local ENU m)
    domain: Polygon
    margin_m: float

    def enu(self, lat_deg, lon_deg, alt_m=None) -> np.ndarray:
        """(n, 2) east, north metres about the config's origin (WGS84 tangent plane)."""
        alt = self.alt0 if alt_m is None else alt_m
        e, n, _ = pymap3d.geodetic2enu(np.asarray(lat_deg), np.asarray(lon_deg), np.broadcast_to(alt, np.shape(lat_deg)),
                                       self.lat0, self.lon0, self.alt0)
        return np.stack([np.atleast_1d(e), np.atleast_1d(n)], axis=-1)

    def geodetic(self, east_m: float, north_m: float, up_m: float = 0.0) -> tuple[float, float, float]:
        lat, lon, alt = pymap3d.enu2geodetic(east_m, north_m, up_m, self.lat0, self.lon0, self.alt0)
        return float(lat), float(lon), float(alt)

    def inside(self, xy: np.ndarray) -> np.ndarray:
        """Per point: inside a zone or outside the domain."""
        pts = shapely.points(xy)
        return shapely.intersects(self.zones, pts) | ~shapely.contains(self.domain, pts)

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Per point: distance (m) to the nearest zone (0 inside one)."""
        return shapely.distance(self.zones, shapely.points(xy))


def read_zones(path: Path) -> Zones:
    cfg = tomllib.loads(Path(path).read_text())
    o, a = cfg["origin"], cfg["airspace"]
    shapes = [Polygon(p["exterior"], p.get("holes", [])) for p in a.get("polygon", [])]
    shapes += [Point(*c["center"]).buffer(c["radius_m"], 512) for c in a.get("circle", [])]
    return Zones(float(o["lat_deg"]), float(o["lon_deg"]), float(o.get("alt_m", 0.0)), shapely.union_all(shapes),
                 Polygon(a["domain"]), float(a.get("margin_m", 0.0)))
