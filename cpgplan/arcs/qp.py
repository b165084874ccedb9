"""Order-l minimum-length arcs as convex QPs (paper Sec. IV, eq. 12–20; Sec. V.A cases 2 and 3).

Frame, scaling and basis
------------------------
An arc lives in the chord frame O'x'y' (Fig. 4a) on the normalized abscissa
u = x'/L ∈ [0, 1], L the chord (m). The QP works on the dimensionless shape
η(u) = y'(u)/L written in the **Bernstein basis** of degree l,

    η(u) = Σ_k b_k B_k^l(u),   B_k^l(u) = C(l, k) u^k (1 − u)^(l−k),

and the solution is converted once to the power basis that the graph stores
(``coef = L · b @ T``, :func:`cpgplan.arcs.polynomials.bernstein_to_power`). Why
Bernstein rather than the monomials of eq. (12)–(19) or Legendre: on [0, 1]
it is well conditioned up to l = 10 (the monomials in x' metres are what
gives the paper its high-order "numerical problems"); its end coefficients
*are* the boundary data, so eq. (14) is solved exactly; and its convex-hull
property bounds η'' cheaply (used by the tests and the Σ1 verification).

The problem (20) for one arc, with end slopes m0, m1 (chord frame)
--------------------------------------------------------------------
* (14) equalities, y(0) = y(L) = 0, y'(0) = m0, y'(L) = m1 ⇔
  b_0 = 0, b_l = 0, b_1 = m0/l, b_{l−1} = −m1/l. They are imposed *exactly* by
  elimination: ADMM would meet them only to its tolerance and break the C¹
  joints of a path. The decision vector δ is the l − 3 interior coefficients.
* (17)–(19) objective: Σ_k (η(u_{k+1}) − η(u_k))² over M equal segments in u
  (the x' increments are constant, the constant c of (17) is dropped).
* (15) Σ1, min turn radius R: |y''| = |η''|/L ≤ 1/R at N2 Chebyshev–Lobatto
  points, tightened by ``curvature_margin``: |η''(u_i)| ≤ (1 − margin)·L/R.
* (16) obstacle sides: y_lo(u_j) ≤ y'(u_j) ≤ y_hi(u_j) at N_o
  Chebyshev–Gauss points u_j (dense near the ends); the caller hands the bounds (m, ±inf where none): the
  solver knows no airspace.

Closed form (KKT)
-----------------
Without inequalities, the KKT system [[2Q, A_Eᵀ], [A_E, 0]] [b; λ] = [0; b_E]
is linear in b_E = (0, 0, m0, m1): b*(m0, m1) = m0·g0 + m1·g1, solved once per
order. That is case 3 for every arc at once (a few ns per arc), and the
unconstrained optimum every other case starts from: an arc whose b* already
meets its inequalities needs no QP (status ``CLOSED_FORM``, the exact optimum).

OSQP
----
Variables z = δ − δ*: the objective is ½ zᵀPz with q = 0, and the constraint
rows A (curvature and/or obstacle rows, normalized) are the same for every arc
of a template (order, N2, N_o, M, which row sets). So a template's OSQP
workspace is set up once per process; per arc only l ≤ Az ≤ u change:
``update(l, u)``, reset ρ (adaptive ρ would otherwise carry over from the
previous arc and make results depend on the order of solves), warm start at
z = 0 (the closed-form optimum), ``solve``, and read x only if the status is
``solved``. Cheap certificates first: for the curvature rows, (m0, m1)/c must
lie in a fixed convex polygon (outer approximation of the projection of
{|η''(u_i)| ≤ 1}, by LP support values); for the obstacle rows, y_lo ≤ y_hi;
for both, the side bounds must meet the corridor that the curvature bound
leaves the arc near its pinned ends (:func:`curvature_corridor`).

The OSQP calls go to the extension object that ``osqp.OSQP`` wraps
(``update_data_vec``, ``update_rho``, ``warm_start``, ``solve``: what
``update``/``update_settings``/``warm_start``/``solve`` call), skipping ~20 µs of
per-call Python bookkeeping (derivative caches, an info namespace); the
public methods are the fallback if that object is not there.

The fixed matrices of an order and a sampling (the nodes u_i and u_j, Q, A_E, the KKT closed form
G, :class:`~cpgplan.arcs.qp_matrices.QpProblem`) are made in :mod:`cpgplan.arcs.qp_matrices`; this
module screens, solves and verifies batches of arcs with them.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from cpgplan.arcs.polynomials import bernstein_matrix, cubic_coef, curvature_within
from cpgplan.arcs.qp_matrices import QpProblem, curvature_nodes, obstacle_nodes, qp_problem

RHO0 = 1.0  # initial ADMM step, reset before every solve (tuned on paper_2d candidates)
CHECK_TERMINATION = 10
SCREEN_DIRECTIONS = 64  # support directions of the curvature-feasibility polygon


class ArcStatus(enum.IntEnum):
    """Outcome of one arc problem; stored as uint8 in :class:`ArcBatch`."""

    CLOSED_FORM = 0  # the unconstrained optimum meets every inequality: used exactly
    SOLVED = 1  # OSQP status "solved"
    INFEASIBLE_SCREEN = 2  # certified infeasible without OSQP (polygon, y_lo > y_hi, no freedom)
    INFEASIBLE = 3  # OSQP: primal infeasible
    NOT_CONVERGED = 4  # OSQP: max iterations, inaccurate, or any other status
    CURVATURE = 5  # solved, but the dense check found true curvature > 1/R




@dataclass(frozen=True, slots=True)
class ArcBatch:
    """Solutions of n arc problems; every array is (n,) unless noted."""

    coef: np.ndarray  # (n, l+1) chord-frame power coefficients on u, m (zeros where not ok)
    status: np.ndarray  # uint8 ArcStatus
    iters: np.ndarray  # int32 OSQP iterations (0 where OSQP was not run)
    solve_s: np.ndarray  # float64 wall time of update + solve, s (0 where OSQP was not run)

    @property
    def ok(self) -> np.ndarray:
        """(n,) bool: an arc exists (closed form or OSQP solved, Σ1 verified)."""
        return self.status <= ArcStatus.SOLVED

    def counts(self) -> dict[str, int]:
        c = np.bincount(self.status, minlength=len(ArcStatus))
        return {s.name.lower(): int(c[s]) for s in ArcStatus}


_SCREENS: dict = {}  # (order, n_curv) → (dirs, support): curvature_polygon's, made or read once per process
_LEBESGUE: dict = {}  # (order, n_curv) → curvature_lebesgue's Λ


def curvature_constants(order: int, n_curv: int) -> dict:
    """The curvature screen's support values and Λ of (order, N2) as JSON values (graph files store
    them, so that the first query of a process need not solve their 161 LPs again)."""
    return {"order": int(order), "n_curv": int(n_curv), "support": curvature_polygon(order, n_curv)[1].tolist(),
            "lebesgue": curvature_lebesgue(order, n_curv)}


def seed_curvature_constants(data: dict) -> bool:
    """Take a graph file's :func:`curvature_constants` as this process's values; False (and nothing
    taken) when they are malformed: then they are made again when needed."""
    try:
        key = (int(data["order"]), int(data["n_curv"]))
        support = np.asarray(data["support"], np.float64)
        lam = float(data["lebesgue"])
    except (KeyError, TypeError, ValueError):
        return False
    if support.shape != (SCREEN_DIRECTIONS,) or not (np.isfinite(support).all() and (support > 0).all()) \
            or not (np.isfinite(lam) and lam >= 1.0):
        return False
    _SCREENS.setdefault(key, (_screen_directions(), support))
    _LEBESGUE.setdefault(key, lam)
    return True


def _screen_directions() -> np.ndarray:
    ang = 2 * np.pi * np.arange(SCREEN_DIRECTIONS) / SCREEN_DIRECTIONS
    return np.column_stack([np.cos(ang), np.sin(ang)])


def curvature_polygon(order: int, n_curv: int) -> tuple[np.ndarray, np.ndarray]:
    """Outer polygon {μ : dirs·μ ≤ support} ⊇ {(m0, m1)/c feasible for |η''(u_i)| ≤ c}.

    Support values are LP maxima over the exact feasible set (c = 1; the set
    scales linearly with c), so a point outside is certainly infeasible.
    Returns ``dirs`` (K, 2) and ``support`` (K,).
    """
    key = (int(order), int(n_curv))
    if key not in _SCREENS:
        _SCREENS[key] = _curvature_polygon(*key)
    return _SCREENS[key]


def _curvature_polygon(order: int, n_curv: int) -> tuple[np.ndarray, np.ndarray]:
    from scipy.optimize import linprog

    prob = qp_problem(order, n_curv, 1, order + 1)
    l = order
    A = prob.D2[:, 1:l]  # variables b_1..b_{l-1}; b_0 = b_l = 0
    A_ub = np.vstack([A, -A])
    b_ub = np.ones(2 * len(A))
    dirs = _screen_directions()
    support = np.empty(SCREEN_DIRECTIONS)
    half = SCREEN_DIRECTIONS // 2
    for k in range(half):  # the set is symmetric under μ → −μ
        c = np.zeros(l - 1)
        c[0], c[-1] = -dirs[k, 0] * l, dirs[k, 1] * l  # maximize d·(l b_1, −l b_{l−1})
        res = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=(None, None), method="highs")
        if res.status != 0:
            raise RuntimeError(f"curvature screen LP failed: {res.message}")
        support[k] = support[k + half] = -res.fun
    return dirs, support * (1 + 1e-9) + 1e-12


def curvature_lebesgue(order: int, n_curv: int) -> float:
    """Λ ≥ max_u |η''(u)| over all η'' (degree d = l − 2) with |η''(u_i)| ≤ 1 at the N2 nodes.

    An LP per grid point g (spacing h = 1/(16 d²), half of [0, 1]: the nodes are
    symmetric) gives Λ_g = max_g sup |p(g)|; between grid points, Markov's
    inequality |p'| ≤ 2d²‖p‖ on [0, 1] gives ‖p‖ ≤ Λ_g + h d² ‖p‖, hence the
    rigorous Λ = Λ_g / (1 − h d²) = Λ_g · 16/15.
    """
    key = (int(order), int(n_curv))
    if key not in _LEBESGUE:
        _LEBESGUE[key] = _curvature_lebesgue(*key)
    return _LEBESGUE[key]


def _curvature_lebesgue(order: int, n_curv: int) -> float:
    from scipy.optimize import linprog

    d = order - 2
    Bn = bernstein_matrix(d, curvature_nodes(n_curv))
    A_ub, b_ub = np.vstack([Bn, -Bn]), np.ones(2 * len(Bn))
    intervals = 16 * d * d
    u = np.linspace(0.0, 0.5, intervals // 2 + 1)
    best = 1.0
    for row in bernstein_matrix(d, u):
        res = linprog(-row, A_ub=A_ub, b_ub=b_ub, bounds=(None, None), method="highs")
        if res.status != 0:
            raise RuntimeError(f"curvature Lebesgue LP failed: {res.message}")
        best = max(best, -res.fun)
    return best / (1.0 - d * d / intervals) * (1 + 1e-9)


def curvature_corridor(order: int, n_curv: int, c: np.ndarray, m0: np.ndarray, m1: np.ndarray,
                       u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range (n, k) that η(u) can reach when |η''(u_i)| ≤ c at the N2 nodes (a necessary condition).

    With |η''| ≤ C = Λ·c everywhere (:func:`curvature_lebesgue`), integrating
    twice from either pinned end: |η(u) − m0·u| ≤ C u²/2 and
    |η(u) + m1(1 − u)| ≤ C (1 − u)²/2.
    """
    C = curvature_lebesgue(order, n_curv) * c[:, None]
    u = u[None, :]
    lo = np.maximum(m0[:, None] * u - C * u * u / 2, -m1[:, None] * (1 - u) - C * (1 - u) ** 2 / 2)
    hi = np.minimum(m0[:, None] * u + C * u * u / 2, -m1[:, None] * (1 - u) + C * (1 - u) ** 2 / 2)
    return lo, hi


