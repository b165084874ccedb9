"""Pop-up no-fly zones on a stored graph: arcs closed without a rebuild, replans around them, expiry.

The oracle is shapely on dense samples of the polynomials (evaluated here, not with cpgplan's
helpers) against the zone polygon the test makes itself, grown by the margin."""

import numpy as np
import pytest
from shapely.geometry import Polygon, box

from cpgplan.errors import CpgError
from cpgplan.graph.storage import CoreGraph
from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner
from cpgplan.query.results import QueryStatus
from cpgplan.query.search import NO_TABLE, astar, transpose

MARGIN = 10.0  # the small airspace's (tests/scenarios.small_airspace)
START, GOAL = Pose2D.from_compass(50, 60, 45), Pose2D.from_compass(950, 740, 0)


def _dense(x0, y0, th, L, coef, n=129):
    u = np.linspace(0, 1, n)
    y = np.polynomial.polynomial.polyval(u, np.atleast_2d(coef).T)
    x = np.asarray(L)[:, None] * u[None]
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    return np.stack([x0[:, None] + x * c - y * s, y0[:, None] + x * s + y * c], -1)  # (k, n, 2)


def _min_dist(pts, poly):
    import shapely

    return shapely.distance(poly, shapely.points(pts.reshape(-1, 2))).reshape(pts.shape[:2]).min(1)


def _route_samples(traj):
    t = traj
    return _dense(t.x0, t.y0, t.theta, t.chord, t.coef).reshape(-1, 2)


@pytest.fixture(scope="module")
def stored(graph, tmp_path_factory):
    return CoreGraph.load(graph.save(tmp_path_factory.mktemp("g") / "g.npz"))


def _zone_across(traj, size=60.0):
    """A square zone centred on the route's middle."""
    mid = traj.position([traj.length_m / 2])[0]
    return box(mid[0] - size / 2, mid[1] - size / 2, mid[0] + size / 2, mid[1] + size / 2)


def test_a_zone_across_the_route_is_flown_around_and_its_expiry_restores_the_route(stored):
    pl = Planner(stored)
    before = pl.plan(START, GOAL, improve=False)
    assert before
    zone = _zone_across(before.trajectory)
    assert _min_dist(_route_samples(before.trajectory)[None], zone)[0] == 0.0  # the route runs through it
    pl.restrict("tfr", zone)
    after = pl.plan(START, GOAL)
    assert after and after.length_m > before.length_m
    assert _min_dist(_route_samples(after.trajectory)[None], zone)[0] > MARGIN
    pl.set_goal(GOAL)
    replanned = pl.replan(START)  # the cached-goal path, on distances made under the zone
    assert replanned.cost == pytest.approx(after.cost, rel=1e-12)
    assert pl.lift("tfr") and not pl.lift("tfr")
    again = pl.plan(START, GOAL, improve=False)
    assert again.cost == pytest.approx(before.cost, rel=1e-12)


def test_every_arc_that_enters_the_grown_zone_is_closed_and_every_reopened_one_is_clear(stored):
    pl = Planner(stored)
    zone = Polygon([(420, 420), (520, 400), (500, 520), (430, 500)])
    pl.restrict("z", zone, reopen=False)
    closed_first = ~pl._enabled.copy()
    pl.reopen("z")
    closed = ~pl._enabled
    ids = np.arange(stored.n_arcs)
    d = _min_dist(_dense(*stored.arc_columns(ids)), zone)
    assert (closed[d < MARGIN]).all()  # no arc that may enter the zone stays open
    assert (closed <= closed_first).all() and closed.sum() < closed_first.sum()  # reopening proved some clear
    assert (d[closed_first & ~closed] > MARGIN - 1e-6).all()
    assert closed.sum() <= 1.5 * (d < MARGIN + 5).sum() + 10  # and not every nearby arc stays closed


def test_start_inside_a_pop_up_zone_is_blocked_with_its_name(stored):
    pl = Planner(stored)
    pl.restrict("hospital", box(20, 30, 90, 100))
    r = pl.plan(START, GOAL)
    assert r.status is QueryStatus.START_BLOCKED and "hospital" in r.reason


def test_goal_arcs_through_a_new_zone_are_dropped(stored):
    pl = Planner(stored)
    pl.set_goal(GOAL)
    assert pl.replan(START)
    pl.restrict("ring", box(880, 650, 1000, 800).difference(box(930, 720, 970, 760)))
    r = pl.replan(START, search_if_stale=True)
    # the goal sits in the ring's 40 m hole (20 m free within the margin): no arc of the goal's leaves it
    assert r.status is QueryStatus.GOAL_BLOCKED and r.reason.endswith("past the pop-up zones"), r.reason


def test_bad_polygons_are_refused_with_a_message(stored):
    pl = Planner(stored)
    with pytest.raises(CpgError, match="not a valid polygon"):
        pl.restrict("bow", Polygon([(0, 0), (10, 10), (10, 0), (0, 10)]))


