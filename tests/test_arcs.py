"""Cubic arcs (eq. 14, l = 3), arc length and curvature against independent references.

Polynomials are evaluated here with numpy.polynomial (values, derivatives), not with
cpgplan.arcs.polynomials, whose functions are only called where they are what is tested."""

from math import factorial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.polynomial import Polynomial
from numpy.polynomial import polynomial as P

from cpgplan.arcs.polynomials import abs_bound, arc_length, cubic_coef, curvature


def _chord_frame(L, coef, u):
    """Chord-frame points (n, m, 2) m, (L·u, y(u)), of arcs ``coef`` (n, 4) ascending in u."""
    return np.stack([L[:, None] * u[None, :], P.polyval(u, coef.T)], -1)


def test_cubic_meets_its_four_boundary_conditions():
    """The paper's cubic joins (0, 0) to (L, 0) in the chord frame, leaving along atan(m0) and
    arriving along atan(m1) off the chord (dy/dx = y'(u)/L): four conditions on a cubic, which
    make it the Hermite interpolant."""
    rng = np.random.default_rng(1)
    L = rng.uniform(10, 5000, 200)
    m0, m1 = rng.uniform(-5, 5, (2, 200))
    c = cubic_coef(L, m0, m1)
    assert c.shape == (200, 4)
    for k in range(200):
        y = Polynomial(c[k])
        assert abs(y(0.0)) <= 1e-9 * L[k] and abs(y(1.0)) <= 1e-9 * L[k]  # both ends on the chord
        dy = y.deriv()
        assert np.arctan2(dy(0.0), L[k]) == pytest.approx(np.arctan(m0[k]), abs=1e-12)
        assert np.arctan2(dy(1.0), L[k]) == pytest.approx(np.arctan(m1[k]), abs=1e-12)


def test_cubic_is_the_hermite_interpolant_in_world_frame():
    # chord from (100, 200) at 30°, start heading along +45°, end along +10° (world, from east CCW)
    L, th = 500.0, np.radians(30)
    m0, m1 = np.tan(np.radians(45 - 30)), np.tan(np.radians(10 - 30))
    y = Polynomial(cubic_coef(np.array([L]), np.array([m0]), np.array([m1]))[0])
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    ends = np.array([100.0, 200.0]) + np.column_stack([[0.0, L], y(np.array([0.0, 1.0]))]) @ rot.T
    np.testing.assert_allclose(ends[0], [100, 200], atol=1e-9)
    np.testing.assert_allclose(ends[1], [100 + L * np.cos(th), 200 + L * np.sin(th)], atol=1e-9)
    # world tangents at the ends: the rotated chord-frame tangent (L, y'(u))
    t = np.column_stack([[L, L], y.deriv()(np.array([0.0, 1.0]))]) @ rot.T
    assert np.degrees(np.arctan2(t[0, 1], t[0, 0])) == pytest.approx(45, abs=1e-9)
    assert np.degrees(np.arctan2(t[1, 1], t[1, 0])) == pytest.approx(10, abs=1e-9)


def test_arc_length_matches_a_dense_polyline():
    rng = np.random.default_rng(2)
    L = rng.uniform(20, 5000, 50)
    m0, m1 = rng.uniform(-5.6, 5.6, (2, 50))
    c = cubic_coef(L, m0, m1)
    u = np.linspace(0, 1, 200_001)
    p = _chord_frame(L, c, u)
    ref = np.hypot(*np.diff(p, axis=1).transpose(2, 0, 1)).sum(axis=1)
    # 32-point composite Gauss-Legendre: ~1e-6 relative at the steepest tangents Σ allows
    # (80° off the chord, slope 5.7), far better for ordinary arcs.
    np.testing.assert_allclose(arc_length(L, c), ref, rtol=5e-6)
    g = cubic_coef(L, m0 / 5, m1 / 5)  # tangents within ±48° of the chord
    pg = _chord_frame(L, g, u)
    ref_g = np.hypot(*np.diff(pg, axis=1).transpose(2, 0, 1)).sum(axis=1)
    np.testing.assert_allclose(arc_length(L, g), ref_g, rtol=1e-9)
    assert (arc_length(L, c) >= L - 1e-9).all()  # never shorter than the chord


def test_straight_arc_length_is_the_chord_and_has_zero_curvature():
    L = np.array([123.4])
    c = cubic_coef(L, np.zeros(1), np.zeros(1))
    assert arc_length(L, c)[0] == pytest.approx(123.4, rel=1e-12)
    assert np.abs(curvature(L, c, np.linspace(0, 1, 11))).max() == 0.0


def test_curvature_of_a_near_circle_matches_its_radius():
    # a shallow symmetric cubic ≈ circular arc: y = -x(L-x)/(2R) has curvature ≈ 1/R at small slope
    R, L = 10_000.0, 200.0
    slope = L / (2 * R)
    c = cubic_coef(np.array([L]), np.array([slope]), np.array([-slope]))
    k = curvature(np.array([L]), c, np.array([0.5]))[0]
    assert k == pytest.approx(-1 / R, rel=2e-3)


@settings(max_examples=300, deadline=None)
@given(coef=arrays(np.float64, st.integers(1, 8), elements=st.floats(-1e3, 1e3)),
       a=st.floats(0, 1), w=st.floats(0, 1))
def test_abs_bound_is_never_below_the_polynomials_size_on_the_interval(coef, a, w):
    """The proofs' bound of |p| on [a, b] (compiled) against numpy.polynomial on 2001 points of it,
    and it is no looser than the sum of the Taylor terms' sizes allows (Σ |p^(k)(m)| (h/2)^k / k!)."""
    b = min(1.0, a + w)
    got = abs_bound(coef[None, :], np.array([a]), np.array([b]))[0]
    u = np.linspace(a, b, 2001)
    p = np.polynomial.Polynomial(coef)
    assert got >= np.abs(p(u)).max()
    m, h = (a + b) / 2, (b - a) / 2
    taylor = sum(abs(p.deriv(k)(m)) * h**k / factorial(k) for k in range(len(coef)))
    assert got <= taylor * (1 + 1e-9) + 1e-9
