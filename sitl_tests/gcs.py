"""A ground station in the tests: pymavlink only, as QGroundControl or MAVProxy would talk.

Used against the internal simulator and against SITL alike, so the simulator's
mission protocol is held to what the real autopilots accept. Nothing of
``companion`` is used here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pymavlink import mavutil

FENCE, MISSION = 1, 0  # MAV_MISSION_TYPE


@dataclass(frozen=True)
class Item:
    """One mission-protocol item: MAV_CMD, params, lat/lon degrees, alt m, MAV_FRAME."""

    command: int
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_m: float = 0.0
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    frame: int = 6  # MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def connect(conn: str, *, source_system: int = 255, target_system: int = 1, timeout_s: float = 30.0, pump=None):
    """A pymavlink GCS connection that has heard the autopilot's heartbeat (``pump``: as for upload)."""
    m = mavutil.mavlink_connection(conn, source_system=source_system, source_component=190, dialect="ardupilotmega")
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        m.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
        for _ in range(20 if pump is not None else 0):
            pump()
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1 if pump is not None else 1.0)
        if hb is not None and m.target_system == target_system and hb.get_srcComponent() == 1:
            return m
    m.close()
    raise TimeoutError(f"no autopilot heartbeat on {conn} in {timeout_s:.0f} s")


def upload(m, items: list[Item], mission_type: int, *, target=(1, 1), timeout_s: float = 20.0,
           pump=None) -> int:
    """Upload ``items`` with the mission protocol; the MISSION_ACK result (0 = accepted).

    ``pump`` is called while waiting (e.g. to step a lock-step simulator)."""
    ts, tc = target
    m.mav.mission_count_send(ts, tc, len(items), mission_type)
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pump is not None:
            pump()
        msg = m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True,
                           timeout=0.05)
        if msg is None or getattr(msg, "mission_type", mission_type) != mission_type:
            continue
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        it = items[msg.seq]
        m.mav.mission_item_int_send(ts, tc, msg.seq, it.frame, it.command, 0, 1, it.param1, it.param2,
                                    it.param3, it.param4, int(round(it.lat_deg * 1e7)), int(round(it.lon_deg * 1e7)),
                                    it.alt_m, mission_type)
    raise TimeoutError(f"upload of {len(items)} items (type {mission_type}) not acknowledged in {timeout_s:.0f} s")


def fence_items(inclusion: list, exclusions: list) -> list[Item]:
    """Items of an inclusion polygon and exclusion polygons ([(lat, lon), ...] each)."""
    out = [Item(5001, la, lo, 0.0, param1=len(inclusion), frame=0) for la, lo in inclusion]
    for poly in exclusions:
        out += [Item(5002, la, lo, 0.0, param1=len(poly), frame=0) for la, lo in poly]
    return out


# -- a test site: a 1 km x 800 m fence with two exclusions and a three-waypoint mission (ENU m about
# the site's origin), and the config that flies it (origin filled in by the test)
SITE_DOMAIN = [(0.0, 0.0), (1000.0, 0.0), (1000.0, 800.0), (0.0, 800.0)]
SITE_EXCLUSIONS = [[(550.0, 150.0), (800.0, 150.0), (800.0, 300.0), (650.0, 300.0), (650.0, 600.0), (550.0, 600.0)],
                   [(250.0, 350.0), (380.0, 350.0), (380.0, 520.0), (250.0, 520.0)]]
SITE_WAYPOINTS = [(450.0, 120.0), (900.0, 120.0), (900.0, 700.0)]
SITE_CONFIG = """
[origin]
lat_deg = {lat}
lon_deg = {lon}
alt_m = {alt}

[airspace]
margin_m = 10.0

[nodes]
directions = 16
grid_spacing_m = 120.0
contour_offset_m = 30.0
contour_spacing_m = 120.0
min_separation_m = 50.0
compat_distance_m = 10.0

[sigma]
max_chord_m = 400.0
max_turn_deg = 70.0
tangent_margin_deg = 10.0

[companion]
cruise_speed_mps = 15.0
"""
