"""Dubins lower bounds and the lazy QP enlargement they allow."""

import math

import numpy as np
import pytest

from cpgplan.arcs.cubic import ArcSettings, solve_arcs
from cpgplan.arcs.connect import connect, connect_best
from cpgplan.arcs.bounds import arc_length_lower_bound, dubins_length
from cpgplan.arcs.polynomials import arc_length
from cpgplan.arcs.sides import SideZones
from cpgplan.airspace.clearance import ClearanceGrid


def test_straight_and_u_turn_lengths():
    assert dubins_length(np.array([500.0]), np.array([0.0]), np.array([0.0]), 100.0)[0] == pytest.approx(500.0)
    # heading north at (0, 0) to heading south at (2R, 0): a half circle to the right, πR
    assert dubins_length(np.array([200.0]), np.array([math.pi / 2]), np.array([-math.pi / 2]), 100.0)[0] == \
        pytest.approx(math.pi * 100.0)
    # a quarter circle: (0, 0) heading east... to (R, R) heading north, chord √2 R at 45° — in the chord frame
    # α = -45°, β = +45°
    assert dubins_length(np.array([math.sqrt(2) * 100.0]), np.array([-math.pi / 4]), np.array([math.pi / 4]),
                         100.0)[0] == pytest.approx(math.pi / 2 * 100.0)


def test_the_bound_is_below_every_solved_curvature_limited_arc_and_not_just_the_chord():
    rng = np.random.default_rng(2)
    n = 400
    L = rng.uniform(300.0, 4000.0, n)
    m0, m1 = np.tan(rng.uniform(-1.2, 1.2, n)), np.tan(rng.uniform(-1.2, 1.2, n))
    b = solve_arcs(ArcSettings(order=6, min_radius_m=300.0), L, m0, m1)
    assert b.ok.sum() > 100
    true = arc_length(L[b.ok], b.coef[b.ok])
    lb = arc_length_lower_bound(L[b.ok], m0[b.ok], m1[b.ok], 300.0)
    assert (lb <= true).all()
    assert np.median((lb - L[b.ok]) / (true - L[b.ok])) > 0.3  # it captures much of the turning


def test_against_ompl_dubins_when_installed():
    ob = pytest.importorskip("ompl.base")
    space = ob.DubinsStateSpace(100.0)
    rng = np.random.default_rng(7)
    for _ in range(50):
        d, a, b = rng.uniform(1, 800), rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi)
        s1, s2 = space.allocState(), space.allocState()
        s1.setXY(0.0, 0.0), s1.setYaw(a), s2.setXY(d, 0.0), s2.setYaw(b)
        assert dubins_length(np.array([d]), np.array([a]), np.array([b]), 100.0)[0] == \
            pytest.approx(space.distance(s1, s2), rel=1e-9, abs=1e-6)


def _ell_airspace():
    from shapely.geometry import Polygon, box

    from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone
    from cpgplan.geodesy import GeoOrigin

    ell = Polygon([(550, 150), (800, 150), (800, 300), (650, 300), (650, 600), (550, 600)])
    return Airspace(GeoOrigin(47.4, 8.5, 400), box(0, 0, 1000, 800), polygons=(PolygonZone(ell, "L"),),
                    circles=(CircleZone(300, 450, 120, "C"),), margin_m=10)


@pytest.mark.parametrize("order, n", [(6, 60), (3, 400)])
@pytest.mark.parametrize("seed", [0, 1])
def test_lazy_enlargement_equals_the_full_one(seed, order, n):
    """connect_best poses QPs only while they can win (cubic arcs: checks them in order of total,
    after passing over those the first look refuses), and finds the best total of a full connect."""
    air = _ell_airspace()
    grid = ClearanceGrid.build(air)
    s = ArcSettings(order=order, min_radius_m=60.0 if order > 3 else 0.0)
    zones = SideZones.from_airspace(air, s.side_pad_m)
    rng = np.random.default_rng(seed)
    for _ in range(8):
        x0, y0 = np.full(n, rng.uniform(50, 450)), np.full(n, rng.uniform(50, 250))
        ex, ey = rng.uniform(50, 950, n), rng.uniform(50, 750, n)
        theta, chord = np.arctan2(ey - y0, ex - x0), np.hypot(ex - x0, ey - y0)
        m0, m1 = np.tan(rng.uniform(-1.2, 1.2, n)), np.tan(rng.uniform(-1.2, 1.2, n))
        extra = rng.uniform(0, 500, n)
        full = connect(air, grid, zones, s, x0, y0, theta, chord, m0, m1)
        lazy = connect_best(air, grid, zones, s, x0, y0, theta, chord, m0, m1, extra)
        ok = np.nonzero(full.ok)[0]
        if len(ok) == 0:
            assert lazy is None
            continue
        k, coef, length = lazy
        assert full.ok[k]
        assert length + extra[k] == pytest.approx((full.length + extra[ok]).min(), rel=1e-12)


