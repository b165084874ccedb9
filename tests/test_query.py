"""Online queries: enlargement, Dijkstra against brute force, statuses, and a property test."""


import numpy as np
import pytest
from hypothesis import assume, HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon, box

from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone
from cpgplan.graph.build import build_graph
from cpgplan.geodesy import GeoOrigin
from cpgplan.graph.nodes import NodeRules
from cpgplan.poses import Pose2D, wrap_angle
from cpgplan.query.planner import Planner
from cpgplan.query.results import QueryStatus
from cpgplan.graph.sigma import Sigma

from checks import dense_path, joint_errors, violations


def test_query_joins_start_and_goal_poses_exactly(graph):
    start, goal = Pose2D.from_compass(50, 60, 45), Pose2D.from_compass(950, 740, 0)
    r = Planner(graph).plan(start, goal)
    assert r, r.reason
    t = r.trajectory
    np.testing.assert_allclose(t.position([0.0])[0], start.xy, atol=1e-6)
    np.testing.assert_allclose(t.position([t.length_m])[0], goal.xy, atol=1e-6)
    assert abs(wrap_angle(t.psi([0.0])[0] - start.psi)) < 1e-9
    assert abs(wrap_angle(t.psi([t.length_m])[0] - goal.psi)) < 1e-9
    assert sum(violations(graph.airspace, dense_path(t)).values()) == 0
    gap, jump = joint_errors(t)
    assert gap < 1e-6 and jump < 1e-9
    assert t.length_m >= np.hypot(*(goal.xy - start.xy))


def test_enlargement_leaves_the_stored_graph_untouched(graph):
    before = {k: getattr(graph, k).copy() for k in ("src", "dst", "length")}
    pl = Planner(graph)
    pl.plan(Pose2D.from_compass(50, 60, 45), Pose2D.from_compass(950, 740, 0))
    pl.plan(Pose2D.from_compass(100, 700, 90), Pose2D.from_compass(900, 100, 180))
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(graph, k), v)


@pytest.mark.parametrize("fans", [False, True])
def test_replan_to_a_cached_goal_equals_a_full_query(graph, fans):
    """Without fans, from three starts; with them, from starts whose goal is behind (where a replan
    turns through its fan, as a full query always may)."""
    goal = Pose2D.from_compass(950, 740, 0)
    pl = Planner(graph, fans=fans, fan_radius_m=30.0)
    pl.set_goal(goal)
    starts = ([Pose2D.from_compass(150, 150, 225), Pose2D.from_compass(900, 80, 180), Pose2D.from_compass(450, 300, 200)]
              if fans else
              [Pose2D.from_compass(50, 60, 45), Pose2D.from_compass(80, 700, 120), Pose2D.from_compass(900, 80, 300)])
    for start in starts:
        assert pl._goal_behind(start, goal) == fans
        a = pl.replan(start)
        b = Planner(graph, fans=fans, fan_radius_m=30.0).plan(start, goal, improve=False)  # (replan does not improve)
        assert a.status == b.status
        if a:
            assert a.length_m == pytest.approx(b.length_m, rel=1e-12)


def test_statuses_for_blocked_and_unreachable_poses(graph):
    pl = Planner(graph)
    ok_pose = Pose2D.from_compass(50, 60, 45)
    r = pl.plan(Pose2D.from_compass(300, 450, 0), Pose2D.from_compass(950, 740, 0))  # start inside circle
    assert r.status is QueryStatus.START_BLOCKED and not r and "zone" in r.reason
    r = pl.plan(ok_pose, Pose2D.from_compass(1200, 400, 0))  # goal outside domain
    assert r.status is QueryStatus.GOAL_BLOCKED and "outside" in r.reason
    r = pl.plan(Pose2D.from_compass(2, 400, 270), Pose2D.from_compass(950, 740, 0))  # points out of the domain
    assert r.status is QueryStatus.START_BLOCKED
    assert r.length_m == float("inf") and r.trajectory is None


def test_dijkstra_equals_brute_force_on_a_tiny_graph():
    air = Airspace(GeoOrigin(0, 0, 0), box(0, 0, 600, 400), circles=(CircleZone(300, 200, 60),), margin_m=5)
    rules = NodeRules(directions=8, explicit=((100, 100), (100, 300), (300, 60), (300, 340), (500, 100), (500, 300)))
    g, _ = build_graph(air, rules, Sigma(450, 90, 5))
    pl = Planner(g)
    start, goal = Pose2D.from_compass(40, 200, 90), Pose2D.from_compass(560, 200, 90)
    res = pl.plan(start, goal, improve=False)  # the search's optimum, before cpgplan.query.improve
    # brute force: every simple path of graph arcs between the enlargement arcs
    sa = pl._arcs(pl._near_nodes(start), start, outgoing=True)
    ga = pl._arcs(pl._near_nodes(goal), goal, outgoing=False)
    into_goal = dict(zip(ga.node.tolist(), ga.length.tolist()))
    out = {}
    for s, d, w in zip(g.src.tolist(), g.dst.tolist(), g.length.tolist()):
        out.setdefault(s, []).append((d, w))
    best = np.inf
    direct = pl._direct(start, goal)
    if len(direct.node):
        best = direct.length[0]

    def dfs(node, cost, seen):
        nonlocal best
        if cost >= best:
            return
        if node in into_goal:
            best = min(best, cost + into_goal[node])
        for d, w in out.get(node, []):
            if d not in seen:
                dfs(d, cost + w, seen | {d})

    for n0, w0 in zip(sa.node.tolist(), sa.length.tolist()):
        dfs(n0, w0, {n0})
    assert np.isfinite(best) and res
    assert res.length_m == pytest.approx(best, rel=1e-12)