# -- OSQP, one workspace per template and process ----------------------------------------
class _Template:
    """An OSQP workspace for one problem and row set; ``setup`` runs once, per process."""

    def __init__(self, prob: QpProblem, curv: bool, obst: bool, eps: float, max_iter: int):
        rows = ([prob.D2] if curv else []) + ([prob.V] if obst else [])
        self.rows = np.vstack(rows)  # (m, l+1) on the full coefficient vector
        A = self.rows[:, prob.free]
        self.scale = 1.0 / np.maximum(np.linalg.norm(A, axis=1), 1e-300)
        m, nf = A.shape
        self.n_free = nf
        import osqp  # (here, not at import: a cubic graph's queries never load it, nor its jinja2)

        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        self._infeasible = {int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE),
                            int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE)}
        self.osqp = osqp.OSQP()
        self.osqp.setup(sp.csc_matrix(np.triu(prob.P)), np.zeros(nf), sp.csc_matrix(A * self.scale[:, None]),
                        -np.ones(m), np.ones(m), verbose=False, eps_abs=eps, eps_rel=eps, max_iter=max_iter,
                        adaptive_rho=1, rho=RHO0, check_termination=CHECK_TERMINATION, polishing=0,
                        warm_starting=1)
        self._x0 = np.zeros(nf)
        self._y0 = np.zeros(m)
        ext = getattr(self.osqp, "_solver", None)
        self._ext = ext if all(hasattr(ext, f) for f in ("update_data_vec", "update_rho", "warm_start", "solve",
                                                          "info", "solution")) else None
        self._inf = float(self.osqp.constant("OSQP_INFTY"))

    def solve(self, lo: np.ndarray, hi: np.ndarray):
        """Solve for every row of bounds ``lo, hi`` (n, m) on A·z → z (n, l-3), status, iters, secs."""
        n = len(lo)
        z = np.zeros((n, self.n_free))
        status = np.empty(n, np.uint8)
        iters = np.zeros(n, np.int32)
        secs = np.zeros(n)
        SOLVED, INFEAS, NOCONV = int(ArcStatus.SOLVED), int(ArcStatus.INFEASIBLE), int(ArcStatus.NOT_CONVERGED)
        if self._ext is not None:
            lo, hi = np.clip(lo, -self._inf, self._inf), np.clip(hi, -self._inf, self._inf)
            ext, x0, y0, clock = self._ext, self._x0, self._y0, time.perf_counter
            for i in range(n):
                t0 = clock()
                ext.update_data_vec(q=None, l=lo[i], u=hi[i])
                ext.update_rho(RHO0)  # each solve a pure function of its own data
                ext.warm_start(x0, y0)
                ext.solve()
                info = ext.info
                secs[i] = clock() - t0
                iters[i], v = info.iter, info.status_val
                if v == self._solved:
                    status[i] = SOLVED
                    z[i] = ext.solution.x
                else:
                    status[i] = INFEAS if v in self._infeasible else NOCONV
            return z, status, iters, secs
        s = self.osqp
        for i in range(n):
            t0 = time.perf_counter()
            s.update(l=lo[i], u=hi[i])
            s.update_settings(rho=RHO0)
            s.warm_start(x=self._x0, y=self._y0)
            r = s.solve(raise_error=False)
            secs[i] = time.perf_counter() - t0
            iters[i], v = r.info.iter, r.info.status_val
            if v == self._solved:
                status[i] = ArcStatus.SOLVED
                z[i] = r.x
            else:
                status[i] = ArcStatus.INFEASIBLE if v in self._infeasible else ArcStatus.NOT_CONVERGED
        return z, status, iters, secs


