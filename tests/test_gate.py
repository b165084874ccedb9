"""The gate (companion.core.gate): every point the companion sends passes one airspace check, the
point and the way the vehicle flies to it (issues 24 and 29).

The oracle is test_safety's: the test plays the autopilot with its own geodetic conversion (pymap3d)
and judges points with its own shapely shapes of ``small_airspace``; nothing of cpgplan's clearance or
companion's frames judges the companion.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pymap3d
import pytest
import shapely
from shapely.geometry import LineString, Point

from companion import messages as M
from companion.core.base import State
from companion.core.loop import Companion
from companion.popups import PopupFolder
from companion.settings import CompanionSettings
from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner

from test_safety import ALT0, LAT0, LON0, MARGIN, ZONES, Autopilot, not_free, setpoints, start, straight

ARDUPLANE_GUIDED = 15
LOITER_R = 80.0  # CompanionSettings' plane_loiter_radius_m default, used until WP_LOITER_RAD comes


def reposition_enu(m: M.CommandInt) -> tuple[float, float]:
    """A DO_REPOSITION's point, ENU m about small_airspace's origin (the test's own conversion)."""
    e, n, _ = pymap3d.geodetic2enu(m.x * 1e-7, m.y * 1e-7, ALT0, LAT0, LON0, ALT0)
    return float(e), float(n)


class PlaneAutopilot(Autopilot):
    """The test's ArduPlane: 22 m/s, turning at most 12°/s towards the last DO_REPOSITION point."""

    mav_type, custom_mode = M.MAV_TYPE_FIXED_WING, ARDUPLANE_GUIDED
    speed, turn_dps = 22.0, 12.0

    def __init__(self, companion, east, north, heading_rad=0.0):
        super().__init__(companion, east, north)
        self.course = heading_rad
        self.v = (self.speed * math.cos(heading_rad), self.speed * math.sin(heading_rad))
        self.goal = None
        self.sent_while: list = []  # (point ENU, the companion's state when it was sent)

    def move(self, out: list, dt_s: float) -> None:
        for m in out:
            if isinstance(m, M.CommandInt) and m.command == M.MAV_CMD_DO_REPOSITION:
                self.goal = reposition_enu(m)
                self.sent_while.append((self.goal, self.c.state))
        if self.goal is not None:
            want = math.atan2(self.goal[1] - self.n, self.goal[0] - self.e)
            turn = (want - self.course + math.pi) % (2 * math.pi) - math.pi
            step = math.radians(self.turn_dps * dt_s)
            self.course += max(-step, min(step, turn))
            self.v = (self.speed * math.cos(self.course), self.speed * math.sin(self.course))
            self.e += self.v[0] * dt_s
            self.n += self.v[1] * dt_s


def plane_start(graph, east=60.0, north=450.0):
    assert graph.airspace.margin_m == MARGIN
    comp = Companion(Planner(graph), Pose2D.from_compass(900.0, 700.0, 45.0), CompanionSettings(), replanning=True)
    ap = PlaneAutopilot(comp, east, north)
    for _ in range(5):
        ap.step()
    assert comp.state is State.FLYING and comp._profile() == "plane"
    return comp, ap


def test_a_plane_on_a_trajectory_through_a_zone_is_sent_no_point_in_a_zone_or_margin(graph):
    """Issue 24: the carrot's fallback (the path point ahead) went out unchecked: 8 DO_REPOSITION points
    inside circle C. Now every point sent is outside every margin, and each hold point's loiter circle too."""
    comp, ap = plane_start(graph)
    # a fault upstream: the trajectory being flown runs east straight through circle C (centre (300, 450))
    comp.streamer.set_trajectory(straight(ap.e, ap.n, 0.0, 600.0), ap.t_ms * 1_000_000,
                                 np.array([ap.e, ap.n]), v_start=22.0)
    n_before = len(ap.sent_while)
    for _ in range(600):
        ap.step()
    sent = ap.sent_while[n_before:]
    assert len(sent) >= 5
    pts = np.array([p for p, _ in sent])
    assert not not_free(pts).any(), pts[not_free(pts)]
    holds = np.array([p for p, state in sent if state in (State.HOLD, State.ARRIVED)])
    if len(holds):
        d = shapely.distance(ZONES, shapely.points(holds))
        assert d.min() > MARGIN + LOITER_R  # the whole loiter circle outside every margin
    blocked = [e for e in comp.events if e.kind == "setpoint_blocked"]
    assert blocked, "the refused carrot was not logged"


def test_a_plane_hold_point_is_sent_only_with_its_loiter_circle_clear(graph):
    """A hold asked for 40 m from circle C's margin (inside the 80 m loiter radius) is not sent there:
    the point the plane is sent has its whole circle outside every margin."""
    comp, ap = plane_start(graph)
    from companion.streamer import hold_setpoint

    bad = (300.0 - 120.0 - MARGIN - 40.0, 450.0)
    out = comp._emit(ap.t_ms * 1_000_000 + 1, hold_setpoint(0, bad[0], bad[1], 30.0, 0.0))
    pts = [reposition_enu(m) for m in out if isinstance(m, M.CommandInt)]
    assert pts, "no hold point was sent at all"
    d = shapely.distance(ZONES, shapely.points(np.array(pts)))
    assert d.min() > MARGIN + LOITER_R


def _segments_not_free(starts, ends) -> np.ndarray:
    """Whether the straight segments cross a zone's margin (the test's own shapes)."""
    lines = shapely.linestrings(np.stack([starts, ends], axis=1))
    return shapely.distance(ZONES, lines) <= MARGIN - 0.2  # the gate's resolution: 0.125 m


def test_a_setpoint_whose_straight_way_crosses_a_zone_is_refused_and_a_reachable_one_sent(graph):
    """Issue 29: a copter blown far off its path (here: across circle C from its setpoints) must not be
    sent a setpoint it would fly to through the zone; it gets one it can reach, and says so once."""
    comp, ap = start(graph, replanning=False, east=100.0, north=450.0)
    # the trajectory passes north of circle C; the vehicle is put south of it, so the straight way
    # from the vehicle to any setpoint crosses the circle
    path = straight(100.0, 630.0, 0.0, 400.0)
    assert not shapely.intersects(ZONES.buffer(MARGIN), LineString([(100, 630), (500, 630)]))
    comp.streamer.set_trajectory(path, ap.t_ms * 1_000_000, np.array([ap.e, ap.n]), v_start=5.0)
    ap.e, ap.n = 300.0, 300.0  # below circle C (its margin ends at 450 - 130 = 320 m north)
    n_before = len(ap.sent)
    starts, ends = [], []
    for _ in range(40):
        vehicle = (ap.e, ap.n)
        out = ap.step(follow=False)
        for m in out:
            if isinstance(m, M.SetPositionTargetGlobalInt):
                starts.append(vehicle)
                ends.append(setpoints([m])[0])
    assert len(ends) >= 30
    assert not _segments_not_free(np.array(starts), np.array(ends)).any()
    assert not not_free(ends).any()
    texts = [m.text for m in ap.sent[n_before:] if isinstance(m, M.StatusText)]
    assert texts.count("CPG: way blocked, flying a safe point") == 1
    assert sum(e.kind == "way_blocked" for e in comp.events) == 1


def test_a_copter_blown_deep_into_a_margin_beside_a_corner_is_sent_the_least_deep_way_out(graph):
    """ArduCopter SITL, 6 m/s from 135°: blown 4.5 m into a building's margin, its last target round the
    building's corner, the copter had no replacement whose every way was clear; nothing was sent for
    2.7 s, it flew on towards the last target and went 7.2 m in. Now it is sent the escape point whose
    straight way from it goes least deep, when that is less deep than its way to the last target."""
    comp, ap = start(graph, replanning=False, east=100.0, north=450.0)
    ap.e, ap.n = 480.0, 135.0  # a street south of the L-shaped building (its south wall y = 150): 15 m off
    comp.streamer.set_trajectory(straight(480.0, 135.0, 0.0, 400.0), ap.t_ms * 1_000_000, np.array([ap.e, ap.n]),
                                 v_start=10.0)
    while ap.e < 600.0:  # fly along it past the building's south-west corner (550, 150)
        ap.step()
    last = (ap.e, ap.n)
    ap.e, ap.n, ap.v = 545.0, 165.0, (0.0, 0.0)  # blown round the corner: 5 m from the west wall, 5 m into the margin
    vehicle = Point(ap.e, ap.n)
    depth = MARGIN - shapely.distance(ZONES, vehicle)
    assert depth == 5.0
    # the way to the last target cuts the corner, through the building itself
    assert shapely.intersects(ZONES, LineString([(ap.e, ap.n), last]))
    sent = []
    for _ in range(10):
        sent += [m for m in ap.step(follow=False) if isinstance(m, M.SetPositionTargetGlobalInt)]
    assert sent, "nothing sent: the copter flies on to its last target, through the corner"
    ends = setpoints(sent)
    assert not not_free(ends).any()
    for e, n in ends:  # each straight way from the copter goes no deeper into the margin than it is
        assert MARGIN - shapely.distance(ZONES, LineString([(ap.e, ap.n), (e, n)])) <= depth + 0.2


def test_on_its_path_the_copter_gets_the_trajectorys_setpoints_unchanged(graph):
    """The gate refuses nothing to a vehicle that tracks an admissible trajectory (no false alarms)."""
    comp, ap = start(graph, replanning=True)
    for _ in range(1500):
        ap.step()
        if comp.state is State.ARRIVED:
            break
    assert comp.state is State.ARRIVED
    assert not [e for e in comp.events if e.kind in ("way_blocked", "setpoint_blocked")]


# -- circular pop-up zones -------------------------------------------------------------------------

POPUP_C = (450.0, 300.0)
POPUP_R = 60.0


def _circle_file(folder, east, north, radius):
    lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, LAT0, LON0, ALT0)
    f = {"type": "Feature", "properties": {"radius_m": radius}, "geometry": {"type": "Point", "coordinates": [lon, lat]}}
    (folder / ".c.tmp").write_text(json.dumps({"type": "FeatureCollection", "features": [f]}))
    (folder / ".c.tmp").rename(folder / "circle.geojson")
    e, n, _ = pymap3d.geodetic2enu(lat, lon, ALT0, LAT0, LON0, ALT0)  # the centre the file says (µm from east, north)
    return float(e), float(n)


