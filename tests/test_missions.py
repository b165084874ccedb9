"""Fences and missions over the mission protocol, waypoint legs, targets from a ground station,
and the published trajectory: the simulator over real UDP on 127.0.0.1, a pymavlink ground station.

Zones and positions are judged with the test's own shapely shapes and pymap3d conversions.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pymap3d
import pytest
import shapely
from shapely.geometry import Point, Polygon

from companion import link as L
from companion import messages as M
from companion import sim as S
from companion.mission import DownloadState, MissionDownload
from cpgplan.airspace.fences import FenceItem, parse_fence_items
from cpgplan.geodesy import GeoOrigin
from cpgplan.airspace.readers import read_zones
from cpgplan.poses import Pose2D

from scenarios import SHARED_DATA, fly_lockstep

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "sitl_tests"))
import gcs  # noqa: E402  (the pymavlink ground station, shared with the SITL tests)
from harness import Capture  # noqa: E402

LAT0, LON0, ALT0 = 47.3977, 8.5456, 408.0  # small_airspace's origin
ZONES = shapely.union_all([Polygon([(550, 150), (800, 150), (800, 300), (650, 300), (650, 600), (550, 600)]),
                           Point(300, 450).buffer(120.0, 256)])
PLAN = SHARED_DATA / "plan" / "qgroundcontrol_custom_ce_geofence_home_base.plan"


class Vehicle:
    """A simulator listening on a loopback port, stepped while the ground station waits."""

    def __init__(self, origin):
        self.sim = S.Simulator.open("udpin:127.0.0.1:0", S.SimConfig(origin=origin, start_alt_m=30.0))
        self.port = self.sim.link.local_address[1]

    def pump(self):
        self.sim.step(0.05)

    def close(self):
        self.sim.close()


def download(port: int, mission_type: int, pump) -> MissionDownload:
    """Our client over our link against the simulator on ``port``."""
    link = L.open_link(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191)
    d = MissionDownload(mission_type)
    try:
        t = 0
        for m in d.start(t):
            link.send(m)
        while not d.finished and t < 30e9:
            pump()
            t += 50_000_000
            out = []
            for env in link.drain():
                if env.from_target:
                    out += d.on_message(env.msg, t)
            for m in out + d.tick(t):
                link.send(m)
    finally:
        link.close()
    return d


@pytest.fixture
def vehicle():
    v = Vehicle(S.DEFAULT_ORIGIN)
    yield v
    v.close()


def plan_items(path: Path) -> list[gcs.Item]:
    """The .plan's geofence polygons as fence items, read by the test itself."""
    plan = json.loads(path.read_text())
    out = []
    for poly in plan["geoFence"]["polygons"]:
        cmd = 5001 if poly["inclusion"] else 5002
        out += [gcs.Item(cmd, la, lo, 0.0, param1=len(poly["polygon"]), frame=0) for la, lo in poly["polygon"]]
    return out


def test_a_fence_uploaded_by_a_ground_station_downloads_as_the_file_describes(shared_data):
    items = plan_items(PLAN)
    lat, lon = json.loads(PLAN.read_text())["geoFence"]["polygons"][0]["polygon"][0]
    origin = GeoOrigin(lat, lon, 0.0)  # the simulator and the graph at the plan's site
    v = Vehicle(origin)
    try:
        m = gcs.connect(f"udpout:127.0.0.1:{v.port}", timeout_s=10, pump=v.pump)
        try:
            assert gcs.upload(m, items, gcs.FENCE, pump=v.pump) == 0
        finally:
            m.close()
        d = download(v.port, M.MAV_MISSION_TYPE_FENCE, v.pump)
    finally:
        v.close()
    assert d.state is DownloadState.DONE, d.error
    assert [(i.command, i.x, i.y) for i in d.items] == [
        (it.command, round(it.lat_deg * 1e7), round(it.lon_deg * 1e7)) for it in items]
    got = parse_fence_items([FenceItem.from_int(i.seq, i.command, i.param1, i.param2, i.param3, i.param4, i.x, i.y)
                             for i in d.items], origin, "downloaded fence")
    want = read_zones(PLAN, origin)
    assert got.domain.equals_exact(want.domain, 0.01)  # ~1e-7 deg rounding of degE7
    assert len(got.polygons) == len(want.polygons) == 1
    assert got.polygons[0].polygon.equals_exact(want.polygons[0].polygon, 0.01)