_TEMPLATES: dict[tuple, _Template] = {}


def _template(prob: QpProblem, curv: bool, obst: bool, eps: float, max_iter: int) -> _Template:
    key = (prob.order, prob.n_curv, prob.n_obst, prob.segments, curv, obst, eps, max_iter)
    t = _TEMPLATES.get(key)
    if t is None:
        t = _TEMPLATES[key] = _Template(prob, curv, obst, eps, max_iter)
    return t


def n_templates() -> int:
    """How many OSQP workspaces this process has set up (for tests and benchmarks)."""
    return len(_TEMPLATES)


# -- the solver ------------------------------------------------------------------------------
def solve_qp_arcs(order: int, chord: np.ndarray, m0: np.ndarray, m1: np.ndarray, *,
                  min_radius_m: float = 0.0, curvature_samples: int = 17, obstacle_samples: int = 16,
                  length_segments: int = 32, curvature_margin: float = 0.02,
                  y_lo: np.ndarray | None = None, y_hi: np.ndarray | None = None,
                  eps: float = 1e-4, max_iter: int = 1000) -> ArcBatch:
    """Minimum-length order-l arcs for n chord-frame problems → :class:`ArcBatch`.

    ``chord`` (n,) m; ``m0``, ``m1`` (n,) end slopes dy'/dx' in the chord frame.
    ``min_radius_m`` R (m; 0 = no Σ1 limit). ``y_lo``, ``y_hi`` (n, N_o) bounds on
    y'(u_j) in metres at :func:`obstacle_nodes` (±inf where none), or None.
    Arcs with an inequality constraint that the closed form violates, and that
    no cheap certificate rules out, go to OSQP. With R > 0 every solved arc's
    true curvature is verified on all of [0, 1] (:func:`curvature_within`).
    """
    chord, m0, m1 = (np.asarray(a, float) for a in (chord, m0, m1))
    n = len(chord)
    prob = qp_problem(order, curvature_samples, obstacle_samples, length_segments)
    status = np.zeros(n, np.uint8)
    iters = np.zeros(n, np.int32)
    secs = np.zeros(n)
    if order == 3:
        coef = cubic_coef(chord, m0, m1)  # bit-identical to the core's case 1
        b = np.column_stack([np.zeros(n), m0 / 3, -m1 / 3, np.zeros(n)])
    else:
        b = m0[:, None] * prob.G[0] + m1[:, None] * prob.G[1]  # (n, l+1) closed form
        coef = chord[:, None] * (m0[:, None] * prob.GT[0] + m1[:, None] * prob.GT[1])
    curv = min_radius_m > 0
    obst = y_lo is not None or y_hi is not None
    if not (curv or obst) or n == 0:
        return ArcBatch(coef, status, iters, secs)

    # Bounds of every row, and whether the closed form already meets them.
    lo_parts, hi_parts = [], []
    if curv:
        c = (1.0 - curvature_margin) * chord / min_radius_m  # bound on |η''|
        lo_parts.append(np.broadcast_to(-c[:, None], (n, prob.n_curv)))
        hi_parts.append(np.broadcast_to(c[:, None], (n, prob.n_curv)))
    if obst:
        ylo = np.full((n, prob.n_obst), -np.inf) if y_lo is None else np.asarray(y_lo, float)
        yhi = np.full((n, prob.n_obst), np.inf) if y_hi is None else np.asarray(y_hi, float)
        lo_parts.append(ylo / chord[:, None])
        hi_parts.append(yhi / chord[:, None])
    lo, hi = np.hstack(lo_parts), np.hstack(hi_parts)
    rows = np.vstack(([prob.D2] if curv else []) + ([prob.V] if obst else []))
    r = b @ rows.T  # (n, m) row values at the closed form
    bind = ((r < lo) | (r > hi)).any(axis=1)

    # Cheap certificates of infeasibility.
    screened = np.zeros(n, bool)
    if curv:
        dirs, support = curvature_polygon(order, curvature_samples)
        mu = np.column_stack([m0, m1])
        screened |= bind & ((mu @ dirs.T) > support[None, :] * c[:, None]).any(axis=1)
    if obst:
        screened |= bind & (lo > hi).any(axis=1)
    if curv and obst:
        clo, chi = curvature_corridor(order, curvature_samples, c, m0, m1, obstacle_nodes(obstacle_samples))
        olo, ohi = lo[:, prob.n_curv:], hi[:, prob.n_curv:]
        screened |= bind & ((olo > chi) | (ohi < clo)).any(axis=1)
    if prob.n_free == 0:
        screened |= bind  # no freedom left: the closed form is the only candidate
    status[screened] = ArcStatus.INFEASIBLE_SCREEN
    todo = np.nonzero(bind & ~screened)[0]

    if len(todo):
        tpl = _template(prob, curv, obst, eps, max_iter)
        sc = tpl.scale[None, :]
        z, st, it, tt = tpl.solve((lo[todo] - r[todo]) * sc, (hi[todo] - r[todo]) * sc)
        status[todo], iters[todo], secs[todo] = st, it, tt
        good = todo[st == ArcStatus.SOLVED]
        b[np.ix_(good, prob.free)] += z[st == ArcStatus.SOLVED]
        coef[good] = chord[good, None] * (b[good] @ prob.T)

    if curv:
        ok = np.nonzero(status <= ArcStatus.SOLVED)[0]
        bad = ~curvature_within(chord[ok], coef[ok], 1.0 / min_radius_m)
        status[ok[bad]] = ArcStatus.CURVATURE
    coef[status > ArcStatus.SOLVED] = 0.0
    return ArcBatch(coef, status, iters, secs)
