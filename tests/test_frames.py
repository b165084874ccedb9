"""companion.frames: telemetry → graph ENU, direction choice, setpoints about another EKF origin."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import frames as F
from companion import link as L
from companion import messages as M
from companion.errors import FrameError
from cpgplan.geodesy import GeoOrigin
from scenarios import SHARED_DATA

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
EKF = GeoOrigin(47.412, 8.521, 470.0)  # ~2.3 km away, 18 m lower: not the graph origin


def gpi(lat_deg, lon_deg, alt_m, vn=0.0, ve=0.0, vd=0.0, hdg=M.UINT16_MAX, t=1000):
    return M.GlobalPositionInt(t, round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000), 0,
                               round(vn * 100), round(ve * 100), round(vd * 100), hdg)


def test_global_position_to_enu_matches_hand_computed_pymap3d():
    lat, lon, alt = 47.4012345, 8.5512345, 530.25
    msg = gpi(lat, lon, alt, vn=12.0)
    pose = F.measured_pose(msg, ORIGIN)
    e, n, u = pymap3d.geodetic2enu(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1e3,
                                   ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    assert (pose.east_m, pose.north_m, pose.up_m) == pytest.approx((e, n, u), abs=1e-6)
    assert 400 < pose.east_m < 450 and 380 < pose.north_m < 400  # sanity on the magnitude


@pytest.mark.parametrize("lat0, metres", [(0.0, 110.574), (47.397742, 111.17), (60.0, 111.412)])
def test_a_thousandth_degree_north_is_about_111_m(lat0, metres):
    o = GeoOrigin(lat0, 8.0, 0.0)
    e, n, u = F.global_position_to_enu(round((lat0 + 0.001) * 1e7), 80000000, 0, o)
    assert float(n) == pytest.approx(metres, abs=0.02)
    assert abs(float(e)) < 1e-6 and -0.01 < float(u) < 0.0  # the tangent plane drops away below


def test_velocity_is_converted_from_ned_cm_s_to_enu_m_s():
    pose = F.measured_pose(gpi(ORIGIN.lat_deg, ORIGIN.lon_deg, 500, vn=3.0, ve=-4.0, vd=1.0), ORIGIN)
    assert (pose.v_east_mps, pose.v_north_mps, pose.v_up_mps) == pytest.approx((-4.0, 3.0, -1.0), abs=1e-9)
    assert pose.ground_speed_mps == pytest.approx(5.0)


def test_crosswind_direction_is_the_course_not_the_heading():
    # A plane crabbing into a west wind: nose 346° (yaw), track due north at 20 m/s.
    msg = gpi(47.40, 8.55, 600, vn=20.0, ve=0.0, hdg=34600)
    pose = F.measured_pose(msg, ORIGIN)
    assert pose.direction_source == "course"
    assert pose.psi == pytest.approx(math.pi / 2, abs=1e-3)
    assert F.hdg_cdeg_to_psi(34600) == pytest.approx(math.pi / 2 + math.radians(14), abs=1e-9)


def test_slow_vehicle_uses_hdg_then_attitude_then_refuses():
    slow = gpi(47.40, 8.55, 600, vn=0.5, ve=0.5, hdg=9000)
    assert F.measured_pose(slow, ORIGIN).direction_source == "hdg"
    assert F.measured_pose(slow, ORIGIN).psi == pytest.approx(0.0, abs=1e-9)  # hdg 90° = east
    no_hdg = gpi(47.40, 8.55, 600, vn=0.5, hdg=M.UINT16_MAX)
    att = M.Attitude(1100, 0.0, 0.0, -math.pi / 2)  # nose west
    pose = F.measured_pose(no_hdg, ORIGIN, attitude=att)
    assert pose.direction_source == "attitude" and pose.psi == pytest.approx(math.pi)
    with pytest.raises(FrameError, match="ATTITUDE"):
        F.measured_pose(no_hdg, ORIGIN, attitude=M.Attitude(5000, 0, 0, 0))  # 4 s stale
    with pytest.raises(FrameError, match="fly faster"):
        F.measured_pose(no_hdg, ORIGIN)


def test_no_position_fix_is_refused_not_placed_at_null_island():
    path = SHARED_DATA / "tlog" / "real_ardusub_no_gps_corrupt_packets.tlog"
    if not path.exists():
        pytest.skip(f"real-world data file {path} is not present (CPG_SHARED_DATA, tests/scenarios.py)")
    real = next(m for m in L.decode(path.read_bytes()[:200_000]) if isinstance(m, M.GlobalPositionInt))
    assert real.lat == 0 and real.lon == 0  # an ROV without GPS
    with pytest.raises(FrameError, match="no position estimate"):
        F.measured_pose(real, ORIGIN)


def test_threshold_is_configurable():
    msg = gpi(47.40, 8.55, 600, vn=1.5, hdg=9000)
    assert F.measured_pose(msg, ORIGIN).direction_source == "hdg"
    assert F.measured_pose(msg, ORIGIN, min_course_speed_mps=1.0).direction_source == "course"


def test_heading_conventions():
    assert F.psi_to_mavlink_yaw(0.0) == pytest.approx(math.pi / 2)  # east
    assert F.psi_to_mavlink_yaw(math.pi / 2) == pytest.approx(0.0)  # north
    assert F.psi_to_hdg_cdeg(math.pi) == 27000  # west
    assert F.psi_to_hdg_cdeg(math.pi / 2 + 1e-9) == 0
    assert math.isnan(F.hdg_cdeg_to_psi(65535))
    assert np.isnan(F.hdg_cdeg_to_psi([0, 65535])[1])


def test_setpoint_about_a_different_ekf_origin_equals_the_geodetic_round_trip():
    point = (350.0, -120.0, 45.0)  # graph ENU
    sp = F.setpoint_local_ned(point, ORIGIN, EKF, velocity_enu=(8.0, 6.0, 0.5), psi=0.3, time_boot_ms=77)
    lat, lon, alt = pymap3d.ned2geodetic(sp.x, sp.y, sp.z, EKF.lat_deg, EKF.lon_deg, EKF.alt_m)
    e, n, u = pymap3d.geodetic2enu(lat, lon, alt, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    assert math.dist((e, n, u), point) < 0.01
    # ...and it is not the naive "subtract the origins" answer
    naive_n = point[1] - float(ORIGIN.to_enu(EKF.lat_deg, EKF.lon_deg, EKF.alt_m)[1])
    assert abs(sp.x - naive_n) > 0.05
    assert sp.coordinate_frame == M.MAV_FRAME_LOCAL_NED and sp.time_boot_ms == 77
    assert sp.type_mask == M.TYPEMASK_ACC_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    assert (sp.vx, sp.vy, sp.vz) == pytest.approx((6.0, 8.0, -0.5), abs=2e-3)
    assert math.hypot(sp.vx, sp.vy, sp.vz) == pytest.approx(math.hypot(8.0, 6.0, 0.5), abs=1e-6)
    assert sp.yaw == pytest.approx(math.pi / 2 - 0.3)


def test_setpoint_type_mask_marks_missing_parts_ignored():
    sp = F.setpoint_local_ned((0.0, 0.0, 10.0), ORIGIN, ORIGIN)
    mask = sp.type_mask
    assert mask & M.TYPEMASK_VEL_IGNORE == M.TYPEMASK_VEL_IGNORE
    assert mask & M.TYPEMASK_ACC_IGNORE == M.TYPEMASK_ACC_IGNORE
    assert mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE and not mask & M.TYPEMASK_POS_IGNORE
    assert (sp.x, sp.y, sp.z) == pytest.approx((0.0, 0.0, -10.0), abs=1e-9)


def test_ardupilot_model_differs_from_wgs84_by_metres_at_km_range():
    lat, lon, alt = ORIGIN.to_geodetic(0.0, 2000.0, 0.0)
    n_w, _, d_w = F.geodetic_to_ekf_ned(lat, lon, alt, ORIGIN, "wgs84")
    n_a, _, d_a = F.geodetic_to_ekf_ned(lat, lon, alt, ORIGIN, "ardupilot")
    assert float(n_w) == pytest.approx(2000.0, abs=1e-6)
    assert 2.0 < float(n_a - n_w) < 4.0  # spherical equatorial radius vs WGS84 meridian radius
    assert float(d_w) == pytest.approx(0.0, abs=1e-6) and float(d_a) == pytest.approx(-0.314, abs=0.01)
    with pytest.raises(FrameError, match="wgs84"):
        F.geodetic_to_ekf_ned(lat, lon, alt, ORIGIN, "flat")


def test_global_int_setpoint_coordinates():
    lat_e7, lon_e7, alt = F.enu_to_global_int(0.0, 111.17, 20.0, ORIGIN)
    assert lat_e7 == pytest.approx(round((ORIGIN.lat_deg + 0.001) * 1e7), abs=2)
    assert lon_e7 == round(ORIGIN.lon_deg * 1e7) and isinstance(lat_e7, int)
    assert alt == pytest.approx(ORIGIN.alt_m + 20.0, abs=0.01)


def test_functions_are_vectorised():
    e = np.linspace(-500, 500, 7)
    n, ea, d = F.enu_to_ekf_ned(e, e * 2, np.full(7, 30.0), ORIGIN, EKF)
    assert n.shape == (7,) and ea.shape == (7,) and d.shape == (7,)
    back = F.ekf_ned_to_enu(n, ea, d, EKF, ORIGIN)
    assert np.allclose(back[0], e, atol=1e-6) and np.allclose(back[1], 2 * e, atol=1e-6)


# ---------------------------------------------------------------- properties

coord = st.floats(-20000.0, 20000.0, allow_nan=False)
height = st.floats(-200.0, 3000.0, allow_nan=False)
origins = st.builds(GeoOrigin, st.floats(-70.0, 70.0), st.floats(-179.0, 179.0), st.floats(-100.0, 4000.0))


@settings(max_examples=80, deadline=None)
@given(origins, coord, coord, height)
def test_enu_geodetic_enu_round_trip(origin, e, n, u):
    lat, lon, alt = origin.to_geodetic(e, n, u)
    back = origin.to_enu(lat, lon, alt)
    assert np.allclose(back, (e, n, u), atol=1e-6)


@settings(max_examples=80, deadline=None)
@given(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4), st.floats(-1e4, 1e4))
def test_ned_enu_are_inverse_axis_swaps(a, b, c):
    n, e, d = F.enu_to_ned(a, b, c)
    assert (float(e), float(n), float(-d)) == (a, b, c)
    assert tuple(float(x) for x in F.ned_to_enu(*F.enu_to_ned(a, b, c))) == (a, b, c)


@settings(max_examples=60, deadline=None)
@given(origins, origins, coord, coord, height, st.sampled_from(F.NED_MODELS))
def test_graph_to_ekf_and_back_round_trip(graph, ekf, e, n, u, model):
    ekf = GeoOrigin(graph.lat_deg + (ekf.lat_deg % 0.2) - 0.1, graph.lon_deg + (ekf.lon_deg % 0.2) - 0.1,
                    ekf.alt_m)
    ned = F.enu_to_ekf_ned(e, n, u, graph, ekf, model)
    back = F.ekf_ned_to_enu(*ned, ekf, graph, model)
    assert np.allclose(back, (e, n, u), atol=1e-4)


@settings(max_examples=60, deadline=None)
@given(origins, st.floats(-0.2, 0.2), st.floats(-0.2, 0.2),
       st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-10, 10)))
def test_vector_rotation_keeps_length_and_inverts(origin, dlat, dlon, v):
    lat, lon = origin.lat_deg + dlat, origin.lon_deg + dlon
    ned = F.enu_vector_to_ned_at(*v, origin, lat, lon)
    assert math.isclose(float(np.linalg.norm(ned)), math.hypot(*v), rel_tol=1e-9, abs_tol=1e-9)
    back = F.ned_vector_at_to_enu(*ned, lat, lon, origin)
    assert np.allclose(back, v, atol=1e-9)


@settings(max_examples=80, deadline=None)
@given(st.floats(-10.0, 10.0))
def test_psi_and_mavlink_yaw_are_inverse(psi):
    back = F.mavlink_yaw_to_psi(F.psi_to_mavlink_yaw(psi))
    assert math.isclose(math.cos(back), math.cos(psi), abs_tol=1e-9)
    assert math.isclose(math.sin(back), math.sin(psi), abs_tol=1e-9)


def test_px4_model_is_an_azimuthal_equidistant_projection_on_a_6371_km_sphere():
    """PX4 MapProjection by hand: along a meridian and along the equator the distance is R·Δangle
    with R = 6 371 000 m (0.01° → 1111.9492 m); the round trip is exact."""
    import math

    from companion import frames as F
    from cpgplan.geodesy import GeoOrigin

    arc = 6371000.0 * math.radians(0.01)  # 1111.949266 m
    n, e, d = F.geodetic_to_ekf_ned(47.41, 8.5, 500.0, GeoOrigin(47.40, 8.5, 488.0), "px4")
    assert float(n) == pytest.approx(arc, abs=1e-6) and float(e) == pytest.approx(0.0, abs=1e-9)
    assert float(d) == pytest.approx(-12.0)
    n, e, _ = F.geodetic_to_ekf_ned(0.0, 0.01, 0.0, GeoOrigin(0.0, 0.0, 0.0), "px4")
    assert float(e) == pytest.approx(arc, abs=1e-6) and float(n) == pytest.approx(0.0, abs=1e-9)
    o = GeoOrigin(-35.36, 149.16, 584.0)
    lat, lon, alt = F.ekf_ned_to_geodetic(-2500.0, 3100.0, -20.0, o, "px4")
    back = F.geodetic_to_ekf_ned(lat, lon, alt, o, "px4")
    assert np.allclose([float(v) for v in back], [-2500.0, 3100.0, -20.0], atol=1e-6)
