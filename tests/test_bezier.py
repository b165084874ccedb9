"""The trajectory as cubic Béziers for a ground station: exact for cubic arcs, within tolerance
for QP arcs; checked with the Bernstein form evaluated here and numpy.polynomial arcs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import link as L
from companion.bezier import bezier_messages, cubic_pieces
from cpgplan.arcs.polynomials import cubic_coef
from cpgplan.query.trajectory import Trajectory

from checks import world


def bernstein(ctrl: np.ndarray, t: np.ndarray) -> np.ndarray:
    """de Casteljau, written out: points (p, m, 2) of cubic Béziers ctrl (p, 4, 2)."""
    pts = np.broadcast_to(ctrl[:, None], (len(ctrl), len(t), 4, 2)).copy()
    for r in range(3, 0, -1):
        pts = (1 - t)[None, :, None, None] * pts[:, :, :r] + t[None, :, None, None] * pts[:, :, 1:r + 1]
    return pts[:, :, 0]


def two_arcs(order: int) -> Trajectory:
    L_ = np.array([300.0, 200.0])
    c = np.zeros((2, order + 1))
    c[:, :4] = cubic_coef(L_, np.array([0.4, -0.3]), np.array([0.3, 0.2]))
    if order > 3:
        c[:, 2:5] += np.array([1.0, -2.0, 1.0]) * 40.0  # u²(1-u)²: keeps the ends
    x1 = 300 * math.cos(0.3)
    return Trajectory(np.array([0.0, x1]), np.array([0.0, 300 * math.sin(0.3)]), np.array([0.3, 0.9]), L_, c)


def test_cubic_arcs_are_exact_bezier_curves():
    traj = two_arcs(3)
    ctrl, span = cubic_pieces(traj)
    assert ctrl.shape == (2, 4, 2)
    t = np.linspace(0, 1, 101)
    arcs = world(traj.x0, traj.y0, traj.theta, traj.chord, traj.coef, t)
    np.testing.assert_allclose(bernstein(ctrl, t), arcs, atol=1e-9)
    np.testing.assert_allclose(span[:, 1] - span[:, 0], np.diff(traj.joints_s), rtol=1e-9)


@pytest.mark.parametrize("tol", [1.0, 0.1, 0.01])
def test_higher_order_arcs_are_split_within_the_tolerance(tol):
    traj = two_arcs(5)
    ctrl, span = cubic_pieces(traj, tol_m=tol)
    assert len(ctrl) > 2
    dense = world(traj.x0, traj.y0, traj.theta, traj.chord, traj.coef, np.linspace(0, 1, 20001)).reshape(-1, 2)
    pts = bernstein(ctrl, np.linspace(0, 1, 201)).reshape(-1, 2)
    gap = np.array([np.hypot(*(dense - p).T).min() for p in pts[::7]])
    assert gap.max() <= tol * 1.01
    # pieces chain: end of one = start of the next, and the spans cover the path in order
    np.testing.assert_allclose(ctrl[1:, 0], ctrl[:-1, 3], atol=1e-9)
    np.testing.assert_allclose(span[1:, 0], span[:-1, 1], atol=1e-6)
    assert span[0, 0] == 0 and span[-1, 1] == pytest.approx(traj.length_m, rel=1e-9)


def test_messages_go_through_pymavlink_and_back():
    ctrl = np.arange(24, dtype=float).reshape(2, 4, 3)
    msgs = bezier_messages(ctrl, np.array([3.0, 4.5]), 123_456)
    back = [L.decode(L.encode(m))[0] for m in msgs]
    assert back[1].valid_points == 4 and back[1].time_usec == 123_456
    np.testing.assert_allclose(back[1].pos_x[:4], ctrl[1, :, 0])
    np.testing.assert_allclose(back[1].pos_z[:4], ctrl[1, :, 2])
    assert math.isnan(back[1].pos_x[4]) and math.isnan(back[0].pos_yaw[0])
    assert back[0].delta[:4] == [3.0] * 4


def test_a_bad_tolerance_is_refused():
    with pytest.raises(ValueError, match="tol_m"):
        cubic_pieces(two_arcs(3), tol_m=0.0)
