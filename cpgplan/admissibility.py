"""Certified arc admissibility (paper Definition 3), vectorized over arcs.

An arc is admissible when every point of it lies in Δ. We *prove* it rather
than sample it: between two samples P_a, P_b of an arc the curve stays within

    dev = h²/8 · max|d²y'/du²|   (interpolation error of the chord-frame y'(u))

of the segment P_a P_b, and every point of that segment has clearance at
least (c_a + c_b − |P_a P_b|)/2, the clearance being 1-Lipschitz. So a
stretch is clear when

    c_a + c_b > |P_a P_b| + 2·dev.

Clearances come first from the certified bounds of a :class:`ClearanceGrid`;
stretches that the grid cannot decide are bisected, and once shorter than a
grid cell they switch to the exact clearance. A stretch shorter than
``min_piece_m`` that still cannot be proven clear blocks its arc: the test errs
on the safe side only, so no arc that cuts a corner between samples survives.

Most candidate arcs cross a zone, so the work is ordered to refuse them
cheaply: a first look at three interior samples with the grid's upper bound
only, then the remaining samples for the survivors; a sample that is certainly
not free (upper bound ≤ 0) blocks its arc at once and drops all its pieces.
"""

from __future__ import annotations

from math import factorial

import numpy as np

from cpgplan.airspace import Airspace
from cpgplan.clearance import ClearanceGrid
from cpgplan.polynomials import polyder

N_INITIAL_PIECES = 8
MIN_PIECE_M = 0.01
MAX_ROUNDS = 60

# Columns of the packed piece table: abscissae, end points, end clearances (certified
# lower bounds), whether those are exact, and |y''| at the ends (cubic arcs only).
UA, UB, AX, AY, BX, BY, CA, CB, EXACT, DA, DB = range(11)
# Columns of the per-arc table.
GX, GY, GC, GS, GL, GK = range(6)  # x0, y0, cos θ, sin θ, chord, then coef...


def _guarded(b):
    """The rounding guard of :func:`cpgplan.polynomials.abs_bound`, for bounds computed here."""
    return b * (1 + 1e-12) + 1e-12


def _polyval_rows(coef, u):
    """Row-wise p_i(u_i): ``coef`` (n, d+1), ``u`` (n,) → (n,)."""
    out = coef[:, -1].copy()
    for k in range(coef.shape[1] - 2, -1, -1):
        out *= u
        out += coef[:, k]
    return out


def _abs_bound_rows(c2, a, b):
    """Rigorous bound of |p(u)| on [a, b] row-wise, as :func:`abs_bound` (Taylor at the midpoint)."""
    mid, half = (a + b) / 2, (b - a) / 2
    total = np.zeros_like(mid)
    c = c2
    for k in range(c2.shape[1]):
        total += np.abs(_polyval_rows(c, mid)) * half**k / factorial(k)
        c = polyder(c)
    return _guarded(total)


