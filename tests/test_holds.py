"""Holds: where the companion holds (a plane's hold point leaves room for the circle it flies round it)
and when it ends one (hold <-> fly hysteresis, issue 29: ArduCopter SITL in wind switched between
"blown deep into a zone margin: holding outside it" and "path found: flying" every 0.5 s for 6 s; a
hold entered in a margin now ends only once the vehicle is out of every margin, and not before
HOLD_MIN_DWELL_S; each change is said once).

The test plays the autopilot: it writes HEARTBEAT, PARAM_VALUE and GLOBAL_POSITION_INT itself
(pymap3d about the airspace origin) and reads what is sent off the wire (:class:`scenarios.Wire`) or
with test_safety's autopilot. Zones are small_airspace's shapes written out again (shapely)."""

from __future__ import annotations

import numpy as np
import pymap3d
import shapely
from shapely.geometry import Point, Polygon, box

from companion import messages as M
from companion.core.base import HOLD_MIN_DWELL_S, PLANE_HOLD_RADII, State
from companion.core.loop import Companion
from companion.settings import CompanionSettings
from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner
from scenarios import Wire

from test_safety import ZONES, start

MARGIN = 10.0
FORBIDDEN = shapely.union_all([Polygon([(550, 150), (800, 150), (800, 300), (650, 300), (650, 600), (550, 600)]),
                               Point(300, 450).buffer(120.0, 256),
                               box(-1, -1, 1001, 801).difference(box(0, 0, 1000, 800))])  # the zones, the domain's outside
ARDUPLANE_GUIDED = 15


def test_a_plane_holds_its_loiter_circle_and_more_outside_every_margin(graph):
    """A plane 5 m into a zone's margin with replanning off holds; ArduPlane circles the hold point at
    WP_LOITER_RAD (60 m here), so the point is PLANE_HOLD_RADII loiter radii plus escape_clearance_m
    outside every margin: the whole circle, and the overshoot of entering it, clear."""
    o = graph.airspace.origin
    settings = CompanionSettings()
    comp = Companion(Planner(graph), Pose2D.from_compass(900.0, 700.0, 45.0), settings, replanning=False)
    wire = Wire(o.lat_deg, o.lon_deg, o.alt_m)
    east, north, radius = 545.0, 400.0, 60.0  # 5 m west of the L-shaped zone's west edge
    assert shapely.distance(FORBIDDEN, Point(east, north)) == 5.0
    lat, lon, alt = pymap3d.enu2geodetic(east, north, 100.0, o.lat_deg, o.lon_deg, o.alt_m)
    for k in range(20):
        t_ns = (k + 1) * 100_000_000
        for msg in (M.Heartbeat(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED, ARDUPLANE_GUIDED),
                    M.ParamValue("WP_LOITER_RAD", radius),
                    M.GlobalPositionInt(t_ns // 1_000_000, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                                        100_000, 0, 2000, 0, 0)):  # 20 m/s east
            comp.on_message(M.Envelope(msg, 1, 1, t_ns))
        for m in comp.tick(t_ns) + comp.after_tick(t_ns):
            wire.on_sent(m, b"", t_ns)
    assert comp.state.name == "HOLD"
    assert wire.setpoints, "no hold point sent"
    assert PLANE_HOLD_RADII >= 1.0  # (less, and the circle itself would cross the margin)
    need = PLANE_HOLD_RADII * radius + settings.escape_clearance_m
    for e, n, _ in wire.setpoints:
        assert shapely.distance(FORBIDDEN, Point(e, n)) - MARGIN >= need - 0.05  # 1e-7 deg on the wire: cm


def _states(comp):
    return [(e.t_ns * 1e-9, e.data["to"]) for e in comp.events if e.kind == "state"]


def test_a_vehicle_held_deep_in_a_margin_stays_in_hold_until_it_is_out(graph):
    comp, ap = start(graph, replanning=True)
    for _ in range(20):
        ap.step()
    # a gust puts it 7 m deep into circle C's margin (centre (300, 450), radius 120, margin 10) and the
    # wind holds it there for 6 s, whatever it is told
    ap.e, ap.n = 300.0 - 120.0 - MARGIN + 7.0, 450.0
    assert shapely.distance(ZONES, shapely.Point(ap.e, ap.n)) < MARGIN / 2
    n_before, t0 = len(ap.sent), ap.t_ms
    for _ in range(60):
        ap.step(follow=False)
    texts = [m.text for m in ap.sent[n_before:] if isinstance(m, M.StatusText)]
    assert texts == ["CPG: blown deep into a zone margin: holding outside it"[:50]]  # STATUSTEXT: 50 characters
    assert comp.state is State.HOLD
    assert [s for t, s in _states(comp) if t * 1e3 > t0] == ["hold"]  # no flying in between
    # out of the margin again (at the hold point, 2 m outside it): flying again, after the dwell
    held = [e for e in comp.events if e.kind == "state" and e.data["to"] == "hold"][-1].t_ns * 1e-9
    for _ in range(40):
        ap.step()
        if comp.state is State.FLYING:
            break
    assert comp.state is State.FLYING
    resumed = _states(comp)[-1][0]
    assert resumed - held >= HOLD_MIN_DWELL_S
    assert shapely.distance(ZONES, shapely.Point(ap.e, ap.n)) > MARGIN


def test_a_hold_lasts_the_dwell_even_when_a_path_is_found_at_once(graph):
    """A hold for a reason outside the margins (the autopilot left GUIDED and came back) also lasts
    HOLD_MIN_DWELL_S before the flight resumes: no fly/hold flicker on a mode that flickers."""
    comp, ap = start(graph, replanning=True)
    for _ in range(10):
        ap.step()
    t_hold = ap.t_ms * 1e-3
    comp._enter_hold(ap.t_ms * 1_000_000, "no admissible path (test): holding")
    times = []
    for _ in range(40):
        ap.step()
        times.append((ap.t_ms * 1e-3, comp.state))
    first_fly = next(t for t, s in times if s is State.FLYING)
    assert HOLD_MIN_DWELL_S <= first_fly - t_hold <= HOLD_MIN_DWELL_S + 0.6
    assert np.isfinite(first_fly)


def test_a_vehicle_lagging_its_setpoint_at_the_trajectorys_end_is_held_at_the_target(graph):
    """The setpoint reaches the end of a trajectory that ends at the target while the vehicle, which lags
    it (ArduCopter in wind), is 17 m from the target: that is no trajectory ending short of the target.
    The setpoint is held at the target; the loop does not hold where the vehicle is and replan."""
    from test_safety import setpoints, start, straight

    comp, ap = start(graph, replanning=False)
    ap.e, ap.n = 892.0, 685.0  # 15 m beside the last 8 m of the path, 17 m from the target (900, 700)
    comp.streamer.set_trajectory(straight(860.0, 700.0, 0.0, 40.0), ap.t_ms * 1_000_000, np.array([892.0, 700.0]),
                                 v_start=5.0)
    sent = []
    for _ in range(150):
        sent += ap.step(follow=False)
    assert comp.state is State.FLYING
    assert not [e for e in comp.events if "end of trajectory short" in e.text]
    assert np.allclose(setpoints(sent)[-1], (900.0, 700.0), atol=0.1)
