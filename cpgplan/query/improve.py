"""Online route improvement after the CPG search (issue 14).

The graph search returns a chain of arcs through stored nodes: start pose E0,
nodes E_1 … E_k (position s_i, direction ψ_i), goal pose Ef. Its length is
limited by the node grid (positions every few hundred metres, directions
every 360°/D). :func:`improve` shortens it without leaving the paper's arc
class:

1. **shortcuts**: every arc E_i → E_j (j > i + 1) between the route's poses is
   posed in one batch; the shortest chain over the route's arcs and the
   shortcuts is a shortest path on a small DAG;
2. **split**: arcs longer than ``SPLIT_CHORD`` of Σ's chord limit are cut at
   their middle pose (more poses to move);
3. **descent**: the interior poses move (along their normal, along their
   heading, and in ψ) by coordinate descent: each round tries a few moves per
   pose (the odd interior poses in one batch, then the even ones, so that no
   two moved poses share an arc) and keeps a move only if the two adjacent
   arcs get shorter;
4. **certification**: every arc of the result that is not one of the
   search's goes through the build's own pipeline in ONE batch
   (:func:`cpgplan.graph.sigma.compatible` for Σ2–Σ4, :func:`cpgplan.arcs.connect.connect`:
   Σ1, certified admissibility, obstacle sides). Steps 1–3 judge arcs by a cheap
   screen (the same solver, and the interpolated clearance of a few samples);
   poses at an arc that fails certification go back, and if that does not
   settle, the search's route is returned.

So every arc returned is one the pipeline accepted and consecutive arcs share
their pose: the route is C1, admissible (Definition 3) and within Σ. It is
never longer than the input: a result whose length is not below the input's
is discarded for the input. On a graph with [cost] weights (``graph.cost is not None``) the
route is returned unchanged: the search's eq. (5) optimum is kept rather than
traded for length.

Frames and units: local ENU metres; ψ in radians from east, counter-clockwise
(the paper's ψ, not the compass heading); offsets are given in degrees.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass

import numpy as np

from cpgplan.arcs.cubic import solve_arcs
from cpgplan.arcs.connect import connect
from cpgplan.arcs.polynomials import arc_length, polyder, polyval, to_world
from cpgplan.poses import Pose2D, wrap_angle
from cpgplan.graph.sigma import compatible
from cpgplan.query.trajectory import Trajectory

# Descent rounds: (position step as a fraction of the pose's shorter arc, ψ step in degrees)
DESCENT_ROUNDS = ((0.15, 10.0), (0.08, 6.0), (0.04, 3.0), (0.015, 1.5))  # coarse first: the budget cuts the fine end
# improve()'s default time bound, ms (the issue: <= 5 ms per query; at 3.5 ms the cubic paper_2d ψ10 query was
# cut before its best descent batch about half the time: 1.0165 of the bound instead of 1.008)
BUDGET_MS = 4.0
CERTIFY_RESERVE_MS = 1.5  # of it, kept for the final certification (at least; see _CERTIFY_MS)
SCREEN_SAMPLES = 24  # points per arc of the clearance screen
SCREEN_PAD = 0.05  # the screen asks for this fraction of the airspace margin (m) of interpolated clearance
SPLIT_CHORD = 0.25  # arcs whose chord exceeds this fraction of Σ's max chord are cut in two before the descent
_SCREEN_U = np.linspace(0.0, 1.0, SCREEN_SAMPLES)
_CERTIFY_MS = weakref.WeakKeyDictionary()  # planner → its last certification's time, ms (the next reserve)


@dataclass(frozen=True, eq=False)
class _Chain:
    """A route: poses (m+1,) and the m arcs between consecutive poses."""

    x: np.ndarray  # pose east, m
    y: np.ndarray  # pose north, m
    psi: np.ndarray  # pose direction, rad from east CCW
    theta: np.ndarray  # (m,) chord angle, rad
    chord: np.ndarray  # (m,) chord length, m
    coef: np.ndarray  # (m, l+1) chord-frame coefficients, m
    length: np.ndarray  # (m,) arc lengths, m
    sure: np.ndarray  # (m,) bool: the arc passed connect (the search's arcs did)


def _approx_clearance(grid, x, y) -> np.ndarray:
    """Bilinear interpolation (m) of the grid's exact node clearances at points ``x``, ``y`` (any
    shape); -inf off the grid. A screen only: every arc returned is certified by connect."""
    v = grid.values
    fx, fy = (x - grid.x0) / grid.cell_m, (y - grid.y0) / grid.cell_m
    ix, iy = np.floor(fx).astype(np.intp), np.floor(fy).astype(np.intp)
    off = (ix < 0) | (iy < 0) | (ix >= v.shape[1] - 1) | (iy >= v.shape[0] - 1)
    ix, iy = np.clip(ix, 0, v.shape[1] - 2), np.clip(iy, 0, v.shape[0] - 2)
    tx, ty = fx - ix, fy - iy
    c = (v[iy, ix] * (1 - tx) * (1 - ty) + v[iy, ix + 1] * tx * (1 - ty) + v[iy + 1, ix] * (1 - tx) * ty
         + v[iy + 1, ix + 1] * tx * ty)
    return np.where(off, -np.inf, c)


def arcs_between(planner, xi, yi, psii, xj, yj, psij, screen_m: float | None = None):
    """Arcs (i → j) for pose pairs (all (n,): ENU m, ψ rad) in one batch → (length (n,) m, inf where
    refused; theta (n,) rad; chord (n,) m; coef (n, l+1) m, zero rows where refused).

    ``screen_m`` None: Σ (:func:`compatible`) and the certified pipeline :func:`connect`.
    Else the cheap screen: Σ, the arc solver alone, and ``SCREEN_SAMPLES`` points per arc whose
    interpolated clearance must be ≥ ``screen_m`` m."""
    g = planner.graph
    mask, theta, chord, m0, m1 = compatible(planner.sigma, xi, yi, psii, xj, yj, psij)
    n = len(mask)
    coef = np.zeros((n, planner.arc_settings.order + 1))
    length = np.full(n, np.inf)
    idx = np.nonzero(mask)[0]
    if len(idx) == 0:
        return length, theta, chord, coef
    if screen_m is None:
        c = connect(g.airspace, g.grid, planner._zones, planner.arc_settings, xi[idx], yi[idx], theta[idx],
                    chord[idx], m0[idx], m1[idx])
        ok, arc_coef, arc_len = idx[c.ok], c.coef, c.length
    else:
        b = solve_arcs(planner.arc_settings, chord[idx], m0[idx], m1[idx])
        idx, arc_coef = idx[b.ok], b.coef[b.ok]
        pts = to_world(xi[idx], yi[idx], theta[idx], chord[idx], arc_coef, _SCREEN_U)
        clear = (_approx_clearance(g.grid, pts[..., 0], pts[..., 1]) >= screen_m).all(axis=1)
        ok, arc_coef = idx[clear], arc_coef[clear]
        arc_len = arc_length(chord[ok], arc_coef)
    coef[ok] = arc_coef
    length[ok] = arc_len
    return length, theta, chord, coef


def _screen(planner) -> float:
    """The screen's clearance threshold, m: ``SCREEN_PAD`` of the airspace's margin."""
    return SCREEN_PAD * planner.graph.airspace.margin_m


def _route(planner, result, start: Pose2D, goal: Pose2D) -> tuple[_Chain, np.ndarray]:
    """The search's route as a chain: start, its fan poses if it turned through a fan (the arcs'
    start points and tangents), its nodes (stored position and ψ), goal; and the graph node of each
    pose (-1 for the start, fan poses and goal)."""
    nodes = np.asarray(result.nodes, np.intp)
    t = result.trajectory
    lead = len(t.chord) - len(nodes) - 1  # fan chain arcs before the first node
    xy = planner.graph.nodes.xy[nodes]
    fan_psi = t.theta[1:lead + 1] + np.arctan(polyval(polyder(t.coef[1:lead + 1]), np.zeros(1))[:, 0] / t.chord[1:lead + 1])
    x = np.concatenate([t.x0[:lead + 1], xy[:, 0], [goal.east_m]])
    y = np.concatenate([t.y0[:lead + 1], xy[:, 1], [goal.north_m]])
    psi = np.concatenate([[start.psi], fan_psi, planner.graph.nodes.psi[nodes], [goal.psi]])
    node_of_pose = np.concatenate([np.full(lead + 1, -1), nodes, [-1]])
    ch = _Chain(x, y, psi, t.theta, t.chord, t.coef, arc_length(t.chord, t.coef), np.ones(len(t.chord), bool))
    return ch, node_of_pose


def shortcut(planner, ch: _Chain) -> tuple[_Chain, np.ndarray]:
    """Shortest chain over the route's arcs and the screened shortcuts E_i → E_j (one batch).

    Returns the chain (shortcuts not yet certified) and the indices of the poses it keeps."""
    n = len(ch.x)
    i, j = np.triu_indices(n, 2)  # j >= i + 2: the skips
    w, th, L, c = arcs_between(planner, ch.x[i], ch.y[i], ch.psi[i], ch.x[j], ch.y[j], ch.psi[j], _screen(planner))
    W = np.full((n, n), np.inf)
    W[i, j] = w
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
    if not skip.any():
        return ch, keep
    pair = np.full((n, n), 0, np.intp)
    pair[i, j] = np.arange(len(i))
    r = pair[a, b]  # the shortcut of each kept step (a route arc's index is a)
    pick = lambda old, new: np.where(skip[(...,) + (None,) * (old.ndim - 1)], new[r], old[a])  # noqa: E731
    out = _Chain(ch.x[keep], ch.y[keep], ch.psi[keep], pick(ch.theta, th), pick(ch.chord, L), pick(ch.coef, c),
                 W[a, b], ~skip)
    return out, keep


def split(planner, ch: _Chain, min_chord_m: float) -> _Chain:
    """The chain with every arc whose chord exceeds ``min_chord_m`` (m) cut at its middle pose (the
    arc's point and tangent at u = 1/2) into two screened arcs (not yet certified), where both pass."""
    cut = np.nonzero(ch.chord > min_chord_m)[0]
    if len(cut) == 0:
        return ch
    half = np.array([0.5])
    mid = to_world(ch.x[cut], ch.y[cut], ch.theta[cut], ch.chord[cut], ch.coef[cut], half)[:, 0]
    mpsi = wrap_angle(ch.theta[cut] + np.arctan(polyval(polyder(ch.coef[cut]), half)[:, 0] / ch.chord[cut]))
    mx, my = mid[:, 0], mid[:, 1]
    w, th, L, c = arcs_between(planner, np.concatenate([ch.x[cut], mx]), np.concatenate([ch.y[cut], my]),
                               np.concatenate([ch.psi[cut], mpsi]), np.concatenate([mx, ch.x[cut + 1]]),
                               np.concatenate([my, ch.y[cut + 1]]), np.concatenate([mpsi, ch.psi[cut + 1]]),
                               _screen(planner))
    k = len(cut)
    ok = np.isfinite(w[:k]) & np.isfinite(w[k:])
    if not ok.any():
        return ch
    cut, sel = cut[ok], np.nonzero(ok)[0]
    # new arcs in order: old arc a (or its first half), then its second half where cut
    n_arcs = len(ch.chord)
    src = np.concatenate([np.arange(n_arcs), cut])  # the old arc each new arc comes from
    row = np.concatenate([np.full(n_arcs, -1), k + sel])  # a second half's row, -1 for an old slot
    first = np.full(n_arcs, -1)
    first[cut] = sel
    row[:n_arcs] = first  # an old slot that was cut holds its first half
    order = np.argsort(np.concatenate([np.arange(n_arcs), cut + 0.5]), kind="stable")
    src, row = src[order], row[order]
    new = row >= 0
    rr = np.maximum(row, 0)
    col = lambda old, fresh: np.where(new[(...,) + (None,) * (old.ndim - 1)], fresh[rr], old[src])  # noqa: E731
    pose_order = np.argsort(np.concatenate([np.arange(len(ch.x)), cut + 0.5]), kind="stable")
    pose = lambda old, fresh: np.concatenate([old, fresh[sel]])[pose_order]  # noqa: E731
    return _Chain(pose(ch.x, mx), pose(ch.y, my), pose(ch.psi, mpsi), col(ch.theta, th), col(ch.chord, L),
                  col(ch.coef, c), col(ch.length, w), ~new & ch.sure[src])


def _moves(steps) -> np.ndarray:
    """(q, 3) pose moves per round: (normal offset m, along-track offset m, ψ offset rad) of a
    3 x 3 grid of (normal, ψ) steps without the centre, and ± along-track."""
    dn, dt, dpsi = steps
    g = np.array([(a * dn, 0.0, b * dpsi) for a in (-1, 0, 1) for b in (-1, 0, 1) if a or b])
    return np.concatenate([g, [(0.0, dt, 0.0), (0.0, -dt, 0.0)]])


def descend(planner, ch: _Chain, rounds=DESCENT_ROUNDS, deadline: float = np.inf):
    """Coordinate descent on the interior poses (position along the normal and the track, and ψ),
    judged by the screen of :func:`arcs_between`; the odd interior poses move in one batch, then
    the even ones, so that no two moved poses share an arc; no batch starts after ``deadline`` (a
    ``time.perf_counter()`` value). Returns the moved poses (x, y, psi) for :func:`certify`."""
    x, y, psi = ch.x.copy(), ch.y.copy(), ch.psi.copy()
    length = ch.length.copy()
    interior = np.arange(1, len(x) - 1)
    pad = _screen(planner)
    scale = np.minimum(ch.chord[:-1], ch.chord[1:])  # (m-1,) per interior pose: its shorter arc, m
    for frac, dpsi_deg in rounds:
        mv = _moves((frac, frac, np.radians(dpsi_deg)))
        q = len(mv)
        for nodes in (interior[0::2], interior[1::2]):
            if len(nodes) == 0 or time.perf_counter() > deadline:
                continue
            v = np.repeat(nodes, q)
            s = scale[v - 1]
            dn, dt, dp = np.tile(mv[:, 0], len(nodes)) * s, np.tile(mv[:, 1], len(nodes)) * s, np.tile(mv[:, 2], len(nodes))
            c, sn = np.cos(psi[v]), np.sin(psi[v])
            cx, cy, cp = x[v] + c * dt - sn * dn, y[v] + sn * dt + c * dn, wrap_angle(psi[v] + dp)
            w = arcs_between(planner, np.concatenate([x[v - 1], cx]), np.concatenate([y[v - 1], cy]),
                             np.concatenate([psi[v - 1], cp]), np.concatenate([cx, x[v + 1]]),
                             np.concatenate([cy, y[v + 1]]), np.concatenate([cp, psi[v + 1]]), pad)[0]
            m = len(v)
            tot = (w[:m] + w[m:]).reshape(len(nodes), q)
            best = np.argmin(tot, axis=1)
            k = np.nonzero(tot[np.arange(len(nodes)), best] < length[nodes - 1] + length[nodes])[0]
            r = k * q + best[k]
            u = nodes[k]
            x[u], y[u], psi[u] = cx[r], cy[r], cp[r]
            length[u - 1], length[u] = w[r], w[m + r]
    return x, y, psi


def certify(planner, ch: _Chain, x, y, psi, max_tries: int = 3) -> _Chain | None:
    """The chain through poses (x, y, psi) with every arc that is not a certified arc of ``ch``
    solved by the certified pipeline (one batch per try). Moved poses at an arc that fails go back
    to ``ch``'s; None if that does not settle within ``max_tries`` or an unmoved arc of ``ch``
    that was only screened fails."""
    x, y, psi = x.copy(), y.copy(), psi.copy()
    theta, chord, coef, length = ch.theta.copy(), ch.chord.copy(), ch.coef.copy(), ch.length.copy()
    moved = (x != ch.x) | (y != ch.y) | (psi != ch.psi)
    todo = np.nonzero(moved[:-1] | moved[1:] | ~ch.sure)[0]
    for _ in range(max_tries):
        if len(todo):
            w, th, L, c = arcs_between(planner, x[todo], y[todo], psi[todo], x[todo + 1], y[todo + 1], psi[todo + 1])
            theta[todo], chord[todo], coef[todo], length[todo] = th, L, c, w
        bad = todo[~np.isfinite(length[todo])]
        if len(bad) == 0:
            return _Chain(x, y, psi, theta, chord, coef, length, np.ones(len(chord), bool))
        if not (moved[bad] | moved[bad + 1]).all():
            return None
        back = np.zeros(len(x), bool)
        back[bad] = back[bad + 1] = True
        back &= moved
        x[back], y[back], psi[back] = ch.x[back], ch.y[back], ch.psi[back]
        moved &= ~back
        touch = np.nonzero(back[:-1] | back[1:])[0]  # arcs at a pose put back
        same = touch[~moved[touch] & ~moved[touch + 1]]
        theta[same], chord[same], coef[same], length[same] = ch.theta[same], ch.chord[same], ch.coef[same], ch.length[same]
        todo = touch[~(~moved[touch] & ~moved[touch + 1] & ch.sure[touch])]
    return None


def improve(planner, result, start: Pose2D, goal: Pose2D, rounds=DESCENT_ROUNDS, budget_ms: float | None = BUDGET_MS):
    """A shorter C1, admissible, Σ-compatible route than ``result``, or ``result`` itself when none
    is found (and on a graph with [cost] weights).

    ``planner`` is the :class:`cpgplan.query.planner.Planner` that produced ``result`` (a QueryResult)
    for ``start`` → ``goal``. The returned result's ``nodes`` are the graph nodes the route was
    made from (their poses may have moved: ``rounds`` are the descent's steps, ``()`` none);
    ``query_ms`` adds the improvement's time. ``budget_ms`` bounds the time: no descent batch
    starts once less than a certification's time is left (``CERTIFY_RESERVE_MS``, or what the
    planner's last one took if more); the route then depends on the machine's speed. None: every
    round runs (deterministic).
    """
    from cpgplan.query.results import QueryResult

    t0 = time.perf_counter()
    if not result or not result.nodes or planner.graph.cost is not None:
        return result
    route, node_of_pose = _route(planner, result, start, goal)
    ch, keep = shortcut(planner, route)
    if SPLIT_CHORD > 0:
        ch = split(planner, ch, SPLIT_CHORD * planner.sigma.max_chord_m)
    poses = (ch.x, ch.y, ch.psi)
    if rounds and len(ch.x) > 2:
        reserve = max(CERTIFY_RESERVE_MS, 1.2 * _CERTIFY_MS.get(planner, 0.0))
        deadline = t0 + (budget_ms - reserve) / 1e3 if budget_ms is not None else np.inf
        poses = descend(planner, ch, rounds, deadline)
    t1 = time.perf_counter()
    ch = certify(planner, ch, *poses)
    _CERTIFY_MS[planner] = (time.perf_counter() - t1) * 1e3
    if ch is None or not ch.length.sum() < route.length.sum():
        return result
    traj = Trajectory(ch.x[:-1], ch.y[:-1], ch.theta, ch.chord, ch.coef)
    if not traj.length_m < result.length_m:
        return result
    nodes = tuple(int(node_of_pose[k]) for k in keep[1:-1] if node_of_pose[k] >= 0)
    ms = result.query_ms + (time.perf_counter() - t0) * 1e3
    return QueryResult(result.status, traj, nodes, result.reason, ms, float(ch.length.sum()))
