"""Frames and heading conventions between MAVLink telemetry and the planner.

Pure functions, no pymavlink. Arrays broadcast; scalar in → numpy 0-d/float out.

Conventions
-----------
Frames
  * **graph ENU**: the planner's local frame, metres (east, north, up) about the
    airspace origin, a :class:`cpgplan.geodesy.GeoOrigin`. It is pymap3d's exact
    WGS84 tangent-plane frame: every geodetic ↔ local step goes through
    ``pymap3d`` (no flat-earth formula anywhere in this module except the
    explicitly named ArduPilot model below).
  * **EKF NED**: MAV_FRAME_LOCAL_NED of SET_POSITION_TARGET_LOCAL_NED, metres
    (north, east, down) about the autopilot's EKF origin (GPS_GLOBAL_ORIGIN),
    which need not equal the graph origin. Points go graph ENU → geodetic
    (lat, lon, alt) → NED about the EKF origin, never by subtracting origins.
  * ENU ↔ NED for vectors in one tangent plane is the axis swap
    (n, e, d) = (y, x, -z); it is its own inverse up to the ordering.
  * Altitudes: ``GeoOrigin.alt_m``, GLOBAL_POSITION_INT.alt and
    GPS_GLOBAL_ORIGIN.altitude are MSL; they are fed to pymap3d as heights. The
    geoid undulation cancels between points a few km apart (< 1 cm), so using MSL
    throughout is consistent. ``relative_alt`` (above home) is not used for up.

Vectors (velocity m/s, acceleration m/s²)
  * GLOBAL_POSITION_INT vx/vy/vz are cm/s in the NED axes *at the vehicle*.
    They are rotated exactly (through ECEF, pymap3d enu2uvw/uvw2enu) from the
    vehicle's tangent plane into the graph origin's tangent plane. Setpoint
    vectors are rotated the other way, from the graph axes into the tangent
    plane at the setpoint's own position, which is how autopilots treat "north"
    in velocity commands. The rotation is applied; it is tiny (about
    Δlon·sin(lat): 1e-4 rad 10 km east-west of the origin at 45°).

Directions and headings
  * ``psi``: the paper's direction, rad from east, counter-clockwise (see
    :mod:`cpgplan.poses`).
  * MAVLink yaw (ATTITUDE.yaw, setpoint yaw): rad from north, clockwise, in
    (-π, π]. ``mavlink_yaw = π/2 - psi``.
  * GLOBAL_POSITION_INT.hdg: vehicle **yaw** in cdeg [0, 35999], 65535 =
    unknown. It is where the nose points, not where the vehicle goes: under
    wind a plane crabs and yaw ≠ course.
  * The planner's direction is the **ground course** atan2(v_north, v_east)
    when ground speed ≥ ``min_course_speed_mps`` (default 2 m/s); below that the
    course is noise, so ``hdg`` is used, else ATTITUDE.yaw.

ArduPilot's own local frame
  ArduPilot converts between Location and its EKF NED with a spherical,
  equirectangular approximation (LOCATION_SCALING_FACTOR, radius 6 378 137 m,
  cos of the mean latitude) and down = -(alt - origin alt). That frame differs
  from the exact WGS84 tangent plane by ~0.2-0.7 % of the distance from the
  EKF origin (≈3 m at 2 km, latitude 45°) plus the tangent-plane curvature drop
  in down (d²/2R: 0.3 m at 2 km). ``ned_model="ardupilot"`` reproduces
  ArduPilot's conversion for setpoints; the default ``"wgs84"`` is the exact
  geodetic route. Far from the EKF origin prefer SET_POSITION_TARGET_GLOBAL_INT
  (lat/lon are unambiguous).

PX4's own local frame
  PX4 (``lib/geo``, MapProjection) uses an azimuthal equidistant projection on a
  sphere of radius 6 371 000 m about the EKF origin. Measured in PX4 SIH hovering
  3.2 km from its origin (latitude 47.4°), the WGS84 tangent plane is 6.0 m off its
  LOCAL_POSITION_NED and ArduPilot's model 3.6 m; ``ned_model="px4"`` is PX4's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d

from companion import messages as M
from companion.errors import FrameError
from cpgplan.geodesy import GeoOrigin
from cpgplan.poses import Pose2D, wrap_angle

DEG_E7 = 1e7
MIN_COURSE_SPEED_MPS = 2.0
MAX_ATTITUDE_AGE_MS = 500
AP_LOCATION_SCALING_FACTOR = 0.011131884502145034  # m per 1e-7 deg at the equator (ArduPilot)
PX4_RADIUS_OF_EARTH_M = 6371000.0  # CONSTANTS_RADIUS_OF_EARTH (PX4 lib/geo)
NED_MODELS = ("wgs84", "ardupilot", "px4")
# What a GLOBAL_POSITION_INT / GPS_GLOBAL_ORIGIN can hold (anything else is a corrupt or hostile message):
# latitude and longitude in range (degE7), altitudes MSL (m) a vehicle / an EKF origin (where GPS was
# first used) can have: the Dead Sea shore is -430 m, stratospheric balloons fly below 50 km.
MAX_LAT_E7 = 900_000_000
MAX_LON_E7 = 1_800_000_000
POSITION_ALT_RANGE_M = (-1000.0, 50_000.0)
EKF_ORIGIN_ALT_RANGE_M = (-1000.0, 10_000.0)


@dataclass(frozen=True, slots=True)
class MeasuredPose:
    """The vehicle's pose for the planner, in graph ENU.

    ``t_ms``: autopilot time_boot_ms of the GLOBAL_POSITION_INT; ``east_m``,
    ``north_m``, ``up_m``: metres about the graph origin; ``psi``: rad from
    east, CCW; ``ground_speed_mps``: horizontal speed over ground;
    ``v_east_mps``, ``v_north_mps``, ``v_up_mps``: velocity in graph ENU axes;
    ``direction_source``: 'course' | 'hdg' | 'attitude'.
    """

    t_ms: int
    east_m: float
    north_m: float
    up_m: float
    psi: float
    ground_speed_mps: float
    v_east_mps: float
    v_north_mps: float
    v_up_mps: float
    direction_source: str

    @property
    def pose2d(self) -> Pose2D:
        return Pose2D(self.east_m, self.north_m, self.psi)


# ---------------------------------------------------------------- axes, headings


def enu_to_ned(east, north, up):
    """ENU components → NED components (same tangent plane): (n, e, d) = (N, E, -U)."""
    return np.asarray(north, float), np.asarray(east, float), -np.asarray(up, float)


def ned_to_enu(north, east, down):
    """NED components → ENU components (same tangent plane): (e, n, u) = (E, N, -D)."""
    return np.asarray(east, float), np.asarray(north, float), -np.asarray(down, float)


def psi_to_mavlink_yaw(psi):
    """ψ (rad from east, CCW) → MAVLink yaw (rad from north, clockwise) in (-π, π]."""
    return wrap_angle(np.pi / 2.0 - np.asarray(psi, float))


def mavlink_yaw_to_psi(yaw):
    """MAVLink yaw (rad from north, clockwise) → ψ (rad from east, CCW) in (-π, π]."""
    return wrap_angle(np.pi / 2.0 - np.asarray(yaw, float))


def hdg_cdeg_to_psi(hdg_cdeg):
    """GLOBAL_POSITION_INT.hdg (cdeg, from north, clockwise) → ψ (rad). 65535 → nan."""
    h = np.asarray(hdg_cdeg, float)
    return wrap_angle(np.where(h == M.UINT16_MAX, np.nan, np.pi / 2.0 - np.radians(h / 100.0)))


def psi_to_hdg_cdeg(psi) -> int:
    """ψ (rad) → hdg cdeg in [0, 35999] as MAVLink sends it."""
    return int(round(float(np.mod(90.0 - np.degrees(psi), 360.0)) * 100.0)) % 36000


# ---------------------------------------------------------------- vector rotation


def rotate_enu(ve, vn, vu, from_lat_deg, from_lon_deg, to_lat_deg, to_lon_deg):
    """Re-express an ENU vector from one tangent plane's axes in another's (exact, via ECEF)."""
    u, v, w = pymap3d.enu2uvw(np.asarray(ve, float), np.asarray(vn, float), np.asarray(vu, float),
                              from_lat_deg, from_lon_deg)
    return pymap3d.uvw2enu(u, v, w, to_lat_deg, to_lon_deg)


# ---------------------------------------------------------------- telemetry → graph ENU


def check_geodetic(what: str, lat_e7: int, lon_e7: int, alt_mm: int, alt_range_m: tuple[float, float]) -> None:
    """FrameError unless lat/lon (degE7) are in range, not both 0 (ArduPilot's and PX4's "not set"), and
    the altitude (mm MSL) is within ``alt_range_m`` (m)."""
    if lat_e7 == 0 and lon_e7 == 0:
        raise FrameError(f"{what} has lat = lon = 0: the autopilot has no position estimate yet; "
                         "wait for a GPS fix and GPS_GLOBAL_ORIGIN before planning")
    if not (abs(lat_e7) <= MAX_LAT_E7 and abs(lon_e7) <= MAX_LON_E7):
        raise FrameError(f"{what} has lat {lat_e7 / DEG_E7:g}°, lon {lon_e7 / DEG_E7:g}°: "
                         "out of range (|lat| <= 90°, |lon| <= 180°), a corrupt message")
    lo, hi = alt_range_m
    if not lo <= alt_mm / 1000.0 <= hi:
        raise FrameError(f"{what} has altitude {alt_mm / 1000.0:g} m MSL: outside {lo:g}..{hi:g} m, a corrupt message")


def origin_from_gps_global_origin(msg: M.GpsGlobalOrigin) -> GeoOrigin:
    """GPS_GLOBAL_ORIGIN (degE7, mm MSL) → GeoOrigin (deg, m MSL).

    FrameError for an origin no autopilot can have: lat = lon = 0 (not set), latitude or
    longitude out of range, altitude outside ``EKF_ORIGIN_ALT_RANGE_M``.
    """
    check_geodetic("GPS_GLOBAL_ORIGIN", msg.latitude, msg.longitude, msg.altitude, EKF_ORIGIN_ALT_RANGE_M)
    return GeoOrigin(msg.latitude / DEG_E7, msg.longitude / DEG_E7, msg.altitude / 1000.0)


def origin_from_home(msg: M.HomePosition) -> GeoOrigin:
    """HOME_POSITION (degE7, mm MSL) → GeoOrigin (deg, m MSL)."""
    return GeoOrigin(msg.latitude / DEG_E7, msg.longitude / DEG_E7, msg.altitude / 1000.0)


def global_position_to_enu(lat_e7, lon_e7, alt_mm, origin: GeoOrigin):
    """GLOBAL_POSITION_INT lat/lon (degE7) and alt (mm MSL) → graph ENU metres."""
    return origin.to_enu(np.asarray(lat_e7, float) / DEG_E7, np.asarray(lon_e7, float) / DEG_E7,
                         np.asarray(alt_mm, float) / 1000.0)


def global_velocity_to_enu(vx_cms, vy_cms, vz_cms, lat_e7, lon_e7, origin: GeoOrigin):
    """GLOBAL_POSITION_INT vx/vy/vz (cm/s NED at the vehicle) → m/s in graph ENU axes."""
    ve, vn, vu = ned_to_enu(np.asarray(vx_cms, float) / 100.0, np.asarray(vy_cms, float) / 100.0,
                            np.asarray(vz_cms, float) / 100.0)
    return rotate_enu(ve, vn, vu, np.asarray(lat_e7, float) / DEG_E7, np.asarray(lon_e7, float) / DEG_E7,
                      origin.lat_deg, origin.lon_deg)


def select_direction(v_east_mps: float, v_north_mps: float, hdg_cdeg: int, attitude_yaw_rad: float | None,
                     min_course_speed_mps: float = MIN_COURSE_SPEED_MPS) -> tuple[float, str]:
    """(ψ rad, source): course if ground speed ≥ threshold, else hdg, else ATTITUDE yaw.

    Raises FrameError when none is available (slow, hdg unknown, no ATTITUDE).
    """
    speed = math.hypot(v_east_mps, v_north_mps)
    if speed >= min_course_speed_mps:
        return float(math.atan2(v_north_mps, v_east_mps)), "course"
    if hdg_cdeg != M.UINT16_MAX:
        return float(hdg_cdeg_to_psi(hdg_cdeg)), "hdg"
    if attitude_yaw_rad is not None and math.isfinite(attitude_yaw_rad):
        return float(mavlink_yaw_to_psi(attitude_yaw_rad)), "attitude"
    raise FrameError(
        f"no direction: ground speed {speed:.2f} m/s is below {min_course_speed_mps} m/s, "
        "GLOBAL_POSITION_INT.hdg is unknown (65535) and no recent ATTITUDE was received; "
        "request ATTITUDE (MAV_CMD_SET_MESSAGE_INTERVAL, id 30) or fly faster"
    )


def measured_pose(gpi: M.GlobalPositionInt, origin: GeoOrigin, *, attitude: M.Attitude | None = None,
                  min_course_speed_mps: float = MIN_COURSE_SPEED_MPS,
                  max_attitude_age_ms: int = MAX_ATTITUDE_AGE_MS) -> MeasuredPose:
    """GLOBAL_POSITION_INT (+ optional ATTITUDE) → MeasuredPose in graph ENU.

    ATTITUDE is used only if its time_boot_ms is within ``max_attitude_age_ms``
    of the position's. lat = lon = 0 is ArduPilot's "no position" (no GPS /
    no EKF origin) and raises FrameError rather than a pose thousands of km away;
    so do a latitude or longitude out of range and an altitude outside
    ``POSITION_ALT_RANGE_M`` (a corrupt message).
    """
    check_geodetic("GLOBAL_POSITION_INT", gpi.lat, gpi.lon, gpi.alt, POSITION_ALT_RANGE_M)
    e, n, u = global_position_to_enu(gpi.lat, gpi.lon, gpi.alt, origin)
    ve, vn, vu = global_velocity_to_enu(gpi.vx, gpi.vy, gpi.vz, gpi.lat, gpi.lon, origin)
    yaw = None
    if attitude is not None and abs(attitude.time_boot_ms - gpi.time_boot_ms) <= max_attitude_age_ms:
        yaw = attitude.yaw
    psi, source = select_direction(float(ve), float(vn), gpi.hdg, yaw, min_course_speed_mps)
    return MeasuredPose(gpi.time_boot_ms, float(e), float(n), float(u), psi, float(math.hypot(ve, vn)),
                        float(ve), float(vn), float(vu), source)


# ---------------------------------------------------------------- graph ENU → EKF NED


def _check_model(ned_model: str) -> None:
    if ned_model not in NED_MODELS:
        raise FrameError(f"unknown ned_model {ned_model!r}; use one of {', '.join(NED_MODELS)}")


def geodetic_to_ekf_ned(lat_deg, lon_deg, alt_m, ekf_origin: GeoOrigin, ned_model: str = "wgs84"):
    """Geodetic (deg, deg, m MSL) → (north, east, down) m about the EKF origin."""
    _check_model(ned_model)
    if ned_model == "wgs84":
        return pymap3d.geodetic2ned(lat_deg, lon_deg, alt_m, ekf_origin.lat_deg, ekf_origin.lon_deg,
                                    ekf_origin.alt_m)
    if ned_model == "px4":  # MapProjection::project
        lat, lon = np.radians(np.asarray(lat_deg, float)), np.radians(np.asarray(lon_deg, float))
        lat0, lon0 = math.radians(ekf_origin.lat_deg), math.radians(ekf_origin.lon_deg)
        cos_dlon = np.cos(lon - lon0)
        c = np.arccos(np.clip(math.sin(lat0) * np.sin(lat) + math.cos(lat0) * np.cos(lat) * cos_dlon, -1.0, 1.0))
        k = np.where(np.abs(c) > 0, c / np.where(c == 0, 1.0, np.sin(c)), 1.0)
        north = k * (math.cos(lat0) * np.sin(lat) - math.sin(lat0) * np.cos(lat) * cos_dlon) * PX4_RADIUS_OF_EARTH_M
        east = k * np.cos(lat) * np.sin(lon - lon0) * PX4_RADIUS_OF_EARTH_M
        return north, east, ekf_origin.alt_m - np.asarray(alt_m, float)
    lat, lon = np.asarray(lat_deg, float), np.asarray(lon_deg, float)
    dlon = (lon - ekf_origin.lon_deg + 180.0) % 360.0 - 180.0
    scale = np.maximum(np.cos(np.radians(0.5 * (lat + ekf_origin.lat_deg))), 0.01)
    north = (lat - ekf_origin.lat_deg) * DEG_E7 * AP_LOCATION_SCALING_FACTOR
    east = dlon * DEG_E7 * AP_LOCATION_SCALING_FACTOR * scale
    return north, east, ekf_origin.alt_m - np.asarray(alt_m, float)


def ekf_ned_to_geodetic(north_m, east_m, down_m, ekf_origin: GeoOrigin, ned_model: str = "wgs84"):
    """(north, east, down) m about the EKF origin → geodetic (deg, deg, m MSL)."""
    _check_model(ned_model)
    if ned_model == "wgs84":
        return pymap3d.ned2geodetic(north_m, east_m, down_m, ekf_origin.lat_deg, ekf_origin.lon_deg,
                                    ekf_origin.alt_m)
    if ned_model == "px4":  # MapProjection::reproject
        x = np.asarray(north_m, float) / PX4_RADIUS_OF_EARTH_M
        y = np.asarray(east_m, float) / PX4_RADIUS_OF_EARTH_M
        lat0, lon0 = math.radians(ekf_origin.lat_deg), math.radians(ekf_origin.lon_deg)
        c = np.hypot(x, y)
        sc, cc = np.sin(c), np.cos(c)
        safe = np.where(c > 0, c, 1.0)
        lat = np.where(c > 0, np.arcsin(cc * math.sin(lat0) + x * sc * math.cos(lat0) / safe), lat0)
        lon = np.where(c > 0, lon0 + np.arctan2(y * sc, c * math.cos(lat0) * cc - x * math.sin(lat0) * sc), lon0)
        return np.degrees(lat), np.degrees(lon), ekf_origin.alt_m - np.asarray(down_m, float)
    dlat = np.asarray(north_m, float) / AP_LOCATION_SCALING_FACTOR / DEG_E7
    lat = ekf_origin.lat_deg + dlat
    scale = np.maximum(np.cos(np.radians(ekf_origin.lat_deg + 0.5 * dlat)), 0.01)
    lon = ekf_origin.lon_deg + np.asarray(east_m, float) / (AP_LOCATION_SCALING_FACTOR * scale) / DEG_E7
    lon = (lon + 180.0) % 360.0 - 180.0
    return lat, lon, ekf_origin.alt_m - np.asarray(down_m, float)


def enu_to_ekf_ned(east_m, north_m, up_m, graph_origin: GeoOrigin, ekf_origin: GeoOrigin,
                   ned_model: str = "wgs84"):
    """Graph ENU point (m) → EKF NED point (m), through geodetic coordinates."""
    lat, lon, alt = graph_origin.to_geodetic(east_m, north_m, up_m)
    return geodetic_to_ekf_ned(lat, lon, alt, ekf_origin, ned_model)


def ekf_ned_to_enu(north_m, east_m, down_m, ekf_origin: GeoOrigin, graph_origin: GeoOrigin,
                   ned_model: str = "wgs84"):
    """EKF NED point (m) → graph ENU point (m), through geodetic coordinates."""
    lat, lon, alt = ekf_ned_to_geodetic(north_m, east_m, down_m, ekf_origin, ned_model)
    return graph_origin.to_enu(lat, lon, alt)


def enu_vector_to_ned_at(ve, vn, vu, graph_origin: GeoOrigin, lat_deg, lon_deg):
    """Graph-ENU-axes vector → NED components in the tangent plane at (lat, lon)."""
    e, n, u = rotate_enu(ve, vn, vu, graph_origin.lat_deg, graph_origin.lon_deg, lat_deg, lon_deg)
    return enu_to_ned(e, n, u)


def ned_vector_at_to_enu(vn, ve, vd, lat_deg, lon_deg, graph_origin: GeoOrigin):
    """NED components at (lat, lon) → vector in graph ENU axes (inverse of enu_vector_to_ned_at)."""
    e, n, u = ned_to_enu(vn, ve, vd)
    return rotate_enu(e, n, u, lat_deg, lon_deg, graph_origin.lat_deg, graph_origin.lon_deg)


def enu_to_global_int(east_m, north_m, up_m, graph_origin: GeoOrigin):
    """Graph ENU point → (lat degE7 int, lon degE7 int, alt m MSL) for *_GLOBAL_INT messages."""
    lat, lon, alt = graph_origin.to_geodetic(east_m, north_m, up_m)
    return int(round(float(lat) * DEG_E7)), int(round(float(lon) * DEG_E7)), float(alt)


def setpoint_local_ned(
    position_enu, graph_origin: GeoOrigin, ekf_origin: GeoOrigin, *, velocity_enu=None,
    acceleration_enu=None, psi: float | None = None, time_boot_ms: int = 0, target_system: int = 1,
    target_component: int = 1, ned_model: str = "wgs84",
) -> M.SetPositionTargetLocalNed:
    """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED about the EKF origin).

    ``position_enu`` (3,) m in graph ENU; ``velocity_enu`` (3,) m/s and
    ``acceleration_enu`` (3,) m/s² in graph ENU axes, or None to mark them
    ignored in type_mask; ``psi`` rad (paper angle) → yaw, None = yaw ignored.
    Yaw rate is always ignored.
    """
    e, n, u = (float(c) for c in position_enu)
    lat, lon, alt = graph_origin.to_geodetic(e, n, u)
    x, y, z = geodetic_to_ekf_ned(lat, lon, alt, ekf_origin, ned_model)
    mask = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    vel = acc = (0.0, 0.0, 0.0)
    if velocity_enu is None:
        mask |= M.TYPEMASK_VEL_IGNORE
    else:
        vel = tuple(float(c) for c in enu_vector_to_ned_at(*velocity_enu, graph_origin, lat, lon))
    if acceleration_enu is None:
        mask |= M.TYPEMASK_ACC_IGNORE
    else:
        acc = tuple(float(c) for c in enu_vector_to_ned_at(*acceleration_enu, graph_origin, lat, lon))
    yaw = 0.0
    if psi is None:
        mask |= M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    else:
        yaw = float(psi_to_mavlink_yaw(psi))
    return M.SetPositionTargetLocalNed(
        int(time_boot_ms), target_system, target_component, M.MAV_FRAME_LOCAL_NED, mask,
        float(x), float(y), float(z), *vel, *acc, yaw, 0.0,
    )


__all__ = [
    "MeasuredPose", "enu_to_ned", "ned_to_enu", "psi_to_mavlink_yaw", "mavlink_yaw_to_psi",
    "hdg_cdeg_to_psi", "psi_to_hdg_cdeg", "rotate_enu", "origin_from_gps_global_origin",
    "origin_from_home", "global_position_to_enu", "global_velocity_to_enu", "select_direction",
    "measured_pose", "geodetic_to_ekf_ned", "ekf_ned_to_geodetic", "enu_to_ekf_ned", "ekf_ned_to_enu",
    "enu_vector_to_ned_at", "ned_vector_at_to_enu", "enu_to_global_int", "setpoint_local_ned",
    "MIN_COURSE_SPEED_MPS", "NED_MODELS",
]
