"""Online route improvement after the CPG search (issue 14).

The graph search returns a chain of arcs through stored nodes: start pose E0,
nodes E_1 … E_k (position s_i, direction ψ_i), goal pose Ef. Its length is
limited by the node grid (positions every few hundred metres, directions
every 360°/D). :func:`improve` shortens it without leaving the paper's arc
class:

1. **shortcuts**: every arc E_i → E_j (j > i + 1) between the route's poses is
   posed in ONE batch and goes through the build's own pipeline
   (:func:`cpgplan.sigma.compatible` for Σ2–Σ4, :func:`cpgplan.connect.connect`
   for Σ1, certified admissibility and obstacle sides); the cheapest chain
   over the route's arcs and the admissible shortcuts is a shortest path on a
   small DAG;
2. **headings**: the directions ψ of the kept interior nodes are refined by
   coordinate descent: each round tries a few offsets per node (the odd
   interior nodes in one batch, then the even ones, so that no two changed
   nodes share an arc), and keeps an offset only if both adjacent arcs pass
   the same pipeline and their sum shrinks.

Every arc kept is one the pipeline accepted (C1 at the joints by
construction: consecutive arcs share the pose), so the route stays C1,
admissible (Definition 3) and within Σ. It is never longer than the
input: the DAG contains the input route, poses move only on strict
improvement, and a result whose length is not below the input's is discarded
for the input. On a graph with [cost] weights (``graph.cost is not None``) the
route is returned unchanged: the search's eq. (5) optimum is kept rather than
traded for length.

Frames and units: local ENU metres; ψ in radians from east, counter-clockwise
(the paper's ψ, not the compass heading); offsets are given in degrees.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from cpgplan.arcs import solve_arcs
from cpgplan.connect import connect
from cpgplan.polynomials import arc_length, to_world
from cpgplan.poses import Pose2D, wrap_angle
from cpgplan.sigma import compatible
from cpgplan.trajectory import Trajectory

# Descent rounds: (position step as a fraction of the pose's shorter arc, ψ step in degrees)
DESCENT_ROUNDS = ((0.04, 4.0), (0.02, 2.0), (0.01, 1.0), (0.005, 0.5))
SCREEN_SAMPLES = 24  # points per arc of the clearance screen
SCREEN_PAD = 0.02  # the screen asks for this fraction of the airspace margin (m) of interpolated clearance
_SCREEN_U = np.linspace(0.0, 1.0, SCREEN_SAMPLES)


@dataclass(frozen=True, eq=False)
class _Chain:
    """A route: poses (m+1,) and the m arcs between consecutive poses, with their weights."""

    x: np.ndarray  # pose east, m
    y: np.ndarray  # pose north, m
    psi: np.ndarray  # pose direction, rad from east CCW
    theta: np.ndarray  # (m,) chord angle, rad
    chord: np.ndarray  # (m,) chord length, m
    coef: np.ndarray  # (m, l+1) chord-frame coefficients, m
    length: np.ndarray  # (m,) arc lengths, m


def solve_pairs(planner, xi, yi, psii, xj, yj, psij):
    """Arcs (i → j) for pose pairs (n,) in one batch, through Σ and :func:`cpgplan.connect.connect`.

    Returns (length (n,) with inf where Σ or the pipeline refuse the arc, theta (n,), chord (n,),
    coef (n, l+1), zero rows where refused)."""
    g = planner.graph
    mask, theta, chord, m0, m1 = compatible(planner.sigma, xi, yi, psii, xj, yj, psij)
    n = len(mask)
    coef = np.zeros((n, planner.arc_settings.order + 1))
    length = np.full(n, np.inf)
    idx = np.nonzero(mask)[0]
    if len(idx):
        c = connect(g.airspace, g.grid, planner._zones, planner.arc_settings, xi[idx], yi[idx], theta[idx],
                    chord[idx], m0[idx], m1[idx])
        ok = idx[c.ok]
        coef[ok] = c.coef
        length[ok] = c.length
    return length, theta, chord, coef


def _route(planner, result, start: Pose2D, goal: Pose2D) -> _Chain:
    """The search's route as a chain: start, its nodes (stored position and ψ), goal."""
    nodes = np.asarray(result.nodes, np.intp)
    xy = planner.graph.nodes.xy[nodes]
    x = np.concatenate([[start.east_m], xy[:, 0], [goal.east_m]])
    y = np.concatenate([[start.north_m], xy[:, 1], [goal.north_m]])
    psi = np.concatenate([[start.psi], planner.graph.nodes.psi[nodes], [goal.psi]])
    t = result.trajectory
    return _Chain(x, y, psi, t.theta, t.chord, t.coef, arc_length(t.chord, t.coef))