def test_a_fence_with_a_missing_vertex_is_refused_and_the_old_one_kept(vehicle):
    good = [gcs.Item(5001, LAT0 + a, LON0 + b, param1=4, frame=0) for a, b in
            ((0, 0), (0.01, 0), (0.01, 0.01), (0, 0.01))]
    m = gcs.connect(f"udpout:127.0.0.1:{vehicle.port}", timeout_s=10, pump=vehicle.pump)
    try:
        assert gcs.upload(m, good, gcs.FENCE, pump=vehicle.pump) == 0
        bad = [gcs.Item(5002, LAT0 + a, LON0 + b, param1=5, frame=0) for a, b in
               ((0.002, 0.002), (0.003, 0.002), (0.003, 0.003), (0.002, 0.003))]
        assert gcs.upload(m, good + bad, gcs.FENCE, pump=vehicle.pump) == 5  # MAV_MISSION_INVALID
    finally:
        m.close()
    d = download(vehicle.port, M.MAV_MISSION_TYPE_FENCE, vehicle.pump)
    assert d.state is DownloadState.DONE and [i.command for i in d.items] == [5001] * 4


def test_a_silent_autopilot_fails_the_download_after_the_retries():
    d = MissionDownload(M.MAV_MISSION_TYPE_MISSION)
    sent = d.start(0)
    for k in range(1, 20):
        sent += d.tick(int(k * 1.5e9))
    assert d.state is DownloadState.FAILED and "after 5 retries of 1.5 s" in d.error
    assert len(sent) == 6 and all(isinstance(m, M.MissionRequestList) for m in sent)


def test_a_mission_download_from_the_simulator_starts_with_home(vehicle):
    wps = [gcs.Item(16, 0, 0, 0)] + [gcs.Item(16, LAT0 + 0.001 * k, LON0, 30.0) for k in range(1, 4)]
    m = gcs.connect(f"udpout:127.0.0.1:{vehicle.port}", timeout_s=10, pump=vehicle.pump)
    try:
        assert gcs.upload(m, wps, gcs.MISSION, pump=vehicle.pump) == 0
    finally:
        m.close()
    d = download(vehicle.port, M.MAV_MISSION_TYPE_MISSION, vehicle.pump)
    assert d.state is DownloadState.DONE and len(d.items) == 4
    home = vehicle.sim.cfg.origin.to_geodetic(0.0, 0.0, 0.0)
    assert d.items[0].x == round(home[0] * 1e7)  # item 0 is home, as ArduPilot stores it
    assert [i.x for i in d.items[1:]] == [round((LAT0 + 0.001 * k) * 1e7) for k in range(1, 4)]


def _enu(lat_deg, lon_deg):
    e, n, _ = pymap3d.geodetic2enu(lat_deg, lon_deg, ALT0, LAT0, LON0, ALT0)
    return float(e), float(n)


def test_three_waypoints_are_flown_in_order_outside_every_zone(graph, airspace):
    legs = [Pose2D.from_compass(450.0, 150.0, 90.0), Pose2D.from_compass(900.0, 100.0, 0.0),
            Pose2D.from_compass(900.0, 700.0, 0.0)]
    track, sent = [], []
    comp, _ = fly_lockstep(graph, airspace, duration_s=400.0, target=legs[-1], observer=Capture(sent),
                           companion_kw=dict(waypoints=tuple(legs[:-1]), waypoint_seq=(1, 2, 3)),
                           on_step=lambda sim, link, t: track.append((sim.state.east_m, sim.state.north_m)))
    assert [m.seq for m in sent if isinstance(m, M.MissionItemReached)] == [1, 2, 3]  # on the wire, in order
    assert [m.text for m in sent if isinstance(m, M.StatusText) and "waypoint" in m.text] == [
        "CPG: waypoint 1 of 3 reached", "CPG: waypoint 2 of 3 reached"]
    track = np.array(track)
    assert comp.state.value == "arrived"
    reached = [e.data["seq"] for e in comp.events if e.text.startswith("waypoint")]
    assert reached == [1, 2]
    # each waypoint was passed within the tolerance, in order
    near = [int(np.argmin(np.hypot(*(track - leg.xy).T))) for leg in legs]
    assert near == sorted(near)
    assert all(np.hypot(*(track[i] - leg.xy)) <= 5.5 for i, leg in zip(near, legs))
    assert not shapely.intersects(ZONES, shapely.points(track)).any()


def test_a_ground_station_reposition_is_flown_and_one_into_a_zone_is_denied(graph, airspace):
    free, blocked = (900.0, 100.0), (300.0, 450.0)  # a free point, and circle C's centre
    sent = []

    gs = {}

    def ground_station(sim, link, t):
        if "m" not in gs:
            gs["m"] = gcs_socket(link)
        if abs(t - 5.0) < 0.011:
            send_reposition(gs["m"], link, *blocked)
        if abs(t - 8.0) < 0.011:
            send_reposition(gs["m"], link, *free)

    try:
        comp, _ = fly_lockstep(graph, airspace, duration_s=200.0, observer=Capture(sent), on_step=ground_station)
    finally:
        if "m" in gs:
            gs["m"].close()
    acks = [m for m in sent if isinstance(m, M.CommandAck) and m.command == M.MAV_CMD_DO_REPOSITION]
    assert [a.result for a in acks] == [M.MAV_RESULT_DENIED, M.MAV_RESULT_ACCEPTED]
    assert all(a.target_system == 255 for a in acks)
    assert "CPG: target denied: in a zone or unreachable" in [m.text for m in sent if isinstance(m, M.StatusText)]
    assert comp.state.value == "arrived"
    assert np.hypot(comp.pose.east_m - free[0], comp.pose.north_m - free[1]) <= 5.5


