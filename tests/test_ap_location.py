"""ArduPilot's Location arithmetic (companion.ap_location, the simulator's) against worked numbers,
and against the companion's own model of it (companion.frames, ned_model="ardupilot")."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import ap_location as AL
from companion import frames as F
from cpgplan.geodesy import GeoOrigin

CMAC = (-353632610, 1491652300)  # ArduPilot's default SITL home, 1e-7 degrees


def test_offset_by_hand_at_cmac():
    # 1000 m north: trunc(1000 * 89.83204953368922) = 89832 (1e-7 deg)
    # mid latitude for the longitude scale: -353632610 + trunc(89832 / 2) = -353587694
    # cos(-35.3587694 deg) = 0.8155444410; 2000 m east: trunc(2000 * 89.83204953368922 / 0.8155444410) = 220299
    assert AL.offset(CMAC, 1000.0, 2000.0) == (-353632610 + 89832, 1491652300 + 220299)
    # back: north (89832 * 0.011131884502145034) = 999.99945 m, east 220299 * 0.0111318845 * 0.8155444410 = 1999.99472 m
    n, e = AL.distance_ne(CMAC, (-353542778, 1491872599))
    assert n == pytest.approx(999.9994486, abs=1e-6) and e == pytest.approx(1999.9947206, abs=1e-6)


def test_offset_truncates_toward_zero_like_c():
    # -1 m north: -89.83 → -89 (toward zero, not floor's -90)
    assert AL.offset((0, 0), -1.0, 0.0) == (-89, 0)
    assert AL.offset((0, 0), 1.0, 0.0) == (89, 0)


def test_longitudes_wrap_across_the_antimeridian():
    lat, lon = AL.offset((0, 1_799_999_000), 0.0, 1000.0)  # 1 km east of 179.9999 E
    assert lon < -1_799_000_000
    n, e = AL.distance_ne((0, 1_799_999_000), (lat, lon))
    assert e == pytest.approx(1000.0, abs=0.02)


@settings(max_examples=200, deadline=None)
@given(lat=st.floats(-70, 70), lon=st.floats(-179, 179), north=st.floats(-5000, 5000), east=st.floats(-5000, 5000))
def test_the_companions_model_of_ardupilot_agrees_with_the_simulators(lat, lon, north, east):
    """Two implementations written apart: the companion's (float degrees) and the simulator's
    (ArduPilot's integer arithmetic). They agree within the 1e-7 degree quantisation (~1.1 cm)."""
    origin_e7 = (round(lat * 1e7), round(lon * 1e7))
    origin = GeoOrigin(origin_e7[0] * 1e-7, origin_e7[1] * 1e-7, 0.0)
    lat_c, lon_c, _ = F.ekf_ned_to_geodetic(north, east, 0.0, origin, "ardupilot")
    lat_s, lon_s = AL.offset(origin_e7, north, east)
    assert abs(float(lat_c) * 1e7 - lat_s) <= 1.0
    scale = math.cos(math.radians(lat))
    assert abs((float(lon_c) * 1e7 - lon_s) * scale) <= 1.0