@pytest.mark.parametrize("radius", [60.0, 1000.0, 5000.0])
def test_a_circular_pop_up_becomes_a_polygon_that_holds_the_whole_circle(tmp_path, airspace, radius):
    """Issue 24: a 64-gon inside the circle let the circle poke 1.2 m out of it at 1 km, 6 m at 5 km."""
    ce, cn = _circle_file(tmp_path, *POPUP_C, radius)
    change = PopupFolder(tmp_path, airspace.origin).poll()
    (poly,) = change.added.values()
    ang = np.linspace(0.0, 2 * np.pi, 20_000, endpoint=False)
    rim = np.column_stack([ce + radius * np.cos(ang), cn + radius * np.sin(ang)])
    assert shapely.contains_xy(poly, rim[:, 0], rim[:, 1]).all()
    # and not much more than the circle: vertices within a metre of it
    far = np.hypot(*(np.array(poly.exterior.coords) - (ce, cn)).T).max()
    assert far - radius < 1.0


def test_the_gate_judges_a_circular_pop_up_at_its_true_circle(graph, tmp_path):
    """Points just inside the true circle's margin, at every bearing (the mid-edges of an inscribed
    polygon among them), are never sent; points just outside it are."""
    comp, ap = start(graph, replanning=True)
    _circle_file(tmp_path, *POPUP_C, POPUP_R)
    comp.on_popups(ap.t_ms * 1_000_000, PopupFolder(tmp_path, comp.origin).poll())
    from companion.streamer import hold_setpoint

    ang = np.linspace(0.0, 2 * np.pi, 256, endpoint=False)
    for r, sent_expected in ((POPUP_R + MARGIN - 0.02, False), (POPUP_R + MARGIN + 1.5, True)):
        sent_ok = []
        for a in ang:
            e, n = POPUP_C[0] + r * math.cos(a), POPUP_C[1] + r * math.sin(a)
            ap.e, ap.n = e, n  # the vehicle at the point: the way is empty, only the point is judged
            comp.on_message(ap.envelope(ap.position()))
            out = comp._emit(ap.t_ms * 1_000_000, hold_setpoint(0, e, n, 30.0, 0.0))
            pts = setpoints(out)
            sent_ok.append(len(pts) and math.hypot(pts[0][0] - e, pts[0][1] - n) < 0.05)
        assert all(bool(s) is sent_expected for s in sent_ok), (r, sent_ok.count(True))


