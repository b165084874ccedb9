"""ArduPilot's flat ``Location`` arithmetic, for the simulator only.

Written from ArduPilot's definition (``libraries/AP_Common/Location.cpp``,
master of 2025-07): an EKF position is a north/east offset in metres from the
EKF origin, and a ``Location`` is (lat, lon) in integer 1e-7 degrees. The two
are related by a spherical scale, not by the WGS84 tangent plane:

* 1e-7 degree of latitude = ``LOCATION_SCALING_FACTOR`` = 0.011131884502145034 m;
* a longitude difference is scaled by ``cos(lat)`` (at least 0.01), with the
  latitude taken halfway between the two points (integer mean, as in C).

ArduCopter reads SET_POSITION_TARGET_LOCAL_NED as such an offset from the EKF
origin, and reports GLOBAL_POSITION_INT as the origin offset by its estimate.
The companion has its own model of this in :mod:`companion.frames`; this module
shares no code with it, so the simulator reads setpoints the autopilot's way
and a shared mistake cannot hide (tests check both against worked numbers).
"""

from __future__ import annotations

import math

LOCATION_SCALING_FACTOR = 0.011131884502145034  # m per 1e-7 degree of latitude (LATLON_TO_M)
LOCATION_SCALING_FACTOR_INV = 89.83204953368922  # 1e-7 degrees per m (LATLON_TO_M_INV)


def _trunc(x: float) -> int:
    """C's float → integer conversion: toward zero."""
    return int(math.trunc(x))


def _c_half(a: int, b: int) -> int:
    """``(a + b) / 2`` on C integers (division truncates toward zero)."""
    return _trunc((a + b) / 2)


def wrap_longitude(lon_e7: int) -> int:
    """Longitude in 1e-7 degrees wrapped into [-180°, 180°]."""
    if lon_e7 > 1_800_000_000:
        return lon_e7 - 3_600_000_000
    if lon_e7 < -1_800_000_000:
        return lon_e7 + 3_600_000_000
    return lon_e7


def diff_longitude(lon1_e7: int, lon2_e7: int) -> int:
    """``lon1 - lon2`` in 1e-7 degrees, across the antimeridian the short way."""
    if (lon1_e7 & 0x80000000) == (lon2_e7 & 0x80000000):  # same sign: no overflow possible
        return lon1_e7 - lon2_e7
    dlon = lon1_e7 - lon2_e7
    if dlon > 1_800_000_000:
        dlon -= 3_600_000_000
    elif dlon < -1_800_000_000:
        dlon += 3_600_000_000
    return dlon


def longitude_scale(lat_e7: int) -> float:
    return max(math.cos(lat_e7 * (1.0e-7 * math.pi / 180.0)), 0.01)


def limit_latitude(lat_e7: int) -> int:
    if lat_e7 > 900_000_000:
        return 1_800_000_000 - lat_e7
    if lat_e7 < -900_000_000:
        return -(1_800_000_000 + lat_e7)
    return lat_e7


def offset(loc_e7: tuple[int, int], north_m: float, east_m: float) -> tuple[int, int]:
    """``Location::offset_latlng``: (lat, lon) 1e-7 deg moved by (north, east) metres."""
    lat, lon = loc_e7
    dlat = _trunc(north_m * LOCATION_SCALING_FACTOR_INV)
    dlon = _trunc((east_m * LOCATION_SCALING_FACTOR_INV) / longitude_scale(lat + _trunc(dlat / 2)))
    return limit_latitude(lat + dlat), wrap_longitude(dlon + lon)


def distance_ne(loc1_e7: tuple[int, int], loc2_e7: tuple[int, int]) -> tuple[float, float]:
    """``loc1.get_distance_NE(loc2)``: (north, east) metres from loc1 to loc2."""
    (lat1, lon1), (lat2, lon2) = loc1_e7, loc2_e7
    return ((lat2 - lat1) * LOCATION_SCALING_FACTOR,
            diff_longitude(lon2, lon1) * LOCATION_SCALING_FACTOR * longitude_scale(_c_half(lat1, lat2)))
