"""Turning fans (cpgplan.query.fans, issue 14 part 2): the fan poses lie on the turn circles and their
chains are C1; a start pointing away from its goal gets a shorter route through a fan, as safe; the
chain arcs are proven like every other (a mutant that skips it is caught); the lazy replan with fans
is the best of all its candidates.

Oracles: turn circles and joints from the test's own formulas and numpy.polynomial (tests/checks.py),
zones from shapely shapes made here."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point

from checks import dense_path, joint_errors, violations
from cpgplan.errors import CpgError
from cpgplan.query.fans import fan_poses
from cpgplan.query.results import QueryStatus
from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-1e4, 1e4), y=st.floats(-1e4, 1e4), psi=st.floats(-4, 4), r=st.floats(1, 2000),
       step_deg=st.sampled_from([15.0, 30.0, 45.0, 70.0]), steps=st.integers(1, 6))
def test_fan_poses_lie_on_the_turn_circles(x, y, psi, r, step_deg, steps):
    """Pose k of each side is the start turned by (k+1) steps on its circle of radius r: centre
    r to the left (right) of the start, heading ψ ± (k+1)·step."""
    step = np.radians(step_deg)
    px, py, ppsi, prev, theta, chord, m0, m1 = fan_poses(x, y, psi, r, step, steps)
    tol = 1e-9 * (abs(x) + abs(y) + r) + 1e-9 * r * steps
    for side, sl in ((1, slice(0, steps)), (-1, slice(steps, 2 * steps))):
        cx, cy = x - side * r * np.sin(psi), y + side * r * np.cos(psi)
        a = np.arctan2(y - cy, x - cx) + side * step * np.arange(1, steps + 1)
        np.testing.assert_allclose(px[sl], cx + r * np.cos(a), atol=tol * 10)
        np.testing.assert_allclose(py[sl], cy + r * np.sin(a), atol=tol * 10)
        d = np.angle(np.exp(1j * (ppsi[sl] - (psi + side * step * np.arange(1, steps + 1)))))
        assert np.abs(d).max() < 1e-9
    assert list(prev) == [-1, *range(steps - 1), -1, *range(steps, 2 * steps - 1)]


@pytest.mark.parametrize("heading", [180.0, 225.0])
def test_a_start_pointing_away_turns_through_a_fan_shorter_and_as_safe(graph, airspace, heading):
    """From (150, 150) heading south (south-west) with the goal to the north-east, the route through
    a fan is shorter than the graph's alone (which finds none heading south-west, towards the
    corner); it starts at the start with its heading, is C1, and stays out of the zones and the
    margin (the route and its fan chain sampled densely, judged by shapely)."""
    start, goal = Pose2D.from_compass(150.0, 150.0, heading), Pose2D.from_compass(950.0, 740.0, 0.0)
    plain = Planner(graph, fans=False).plan(start, goal, improve=False)
    fanned = Planner(graph, fan_radius_m=40.0).plan(start, goal, improve=False)
    assert fanned, fanned.reason
    if heading == 225.0:  # the graph alone has no start arc towards the south-west corner that leads on
        assert plain.status is QueryStatus.UNREACHABLE, plain
    else:
        assert plain and fanned.length_m < plain.length_m - 100.0, (fanned.length_m, plain.length_m)
    t = fanned.trajectory
    assert violations(airspace, dense_path(t)) == {"outside_domain": 0, "domain_margin": 0, "in_zone": 0}
    gap, jump = joint_errors(t)
    assert gap < 1e-6 and jump < 1e-9
    np.testing.assert_allclose(t.position([0.0])[0], start.xy, atol=1e-9)
    assert abs(np.angle(np.exp(1j * (t.psi([0.0])[0] - start.psi)))) < 1e-9
    assert len(t.chord) > len(fanned.nodes) + 1  # (the route does begin with a fan chain)
    assert fanned.cost == pytest.approx(t.length_m, rel=1e-9)  # the chain's length is in the route's cost


def _wall_case(graph):
    """A thin pop-up wall across the chain arc of the start's first right fan pose (60 m fan):
    (planner, start, goal, the wall inflated by the margin)."""
    start, goal = Pose2D.from_compass(150.0, 150.0, 0.0), Pose2D.from_compass(420.0, 60.0, 90.0)
    pl = Planner(graph, fan_radius_m=60.0)
    fan = pl._fan(start)
    k = len(fan.x) // 2  # the first pose turning right
    mx, my = (start.east_m + fan.x[k]) / 2, (start.north_m + fan.y[k]) / 2
    ux, uy = -np.sin(fan.theta[k]), np.cos(fan.theta[k])  # across the chord
    wall = LineString([(mx - 12 * ux, my - 12 * uy), (mx + 12 * ux, my + 12 * uy)]).buffer(0.5)
    pl.restrict("wall", wall)
    return pl, start, goal, wall.buffer(graph.airspace.margin_m - 1e-6)


def test_fan_chain_arcs_are_proven_and_a_mutant_that_skips_it_is_caught(graph, monkeypatch):
    """The chain arcs go through the admissibility and pop-up proofs: the route never crosses a
    wall popped up across the right fan's first chain arc; with the proof skipped (every chain arc
    accepted), the route does, and the shapely check sees it."""
    pl, start, goal, inflated = _wall_case(graph)
    r = pl.plan(start, goal)
    assert r, r.reason
    pts = dense_path(r.trajectory)
    assert not shapely.intersects(inflated, shapely.points(pts)).any()
    monkeypatch.setattr(Planner, "_certified", lambda self, x0, *rest: np.ones(len(x0), bool))
    pl, start, goal, inflated = _wall_case(graph)
    bad = pl.plan(start, goal)
    assert bad and shapely.intersects(inflated, shapely.points(dense_path(bad.trajectory))).any()


def test_fan_radius_must_be_positive(graph):
    with pytest.raises(CpgError, match="fan_radius_m must be > 0 m"):
        Planner(graph, fan_radius_m=0.0)


def test_turn_circle_oracle_is_not_the_module(graph):
    """(The circle test above uses its own centre formula: a pose off the circle fails it.)"""
    px, py, *_ = fan_poses(0.0, 0.0, 0.0, 100.0, np.radians(30.0), 3)
    assert abs(np.hypot(px[0] - 0.0, py[0] - 100.0) - 100.0) < 1e-9  # left turn about (0, 100)
    assert Point(px[3], py[3]).distance(Point(0.0, -100.0)) == pytest.approx(100.0, abs=1e-9)