def test_a_circular_pop_up_across_the_route_is_flown_round_at_its_true_circle(graph, airspace, tmp_path):
    """In flight (lock step with the simulator): every setpoint after the zone is taken keeps the margin
    from the true circle, read back from the MAVLink fields as ArduPilot reads LOCAL_NED."""
    from scenarios import fly_lockstep

    assert Point(420.0, 330.0).buffer(70.0).distance(Point(900.0, 700.0)) > MARGIN  # the target stays reachable
    folder = tmp_path / "popups"
    folder.mkdir()
    sent = []

    class Capture:
        def on_received(self, env): pass
        def on_sent(self, msg, raw, t_ns): sent.append((t_ns, msg))
        def on_event(self, ev): pass

    def drop(sim, link, t):
        if t >= 4.0 and not (folder / "circle.geojson").exists():
            _circle_file(folder, 420.0, 330.0, 70.0)

    comp, _ = fly_lockstep(graph, airspace, duration_s=240.0, observer=Capture(), on_step=drop,
                           setup=lambda c: setattr(c, "popups", PopupFolder(folder, airspace.origin)))
    taken = [e for e in comp.events if e.kind == "popup" and e.data.get("action") == "restrict"]
    assert len(taken) == 1
    o = airspace.origin
    ned = np.array([(m.x, m.y) for t, m in sent if t > taken[0].t_ns and isinstance(m, M.SetPositionTargetLocalNed)])
    lsf = 0.011131884502145034  # m per 1e-7 deg (ArduPilot's LOCATION_SCALING_FACTOR)
    lat = o.lat_deg + ned[:, 0] / lsf * 1e-7
    lon = o.lon_deg + ned[:, 1] / (lsf * np.cos(np.radians((lat + o.lat_deg) / 2))) * 1e-7
    e, n, _ = pymap3d.geodetic2enu(lat, lon, o.alt_m, o.lat_deg, o.lon_deg, o.alt_m)
    assert len(e) > 100
    assert (np.hypot(e - 420.0, n - 330.0) > 70.0 + MARGIN).all()
    assert comp.state is State.ARRIVED


