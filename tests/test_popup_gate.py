"""Pop-up zones in the setpoint gate: once the companion has taken a pop-up zone, no setpoint inside
it or its margin goes out, whatever trajectory is being flown (one kept because the replan around the
zone failed, planned before the zone came).

Zones are the test's own shapely polygons, written to the pop-up folder as GeoJSON with pymap3d;
setpoints are read off the wire as ArduCopter reads them (:class:`scenarios.Wire`)."""

from __future__ import annotations

import json

import numpy as np
import pymap3d
import shapely
from shapely.geometry import Point, Polygon, box

from companion.popups import PopupFolder
from companion.space import FlightSpace
from cpgplan.query.planner import Planner
from scenarios import Wire, fly_lockstep

MARGIN = 10.0  # small_airspace's
WALL = box(-50.0, 380.0, 1050.0, 420.0)  # across the whole domain (0..1000 m east), between start and target
STATIC = shapely.union_all([Polygon([(550, 150), (800, 150), (800, 300), (650, 300), (650, 600), (550, 600)]),
                            Point(300, 450).buffer(120.0, 256)])  # small_airspace's zones, written out again


def write_zone(folder, name: str, polygon: Polygon, origin) -> None:
    """``polygon`` (ENU m about ``origin``) as a GeoJSON file in the pop-up folder, written atomically."""
    e, n = np.asarray(polygon.exterior.coords).T
    lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, origin.lat_deg, origin.lon_deg, origin.alt_m)
    ring = np.column_stack([lon, lat]).tolist()
    doc = {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {},
                                                      "geometry": {"type": "Polygon", "coordinates": [ring]}}]}
    tmp = folder / f".{name}.tmp"
    tmp.write_text(json.dumps(doc))
    tmp.rename(folder / f"{name}.geojson")


def test_a_wall_no_replan_can_pass_stops_the_kept_trajectory_at_its_margin(graph, airspace, tmp_path):
    """A pop-up wall across the domain, 6 s into the flight: no path passes it, so the replan fails and
    the trajectory being flown (through the wall) is kept, then the vehicle holds short of the wall and
    retries from there. No setpoint sent after the zone was taken is within the margin of the wall
    (the holds included: at a point outside it), and the vehicle does not arrive (the target is beyond it)."""
    o = airspace.origin
    folder = tmp_path / "popups"
    folder.mkdir()
    wire = Wire(o.lat_deg, o.lon_deg, o.alt_m)

    track = []

    def on_step(sim, link, t):
        track.append((sim.state.east_m, sim.state.north_m))
        if 6.0 <= t < 6.02:
            write_zone(folder, "wall", WALL, o)

    comp, _ = fly_lockstep(graph, airspace, duration_s=90.0, observer=wire, on_step=on_step,
                           setup=lambda c: setattr(c, "popups", PopupFolder(folder, o)))
    taken = [e.t_ns for e in comp.events if e.kind == "popup" and e.data.get("action") == "restrict"]
    assert len(taken) == 1
    pts = np.array(wire.setpoints)[np.array(wire.times) > taken[0]]
    assert len(pts) > 100
    assert shapely.distance(WALL, shapely.points(pts[:, :2])).min() > MARGIN - 0.01
    assert comp.state.name != "ARRIVED"
    # and the vehicle itself stops short: the kept trajectory is left as soon as the wall is taken (it
    # was kept until its setpoints reached the margin, and the copter, at 7 m/s, overshot 2 m into the wall)
    assert not shapely.intersects(WALL, shapely.points(np.array(track))).any()


def test_the_flight_space_clearance_the_gate_reads_sees_a_pop_up_zone(graph):
    """FlightSpace.clearance (what the gate reads) with a pop-up zone against shapely: its sign is that
    of the signed distance to the nearer zone (or the domain's edge) minus the margin; outside the
    pop-up zone it is never more than that distance (the grid's bound where positive, else exact)."""
    pl = Planner(graph)
    zone = Polygon([(380, 120), (470, 110), (460, 220), (400, 200)])
    space = FlightSpace(graph, graph.airspace, None, (pl.restrict("z", zone),))
    rng = np.random.default_rng(24)
    xy = np.vstack([rng.uniform([330, 60], [520, 270], (400, 2)), [[420, 160], [300, 450]]])
    got = space.clearance(np.column_stack([xy, np.full(len(xy), 30.0)]))
    pts = shapely.points(xy)
    signed = lambda shape: np.where(shapely.contains(shape, pts), -shapely.distance(shape.boundary, pts),  # noqa: E731
                                    shapely.distance(shape, pts)) - MARGIN
    want = np.minimum(signed(zone), signed(STATIC))
    want = np.minimum(want, shapely.distance(box(0, 0, 1000, 800).boundary, pts) - MARGIN)
    inside = shapely.contains(zone, pts)
    assert inside.sum() > 50 and inside[-2] and not inside[-1]
    assert ((got > 0) == (want > 0)).all()  # the sign, exact: what the gate decides by
    assert (got[~inside] <= want[~inside] + 1e-6).all()  # never more clearance than there is
    assert (got[inside] <= -MARGIN).all()  # in the pop-up zone: at least the margin deep (its depth is not measured)
