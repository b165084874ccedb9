"""Polynomial arcs in the chord frame (paper Sec. IV, Fig. 4a), vectorized over arcs.

An arc from s_i to s_j lives in the local frame O'x'y' whose origin is s_i and
whose x' axis points along the chord to s_j (angle ``theta`` from east, CCW,
length ``chord`` L, metres). The arc is the graph of a polynomial

    y'(x') = Σ_k coef[k] · u^k,   u = x'/L ∈ [0, 1],

with ``coef`` in metres on the *normalized* abscissa u (a power basis on
[0, 1]; well conditioned up to order 10 and shared by every solver). Every
function takes all arcs at once: ``coef`` is (n_arcs, l+1).

The QP solver (:mod:`cpgplan.arcs.qp`) works in the Bernstein basis on the
same u and converts once (:func:`bernstein_to_power`); :func:`curvature_within`
is the certified Σ1 check (true curvature ≤ 1/R on all of [0, 1]).
"""

from __future__ import annotations

from math import comb

import numpy as np
from numba import njit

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
    return (np.sqrt(chord[:, None] ** 2 + dy**2) * GL_W).sum(axis=1)  # no BLAS threads


def abs_bound(coef: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rigorous upper bound of |p(u)| for u ∈ [a, b], row-wise (Taylor about the midpoint).

    |p(m + t)| ≤ Σ_k |p^(k)(m)| (h/2)^k / k!  for |t| ≤ h/2, exact arithmetic aside; the result
    is widened by a relative and an absolute 1e-12 for the rounding of that sum. Compiled: the
    proofs call it on a few arcs at a time in flight, where numpy's per-call cost dominated.
    """
    coef = np.ascontiguousarray(coef, dtype=np.float64)
    a, b = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64))
    return _abs_bound_rows(coef, np.ascontiguousarray(a), np.ascontiguousarray(b))


@njit(cache=True, nogil=True)
def _abs_bound_rows(coef, a, b):  # pragma: no cover - compiled
    n, d1 = coef.shape
    out = np.empty(n)
    c = np.empty(d1)
    for i in range(n):
        mid = (a[i] + b[i]) / 2
        half = (b[i] - a[i]) / 2
        for j in range(d1):
            c[j] = coef[i, j]
        total = 0.0
        weight = 1.0  # half^k / k!
        m = d1  # coefficients of the k-th derivative
        for k in range(d1):
            v = c[m - 1]
            for j in range(m - 2, -1, -1):
                v = v * mid + c[j]
            total += abs(v) * weight
            for j in range(m - 1):
                c[j] = c[j + 1] * (j + 1)
            m -= 1
            weight = weight * half / (k + 1)
        out[i] = total * (1 + 1e-12) + 1e-12
    return out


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


# -- Bernstein basis on [0, 1] (the QP solver's basis, see cpgplan.arcs.qp) ------------
def bernstein_matrix(degree: int, u: np.ndarray) -> np.ndarray:
    """Bernstein basis B_k^d(u) = C(d,k) u^k (1-u)^(d-k) at ``u`` (k,) → (k, d+1)."""
    u = np.asarray(u, float)[:, None]
    k = np.arange(degree + 1)[None, :]
    binom = np.array([comb(degree, j) for j in range(degree + 1)], float)[None, :]
    return binom * u**k * (1.0 - u) ** (degree - k)


def bernstein_to_power(degree: int) -> np.ndarray:
    """Matrix T (d+1, d+1) with power coefficients = Bernstein coefficients @ T.

    B_k^d(u) = Σ_{j≥k} (-1)^(j-k) C(d,j) C(j,k) u^j.
    """
    T = np.zeros((degree + 1, degree + 1))
    for k in range(degree + 1):
        for j in range(k, degree + 1):
            T[k, j] = (-1) ** (j - k) * comb(degree, j) * comb(j, k)
    return T


def curvature_within(chord: np.ndarray, coef: np.ndarray, kappa_max: float, n_initial: int = 4,
                     max_rounds: int = 12, rtol: float = 1e-9) -> np.ndarray:
    """Certified Σ1 test: true curvature |κ(u)| ≤ ``kappa_max`` (1/m) for all u ∈ [0, 1] → (n,) bool.

    ``chord`` (n,) m; ``coef`` (n, l+1) chord-frame power coefficients on u, m.
    κ = |y_x'x'| / (1 + y_x'^2)^{3/2} with y_x' = y_u/L and y_x'x' = y_uu/L². On a
    piece [a, b] of half-width h, with U ≥ max|y_uu| (:func:`abs_bound`, rigorous),

        |κ| ≤ (U/L²) / (1 + (max(0, |y_u(mid)| - h·U)/L)²)^{3/2}

    (mean-value bound on |y_u|). Pieces so certified are done; a piece whose
    midpoint already has |κ| > kappa_max refutes its arc; the rest are bisected.
    Arcs still undecided after ``max_rounds`` are refused (safe side).
    """
    n = len(chord)
    ok = np.ones(n, bool)
    if n == 0 or not np.isfinite(kappa_max):
        return ok
    lim = kappa_max * (1 + rtol)
    c1, c2 = polyder(coef, 1), polyder(coef, 2)
    L2 = chord**2
    arc = np.repeat(np.arange(n), n_initial)
    a = np.tile(np.arange(n_initial) / n_initial, n)
    b = a + 1.0 / n_initial
    for _ in range(max_rounds + 1):
        mid, h = (a + b) / 2, (b - a) / 2
        U = abs_bound(c2[arc], a, b)
        d1 = np.abs(polyval(c1[arc], mid[:, None])[:, 0])
        d2 = np.abs(polyval(c2[arc], mid[:, None])[:, 0])
        L = chord[arc]
        kmid = d2 / L2[arc] / (1 + (d1 / L) ** 2) ** 1.5
        ok[arc[kmid > lim]] = False
        kub = U / L2[arc] / (1 + (np.maximum(0.0, d1 - h * U) / L) ** 2) ** 1.5
        open_ = (kub > lim) & ok[arc]
        arc, a, b, mid = arc[open_], a[open_], b[open_], mid[open_]
        if len(arc) == 0:
            return ok
        arc = np.concatenate([arc, arc])
        a, b = np.concatenate([a, mid]), np.concatenate([mid, b])
    ok[arc] = False  # undecided: refuse, never guess
    return ok


def power_to_bernstein(degree: int) -> np.ndarray:
    """Matrix P (d+1, d+1) with Bernstein coefficients = power coefficients @ P:
    b_k = Σ_{i≤k} C(k, i) / C(d, i) · a_i."""
    P = np.zeros((degree + 1, degree + 1))
    for k in range(degree + 1):
        for i in range(k + 1):
            P[i, k] = comb(k, i) / comb(degree, i)
    return P


BOX_SPLITS = 2  # arc_boxes: the hull of 4 sub-arcs' control points


def _halves(b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """De Casteljau at u = 1/2: Bernstein ordinates (n, d+1) → those of the two halves."""
    left, right, w = [b[:, 0]], [b[:, -1]], b
    while w.shape[1] > 1:
        w = 0.5 * (w[:, :-1] + w[:, 1:])
        left.append(w[:, 0])
        right.append(w[:, -1])
    return np.column_stack(left), np.column_stack(right[::-1])


def arc_boxes(x0, y0, theta, chord, coef) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned boxes (lo (n, 2), hi (n, 2)), ENU m, containing each arc: the box of the
    Bézier control points (u_k · L, b_k) of its four quarter arcs rotated into ENU (each quarter
    lies in its points' convex hull), widened by a relative 1e-12 for the conversion's rounding."""
    x0, y0, theta, chord = (np.asarray(v, float) for v in (x0, y0, theta, chord))
    d = coef.shape[1] - 1
    pieces = [np.asarray(coef, float) @ power_to_bernstein(d)]  # (n, d+1) chord-frame control ordinates, m
    for _ in range(BOX_SPLITS):  # de Casteljau halves: the hulls hug the arc ~4× closer per split
        pieces = [h for p in pieces for h in _halves(p)]
    b = np.concatenate(pieces, axis=1)
    u = np.concatenate([(k + np.arange(d + 1) / d) / len(pieces) for k in range(len(pieces))])
    along = chord[:, None] * u[None]
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    xs = x0[:, None] + along * c - b * s
    ys = y0[:, None] + along * s + b * c
    pad = 1e-12 * (np.abs(x0) + np.abs(y0) + chord + np.abs(b).max(1)) + 1e-12
    lo = np.column_stack([xs.min(1) - pad, ys.min(1) - pad])
    return lo, np.column_stack([xs.max(1) + pad, ys.max(1) + pad])