def test_astar_equals_dijkstra_on_random_queries(stored):
    """A* (goal-directed, with arc masks) gives the exact optimum of a full Dijkstra."""
    rng = np.random.default_rng(3)
    ip, dst, w, xy = stored.indptr, stored.dst, stored.length, stored.nodes.xy
    enabled = rng.random(stored.n_arcs) > 0.2
    it, st, at = transpose(ip, dst)
    order = np.argsort(dst, kind="stable")  # the transpose by its definition: arcs grouped by end node, in order
    assert (at == order).all() and (st == stored.src[order]).all() and (it[1:] == np.cumsum(np.bincount(dst))).all()
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    # the oracle: scipy's Dijkstra on the transposed graph of the open arcs only, made here from (src, dst)
    masked = csr_matrix((w[enabled], (dst[enabled], stored.src[enabled])), shape=(stored.n_nodes,) * 2)
    for _ in range(30):
        s, t = rng.integers(0, stored.n_nodes, 2)
        dist = dijkstra(masked, indices=t)  # scipy's, on the transpose with closed arcs removed
        goal_w = np.full(stored.n_nodes, np.inf)
        goal_w[t] = 0.0
        cost, k, path, _ = astar(ip, dst, w, enabled, xy, 1.0, np.array([s]), np.array([0.0]), goal_w,
                                 xy[t, 0], xy[t, 1], NO_TABLE)
        if not np.isfinite(dist[s]):
            assert not np.isfinite(cost)
            continue
        assert cost == pytest.approx(dist[s], rel=1e-12)
        assert path[0] == s and path[-1] == t and k == 0
        ids = stored.arc_ids(path[:-1], path[1:])
        assert enabled[ids].all() and (stored.src[ids] == path[:-1]).all() and (dst[ids] == path[1:]).all()
        assert w[ids].sum() == pytest.approx(cost, rel=1e-12)


# -- in flight: a zone dropped into the companion's watched folder ---------------------------
def _fly_with_popup(graph, airspace, tmp_path, zone_at, duration_s):
    """Lock-step flight (simulator over loopback UDP) with a watched folder; 6 s in, the polygon
    ``zone_at(east, north)`` (ENU m, from the vehicle's position then) is written into it as GeoJSON.
    Returns (companion, zone, the setpoints sent after the companion took it (E, N) m, the track
    after it (E, N) m, the STATUSTEXTs sent)."""
    import json

    import pymap3d

    from companion import messages as M
    from companion.popups import PopupFolder
    from scenarios import fly_lockstep

    o = airspace.origin
    folder = tmp_path / "popups"
    folder.mkdir()
    sent, track, zone = [], [], []

    class Capture:
        def on_received(self, env): pass
        def on_sent(self, msg, raw, t_ns): sent.append((t_ns, msg))
        def on_event(self, ev): pass

    def drop(sim, link, t):
        track.append((t * 1e9, sim.state.east_m, sim.state.north_m))
        if t >= 6.0 and not zone:
            zone.append(zone_at(sim.state.east_m, sim.state.north_m))
            lat, lon, _ = pymap3d.enu2geodetic(*np.array(zone[0].exterior.coords).T, 0.0, o.lat_deg, o.lon_deg, o.alt_m)
            f = {"type": "Feature", "properties": {},
                 "geometry": {"type": "Polygon", "coordinates": [np.column_stack([lon, lat]).tolist()]}}
            (folder / ".tfr.tmp").write_text(json.dumps({"type": "FeatureCollection", "features": [f]}))
            (folder / ".tfr.tmp").rename(folder / "tfr.geojson")  # atomically, as the README asks

    comp, _ = fly_lockstep(graph, airspace, duration_s=duration_s, observer=Capture(), on_step=drop,
                           setup=lambda c: setattr(c, "popups", PopupFolder(folder, o)))
    taken = [e for e in comp.events if e.kind == "popup" and e.data.get("action") == "restrict"]
    assert len(taken) == 1 and taken[0].data["closed_arcs"] > 0
    t_taken = taken[0].t_ns
    assert t_taken <= 6.5e9  # read within a poll or two of the write
    # MAV_FRAME_LOCAL_NED: x north, y east of the EKF origin (the simulator puts it at the airspace's origin),
    # as ArduPilot reads them (Location::offset: 1e-7 deg per LOCATION_SCALING_FACTOR m, east scaled by the
    # cosine of the mid latitude), then ENU with pymap3d
    ned = np.array([(m.x, m.y) for t, m in sent if t > t_taken and isinstance(m, M.SetPositionTargetLocalNed)])
    lsf = 0.011131884502145034  # m per 1e-7 deg (ArduPilot's LOCATION_SCALING_FACTOR)
    lat = o.lat_deg + ned[:, 0] / lsf * 1e-7
    lon = o.lon_deg + ned[:, 1] / (lsf * np.maximum(np.cos(np.radians((lat + o.lat_deg) / 2)), 0.01)) * 1e-7
    e, n, _ = pymap3d.geodetic2enu(lat, lon, o.alt_m, o.lat_deg, o.lon_deg, o.alt_m)
    pts = np.column_stack([e, n])
    flown = np.array([(e, n) for t, e, n in track if t > t_taken])
    texts = [m.text for t, m in sent if isinstance(m, M.StatusText)]
    return comp, zone[0], pts, flown, texts


