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

Exact clearances enter the test as lower bounds c − 1e-9·(|x0|+|y0|+cell), the
grid's own rounding guard, so float rounding cannot tip a certificate.

Most candidate arcs cross a zone, so the work is ordered to refuse them
cheaply: a first look at three interior samples, testing only whether a
sample is certainly not free (grid node value + the largest nearest-node
slack ≤ 0); then all samples with full grid bounds for the survivors, and the
first certificate round on a (samples, arcs) layout, block by block. Open
stretches are then bisected together; an arc found blocked drops all its
pieces at once.

Admissibility of a 3-D arc (:func:`admissible_3d`, in the
:class:`~cpgplan.airspace.volumes.Airspace3D`) reuses the certified 2-D
machinery: the arc is cut into pieces in u; on each piece the altitude range
is exact (:func:`cpgplan.arcs.vertical.poly_range`), the zones whose band meets that
range form a 2-D airspace (built once per zone subset, with its clearance
grid) and the horizontal piece must be provably clear of it
(:func:`admissible`). A piece that fails while some
zone's band covers only part of its altitude range is bisected (up to
``max_depth`` times), so an arc that climbs over a low zone is not refused
for the altitudes it had before reaching it.
"""

from __future__ import annotations

import numpy as np

from cpgplan.airspace.planar import Airspace
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.airspace.volumes import Airspace3D
from cpgplan.arcs.polynomials import abs_bound, polyder
from cpgplan.arcs.vertical import poly_range, shift_scale

N_INITIAL_PIECES = 8
MIN_PIECE_M = 0.01
MAX_ROUNDS = 60
BLOCK = 16384  # arcs per block of the dense first stages (cache-sized)

# Rows of the (column-major) piece table: start abscissa, end points, end clearances
# (certified lower bounds), guarded |y''| at the ends (used when y'' is linear). Every piece
# of a round has the same length h in u, so the end abscissa is ua + h, and a piece
# uses exact clearances exactly when chord·h < grid cell.
UA, AX, AY, BX, BY, CA, CB, DA, DB = range(9)


def _guarded(b):
    """The rounding guard of :func:`cpgplan.arcs.polynomials.abs_bound`, for bounds computed here."""
    return b * (1 + 1e-12) + 1e-12


def _dist(dx, dy):
    """sqrt(dx² + dy²) (np.hypot costs ~20 ns per element here; this ~2 ns, ≤ 2 ulp off)."""
    out = dx * dx
    out += dy * dy
    return np.sqrt(out, out=out)


def _polyval_rows(coef, u):
    """Row-wise p_i(u_i): ``coef`` (n, d+1), ``u`` (n,) → (n,)."""
    out = coef[:, -1].copy()
    for k in range(coef.shape[1] - 2, -1, -1):
        out *= u
        out += coef[:, k]
    return out


def _horner_scalar(rows, u: float):
    """Σ_k rows[k] u^k for coefficient rows (d+1, n) at one abscissa → (n,)."""
    out = rows[-1] * u
    for k in range(len(rows) - 2, 0, -1):
        out += rows[k]
        out *= u
    return out + rows[0] if len(rows) > 1 else rows[0].copy()


def _horner_take(rows, idx, u):
    """Σ_k rows[k][idx] u^k for coefficient rows (d+1, n) → (len(idx),)."""
    out = rows[-1].take(idx)
    for k in range(len(rows) - 2, -1, -1):
        out *= u
        out += rows[k].take(idx)
    return out


def _first_look(grid, x0, y0, cos, sin, chord, cT, u) -> np.ndarray:
    """The first look of the proof → (n,) bool, True for arcs certainly not admissible: a few interior
    samples (of the ``u`` grid) with the grid node value + the largest slack only."""
    n_initial = len(u) - 1
    first = sorted({k for k in (n_initial // 2, n_initial // 4, (3 * n_initial) // 4) if 0 < k < n_initial})
    blocked = np.zeros(len(chord), bool)
    for k in first:
        yl = _horner_scalar(cT, u[k])
        xl = chord * u[k]
        px = x0 + cos * xl - sin * yl
        py = y0 + sin * xl + cos * yl
        blocked |= grid._surely_blocked(px, py)
    return blocked


def surely_inadmissible(grid: ClearanceGrid, x0, y0, theta, chord, coef,
                        n_initial: int = N_INITIAL_PIECES) -> np.ndarray:
    """(n,) bool: arcs that :func:`admissible` refuses at its first look (a sample certainly not free),
    found alone and cheaply, e.g. to pass over them before a lazy search checks arcs in order."""
    return _first_look(grid, x0, y0, np.cos(theta), np.sin(theta), chord, np.ascontiguousarray(coef.T),
                       np.linspace(0.0, 1.0, n_initial + 1))


def _first_round(grid, x0, y0, theta, chord, coef, n_initial, linear_d2):
    """Refusal passes and the first certificate round for one block of arcs.

    Returns (blocked (n,), alive (na,) rows of the block still undecided or proven,
    their chords (na,), world polynomials PX, PY (l+1, na), y'' coefficients (l-1, na),
    and the open pieces: arc column ``ai`` (m,) into the survivors, table T (9, m)).
    """
    deg = coef.shape[1] - 1
    cos, sin = np.cos(theta), np.sin(theta)
    u = np.linspace(0.0, 1.0, n_initial + 1)
    cT = np.ascontiguousarray(coef.T)  # (l+1, n)
    # (No matmul here: OpenBLAS threads cost more than they give on these thin products.)
    blocked = _first_look(grid, x0, y0, cos, sin, chord, cT, u)
    alive = np.flatnonzero(~blocked)

    # The survivors' world coordinates as polynomials in u: x(u) = Σ PX[k] u^k, y likewise.
    ca, sa, La = cos[alive], sin[alive], chord[alive]
    cf = cT[:, alive]  # (l+1, na)
    PX = -sa * cf
    PX[0] += x0[alive]
    PY = ca * cf
    PY[0] += y0[alive]
    if deg == 0:
        PX, PY = np.vstack([PX, np.zeros_like(La)]), np.vstack([PY, np.zeros_like(La)])
    PX[1] += ca * La
    PY[1] += sa * La
    # All samples for the survivors (sample-major (k+1, na)), with exact node distances.
    px = np.stack([_horner_scalar(PX, uk) for uk in u])
    py = np.stack([_horner_scalar(PY, uk) for uk in u])
    lo, hi = grid._bounds_xy(px, py)
    dead = (hi <= 0).any(axis=0)  # blocked survivors: kept in the tables, no pieces
    na = len(alive)

    # First round on the (k, n) layout: most stretches are proven clear here.
    h = 1.0 / n_initial
    C2r = np.ascontiguousarray(polyder(cf.T, 2).T)  # (l-1, na) coefficients of y''
    if linear_d2:
        D0 = C2r[0]
        D1 = C2r[1] if len(C2r) > 1 else np.zeros(na)
        d2 = _guarded(np.abs(D0 + D1 * u[:, None]))  # (k+1, na); the guard is monotone
        d2max = np.maximum(d2[:-1], d2[1:])
    else:
        # every first-round piece of every arc in one call: rows piece-major, like the samples
        d2max = abs_bound(np.tile(C2r.T, (n_initial, 1)), np.repeat(u[:-1], na),
                          np.repeat(u[1:], na)).reshape(n_initial, na)
    seg = _dist(px[1:] - px[:-1], py[1:] - py[:-1])
    open_ = ~(lo[:-1] + lo[1:] > seg + 2 * (h * h / 8) * d2max) & ~dead
    piece, ai = np.nonzero(open_)  # pieces refer to arcs by their column in the survivors' tables
    T = np.empty((9, len(ai)))
    T[UA] = u[piece]
    T[AX], T[AY] = px[piece, ai], py[piece, ai]
    T[BX], T[BY] = px[piece + 1, ai], py[piece + 1, ai]
    T[CA], T[CB] = lo[piece, ai], lo[piece + 1, ai]
    if linear_d2:
        T[DA], T[DB] = d2[piece, ai], d2[piece + 1, ai]
    del px, py, lo, hi, seg, open_, d2max
    return blocked, alive, dead, La, PX, PY, C2r, ai, T, sa, ca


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
    # The dense first stages run on cache-sized blocks; the rounds on all their open pieces.
    parts = [_first_round(grid, x0[i:i + BLOCK], y0[i:i + BLOCK], theta[i:i + BLOCK], chord[i:i + BLOCK],
                          coef[i:i + BLOCK], n_initial, linear_d2) for i in range(0, n, BLOCK)]
    blocked = np.concatenate([p[0] for p in parts])
    alive = np.concatenate([p[1] + i for p, i in zip(parts, range(0, n, BLOCK))])
    offsets = np.cumsum([0] + [len(p[1]) for p in parts])
    blocked_a = np.concatenate([p[2] for p in parts])  # blocked, indexed like the survivors
    La = np.concatenate([p[3] for p in parts])
    PXr, PYr, C2r, T = (np.concatenate([p[k] for p in parts], axis=1) for k in (4, 5, 6, 8))
    Sa, Ca = (np.concatenate([p[k] for p in parts]) for k in (9, 10))
    ai = np.concatenate([p[7] + o for p, o in zip(parts, offsets)])
    del parts
    D0 = C2r[0]
    D1 = C2r[1] if len(C2r) > 1 else np.zeros(len(La))
    h = 1.0 / n_initial
    Lmin, Lmax = (La.min(), La.max()) if len(La) else (0.0, 0.0)

    cell = grid.cell_m
    eps = grid._guard  # exact clearances enter the certificate as lower bounds c - eps
    for r in range(MAX_ROUNDS):
        if len(ai) == 0:
            break
        newly = False  # pieces of newly blocked arcs to drop before bisecting?
        if r > 0 and Lmin * h < min_piece_m:
            # Too short to split further and still not proven clear: block, safely.
            L = La.take(ai)
            short = (L * (2 * h) < cell) & (L * h < min_piece_m)
            if short.any():
                blocked_a[ai[short]] = True
                newly = True
        # Pieces below a grid cell switch to exact end clearances.
        if Lmin * h >= cell:
            exact = switch = None  # none yet
        elif Lmax * (2 * h) < cell and r > 0:
            exact, switch = True, None  # all switched before
        else:
            L = La.take(ai)
            exact = L * h < cell
            switch = exact & ~(L * (2 * h) < cell) if r > 0 else exact
            if not switch.any():
                switch = None
        if switch is not None:
            newly = True
            sw = np.flatnonzero(switch)
            ex, ey = np.concatenate([T[AX, sw], T[BX, sw]]), np.concatenate([T[AY, sw], T[BY, sw]])
            # Neighbouring open pieces share an end: evaluate each distinct (arc, u) once.
            nk = int(round(1.0 / h)) + 1
            if nk * (len(La) + 1) < 2**62:
                j = np.rint(T[UA, sw] / h).astype(np.int64)
                key = ai[sw].astype(np.int64) * nk + j
                key, first_of, inv = np.unique(np.concatenate([key, key + 1]), return_index=True,
                                               return_inverse=True)
                ce = airspace.clearance(np.column_stack([ex[first_of], ey[first_of]]))[inv]
            else:
                ce = airspace.clearance(np.column_stack([ex, ey]))
            cea, ceb = ce[:len(sw)], ce[len(sw):]
            blocked_a[ai[sw[(cea <= 0) | (ceb <= 0)]]] = True
            T[CA, sw], T[CB, sw] = cea - eps, ceb - eps
        if newly:
            live = ~blocked_a.take(ai)
            if not live.all():
                ai, T = ai[live], T[:, live]
                if exact is not None and exact is not True:
                    exact = exact[live]
        m = len(ai)
        if m == 0:
            break
        # Bisect every open stretch.
        um = T[UA] + h / 2
        if linear_d2:
            # y of degree <= 3: y(m) = (y(a) + y(b))/2 - h²/8·y''(m) exactly, and the chord-frame
            # x is linear in u, so the world midpoint is the chord midpoint pushed along the normal.
            # (Rounding adds ~2 ulp of the coordinates per round: far inside the 1e-9 guards.)
            d2m = D0.take(ai) + D1.take(ai) * um
            corr = d2m * (h * h / 8)
            mx = (T[AX] + T[BX]) * 0.5 + corr * Sa.take(ai)
            my = (T[AY] + T[BY]) * 0.5 - corr * Ca.take(ai)
        else:
            mx, my = _horner_take(PXr, ai, um), _horner_take(PYr, ai, um)
        if exact is True or (exact is not None and exact.all()):
            cm = airspace.clearance(np.column_stack([mx, my]))
            blocked_a[ai[cm <= 0]] = True
            cm -= eps
        else:
            cm, hi_m = grid._bounds_xy(mx, my)
            if exact is None or not exact.any():
                blocked_a[ai[hi_m <= 0]] = True
            else:
                blocked_a[ai[(hi_m <= 0) & ~exact]] = True
                ce = airspace.clearance(np.column_stack([mx[exact], my[exact]]))
                blocked_a[ai[exact][ce <= 0]] = True
                cm[exact] = ce - eps
        h /= 2
        # Keep only the halves that are still open.
        if linear_d2:
            dm = _guarded(np.abs(d2m))
            d2l = np.maximum(T[DA], dm)
            d2r = np.maximum(dm, T[DB])
        else:
            c2 = C2r[:, ai].T
            d2l = abs_bound(c2, T[UA], um)
            d2r = abs_bound(c2, um, um + h)
        k = h * h / 4  # 2·dev = 2·h²/8·max|y''|
        live = ~blocked_a.take(ai)
        ol = ~(T[CA] + cm > _dist(mx - T[AX], my - T[AY]) + k * d2l) & live
        orr = ~(cm + T[CB] > _dist(T[BX] - mx, T[BY] - my) + k * d2r) & live
        nl = int(np.count_nonzero(ol))
        Tn = np.empty((9, nl + int(np.count_nonzero(orr))))
        for row, left, right in ((UA, T[UA], um), (AX, T[AX], mx), (AY, T[AY], my), (BX, mx, T[BX]),
                                 (BY, my, T[BY]), (CA, T[CA], cm), (CB, cm, T[CB])):
            np.compress(ol, left, out=Tn[row, :nl])
            np.compress(orr, right, out=Tn[row, nl:])
        if linear_d2:
            np.compress(ol, T[DA], out=Tn[DA, :nl])
            np.compress(orr, dm, out=Tn[DA, nl:])
            np.compress(ol, dm, out=Tn[DB, :nl])
            np.compress(orr, T[DB], out=Tn[DB, nl:])
        ai = np.concatenate([ai[ol], ai[orr]])
        T = Tn
    else:
        blocked_a[ai] = True  # undecided after MAX_ROUNDS: refuse, never guess
    blocked[alive[blocked_a]] = True
    return ~blocked


# -- 3-D arcs: the 2-D proof on pieces of the arc, against the zones that meet each piece's altitudes --
def admissible_3d(a3: Airspace3D, x0, y0, theta, chord, coef, zcoef, n_initial: int = 4,
                  max_depth: int = 4) -> np.ndarray:
    """Whether each 3-D arc lies in the 3-D Δ → (n,) bool (certified; see the module docstring).

    ``x0, y0`` (n,) chord origin, m; ``theta`` (n,) rad; ``chord`` (n,) m;
    ``coef`` (n, l+1) horizontal chord-frame polynomial, m; ``zcoef`` (n, ≤4) altitude polynomial on u, m.
    """
    n = len(chord)
    if n == 0:
        return np.zeros(0, bool)
    zmin, zmax = poly_range(zcoef, np.zeros(n), np.ones(n))
    ok = a3.within_limits(zmin, zmax)
    arc = np.repeat(np.nonzero(ok)[0], n_initial)
    a = np.tile(np.arange(n_initial) / n_initial, int(ok.sum()))
    b = a + 1.0 / n_initial
    for depth in range(max_depth + 1):
        if len(arc) == 0:
            break
        zlo, zhi = poly_range(zcoef[arc], a, b)
        meet = a3.zones_meeting(zlo, zhi)
        partial = (meet & ~a3.zones_covering(zlo, zhi)).any(axis=1)
        clear = np.zeros(len(arc), bool)
        keys, inv = np.unique(meet, axis=0, return_inverse=True)
        inv = inv.ravel()
        for k, key in enumerate(keys):
            sel = np.nonzero(inv == k)[0]
            sub, grid = a3.layer(key)
            i = arc[sel]
            w = b[sel] - a[sel]
            L = chord[i]
            c, s = np.cos(theta[i]), np.sin(theta[i])
            xs = x0[i] + L * a[sel] * c
            ys = y0[i] + L * a[sel] * s
            clear[sel] = admissible(sub, grid, xs, ys, theta[i], L * w, shift_scale(coef[i], a[sel], w))
        bad = ~clear
        hard = bad & (~partial | (depth == max_depth))
        ok[arc[hard]] = False
        split = bad & ~hard & ok[arc]
        mid = (a[split] + b[split]) / 2
        arc = np.concatenate([arc[split], arc[split]])
        a, b = np.concatenate([a[split], mid]), np.concatenate([mid, b[split]])
    return ok
