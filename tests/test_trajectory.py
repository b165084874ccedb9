"""Trajectory evaluation by arc length, independent of the table it uses."""

import json

import numpy as np
import pytest

from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner

from checks import dense_path


@pytest.fixture(scope="module")
def traj(graph):
    r = Planner(graph).plan(Pose2D.from_compass(50, 60, 45), Pose2D.from_compass(950, 740, 0))
    assert r
    return r.trajectory


def test_position_by_arc_length_matches_a_dense_polyline(traj):
    p = dense_path(traj, per_arc=20_000)
    seg = np.hypot(*np.diff(p, axis=0).T)
    s_ref = np.concatenate([[0], np.cumsum(seg)])
    assert traj.length_m == pytest.approx(s_ref[-1], rel=1e-7)
    idx = np.linspace(0, len(p) - 1, 97).astype(int)
    np.testing.assert_allclose(traj.position(s_ref[idx]), p[idx], atol=2e-3)


def test_tangent_is_the_unit_derivative_and_curvature_its_turn_rate(traj):
    s = np.linspace(1, traj.length_m - 1, 200)
    h = 1e-3
    d = (traj.position(s + h) - traj.position(s - h)) / (2 * h)
    np.testing.assert_allclose(np.linalg.norm(traj.tangent(s), axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(traj.tangent(s), d / np.linalg.norm(d, axis=1, keepdims=True), atol=1e-5)
    # curvature = dψ/ds away from the joints (ψ is only C0 across arcs: κ may jump there)
    joints = traj.joints_s
    far = np.min(np.abs(s[:, None] - joints[None, :]), axis=1) > 0.5
    dpsi = np.angle(np.exp(1j * (traj.psi(s + h) - traj.psi(s - h)))) / (2 * h)
    np.testing.assert_allclose(traj.curvature(s)[far], dpsi[far], atol=1e-5)


def test_sampling_spacing_and_exports(traj, graph):
    pts = traj.sample(5.0)
    assert np.hypot(*np.diff(pts, axis=0).T).max() <= 5.0 + 1e-9
    gj = traj.to_geojson(graph.airspace.origin)
    assert gj["geometry"]["type"] == "LineString"
    lon, lat = np.array(gj["geometry"]["coordinates"]).T
    e, n, _ = graph.airspace.origin.to_enu(lat, lon)
    np.testing.assert_allclose(np.column_stack([e, n]), pts, atol=0.01)
    json.dumps(gj)
    rows = traj.to_csv(graph.airspace.origin).strip().splitlines()
    assert rows[0].startswith("s_m,east_m,north_m,heading_deg")
    assert len(rows) == len(pts) + 1


def test_evaluate_equals_the_separate_evaluations(traj):
    s = np.linspace(0, traj.length_m, 333)
    p, t, k = traj.evaluate(s)
    np.testing.assert_allclose(p, traj.position(s), atol=1e-9)
    np.testing.assert_allclose(t, traj.tangent(s), atol=1e-12)
    np.testing.assert_allclose(k, traj.curvature(s), atol=1e-12)