def gcs_socket(link):
    from pymavlink import mavutil

    return mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.local_address[1]}", source_system=255,
                                      source_component=190, dialect="ardupilotmega")


def send_reposition(m, link, east: float, north: float) -> None:
    lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, LAT0, LON0, ALT0)
    m.mav.command_int_send(1, 191, 6, 192, 0, 0, -1.0, 0, 0, math.nan, int(round(lat * 1e7)), int(round(lon * 1e7)), 30.0)


def test_the_trajectory_is_published_as_bezier_curves_on_the_flown_path(graph, airspace):
    sent = []

    comp, _ = fly_lockstep(graph, airspace, observer=Capture(sent), duration_s=20.0)
    curves = [m for m in sent if isinstance(m, M.TrajectoryRepresentationBezier)]
    assert len(curves) >= comp.replans  # every replan publishes its trajectory
    # the control points are LOCAL_NED about the EKF origin (= the simulator's origin here): x north, y east
    pts = []
    for c in curves[:20]:
        b = np.array([[c.pos_y[i], c.pos_x[i]] for i in range(4)])  # → east, north
        t = np.linspace(0, 1, 11)[:, None]
        pts += list((1 - t) ** 3 * b[0] + 3 * t * (1 - t) ** 2 * b[1] + 3 * t**2 * (1 - t) * b[2] + t**3 * b[3])
        assert c.valid_points == 4 and math.isnan(c.pos_x[4])
    pts = np.array(pts)
    assert not shapely.intersects(ZONES.buffer(10.0), shapely.points(pts)).any()  # outside every margin
    first = [e for e in comp.events if e.kind == "replan"][0].data["path"]
    gap = [np.hypot(*(np.array(first) - p).T).min() for p in pts[:30]]
    assert max(gap) < 6.0  # on the first plan's path (sampled every 10 m)


def test_a_real_qgc_plan_gives_its_nav_waypoints_in_order(shared_data):
    from companion.preflight import mission_file_waypoints

    path = shared_data / "plan" / "mission_only_no_fence.plan"
    plan = json.loads(path.read_text())
    lat0, lon0, _ = plan["mission"]["plannedHomePosition"]
    origin = GeoOrigin(lat0, lon0, 0.0)
    want = [it for it in plan["mission"]["items"] if it["type"] == "SimpleItem" and it["command"] == 16]
    got = mission_file_waypoints(path, origin)
    assert len(got) == len(want) == 3  # the takeoff, the camera command and the RTL are not legs
    for w, it in zip(got, want):
        e, n, _ = pymap3d.geodetic2enu(it["params"][4], it["params"][5], 0.0, lat0, lon0, 0.0)
        assert (w.east_m, w.north_m) == pytest.approx((e, n), abs=0.01)
        assert w.seq == it["doJumpId"]


def test_a_mission_waypoint_in_a_zone_is_refused_or_skipped(graph):
    from companion.errors import CompanionError
    from companion.preflight import Waypoint, check_waypoints, route
    from cpgplan.query.planner import Planner

    planner = Planner(graph)
    wps = [Waypoint(450.0, 150.0, None, 1, "item 1"), Waypoint(300.0, 450.0, None, 2, "item 2"),
           Waypoint(900.0, 700.0, 0.0, 3, "item 3")]
    with pytest.raises(CompanionError, match=r"item 2 at E 300 m, N 450 m is inside a zone's margin.*--skip-blocked-items"):
        check_waypoints(planner, wps, skip_blocked=False)
    kept = check_waypoints(planner, wps, skip_blocked=True, log=lambda s: None)
    assert [w.seq for w in kept] == [1, 3]
    poses = route(planner, Pose2D(100.0, 100.0, 0.8), kept, 16)
    assert poses[1].psi == 0.0  # a given heading is kept
    # the chosen heading at item 1 is the best of the 16: no other one gives a shorter route
    def total(psi):
        planner.set_goal(Pose2D(450.0, 150.0, psi))
        a = planner.replan(Pose2D(100.0, 100.0, 0.8))
        planner.set_goal(poses[1])
        b = planner.replan(Pose2D(450.0, 150.0, psi))
        return (a.length_m + b.length_m) if a and b else math.inf
    best = total(poses[0].psi)
    assert math.isfinite(best)
    assert all(best <= total(k * 2 * math.pi / 16) + 1e-6 for k in range(16))