def test_a_zone_popping_up_across_the_path_in_flight_is_flown_around(graph, airspace, tmp_path):
    """A zone written across the path ahead: every setpoint sent after the companion took it keeps
    the margin from it (read here from the MAVLink fields), the vehicle never enters it, it arrives."""
    import shapely

    first = Planner(graph).plan(Pose2D.from_compass(100.0, 100.0, 45.0), Pose2D.from_compass(900.0, 700.0, 45.0))
    ahead = _zone_across(first.trajectory, 70.0)
    comp, zone, pts, flown, texts = _fly_with_popup(graph, airspace, tmp_path, lambda e, n: ahead, 150.0)
    assert len(pts) > 100
    d = shapely.distance(zone, shapely.points(pts))
    assert d.min() > MARGIN - 0.01, d.min()
    assert shapely.distance(zone, shapely.points(flown)).min() > 0.0
    assert comp.state.name == "ARRIVED"
    # taken and replanned at once: in the same loop turn, a replan around the zone (its path, read
    # here with shapely, keeps the margin), announced once (how long it takes: the benchmark)
    t_taken = next(e.t_ns for e in comp.events if e.kind == "popup")
    replans = [e for e in comp.events if e.kind == "replan" and e.data["trigger"] == "pop-up zone"]
    assert len(replans) == 1 and replans[0].t_ns == t_taken and replans[0].data["status"] == "ok"
    assert shapely.distance(zone, shapely.points(replans[0].data["path"])).min() > MARGIN - 0.01
    assert texts.count("CPG: pop-up zone tfr: replanning") == 1


def test_a_zone_popping_up_on_the_vehicle_is_left_by_the_nearest_way_and_the_flight_goes_on(graph, airspace, tmp_path):
    """A zone (with its margin) arrives around the flying vehicle: it leaves it towards the nearest
    free point, as after a gust, and still arrives; no setpoint is ever sent inside the zone itself
    (docs/popup-zones.md), only inside its margin while it leaves."""
    import shapely

    comp, poly, pts, after, _ = _fly_with_popup(graph, airspace, tmp_path,
                                                lambda e, n: box(e - 12, n - 30, e + 40, n + 30), 260.0)
    depth = -shapely.distance(poly.exterior, shapely.points(after)) * shapely.contains_xy(poly, after[:, 0], after[:, 1])
    out_at = np.argmax(depth == 0)
    assert depth[out_at] == 0 and out_at * 0.02 < 15.0  # out of the zone within 15 s
    assert (depth[out_at:] == 0).all()  # and it stays out
    assert comp.state.name == "ARRIVED", [e.text for e in comp.events if e.kind != "param"][-25:]
    assert len(pts) > 100
    assert not shapely.intersects(poly, shapely.points(pts)).any()  # not even on its boundary


def test_the_component_shortcut_never_calls_a_joined_pair_unreachable(stored):
    """Planner._may_join (weak components, labelled once) may only say False when no path exists:
    on a graph whose east part is cut off (every arc touching it removed), it says False exactly for
    the pairs the test's own Dijkstra (scipy, on a matrix built here) finds no path between, and a
    query from the west to the isolated east is answered unreachable without a search."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    g = stored
    east = g.nodes.xy[:, 0] > 700.0
    keep = ~(east[g.src] | east[g.dst])
    cut = CoreGraph(g.airspace, g.nodes, g.dst[keep], g.length[keep], g.grid, g.settings, src=g.src[keep],
                    coef=g.coef[keep])
    pl = Planner(cut)
    m = csr_matrix((cut.length, (cut.src, cut.dst)), shape=(g.n_nodes, g.n_nodes))
    rng = np.random.default_rng(8)
    a = rng.integers(0, g.n_nodes, 40)
    b = rng.integers(0, g.n_nodes, 40)
    reach = np.isfinite(dijkstra(m, indices=a)[:, b])  # (40, 40)
    for i in range(40):
        for j in range(40):
            if not pl._may_join(a[i:i + 1], b[j:j + 1]):
                assert not reach[i, j]
    assert not pl._may_join(np.nonzero(~east)[0][:50], np.nonzero(east)[0][:50])
    assert pl._may_join(np.nonzero(~east)[0][:50], np.nonzero(~east)[0][-50:])