# -- property test: random airspaces and poses --------------------------------
@st.composite
def scenarios(draw):
    W, H = 800.0, 600.0
    circles, polys = [], []
    for _ in range(draw(st.integers(0, 2))):
        circles.append(CircleZone(draw(st.floats(150, W - 150)), draw(st.floats(150, H - 150)),
                                  draw(st.floats(20, 90))))
    for _ in range(draw(st.integers(0, 2))):
        x, y = draw(st.floats(100, W - 250)), draw(st.floats(100, H - 250))
        w, h = draw(st.floats(30, 150)), draw(st.floats(30, 150))
        notch = draw(st.booleans())
        ring = [(x, y), (x + w, y), (x + w, y + h), (x, y + h)]
        if notch:  # an L shape: non-convex
            ring = [(x, y), (x + w, y), (x + w, y + h / 2), (x + w / 2, y + h / 2), (x + w / 2, y + h), (x, y + h)]
        polys.append(PolygonZone(Polygon(ring)))
    air = Airspace(GeoOrigin(draw(st.floats(-60, 60)), draw(st.floats(-170, 170)), 0.0),
                   box(0, 0, W, H), tuple(polys), tuple(circles), margin_m=draw(st.floats(0, 15)))
    poses = []
    for _ in range(2):
        poses.append(Pose2D(draw(st.floats(10, W - 10)), draw(st.floats(10, H - 10)), draw(st.floats(-np.pi, np.pi))))
    return air, poses[0], poses[1]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_every_returned_path_stays_in_the_domain_and_out_of_every_zone(scn):
    air, start, goal = scn
    g, _ = build_graph(air, NodeRules(directions=12, grid_spacing_m=110, contour_offset_m=20,
                                      contour_spacing_m=100, min_separation_m=40, compat_distance_m=5),
                       Sigma(350, 70, 10))
    r = Planner(g).plan(start, goal)
    if not r:  # the goal (its pose, then its arcs) is judged first, then the start
        assert r.trajectory is None and r.length_m == float("inf")
        goal_out, start_out = (sum(violations(air, p.xy[None], tol=0.0).values()) > 0 for p in (goal, start))
        if goal_out:  # the test's own check: outside the domain, in its edge's margin or a zone's
            assert r.status is QueryStatus.GOAL_BLOCKED and r.reason.startswith(f"{goal} is "), r.reason
        else:
            why = {QueryStatus.GOAL_BLOCKED: (f"{goal} points into", f"no admissible arc reaches the goal {goal}")}
            if start_out:
                why[QueryStatus.START_BLOCKED] = (f"{start} is ",)
            else:
                why[QueryStatus.START_BLOCKED] = (f"{start} points into", f"no admissible arc leaves the start {start}")
                why[QueryStatus.UNREACHABLE] = (f"the graph joins no arc from {start} to the goal {goal}",)
            assert r.status in why and r.reason.startswith(why[r.status]), (r.status, r.reason)
    assume(bool(r))  # a scenario without a path proves nothing here; hypothesis fails if most have none
    v = violations(air, dense_path(r.trajectory))
    assert v == {"outside_domain": 0, "domain_margin": 0, "in_zone": 0}, v
    gap, jump = joint_errors(r.trajectory)
    assert gap < 1e-6 and jump < 1e-9
    np.testing.assert_allclose(r.trajectory.position([0.0])[0], start.xy, atol=1e-6)


@pytest.mark.parametrize("fans", [False, True])
def test_lazy_replan_equals_the_full_enlargement(graph, fans):
    """The replan checks admissibility cheapest-first; its start arc must minimize (fan chain +) arc
    + distance on to the goal over every candidate of the start (and its fan), all solved."""
    rng = np.random.default_rng(5)
    pl = Planner(graph, fans=fans, fan_radius_m=30.0)
    goal = Pose2D.from_compass(950, 740, 0)
    pl.set_goal(goal)
    g = pl.distances()
    n = through_fan = 0
    while n < 25:
        p = rng.uniform([10, 10], [990, 790])
        if graph.airspace.clearance(p[None])[0] <= 5:
            continue
        start = Pose2D(p[0], p[1], rng.uniform(-np.pi, np.pi))
        n += 1
        lazy = pl._best_start_arc(start, g.dist)
        full = pl._solve(pl._start_cands(start, goal, fan=pl._goal_behind(start, goal))[0])[1]
        cost = full.weight + np.where(full.node >= 0, g.dist[np.maximum(full.node, 0)], 0.0)
        if lazy is None:
            assert not np.isfinite(cost).any()
            continue
        arc = lazy[0]
        lazy_cost = arc.weight[0] + (g.dist[arc.node[0]] if arc.node[0] >= 0 else 0.0)
        assert lazy_cost == pytest.approx(cost.min(), rel=1e-12)
        through_fan += int(arc.origin[0] > 0)
    assert (through_fan > 0) == fans  # some of these random starts do turn through their fan
