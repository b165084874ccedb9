"""Where the companion holds: a plane's hold point leaves room for the circle it flies round it.

The test plays the autopilot: it writes HEARTBEAT, PARAM_VALUE and GLOBAL_POSITION_INT itself
(pymap3d about the airspace origin) and reads the hold off the wire (:class:`scenarios.Wire`: a
plane's DO_REPOSITION point). Zones are small_airspace's shapes written out again (shapely)."""

from __future__ import annotations

import pymap3d
import shapely
from shapely.geometry import Point, Polygon, box

from companion import messages as M
from companion.core.base import PLANE_HOLD_RADII
from companion.core.loop import Companion
from companion.settings import CompanionSettings
from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner
from scenarios import Wire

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