def admissible(airspace: Airspace, grid: ClearanceGrid, x0, y0, theta, chord, coef,
               n_initial: int = N_INITIAL_PIECES, min_piece_m: float = MIN_PIECE_M) -> np.ndarray:
    """Whether each arc lies entirely in Δ → (n_arcs,) bool.

    ``x0, y0`` (n,) chord origin, ENU m; ``theta`` (n,) chord angle, rad;
    ``chord`` (n,) m; ``coef`` (n, l+1) chord-frame polynomial on u ∈ [0, 1], m.
    """
    n = len(chord)
    if n == 0:
        return np.zeros(0, bool)
    x0, y0, theta, chord = (np.asarray(a, float) for a in (x0, y0, theta, chord))
    coef = np.asarray(coef, float)
    deg = coef.shape[1] - 1
    linear_d2 = deg <= 3  # y'' is linear: its bound on a stretch is the larger end value
    coef2 = polyder(coef, 2)
    G = np.column_stack([x0, y0, np.cos(theta), np.sin(theta), chord, coef])
    blocked = np.zeros(n, bool)
    u = np.linspace(0.0, 1.0, n_initial + 1)

    def world(rows, uu):
        """ENU points of arcs ``G[rows]``-like table ``rows`` at ``uu`` (m, k) → x, y (m, k)."""
        yl = rows[:, GK + deg, None] * np.ones_like(uu)
        for k in range(deg - 1, -1, -1):
            yl *= uu
            yl += rows[:, GK + k, None]
        xl = rows[:, GL, None] * uu
        c, s = rows[:, GC, None], rows[:, GS, None]
        return rows[:, GX, None] + c * xl - s * yl, rows[:, GY, None] + s * xl + c * yl

    # First look: a few interior samples, node value + the largest slack only.
    first = [k for k in (n_initial // 2, n_initial // 4, (3 * n_initial) // 4) if 0 < k < n_initial]
    first = sorted(set(first))
    if first:
        px, py = world(G, np.broadcast_to(u[first], (n, len(first))))
        blocked = grid._surely_blocked(px, py).any(axis=1)
    alive = np.flatnonzero(~blocked)
    Ga = G[alive]
    na = len(alive)
    # All samples for the survivors, with exact node distances.
    px, py = world(Ga, np.broadcast_to(u, (na, len(u))))
    lo, hi = grid._bounds_xy(px, py)
    blocked[alive[(hi <= 0).any(axis=1)]] = True
    keep = ~blocked[alive]
    alive, Ga, px, py, lo = alive[keep], Ga[keep], px[keep], py[keep], lo[keep]
    na = len(alive)

    # First round on the (n, k) layout: most stretches are proven clear here.
    h = 1.0 / n_initial
    if linear_d2:
        c2a = coef2[alive]
        d2 = np.abs(c2a[:, :1] + (c2a[:, 1:2] * u if c2a.shape[1] > 1 else 0.0))  # (na, k+1)
        d2 = np.broadcast_to(d2, (na, len(u)))
        d2max = _guarded(np.maximum(d2[:, :-1], d2[:, 1:]))
    else:
        c2a = np.repeat(coef2[alive], n_initial, axis=0)
        d2max = _abs_bound_rows(c2a, np.tile(u[:-1], na), np.tile(u[1:], na)).reshape(na, -1)
    seg = np.hypot(px[:, 1:] - px[:, :-1], py[:, 1:] - py[:, :-1])
    open_ = ~(lo[:, :-1] + lo[:, 1:] > seg + 2 * (h * h / 8) * d2max)
    ai, piece = np.nonzero(open_)
    arc = alive[ai]
    T = np.empty((len(arc), 11))
    T[:, UA] = u[piece]
    T[:, UB] = u[piece + 1]
    T[:, AX] = px[ai, piece]
    T[:, AY] = py[ai, piece]
    T[:, BX] = px[ai, piece + 1]
    T[:, BY] = py[ai, piece + 1]
    T[:, CA] = lo[ai, piece]
    T[:, CB] = lo[ai, piece + 1]
    T[:, EXACT] = 0.0
    if linear_d2:
        T[:, DA] = d2[ai, piece]
        T[:, DB] = d2[ai, piece + 1]
    del px, py, lo, hi, seg, open_, d2max

    cell = grid.cell_m
    for _ in range(MAX_ROUNDS):
        if len(arc) == 0:
            break
        Ga = G[arc]
        piece_m = (T[:, UB] - T[:, UA]) * Ga[:, GL]
        exact = T[:, EXACT] > 0
        # Too short to split further and still not proven clear: block, safely.
        blocked[arc[exact & (piece_m < min_piece_m)]] = True
        # Pieces below a grid cell switch to exact endpoint clearances.
        switch = ~exact & (piece_m < cell)
        if switch.any():
            sw = np.flatnonzero(switch)
            ce = airspace.clearance(np.concatenate([T[sw][:, AX:AY + 1], T[sw][:, BX:BY + 1]]))
            T[sw, CA], T[sw, CB] = ce[:len(sw)], ce[len(sw):]
            T[sw, EXACT] = 1.0
            blocked[arc[sw[(T[sw, CA] <= 0) | (T[sw, CB] <= 0)]]] = True
        live = ~blocked[arc]
        if not live.all():
            arc, T, Ga = arc[live], T[live], Ga[live]
        if len(arc) == 0:
            break
        # Bisect every open stretch.
        um = (T[:, UA] + T[:, UB]) / 2
        mx, my = world(Ga, um[:, None])
        mx, my = mx[:, 0], my[:, 0]
        exact = T[:, EXACT] > 0
        cm = np.empty(len(arc))
        if exact.all():
            cm = airspace.clearance(np.column_stack([mx, my]))
            blocked[arc[cm <= 0]] = True
        else:
            ne = ~exact
            lo_m, hi_m = grid._bounds_xy(mx[ne], my[ne])
            cm[ne] = lo_m
            blocked[arc[ne][hi_m <= 0]] = True
            if exact.any():
                ce = airspace.clearance(np.column_stack([mx[exact], my[exact]]))
                cm[exact] = ce
                blocked[arc[exact][ce <= 0]] = True
        left, right = T.copy(), T
        left[:, UB], left[:, BX], left[:, BY], left[:, CB] = um, mx, my, cm
        right[:, UA], right[:, AX], right[:, AY], right[:, CA] = um, mx, my, cm
        if linear_d2:
            c2 = coef2[arc]
            dm = np.abs(c2[:, 0] + c2[:, 1] * um) if c2.shape[1] > 1 else np.abs(c2[:, 0])
            left[:, DB] = dm
            right[:, DA] = dm
        arc = np.concatenate([arc, arc])
        T = np.concatenate([left, right])
        # Keep only the halves that are still open.
        hh = T[:, UB] - T[:, UA]
        if linear_d2:
            d2b = _guarded(np.maximum(T[:, DA], T[:, DB]))
        else:
            d2b = _abs_bound_rows(coef2[arc], T[:, UA], T[:, UB])
        dev = hh * hh / 8 * d2b
        seg = np.hypot(T[:, BX] - T[:, AX], T[:, BY] - T[:, AY])
        open_ = ~(T[:, CA] + T[:, CB] > seg + 2 * dev) & ~blocked[arc]
        arc, T = arc[open_], T[open_]
    else:
        blocked[arc] = True  # undecided after MAX_ROUNDS: refuse, never guess
    return ~blocked
