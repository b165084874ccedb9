"""The fixed matrices of the order-l arc QP (paper Sec. IV, eq. 14–19), one set per order and sampling.

In the chord frame on u = x'/L ∈ [0, 1], with the dimensionless shape η = y'/L in the Bernstein
basis of degree l (why that basis: :mod:`cpgplan.arcs.qp`): the constraint nodes u_i of (15) and
u_j of (16), the objective Q of (17)–(19), the equalities A_E of (14), their KKT closed form
b*(m0, m1) = m0·G[0] + m1·G[1] (case 3), and :class:`QpProblem`, all of these for one order and
sampling, made once and cached. :mod:`cpgplan.arcs.qp` solves arcs with them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from cpgplan.arcs.polynomials import bernstein_matrix, bernstein_to_power

MIN_ORDER, MAX_ORDER = 3, 10


def curvature_nodes(n: int) -> np.ndarray:
    """N2 Chebyshev–Lobatto points on [0, 1] (ends included), where (15) is imposed."""
    return (1.0 - np.cos(np.pi * np.arange(n) / (n - 1))) / 2.0 if n > 1 else np.array([0.5])


def obstacle_nodes(n: int) -> np.ndarray:
    """N_o Chebyshev–Gauss points u_j = (1 − cos(π(j + ½)/N_o))/2, where (16) is imposed.

    Dense near the chord ends, where an arc pinned at y' = 0 runs closest to a
    zone beside its node.
    """
    return (1.0 - np.cos(np.pi * (np.arange(n) + 0.5) / n)) / 2.0


@dataclass(frozen=True, eq=False)
class QpProblem:
    """Matrices shared by every arc of one order and sampling (dimensionless, Bernstein)."""

    order: int
    n_curv: int
    n_obst: int
    segments: int
    T: np.ndarray  # (l+1, l+1) Bernstein → power
    G: np.ndarray  # (2, l+1): b* = m0·G[0] + m1·G[1]
    GT: np.ndarray  # (2, l+1) = G @ T
    free: np.ndarray  # (l-3,) indices of the interior coefficients δ
    P: np.ndarray  # (l-3, l-3) Hessian of the objective in δ
    D2: np.ndarray  # (N2, l+1) rows η''(u_i)
    V: np.ndarray  # (N_o, l+1) rows η(u_j)

    @property
    def n_free(self) -> int:
        return len(self.free)


def objective_matrix(order: int, segments: int) -> np.ndarray:
    """Q (l+1, l+1) of (17)–(19) in Bernstein coefficients: Σ_k Δη_k² = bᵀQb (scaled by M)."""
    B = bernstein_matrix(order, np.linspace(0.0, 1.0, segments + 1))
    H = np.diff(B, axis=0)  # (M, l+1): d_y = H b, eq. (19)
    return segments * (H.T @ H)  # the factor M only rescales: same minimizer


def equality_matrix(order: int) -> np.ndarray:
    """A_E (4, l+1) of eq. (14) in Bernstein form: rows η(0), η(1), η'(0), η'(1)."""
    l = order
    A = np.zeros((4, l + 1))
    A[0, 0] = 1.0
    A[1, l] = 1.0
    A[2, 0], A[2, 1] = -l, l
    A[3, l - 1], A[3, l] = -l, l
    return A


def kkt_closed_form(order: int, segments: int) -> np.ndarray:
    """G (2, l+1): the KKT solution of min bᵀQb s.t. A_E b = (0, 0, m0, m1) is m0·G[0] + m1·G[1]."""
    l = order
    Q = objective_matrix(order, segments)
    AE = equality_matrix(order)
    K = np.block([[2 * Q, AE.T], [AE, np.zeros((4, 4))]])
    rhs = np.zeros((l + 5, 2))
    rhs[l + 1 + 2, 0] = 1.0
    rhs[l + 1 + 3, 1] = 1.0
    G = np.linalg.solve(K, rhs)[: l + 1].T
    # (14) in Bernstein form is exact: snap the four fixed coefficients.
    G[:, [0, l]] = 0.0
    G[:, 1] = [1.0 / l, 0.0]
    G[:, l - 1] = [0.0, -1.0 / l]
    return G


@lru_cache(maxsize=32)
def qp_problem(order: int, n_curv: int, n_obst: int, segments: int) -> QpProblem:
    """The (cached) fixed matrices for an order and a constraint sampling."""
    if not MIN_ORDER <= order <= MAX_ORDER:
        raise ValueError(f"order must be in [{MIN_ORDER}, {MAX_ORDER}], got {order}")
    if segments < order + 1:
        raise ValueError(f"length_segments must be > order ({order}), got {segments}")
    l = order
    T = bernstein_to_power(l)
    G = kkt_closed_form(l, segments)
    free = np.arange(2, l - 1)
    Q = objective_matrix(l, segments)
    D = np.zeros((l - 1, l + 1))  # second differences: η'' = l(l-1) Σ Δ²b_k B_k^{l-2}
    for k in range(l - 1):
        D[k, k:k + 3] = (1.0, -2.0, 1.0)
    D2 = l * (l - 1) * bernstein_matrix(l - 2, curvature_nodes(n_curv)) @ D
    V = bernstein_matrix(l, obstacle_nodes(n_obst))
    for a in (T, G, free, D2, V):
        a.setflags(write=False)
    return QpProblem(l, n_curv, n_obst, segments, T, G, G @ T, free, 2 * Q[np.ix_(free, free)], D2, V)
