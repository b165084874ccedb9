"""Polynomial arcs in the chord frame (paper Sec. IV, Fig. 4a), vectorized over arcs.

An arc from s_i to s_j lives in the local frame O'x'y' whose origin is s_i and
whose x' axis points along the chord to s_j (angle ``theta`` from east, CCW,
length ``chord`` L, metres). The arc is the graph of a polynomial

    y'(x') = Σ_k coef[k] · u^k,   u = x'/L ∈ [0, 1],

with ``coef`` in metres on the *normalized* abscissa u (a power basis on
[0, 1]; well conditioned up to order 10 and shared by every solver). Every
function takes all arcs at once: ``coef`` is (n_arcs, l+1).
"""

from __future__ import annotations

from math import factorial

import numpy as np

# Composite Gauss–Legendre rule on [0, 1]: 4 panels × 8 nodes.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_PANELS = 4
GL_U = ((np.arange(_PANELS)[:, None] + (_GL_X[None, :] + 1) / 2) / _PANELS).ravel()
GL_W = np.tile(_GL_W / (2 * _PANELS), _PANELS)


def polyval(coef: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Evaluate rows of ``coef`` (n, d+1) at ``u``: (k,) shared or (n, k) per row → (n, k)."""
    u = np.asarray(u, float)
    out = np.broadcast_to(coef[:, -1:], (coef.shape[0],) + u.shape[-1:]).copy()
    for k in range(coef.shape[1] - 2, -1, -1):
        out *= u
        out += coef[:, k:k + 1]
    return out


def polyder(coef: np.ndarray, m: int = 1) -> np.ndarray:
    """Coefficients (n, d+1-m) of the m-th derivative d^m y/du^m."""
    c = coef
    for _ in range(m):
        if c.shape[1] == 1:
            return np.zeros((c.shape[0], 1))
        c = c[:, 1:] * np.arange(1, c.shape[1])
    return c


def to_world(x0, y0, theta, chord, coef, u) -> np.ndarray:
    """ENU points (n, k, 2) of arcs at abscissae ``u`` ((k,) or (n, k))."""
    u = np.asarray(u, float)
    yl = polyval(coef, u)
    xl = chord[:, None] * u
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    return np.stack([x0[:, None] + c * xl - s * yl, y0[:, None] + s * xl + c * yl], axis=-1)


def arc_length(chord: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """True arc length (m), ∫₀¹ sqrt(L² + (dy/du)²) du by composite Gauss–Legendre."""
    dy = polyval(polyder(coef), GL_U)
    return np.sqrt(chord[:, None] ** 2 + dy**2) @ GL_W


def abs_bound(coef: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rigorous upper bound of |p(u)| for u ∈ [a, b], row-wise (Taylor about the midpoint).

    |p(m + t)| ≤ Σ_k |p^(k)(m)| (h/2)^k / k!  for |t| ≤ h/2, exact arithmetic aside.
    """
    mid, half = (a + b) / 2, (b - a) / 2
    total = np.zeros_like(mid)
    c = coef
    for k in range(coef.shape[1]):
        total += np.abs(polyval(c, mid[:, None])[:, 0]) * half**k / factorial(k)
        c = polyder(c)
    return total * (1 + 1e-12) + 1e-12


def cubic_coef(chord: np.ndarray, m0: np.ndarray, m1: np.ndarray) -> np.ndarray:
    """Closed-form cubic (eq. 14, l = 3) with y(0)=y(L)=0, y'(0)=m0, y'(L)=m1 → (n, 4).

    ``m0``, ``m1`` are the end slopes dy'/dx' in the chord frame (tan of the end
    tangent angles relative to the chord).
    """
    a = chord * m0
    b = chord * m1
    return np.column_stack([np.zeros_like(a), a, -(2 * a + b), a + b])


def curvature(chord, coef, u) -> np.ndarray:
    """Signed curvature (1/m) at ``u``: y''/(1 + y'²)^{3/2} with x'-derivatives."""
    L = chord[:, None]
    d1 = polyval(polyder(coef, 1), u) / L
    d2 = polyval(polyder(coef, 2), u) / L**2
    return d2 / (1 + d1**2) ** 1.5