def shortcut(planner, ch: _Chain) -> tuple[_Chain, np.ndarray]:
    """Cheapest chain over the route's arcs and every admissible shortcut E_i → E_j (one batch).

    Returns the chain and the indices (into ``ch``'s poses) of the poses it keeps."""
    n = len(ch.x)
    i, j = np.triu_indices(n, 2)  # j >= i + 2: the skips
    w_new, th_new, L_new, c_new = solve_pairs(planner, ch.x[i], ch.y[i], ch.psi[i], ch.x[j], ch.y[j], ch.psi[j])
    W = np.full((n, n), np.inf)
    W[i, j] = w_new
    k = np.arange(n - 1)
    W[k, k + 1] = ch.length
    best = np.full(n, np.inf)
    best[0] = 0.0
    prev = np.zeros(n, np.intp)
    for b in range(1, n):  # DAG shortest path; poses are in route order (n is the route's, ~5-20)
        tot = best[:b] + W[:b, b]
        prev[b] = int(np.argmin(tot))  # first minimum: the longest skip among equals
        best[b] = tot[prev[b]]
    keep = [n - 1]
    while keep[-1] != 0:
        keep.append(int(prev[keep[-1]]))
    keep = np.array(keep[::-1])
    a, b = keep[:-1], keep[1:]
    skip = b > a + 1
    pair = np.full((n, n), -1, np.intp)
    pair[i, j] = np.arange(len(i))
    r = pair[a, b]  # the shortcut of each kept step, -1 for a route arc (its index is a)
    pick = lambda old, new: np.where(skip, new[r], old[a])  # noqa: E731
    coef = np.where(skip[:, None], c_new[r], ch.coef[a])
    out = _Chain(ch.x[keep], ch.y[keep], ch.psi[keep], pick(ch.theta, th_new), pick(ch.chord, L_new), coef, W[a, b])
    return out, keep


def _approx_clearance(grid, x, y) -> np.ndarray:
    """Bilinear interpolation (m) of the grid's exact node clearances at points ``x``, ``y`` (any shape);
    -inf off the grid. A screen only: every arc kept is certified by :func:`connect` afterwards."""
    v = grid.values
    fx, fy = (x - grid.x0) / grid.cell_m, (y - grid.y0) / grid.cell_m
    ix, iy = np.floor(fx).astype(np.intp), np.floor(fy).astype(np.intp)
    off = (ix < 0) | (iy < 0) | (ix >= v.shape[1] - 1) | (iy >= v.shape[0] - 1)
    ix, iy = np.clip(ix, 0, v.shape[1] - 2), np.clip(iy, 0, v.shape[0] - 2)
    tx, ty = fx - ix, fy - iy
    c = (v[iy, ix] * (1 - tx) * (1 - ty) + v[iy, ix + 1] * tx * (1 - ty) + v[iy + 1, ix] * (1 - tx) * ty
         + v[iy + 1, ix + 1] * tx * ty)
    return np.where(off, -np.inf, c)


def screen_pairs(planner, xi, yi, psii, xj, yj, psij, pad_m: float):
    """Cheap estimate of :func:`solve_pairs`: Σ, the arc solver (no admissibility, no sides) and an
    interpolated-clearance screen of ``SCREEN_SAMPLES`` points per arc (≥ ``pad_m`` m) → length
    (n,) with inf where refused."""
    g = planner.graph
    mask, theta, chord, m0, m1 = compatible(planner.sigma, xi, yi, psii, xj, yj, psij)
    length = np.full(len(mask), np.inf)
    idx = np.nonzero(mask)[0]
    if len(idx) == 0:
        return length
    b = solve_arcs(planner.arc_settings, chord[idx], m0[idx], m1[idx])
    idx, coef = idx[b.ok], b.coef[b.ok]
    pts = to_world(xi[idx], yi[idx], theta[idx], chord[idx], coef, _SCREEN_U)
    clear = (_approx_clearance(g.grid, pts[..., 0], pts[..., 1]) >= pad_m).all(axis=1)
    idx, coef = idx[clear], coef[clear]
    length[idx] = arc_length(chord[idx], coef)
    return length


def _moves(steps) -> np.ndarray:
    """(q, 3) pose moves per round: (normal offset m, along-track offset m, ψ offset rad) of a
    3 x 3 grid of (normal, ψ) steps without the centre, and ± along-track."""
    dn, dt, dpsi = steps
    g = np.array([(a * dn, 0.0, b * dpsi) for a in (-1, 0, 1) for b in (-1, 0, 1) if a or b])
    return np.concatenate([g, [(0.0, dt, 0.0), (0.0, -dt, 0.0)]])