def test_lazy_full_query_on_a_qp_graph_equals_the_full_enlargement():
    """Planner.plan on an order-6 graph solves only the end QPs that can win; its paths cost what the
    full enlargement (every goal arc solved, then Dijkstra) gives, and are as safe; with the turning fans
    too (the lazy loop's fan candidates against the replan's)."""
    from shapely.geometry import Polygon, box

    from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone
    from cpgplan.graph.build import build_graph
    from cpgplan.geodesy import GeoOrigin
    from cpgplan.graph.nodes import NodeRules
    from cpgplan.poses import Pose2D
    from cpgplan.query.planner import Planner
    from cpgplan.graph.sigma import Sigma

    ell = Polygon([(550, 150), (800, 150), (800, 300), (650, 300), (650, 600), (550, 600)])
    air = Airspace(GeoOrigin(47.4, 8.5, 400), box(0, 0, 1000, 800), polygons=(PolygonZone(ell, "L"),),
                   circles=(CircleZone(300, 450, 120, "C"),), margin_m=10)
    rules = NodeRules(directions=8, grid_spacing_m=200, contour_offset_m=30, contour_spacing_m=200,
                      min_separation_m=60, compat_distance_m=10)
    g, _ = build_graph(air, rules, Sigma(400, 70, 10), ArcSettings(order=6, min_radius_m=60), workers=1)
    zones = ell.buffer(10 - 1e-6).union(box(0, 0, 1000, 800).exterior.buffer(10 - 1e-6))
    rng = np.random.default_rng(4)
    plain, fanned, n_ok, n_fans = Planner(g, fans=False), Planner(g), 0, 0
    for _ in range(30):
        a, b = rng.uniform([20, 20], [980, 780], (2, 2))
        start, goal = Pose2D(*a, rng.uniform(-np.pi, np.pi)), Pose2D(*b, rng.uniform(-np.pi, np.pi))
        # (with fans where a replan uses them too: the goal behind the start)
        fans = fanned._goal_behind(start, goal)
        n_fans += fans
        r = (fanned if fans else plain).plan(start, goal, improve=False)
        full = Planner(g, fans=fans)
        full.set_goal(goal)
        f = full.replan(start)
        assert bool(r) == bool(f), (r.reason, f.reason)  # (both blocked: either end may be named first)
        if r:
            n_ok += 1
            assert r.cost == pytest.approx(f.cost, rel=1e-9)
            pts = r.trajectory.sample(2.0)
            import shapely
            assert not shapely.intersects(zones, shapely.points(pts)).any()
            assert shapely.distance(shapely.Point(300, 450), shapely.points(pts)).min() > 130 - 1e-6
    assert n_ok >= 5 and n_fans >= 5


def test_the_first_look_refuses_only_arcs_the_proof_refuses():
    """surely_inadmissible (the proof's first look alone) flags only arcs that admissible() refuses,
    and on random arcs across two zones a good share of those."""
    from cpgplan.arcs.admissibility import admissible, surely_inadmissible
    from cpgplan.arcs.cubic import solve_arcs

    air = _ell_airspace()
    grid = ClearanceGrid.build(air)
    rng = np.random.default_rng(3)
    n = 3000
    x0, y0 = rng.uniform(0, 1000, n), rng.uniform(0, 800, n)
    ex, ey = rng.uniform(0, 1000, n), rng.uniform(0, 800, n)
    theta, chord = np.arctan2(ey - y0, ex - x0), np.hypot(ex - x0, ey - y0)
    b = solve_arcs(ArcSettings(), chord, np.tan(rng.uniform(-1.2, 1.2, n)), np.tan(rng.uniform(-1.2, 1.2, n)))
    k = np.nonzero(b.ok)[0]
    surely = surely_inadmissible(grid, x0[k], y0[k], theta[k], chord[k], b.coef[k])
    ok = admissible(air, grid, x0[k], y0[k], theta[k], chord[k], b.coef[k])
    assert not (surely & ok).any()
    assert surely.sum() > 0.5 * (~ok).sum()
