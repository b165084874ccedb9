"""Candidate arcs → admissible CPG arcs with their weights (paper Sec. III.A step 2, III.C, IV).

One batch of Σ-compatible candidates (chord origin, angle, length, end slopes)
goes through the same steps offline (:mod:`cpgplan.graph.build`) and online
(:mod:`cpgplan.query.enlargement`), so the enlargement makes the arcs the graph would:

1. :func:`cpgplan.arcs.cubic.solve_arcs`: closed form, or the Σ1 QP (15); no arc
   where it is infeasible, not converged, or over the curvature limit (III.C 2);
2. certified admissibility (Definition 3) of every solved arc (III.C 3);
3. obstacle sides (16, Fig. 4b), for orders > 3: an arc that was solved but is
   inadmissible gets, for each zone that its chord or the arc itself crosses
   (at most ``side_zones`` of them), a side constraint; every side combination
   (2^k problems) is solved and checked, and the shortest admissible one kept —
   except combinations whose length lower bound (:func:`length_lower_bound`)
   is already beaten by an admissible arc of another combination: they could
   not be shorter, so they are not posed;
4. the weight of an arc is the true length of its polynomial (m).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import product

import numpy as np

from cpgplan.arcs.admissibility import admissible, surely_inadmissible
from cpgplan.airspace.planar import Airspace
from cpgplan.arcs.cubic import ArcBatch, ArcSettings, ArcStatus, obstacle_nodes, solve_arcs
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.arcs.bounds import arc_length_lower_bound
from cpgplan.arcs.polynomials import arc_length
from cpgplan.arcs.sides import SideZones, side_bounds

_STATUS_NAMES = [s.name.lower() for s in ArcStatus]
SIDE_ROUNDS = 2  # round 2 adds the zones that round-1 side solutions ran into


@dataclass
class ArcStats:
    """Counts (and OSQP effort) of one or more batches; ``merge`` adds another."""

    candidates: int = 0
    status: dict = field(default_factory=lambda: dict.fromkeys(_STATUS_NAMES, 0))  # first pass
    admissible: int = 0  # final arcs (first pass or sides)
    inadmissible: int = 0  # solved, and no admissible arc, sides included
    side_arcs: int = 0  # arcs given side constraints
    side_too_many: int = 0  # inadmissible arcs crossing more than side_zones zones (no sides tried)
    side_problems: int = 0  # side QPs posed (arcs × side combinations)
    side_status: dict = field(default_factory=lambda: dict.fromkeys(_STATUS_NAMES, 0))
    side_rescued: int = 0  # arcs made admissible by their side constraints
    osqp_iters: list = field(default_factory=list)  # arrays of iterations per OSQP solve (first pass)
    osqp_secs: list = field(default_factory=list)  # arrays of wall time per OSQP solve, s (first pass)
    side_osqp_iters: list = field(default_factory=list)  # the same for the side problems
    side_osqp_secs: list = field(default_factory=list)

    def _record(self, batch: ArcBatch, side: bool = False) -> None:
        counts = self.side_status if side else self.status
        for k, v in batch.counts().items():
            counts[k] += v
        ran = batch.iters > 0
        (self.side_osqp_iters if side else self.osqp_iters).append(batch.iters[ran])
        (self.side_osqp_secs if side else self.osqp_secs).append(batch.solve_s[ran])

    def merge(self, other: "ArcStats") -> "ArcStats":
        for k in ("candidates", "admissible", "inadmissible", "side_arcs", "side_too_many", "side_problems",
                  "side_rescued"):
            setattr(self, k, getattr(self, k) + getattr(other, k))
        for k in _STATUS_NAMES:
            self.status[k] += other.status[k]
            self.side_status[k] += other.side_status[k]
        for k in ("osqp_iters", "osqp_secs", "side_osqp_iters", "side_osqp_secs"):
            getattr(self, k).extend(getattr(other, k))
        return self

    @property
    def unsolved(self) -> int:
        s = self.status
        return self.candidates - s["closed_form"] - s["solved"]

    @property
    def infeasible(self) -> int:
        return self.status["infeasible_screen"] + self.status["infeasible"]

    def iters(self, which: str = "all") -> np.ndarray:
        """OSQP iterations per solve: ``which`` = "all", "first" (pass 1) or "side"."""
        return _cat(self._pick(self.osqp_iters, self.side_osqp_iters, which), np.int32)

    def secs(self, which: str = "all") -> np.ndarray:
        """Wall time (s) of update + solve per OSQP solve; ``which`` as for :meth:`iters`."""
        return _cat(self._pick(self.osqp_secs, self.side_osqp_secs, which), np.float64)

    @staticmethod
    def _pick(first, side, which):
        return {"all": first + side, "first": first, "side": side}[which]


def _cat(parts, dtype):
    return np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros(0, dtype)


@dataclass(frozen=True, eq=False)
class Connected:
    """The admissible arcs of a batch: ``ok`` (n,) selects rows of the batch."""

    ok: np.ndarray  # (n,) bool
    coef: np.ndarray  # (k, l+1) chord-frame power coefficients of the ok rows, m
    length: np.ndarray  # (k,) true arc length, m
    stats: ArcStats


def connect(airspace: Airspace, grid: ClearanceGrid, zones: SideZones, settings: ArcSettings,
            x0, y0, theta, chord, m0, m1, race: tuple | None = None) -> Connected:
    """Admissible arcs for candidates (all (n,): chord origin ENU m, chord angle rad, chord m, slopes).

    ``race`` = (bound (n,), extra (n,), best): only the best total (length + extra) matters, ``best``
    being one already found elsewhere: candidates whose lower bound ``bound`` of the total is no less
    than the best so far (first-pass arcs included) get no obstacle sides (they could not win)."""
    n = len(chord)
    st = ArcStats(candidates=n)
    batch = solve_arcs(settings, chord, m0, m1)
    st._record(batch)
    coef = batch.coef
    good = np.zeros(n, bool)
    idx = np.nonzero(batch.ok)[0]
    good[idx] = admissible(airspace, grid, x0[idx], y0[idx], theta[idx], chord[idx], coef[idx])

    if settings.has_freedom and settings.side_zones > 0 and zones.n_zones > 0:
        cand = np.nonzero(batch.ok & ~good)[0]
        if race is not None and len(cand):
            bound, extra, best = race
            g = np.nonzero(good)[0]
            if len(g):
                best = min(best, float((arc_length(chord[g], coef[g]) + extra[g]).min()))
            cand = cand[bound[cand] < best]
        if len(cand):
            rescued, new_coef = _sides(airspace, grid, zones, settings, st, cand, x0, y0, theta, chord, m0, m1,
                                       coef[cand])
            coef = coef.copy()
            coef[cand[rescued]] = new_coef[rescued]
            good[cand[rescued]] = True
            st.side_rescued = int(rescued.sum())

    st.admissible = int(good.sum())
    st.inadmissible = int(batch.ok.sum()) - int((good & batch.ok).sum())
    return Connected(good, coef[good], arc_length(chord[good], coef[good]), st)


LAZY_BATCHES = (16, 64, 256)  # candidates checked per lazy round, cheapest first
LAZY_QP_BATCHES = (12, 48, 192)  # QP candidates solved per lazy round, lowest bound first


def connect_best(airspace: Airspace, grid: ClearanceGrid, zones: SideZones, settings: ArcSettings,
                 x0, y0, theta, chord, m0, m1, extra: np.ndarray,
                 disks: np.ndarray | None = None) -> tuple[int, np.ndarray, float] | None:
    """The candidate minimizing arc length + ``extra`` (m, e.g. the distance on to a goal) among
    the admissible ones → (index, coef (l+1,), length m), or None if none is admissible.

    Same arcs as :func:`connect`, found lazily. Closed-form arcs: lengths are exact before
    admissibility, so the first admissible candidate in order of total cost is the best one,
    and only the cheapest few are checked. QP arcs (orders > 3): candidates go through the whole
    pipeline (QP, Σ1, admissibility, sides) in rounds, in order of a lower bound of their total
    (:func:`cpgplan.arcs.bounds.arc_length_lower_bound` + ``extra``), until the best admissible total
    is no more than the next candidate's bound: the others could not beat it, so their QPs are
    never posed. ``disks``: :func:`cpgplan.arcs.bounds.zone_disks` of the airspace (sharpens the bound).
    """
    if settings.order > 3:
        return _connect_best_qp(airspace, grid, zones, settings, x0, y0, theta, chord, m0, m1, extra, disks)
    batch = solve_arcs(settings, chord, m0, m1)
    idx = np.nonzero(batch.ok & np.isfinite(extra))[0]
    # the arcs the proof refuses at its first look, passed over at once (the proof would refuse them
    # in the same order): a round of the lazy check is then seldom spent on candidates through a zone
    idx = idx[~surely_inadmissible(grid, x0[idx], y0[idx], theta[idx], chord[idx], batch.coef[idx])]
    length = arc_length(chord[idx], batch.coef[idx])
    order = np.argsort(length + extra[idx], kind="stable")
    idx, length = idx[order], length[order]
    start = 0
    for size in (*LAZY_BATCHES, len(idx)):
        sl = slice(start, start + size)
        if sl.start >= len(idx):
            break
        j = idx[sl]
        good = admissible(airspace, grid, x0[j], y0[j], theta[j], chord[j], batch.coef[j])
        if good.any():
            k = int(np.argmax(good))  # sorted: the first admissible is the cheapest
            return int(j[k]), batch.coef[j[k]], float(length[sl][k])
        start += size
    return None


def _connect_best_qp(airspace, grid, zones, settings, x0, y0, theta, chord, m0, m1, extra, disks):
    ends = (x0, y0, x0 + chord * np.cos(theta), y0 + chord * np.sin(theta))
    bound = arc_length_lower_bound(chord, m0, m1, settings.min_radius_m, ends, disks) + extra
    idx = np.nonzero(np.isfinite(bound))[0]
    idx = idx[np.argsort(bound[idx], kind="stable")]
    best, best_total, start = None, np.inf, 0
    sizes = list(LAZY_QP_BATCHES)
    while start < len(idx):
        size = sizes.pop(0) if sizes else len(idx)
        j = idx[start:start + size]
        j = j[bound[j] < best_total]  # (sorted: once one cannot win, none after it can)
        if len(j) == 0:
            break
        c = connect(airspace, grid, zones, settings, x0[j], y0[j], theta[j], chord[j], m0[j], m1[j],
                    race=(bound[j], extra[j], best_total))
        ok = np.nonzero(c.ok)[0]
        if len(ok):
            total = c.length + extra[j[ok]]
            k = int(np.argmin(total))
            if total[k] < best_total:
                best_total, best = total[k], (int(j[ok[k]]), c.coef[k], float(c.length[k]))
        start += size
    return best


def length_lower_bound(chord: np.ndarray, y_lo: np.ndarray, y_hi: np.ndarray) -> np.ndarray:
    """A lower bound (n,) m on the length of any arc with y_lo ≤ y'(u_j) ≤ y_hi at the side nodes.

    An arc from (0, 0) to (L, 0) through a point of the vertical line x' = x_j
    at height |y| ≥ h_j (the bound that excludes y' = 0) is at least
    hypot(x_j, h_j) + hypot(L − x_j, h_j) long; the best node gives the bound.
    """
    u = obstacle_nodes(y_lo.shape[1])
    h = np.maximum(np.maximum(y_lo, 0.0), np.maximum(-y_hi, 0.0))  # (n, N_o), 0 where y' = 0 is allowed
    x = chord[:, None] * u[None, :]
    return np.maximum(np.hypot(x, h) + np.hypot(chord[:, None] - x, h), chord[:, None]).max(axis=1)


def _sides(airspace, grid, zones, settings, st, cand, x0, y0, theta, chord, m0, m1, coef_cand):
    """Side-constrained retries for the inadmissible arcs ``cand`` → (rescued (c,) bool, coef (c, l+1)).

    Round 1 gives sides to the zones that the chord or the arc crosses; round 2
    adds, for arcs still without an admissible arc, the zones that their side
    solutions ran into (as long as there are at most ``side_zones``).
    """
    X0, Y0, TH, L = x0[cand], y0[cand], theta[cand], chord[cand]
    nc = len(cand)
    sets = zones.crossed(X0, Y0, TH, L, coef_cand)  # (c, n_zones)
    st.side_too_many += int((sets.sum(axis=1) > settings.side_zones).sum())
    prev = np.zeros_like(sets)
    best_len = np.full(nc, np.inf)
    best_coef = np.zeros_like(coef_cand)
    attempted = np.zeros(nc, bool)
    n_nodes = settings.obstacle_samples
    for rnd in range(SIDE_ROUNDS):
        k = sets.sum(axis=1)
        todo = ~np.isfinite(best_len) & (k <= settings.side_zones) & (sets != prev).any(axis=1)
        if rnd == 0 and zones.has_domain_bounds:
            todo |= k == 0  # out of Δ through the (convex) domain edge only
        prev = sets.copy()
        grow = np.zeros_like(sets)
        for kk in np.unique(k[todo]):
            arcs = np.nonzero(todo & (k == kk))[0]
            zone = np.nonzero(sets[arcs])[1].reshape(len(arcs), kk)  # zone ids per arc, ascending
            patterns = np.array(list(product([True, False], repeat=int(kk))), bool).reshape(2 ** int(kk), int(kk))
            if kk:
                rep = np.repeat(arcs, kk)
                flat = zone.ravel()
                lo, hi = zones.envelopes(flat, X0[rep], Y0[rep], TH[rep], L[rep], n_nodes)
                up_ok, dn_ok = zones.end_sides(flat, X0[rep], Y0[rep], TH[rep], L[rep])
                lo, hi = lo.reshape(len(arcs), kk, n_nodes), hi.reshape(len(arcs), kk, n_nodes)
                up_ok, dn_ok = up_ok.reshape(len(arcs), kk), dn_ok.reshape(len(arcs), kk)
                allowed = np.where(patterns[None], up_ok[:, None], dn_ok[:, None]).all(axis=2)  # (n_a, P)
            else:
                lo = hi = np.zeros((len(arcs), 0, n_nodes))
                allowed = np.ones((len(arcs), 1), bool)
            ra, rp = np.nonzero(allowed)  # problems: (arc, side pattern)
            if len(ra) == 0:
                continue
            y_lo, y_hi = side_bounds(lo[ra], hi[ra], patterns[rp])
            a = arcs[ra]  # index into cand
            attempted[a] = True
            d_lo, d_hi = zones.domain_bounds(X0[arcs], Y0[arcs], TH[arcs], L[arcs], n_nodes)  # once per arc
            y_lo, y_hi = np.maximum(y_lo, d_lo[ra]), np.minimum(y_hi, d_hi[ra])
            lb = length_lower_bound(L[a], y_lo, y_hi)
            # Stage 1: per arc, the side combination with the smallest length bound; stage 2:
            # the others, unless an admissible arc no longer than their bound was already found.
            first = np.zeros(len(a), bool)
            o = np.lexsort((lb, a))
            first[o[np.r_[True, a[o][1:] != a[o][:-1]]]] = True
            for stage in (first, ~first):
                p = np.nonzero(stage & (lb < best_len[a]))[0]
                if len(p) == 0:
                    continue
                pa, ca = a[p], cand[a[p]]
                sb = solve_arcs(settings, chord[ca], m0[ca], m1[ca], y_lo[p], y_hi[p])
                st.side_problems += len(p)
                st._record(sb, side=True)
                ok = np.nonzero(sb.ok)[0]
                adm = admissible(airspace, grid, x0[ca[ok]], y0[ca[ok]], theta[ca[ok]], chord[ca[ok]], sb.coef[ok])
                bad = ok[~adm]
                if len(bad) and rnd + 1 < SIDE_ROUNDS:
                    hit = zones.crossed(X0[pa[bad]], Y0[pa[bad]], TH[pa[bad]], L[pa[bad]], sb.coef[bad])
                    np.logical_or.at(grow, pa[bad], hit)
                ok = ok[adm]
                length = arc_length(chord[ca[ok]], sb.coef[ok])
                # keep, per arc, the shortest admissible side combination (first one on ties)
                order = np.lexsort((ok, length, pa[ok]))
                ok, length = ok[order], length[order]
                one = np.r_[True, pa[ok][1:] != pa[ok][:-1]] if len(ok) else np.zeros(0, bool)
                ok, length = ok[one], length[one]
                win = length < best_len[pa[ok]]
                best_len[pa[ok][win]] = length[win]
                best_coef[pa[ok][win]] = sb.coef[ok[win]]
        sets = sets | grow
    st.side_arcs += int(attempted.sum())
    return np.isfinite(best_len), best_coef