def descend(planner, ch: _Chain, rounds=DESCENT_ROUNDS, pad_m: float | None = None):
    """Coordinate descent on the interior poses (position along the normal and the track, and ψ),
    judged by :func:`screen_pairs`; the odd interior poses move in one batch, then the even ones,
    so that no two moved poses share an arc. Returns the moved poses (x, y, psi); they still need
    :func:`certify`."""
    x, y, psi = ch.x.copy(), ch.y.copy(), ch.psi.copy()
    length = ch.length.copy()
    interior = np.arange(1, len(x) - 1)
    pad = pad_m if pad_m is not None else SCREEN_PAD * planner.graph.airspace.margin_m
    scale = np.minimum(ch.chord[:-1], ch.chord[1:])  # (m-1,) per interior pose: its shorter arc, m
    for frac, dpsi_deg in rounds:
        mv = _moves((frac, frac, np.radians(dpsi_deg)))
        q = len(mv)
        for nodes in (interior[0::2], interior[1::2]):
            if len(nodes) == 0:
                continue
            v = np.repeat(nodes, q)
            s = scale[v - 1] * 1.0
            dn, dt, dp = mv[:, 0][None].repeat(len(nodes), 0).ravel() * s, np.tile(mv[:, 1], len(nodes)) * s, \
                np.tile(mv[:, 2], len(nodes))
            c, sn = np.cos(psi[v]), np.sin(psi[v])
            cx, cy, cp = x[v] + c * dt - sn * dn, y[v] + sn * dt + c * dn, wrap_angle(psi[v] + dp)
            w = screen_pairs(planner, np.concatenate([x[v - 1], cx]), np.concatenate([y[v - 1], cy]),
                             np.concatenate([psi[v - 1], cp]), np.concatenate([cx, x[v + 1]]),
                             np.concatenate([cy, y[v + 1]]), np.concatenate([cp, psi[v + 1]]), pad)
            m = len(v)
            tot = (w[:m] + w[m:]).reshape(len(nodes), q)
            best = np.argmin(tot, axis=1)
            k = np.nonzero(tot[np.arange(len(nodes)), best] < length[nodes - 1] + length[nodes])[0]
            r = k * q + best[k]
            u = nodes[k]
            x[u], y[u], psi[u] = cx[r], cy[r], cp[r]
            length[u - 1], length[u] = w[r], w[m + r]
    return x, y, psi


def certify(planner, ch: _Chain, x, y, psi, max_tries: int = 3) -> _Chain:
    """The moved route with every changed arc solved by :func:`solve_pairs` (the certified
    pipeline); poses at an arc that fails go back to ``ch``'s, and their arcs are solved again.
    Falls back to ``ch`` (already certified) if that does not settle within ``max_tries``."""
    x, y, psi = x.copy(), y.copy(), psi.copy()
    theta, chord, coef, length = ch.theta.copy(), ch.chord.copy(), ch.coef.copy(), ch.length.copy()
    moved = (x != ch.x) | (y != ch.y) | (psi != ch.psi)
    todo = np.nonzero(moved[:-1] | moved[1:])[0]  # arcs with a moved end
    for _ in range(max_tries):
        if len(todo) == 0:
            return _Chain(x, y, psi, theta, chord, coef, length)
        w, th, L, c = solve_pairs(planner, x[todo], y[todo], psi[todo], x[todo + 1], y[todo + 1], psi[todo + 1])
        theta[todo], chord[todo], coef[todo], length[todo] = th, L, c, w
        bad = todo[~np.isfinite(w)]
        back = np.zeros(len(x), bool)
        back[bad] = back[bad + 1] = True
        back &= moved
        x[back], y[back], psi[back] = ch.x[back], ch.y[back], ch.psi[back]
        moved &= ~back
        # arcs touching a pose put back: the input's own arc if both ends are the input's, else solve again
        touch = np.nonzero(back[:-1] | back[1:])[0]
        same = ~moved[touch] & ~moved[touch + 1]
        for arc in touch[same]:
            theta[arc], chord[arc], coef[arc], length[arc] = ch.theta[arc], ch.chord[arc], ch.coef[arc], ch.length[arc]
        todo = touch[~same]
    return ch


def improve(planner, result, start: Pose2D, goal: Pose2D, rounds=DESCENT_ROUNDS):
    """A shorter C1, admissible, Σ-compatible route than ``result``, or ``result`` itself when none
    is found (and on a graph with [cost] weights).

    ``planner`` is the :class:`cpgplan.query.Planner` that produced ``result`` (a QueryResult)
    for ``start`` → ``goal``. The returned result's ``nodes`` are the graph nodes the route was
    made from (their poses may have moved: ``rounds`` are the descent's steps, ``()`` only
    shortcuts); ``query_ms`` adds the improvement's time.
    """
    from cpgplan.query import QueryResult

    t0 = time.perf_counter()
    if not result or not result.nodes or planner.graph.cost is not None:
        return result
    ch, keep = shortcut(planner, _route(planner, result, start, goal))
    if rounds and len(ch.x) > 2:
        ch = certify(planner, ch, *descend(planner, ch, rounds))
    if not ch.length.sum() < arc_length(result.trajectory.chord, result.trajectory.coef).sum():
        return result
    traj = Trajectory(ch.x[:-1], ch.y[:-1], ch.theta, ch.chord, ch.coef)
    if not traj.length_m < result.length_m:
        return result
    nodes = tuple(int(result.nodes[k - 1]) for k in keep[1:-1])
    ms = result.query_ms + (time.perf_counter() - t0) * 1e3
    return QueryResult(result.status, traj, nodes, result.reason, ms, float(ch.length.sum()))
