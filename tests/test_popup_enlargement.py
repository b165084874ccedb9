"""Pop-up zones and the arcs the enlargement makes at query time (start and goal arcs): proven clear
of the zones with the margin, as the stored arcs they close are (tests/test_restrictions.py).

The oracle: the route sampled densely with numpy.polynomial (checks.dense_path) against the test's
own shapely boxes."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import box

from checks import dense_path
from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner

MARGIN = 10.0  # small_airspace's
START, GOAL = Pose2D.from_compass(50, 60, 45), Pose2D.from_compass(950, 740, 0)


def clearance(traj, zone) -> float:
    return float(shapely.distance(zone, shapely.points(dense_path(traj))).min())


def test_start_and_goal_arcs_through_pop_up_zones_are_not_flown(graph):
    """Boxes on the middle of the route's first and last arcs (made by the enlargement, not stored):
    the routes of a full query, and of a replan to a goal set after the zones came, keep the margin."""
    first = Planner(graph).plan(START, GOAL, improve=False)
    tr = first.trajectory
    s_mid = np.array([tr.chord[0] / 2, tr.length_m - tr.chord[-1] / 2])  # ~ the middles of the end arcs (m)
    zones = [box(x - 15, y - 15, x + 15, y + 15) for x, y in tr.position(s_mid)]
    assert all(clearance(tr, z) == 0.0 for z in zones)  # both on the route before
    assert all(z.distance(shapely.Point(p.east_m, p.north_m)) > 2 * MARGIN for z in zones for p in (START, GOAL))

    pl = Planner(graph)
    for k, z in enumerate(zones):
        pl.restrict(f"z{k}", z)
    full = pl.plan(START, GOAL, improve=False)
    assert full and full.length_m > first.length_m
    pl.set_goal(GOAL)
    replan = pl.replan(START, search_if_stale=True)
    assert replan
    for r in (full, replan):
        assert min(clearance(r.trajectory, z) for z in zones) > MARGIN
