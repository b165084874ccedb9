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
grid cell they switch to the exact (shapely) clearance. A stretch shorter than
``min_piece_m`` that still cannot be proven clear blocks its arc: the test errs
on the safe side only, so no arc that cuts a corner between samples survives.
"""

from __future__ import annotations

import numpy as np

from cpgplan.airspace import Airspace
from cpgplan.clearance import ClearanceGrid
from cpgplan.polynomials import abs_bound, polyder, to_world

N_INITIAL_PIECES = 8
MIN_PIECE_M = 0.01
MAX_ROUNDS = 60

# Columns of the packed piece table.
UA, UB, AX, AY, BX, BY, CA, CB, EXACT = range(9)


def admissible(airspace: Airspace, grid: ClearanceGrid, x0, y0, theta, chord, coef,
               n_initial: int = N_INITIAL_PIECES, min_piece_m: float = MIN_PIECE_M) -> np.ndarray:
    """Whether each arc lies entirely in Δ → (n_arcs,) bool.

    ``x0, y0`` (n,) chord origin, ENU m; ``theta`` (n,) chord angle, rad;
    ``chord`` (n,) m; ``coef`` (n, l+1) chord-frame polynomial on u ∈ [0, 1], m.
    """
    n = len(chord)
    if n == 0:
        return np.zeros(0, bool)
    coef2 = polyder(coef, 2)
    u = np.linspace(0.0, 1.0, n_initial + 1)
    pts = to_world(x0, y0, theta, chord, coef, u)  # (n, k+1, 2)
    lo, hi = grid.bounds(pts)
    blocked = (hi <= 0).any(axis=1)

    # First round on the (n, k) layout: most stretches are proven clear here.
    h = 1.0 / n_initial
    d2max = abs_bound(np.repeat(coef2, n_initial, axis=0), np.tile(u[:-1], n), np.tile(u[1:], n)).reshape(n, -1)
    seg = np.hypot(*np.moveaxis(pts[:, 1:] - pts[:, :-1], -1, 0))
    open_ = ~(lo[:, :-1] + lo[:, 1:] > seg + 2 * (h * h / 8) * d2max) & ~blocked[:, None]
    arc, piece = np.nonzero(open_)
    T = np.empty((len(arc), 9))
    T[:, UA] = u[piece]
    T[:, UB] = u[piece + 1]
    T[:, AX:AY + 1] = pts[arc, piece]
    T[:, BX:BY + 1] = pts[arc, piece + 1]
    T[:, CA] = lo[arc, piece]
    T[:, CB] = lo[arc, piece + 1]
    T[:, EXACT] = 0.0

    for _ in range(MAX_ROUNDS):
        if len(arc) == 0:
            break
        piece_m = (T[:, UB] - T[:, UA]) * chord[arc]
        exact = T[:, EXACT] > 0
        # Too short to split further and still not proven clear: block, safely.
        blocked[arc[exact & (piece_m < min_piece_m)]] = True
        # Pieces below a grid cell switch to exact endpoint clearances.
        switch = ~exact & (piece_m < grid.cell_m)
        if switch.any():
            T[switch, CA] = airspace.clearance(T[switch, AX:AY + 1])
            T[switch, CB] = airspace.clearance(T[switch, BX:BY + 1])
            T[switch, EXACT] = 1.0
            blocked[arc[switch & ((T[:, CA] <= 0) | (T[:, CB] <= 0))]] = True
        live = ~blocked[arc]
        arc, T = arc[live], T[live]
        if len(arc) == 0:
            break
        # Bisect every open stretch.
        um = (T[:, UA] + T[:, UB]) / 2
        pm = to_world(x0[arc], y0[arc], theta[arc], chord[arc], coef[arc], um[:, None])[:, 0, :]
        exact = T[:, EXACT] > 0
        cm = np.empty(len(arc))
        if (~exact).any():
            lo_m, hi_m = grid.bounds(pm[~exact])
            cm[~exact] = lo_m
            blocked[arc[~exact][hi_m <= 0]] = True
        if exact.any():
            cm[exact] = airspace.clearance(pm[exact])
            blocked[arc[exact][cm[exact] <= 0]] = True
        left, right = T.copy(), T
        left[:, UB], left[:, BX:BY + 1], left[:, CB] = um, pm, cm
        right[:, UA], right[:, AX:AY + 1], right[:, CA] = um, pm, cm
        arc = np.concatenate([arc, arc])
        T = np.concatenate([left, right])
        # Keep only the halves that are still open.
        hh = T[:, UB] - T[:, UA]
        dev = hh * hh / 8 * abs_bound(coef2[arc], T[:, UA], T[:, UB])
        seg = np.hypot(T[:, BX] - T[:, AX], T[:, BY] - T[:, AY])
        open_ = ~(T[:, CA] + T[:, CB] > seg + 2 * dev) & ~blocked[arc]
        arc, T = arc[open_], T[open_]
    else:
        blocked[arc] = True  # undecided after MAX_ROUNDS: refuse, never guess
    return ~blocked