# -- the way's clearance -----------------------------------------------------------------------------

from hypothesis import given, settings, strategies as st  # noqa: E402

from companion.space import FlightSpace  # noqa: E402
from test_safety import DOMAIN  # noqa: E402


@pytest.fixture(scope="module")
def space(graph):
    return FlightSpace.of(graph)


@settings(max_examples=150, deadline=None)
@given(pts=st.lists(st.tuples(st.floats(-50, 1050), st.floats(-50, 850)), min_size=2, max_size=5),
       floor=st.sampled_from([-0.125, -3.0, 0.0]), stride=st.sampled_from([1, 4, 16]))
def test_a_ways_clearance_is_a_certified_bound_and_not_a_timid_one(space, pts, floor, stride):
    """Against the exact least distance of the polyline to the test's own zones and domain edge: the
    bound is never above it, and a way clear by half a metre more than the floor is never refused."""
    line = LineString(pts)
    if line.length < 1.0:
        return
    # samples 0.25 m apart or less on every segment, its vertices among them (the way is the polyline
    # through the samples, so it must pass through the line's corners to be the line)
    pts_a = np.asarray(line.coords, float)
    samples = np.vstack([np.linspace(a, b, int(np.ceil(np.hypot(*(b - a)) / 0.25)) + 1)[:-1]
                         for a, b in zip(pts_a[:-1], pts_a[1:])] + [pts_a[-1:]])
    k = len(samples)
    way = np.column_stack([samples, np.full(k, 30.0)])
    both = space.way_clearance(np.stack([way, way[::-1]]), floor, stride=stride)  # several ways in one call
    lb = both[0]
    if lb > floor:
        assert both[1] > floor  # the same way backwards (its coarse samples differ)
    exact = min(shapely.distance(ZONES, line), shapely.distance(DOMAIN.exterior, line)) - MARGIN
    if not shapely.contains(DOMAIN, line) or shapely.intersects(ZONES, line):
        exact = -MARGIN  # at least this deep somewhere (the exact depth is less)
    assert lb <= exact + 1e-6
    if exact > floor + 0.5:
        assert lb > floor


def test_a_new_target_across_a_zone_from_the_last_one_is_reached_by_way_of_the_vehicle(graph):
    """ArduCopter shapes its own target from the last one it was sent towards a new one: a replan that
    moves the target across a zone leads it (and the vehicle behind it) across. The last target sent is
    north of circle C, the vehicle has been blown south-west of it, and the new trajectory runs east from
    there: every target sent is joined to the one before by a segment clear of every margin, or is a
    hold where the vehicle is (which brings the autopilot's own target back the way it came)."""
    comp, ap = start(graph, replanning=False, east=250.0, north=600.0)
    comp.streamer.set_trajectory(straight(250.0, 600.0, 0.0, 200.0), ap.t_ms * 1_000_000, np.array([250.0, 600.0]),
                                 v_start=5.0)
    for _ in range(10):
        ap.step()
    first = len(setpoints(ap.sent))
    last = setpoints(ap.sent)[-1]
    assert abs(last[1] - 600.0) < 1.0 and 250.0 < last[0] < 320.0  # the last target: north of C
    ap.e, ap.n = 100.0, 300.0
    comp.on_message(ap.envelope(ap.position()))
    comp.streamer.set_trajectory(straight(100.0, 300.0, 0.0, 400.0), ap.t_ms * 1_000_000, np.array([100.0, 300.0]),
                                 v_start=5.0)
    at_vehicle = []
    for _ in range(30):
        vehicle = (ap.e, ap.n)
        out = ap.step()
        at_vehicle += [bool(np.hypot(*(p - vehicle)) < 0.05) for p in setpoints(out)]
    sps = setpoints(ap.sent)
    assert len(sps) - first >= 25
    crossing = _segments_not_free(sps[first - 1:-1], sps[first:])
    assert crossing[0] and at_vehicle[0]  # the first: a hold where the vehicle is
    assert not (crossing & ~np.array(at_vehicle)).any()
    assert sps[-1][0] > 120.0  # and it flies on along the new trajectory
