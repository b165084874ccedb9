"""Regenerate tests/data/qp_golden.npz: reference QP arcs from an independent solver.

Each problem is posed directly in the paper's form, eq. (14)-(19), with the
matrices written in the power basis on u, and solved by SciPy's SLSQP (not
OSQP) over shifted-Legendre coefficients (not the Bernstein basis of
cpgplan.arcs.qp): with power-basis variables SLSQP stalls at order 10, the
paper's "numerical problems". The stored coefficients are metres, power basis
on u, as the graph stores them. Run from the repository root:

    python tests/data/make_qp_golden.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from cpgplan.arcs.qp_matrices import curvature_nodes, obstacle_nodes

OUT = Path(__file__).with_name("qp_golden.npz")
N2, NO, M, MARGIN = 18, 16, 32, 0.02
FTOL = 1e-12

# order, chord m, m0, m1, R m (0: none), side: 0 none, +1 y' >= 60 m over u in [0.3, 0.7], -1 y' <= -60 m there
CASES = [
    (4, 1500.0, 0.3, -0.2, 300.0, 0),
    (6, 900.0, 0.8, -0.6, 300.0, 0),
    (6, 2500.0, -0.5, 0.9, 300.0, 0),
    (6, 1200.0, 0.2, 0.1, 0.0, +1),
    (6, 1200.0, 0.2, 0.1, 300.0, -1),
    (8, 3000.0, 1.1, -0.7, 300.0, 0),
    (10, 2000.0, 0.6, 0.4, 300.0, +1),
]


def legendre_to_power(order):
    """C (l+1, l+1): power coefficients on u = C @ shifted-Legendre coefficients (P_k(2u - 1))."""
    from numpy.polynomial import Legendre, Polynomial

    C = np.zeros((order + 1, order + 1))
    for k in range(order + 1):
        p = Legendre.basis(k, domain=[0, 1]).convert(kind=Polynomial, domain=[-1, 1], window=[-1, 1])
        C[: len(p.coef), k] = p.coef
    return C


def solve(order, L, m0, m1, R, side):
    u = np.linspace(0, 1, M + 1)
    Vs = np.vander(u, order + 1, increasing=True)
    H = np.diff(Vs, axis=0)  # eq. (19) on the normalized abscissa
    k = np.arange(order + 1)
    A_E = np.array([k == 0, np.ones(order + 1), k == 1, k], float)  # eq. (14)
    b_E = np.array([0.0, 0.0, m0, m1])
    cons = [{"type": "eq", "fun": lambda a: A_E @ a - b_E, "jac": lambda a: A_E}]
    if R > 0:
        uc = curvature_nodes(N2)[:, None]
        D2 = np.where(k >= 2, k * (k - 1) * uc ** np.maximum(k - 2, 0), 0.0)  # eq. (15)
        c = (1 - MARGIN) * L / R
        cons.append({"type": "ineq", "fun": lambda a: c - D2 @ a, "jac": lambda a: -D2})
        cons.append({"type": "ineq", "fun": lambda a: c + D2 @ a, "jac": lambda a: D2})
    y_lo = np.full(NO, -np.inf)
    y_hi = np.full(NO, np.inf)
    uo = obstacle_nodes(NO)
    band = (uo >= 0.3) & (uo <= 0.7)
    if side:
        (y_lo if side > 0 else y_hi)[band] = 60.0 * side
        V = np.vander(uo[band], order + 1, increasing=True)  # eq. (16)
        b = 60.0 / L
        cons.append({"type": "ineq", "fun": (lambda a: V @ a - b) if side > 0 else (lambda a: -b - V @ a),
                     "jac": (lambda a: V) if side > 0 else (lambda a: -V)})
    C = legendre_to_power(order)
    a0 = np.zeros(order + 1)
    a0[1], a0[2], a0[3] = m0, -(2 * m0 + m1), m0 + m1  # the cubic: feasible for (14)
    cons_c = [{"type": c["type"], "fun": (lambda f: lambda x: f(C @ x))(c["fun"]),
               "jac": (lambda j: lambda x: j(C @ x) @ C)(c["jac"])} for c in cons]
    res = minimize(lambda x: M * np.sum((H @ C @ x) ** 2), np.linalg.solve(C, a0),
                   jac=lambda x: 2 * M * C.T @ H.T @ (H @ C @ x), constraints=cons_c,
                   method="SLSQP", options={"ftol": FTOL, "maxiter": 2000})
    assert res.success, (order, L, m0, m1, R, side, res.message)
    return L * (C @ res.x), y_lo, y_hi


def main():
    rows = [solve(*c) for c in CASES]
    lmax = max(c[0] for c in CASES) + 1
    coef = np.array([np.pad(r[0], (0, lmax - len(r[0]))) for r in rows])
    np.savez(OUT, order=np.array([c[0] for c in CASES]), chord=np.array([c[1] for c in CASES]),
             m0=np.array([c[2] for c in CASES]), m1=np.array([c[3] for c in CASES]),
             min_radius_m=np.array([c[4] for c in CASES]), y_lo=np.array([r[1] for r in rows]),
             y_hi=np.array([r[2] for r in rows]), coef=coef,
             sampling=np.array([N2, NO, M]), margin=np.array(MARGIN))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
