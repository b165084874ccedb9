"""Obstacle-side constraints (paper eq. 16, Fig. 4b): no-fly zones → bounds on y' in the chord frame.

This is the one place where the airspace meets the arc solver, and it hands
the solver plain arrays only. For an arc from s0 (ENU m) along the chord angle
θ with chord L, and a zone Z inflated by the airspace margin plus ``pad_m``,
the envelopes over the window W_j around each side node u_j
(:func:`cpgplan.arcs.qp_matrices.obstacle_nodes`, dense near the ends; W_j reaches
half-way to each neighbouring node) are

    upper_j = max{ y' : (x', y') ∈ Z, x'/L ∈ W_j },   lower_j = min{ ... },

NaN where the window misses Z. Passing Z *above* is y'(u_j) ≥ upper_j at
every node whose window meets Z; *below* is y'(u_j) ≤ lower_j.

* Envelopes over windows, not points, keep the arc off the zone between nodes.
* Envelopes of all of Z ∩ strip handle **non-convex** zones and holes: the arc
  passes the whole zone on one side and never enters a notch.
* **Zones reaching past a chord end**: windows are clipped to [0, 1] (only the
  part over the arc matters), and the side is then forced: an arc is a graph
  y'(x') pinned at y' = 0, so if the vertical line x' = 0 (or x' = L) meets
  the margin-inflated zone, the arc can only pass on the side where its node
  is (:meth:`SideZones.end_sides`); the other side is never posed.
* A **convex domain** adds its own bounds (the cross-section of the domain
  over each window), so a detour round a zone is not pushed out of Δ; holes of
  the domain are zones. Non-convex domain outlines get no bounds (their
  cross-section is not one interval) and rely on the admissibility check.

Circles are exact; a polygon's envelope over a strip is attained at a vertex
inside the strip or where an edge crosses a strip edge, which is what
:func:`_polygon_envelopes` evaluates for all arcs and nodes at once. The exact
admissibility check still decides every solved arc: these bounds only steer
the QP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from cpgplan.airspace.planar import Airspace
from cpgplan.arcs.polynomials import polyval
from cpgplan.arcs.qp_matrices import obstacle_nodes

QUAD_SEGS = 8  # buffered polygon corners; the sagitta (< 2% of the margin) is within the pad
CROSS_POINTS = 33  # polyline samples of an arc for the crossing test
CHUNK_ELEMS = 4_000_000  # arcs × nodes × edges per vectorized polygon step


def _edges(poly: Polygon) -> np.ndarray:
    """(E, 4) edges x_a, y_a, x_b, y_b of every ring of a polygon, ENU m."""
    out = []
    for ring in [poly.exterior, *poly.interiors]:
        c = np.asarray(ring.coords)[:, :2]
        out.append(np.column_stack([c[:-1], c[1:]]))
    return np.concatenate(out)


@dataclass(frozen=True, eq=False)
class SideZones:
    """The zones of an airspace as arrays (ENU m): inflated by margin + pad, and by margin only."""

    circles: np.ndarray  # (nc, 4) east, north, radius + margin + pad, radius + margin
    polygons: tuple  # shapely Polygons inflated by margin + pad (crossing tests)
    rings: tuple  # per polygon: (E, 4) edges of the margin + pad polygon (envelopes)
    core_rings: tuple  # per polygon: (E, 4) edges of the margin-only polygon (end tests)
    domain_edges: np.ndarray | None  # (E, 4) exterior edges of a convex domain, else None
    pad_m: float

    @classmethod
    def from_airspace(cls, airspace: Airspace, pad_m: float) -> "SideZones":
        m = airspace.margin_m
        circ = np.array([[c.east_m, c.north_m, c.radius_m + m + pad_m, c.radius_m + m] for c in airspace.circles],
                        float).reshape(-1, 4)
        polys, rings, core = [], [], []
        # zones and the holes of the domain are inflated by the margin (as in Airspace.clearance)
        shapes = [(z.polygon, m) for z in airspace.polygons]
        shapes += [(Polygon(h), m) for h in airspace.domain.interiors]
        for shp, infl in shapes:
            g = shp.buffer(infl + pad_m, quad_segs=QUAD_SEGS) if infl + pad_m > 0 else shp
            g0 = shp.buffer(infl, quad_segs=QUAD_SEGS) if infl > 0 else shp
            for p in getattr(g, "geoms", [g]):
                shapely.prepare(p)
                polys.append(p)
                rings.append(_edges(p))
                core.append(_edges(g0) if not hasattr(g0, "geoms") else np.concatenate([_edges(q) for q in g0.geoms]))
        outline = Polygon(airspace.domain.exterior)
        convex = outline.convex_hull.area <= outline.area * (1 + 1e-9)
        dom = _edges(outline) if convex else None
        return cls(circ, tuple(polys), tuple(rings), tuple(core), dom, float(pad_m))

    @property
    def n_zones(self) -> int:
        return len(self.circles) + len(self.polygons)

    @property
    def has_domain_bounds(self) -> bool:
        return self.domain_edges is not None

    # -- which zones an arc must be given a side of ---------------------------------
    def crossed(self, x0, y0, theta, chord, coef) -> np.ndarray:
        """(n, n_zones) bool: the chord or the arc (polyline of CROSS_POINTS) meets the padded zone.

        ``x0, y0, theta, chord`` (n,) ENU m / rad / m; ``coef`` (n, l+1) chord-frame, m.
        Zone indices: circles first, then polygons.
        """
        n = len(chord)
        u = np.linspace(0.0, 1.0, CROSS_POINTS)
        yl = polyval(coef, u)  # (n, k)
        xl = chord[:, None] * u
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        px, py = x0[:, None] + c * xl - s * yl, y0[:, None] + s * xl + c * yl
        ex, ey = x0 + c[:, 0] * chord, y0 + s[:, 0] * chord
        out = np.zeros((n, self.n_zones), bool)
        for k, (cx, cy, r, _) in enumerate(self.circles):
            d_arc = _seg_dist(px[:, :-1], py[:, :-1], px[:, 1:], py[:, 1:], cx, cy).min(axis=1)
            out[:, k] = np.minimum(d_arc, _seg_dist(x0, y0, ex, ey, cx, cy)) < r
        if self.polygons and n:
            lines = shapely.linestrings(np.stack([px, py], axis=-1))
            chords = shapely.linestrings(np.stack([np.column_stack([x0, ex]), np.column_stack([y0, ey])], axis=-1))
            for k, p in enumerate(self.polygons):
                out[:, len(self.circles) + k] = shapely.intersects(lines, p) | shapely.intersects(chords, p)
        return out

    # -- which side is possible at the chord ends -----------------------------------------
    def end_sides(self, zone: np.ndarray, x0, y0, theta, chord) -> tuple[np.ndarray, np.ndarray]:
        """(above_ok, below_ok) (n,) bool for zone ``zone`` (n,) of each row (circles first).

        Where the vertical line x' = 0 or x' = L meets the margin-inflated zone,
        only the side on which the arc's node lies (y' = 0) is possible.
        """
        n = len(chord)
        above = np.ones(n, bool)
        below = np.ones(n, bool)
        c, s = np.cos(theta), np.sin(theta)
        nc = len(self.circles)
        for k in np.unique(zone):
            rows = np.nonzero(zone == k)[0]
            for X in (np.zeros(len(rows)), chord[rows]):
                if k < nc:
                    cx, cy, _, r = self.circles[k]
                    xc, yc = _local(cx, cy, x0[rows], y0[rows], c[rows], s[rows])
                    w2 = r * r - (X - xc) ** 2
                    w = np.sqrt(np.maximum(w2, 0.0))
                    meet = w2 > 0
                    hi, lo = yc + w, yc - w
                else:
                    lo, hi = _line_section(self.core_rings[k - nc], x0[rows], y0[rows], c[rows], s[rows], X)
                    meet = np.isfinite(hi)
                above[rows] &= ~meet | (hi < 0)
                below[rows] &= ~meet | (lo > 0)
        return above, below

    # -- envelopes --------------------------------------------------------------------------
    def envelopes(self, zone: np.ndarray, x0, y0, theta, chord, n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper envelopes (n, N_o), m (chord-frame y'), NaN where a window misses the zone.

        ``zone`` (n,) int: the zone index of each row; the rest as in :meth:`crossed`.
        """
        n = len(chord)
        lo = np.full((n, n_nodes), np.nan)
        hi = np.full((n, n_nodes), np.nan)
        a, b = windows(n_nodes)
        A, B = chord[:, None] * a, chord[:, None] * b  # (n, N_o) window ends in x', m
        c, s = np.cos(theta), np.sin(theta)
        nc = len(self.circles)
        for k in np.unique(zone):
            rows = np.nonzero(zone == k)[0]
            if k < nc:
                cx, cy, r, _ = self.circles[k]
                xc, yc = _local(cx, cy, x0[rows], y0[rows], c[rows], s[rows])
                xc, yc = xc[:, None], yc[:, None]
                xn = np.clip(xc, A[rows], B[rows])
                w2 = r * r - (xn - xc) ** 2
                w = np.sqrt(np.maximum(w2, 0.0))
                meet = w2 >= 0
                lo[rows] = np.where(meet, yc - w, np.nan)
                hi[rows] = np.where(meet, yc + w, np.nan)
            else:
                e = self.rings[k - nc]
                step = max(1, CHUNK_ELEMS // (n_nodes * len(e)))
                for i in range(0, len(rows), step):
                    rr = rows[i:i + step]
                    lo[rr], hi[rr] = _polygon_envelopes(e, x0[rr], y0[rr], c[rr], s[rr], A[rr], B[rr])
        return lo, hi

    def domain_bounds(self, x0, y0, theta, chord, n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (n, N_o), m, keeping y'(u_j) inside a convex domain over each window (minus the pad).

        The cross-section of a convex domain is one interval [d_lo(x'), d_hi(x')]
        with d_lo convex and d_hi concave, so over a window the binding values
        are at its ends. ±inf when the domain outline is not convex.
        """
        n = len(chord)
        if self.domain_edges is None:
            return np.full((n, n_nodes), -np.inf), np.full((n, n_nodes), np.inf)
        a, b = windows(n_nodes)
        c, s = np.cos(theta), np.sin(theta)
        X = chord[:, None] * np.concatenate([a, b])[None, :]  # (n, 2 N_o) window ends in x', m
        dlo, dhi = _line_section(self.domain_edges, x0, y0, c, s, X)
        lo = np.fmax(dlo[:, :n_nodes], dlo[:, n_nodes:]) + self.pad_m
        hi = np.fmin(dhi[:, :n_nodes], dhi[:, n_nodes:]) - self.pad_m
        return np.where(np.isnan(lo), -np.inf, lo), np.where(np.isnan(hi), np.inf, hi)


def windows(n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Window ends (N_o,) in u: from the midpoint to the previous node to the midpoint to the next."""
    u = obstacle_nodes(n_nodes)
    mids = np.concatenate([[0.0], (u[:-1] + u[1:]) / 2, [1.0]])
    return mids[:-1], mids[1:]


def _local(px, py, x0, y0, c, s):
    """Chord-frame coordinates of the point (px, py) for arcs (x0, y0, cos θ, sin θ)."""
    dx, dy = px - x0, py - y0
    return dx * c + dy * s, -dx * s + dy * c


def _seg_dist(ax, ay, bx, by, px, py):
    """Distance from point (px, py) to segments a→b (arrays broadcast), m."""
    dx, dy = bx - ax, by - ay
    L2 = dx * dx + dy * dy
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    return np.hypot(ax + t * dx - px, ay + t * dy - py)


def _to_local(edges, x0, y0, c, s):
    """Edge end points in each arc's chord frame → Xa, Ya, Xb, Yb (n, E)."""
    Xa, Ya = _local(edges[None, :, 0], edges[None, :, 1], x0[:, None], y0[:, None], c[:, None], s[:, None])
    Xb, Yb = _local(edges[None, :, 2], edges[None, :, 3], x0[:, None], y0[:, None], c[:, None], s[:, None])
    return Xa, Ya, Xb, Yb


def _line_section(edges, x0, y0, c, s, X):
    """Lowest and highest crossings of the polygon rings with lines x' = X, NaN if none.

    ``X`` (n,) or (n, k) abscissae in each arc's chord frame, m → (lo, hi) of X's shape.
    """
    Xa, Ya, Xb, Yb = _to_local(edges, x0, y0, c, s)  # (n, E)
    squeeze = np.ndim(X) == 1
    X = np.asarray(X, float).reshape(len(x0), -1)[:, :, None]  # (n, k, 1)
    Xa, Ya, Xb, Yb = (v[:, None, :] for v in (Xa, Ya, Xb, Yb))
    dX = Xb - Xa
    cross = ((Xa - X) * (Xb - X) <= 0) & (dX != 0)
    y = Ya + (X - Xa) / np.where(dX != 0, dX, 1.0) * (Yb - Ya)
    hi = np.where(cross, y, -np.inf).max(axis=2)
    lo = np.where(cross, y, np.inf).min(axis=2)
    miss = ~cross.any(axis=2)
    lo, hi = np.where(miss, np.nan, lo), np.where(miss, np.nan, hi)
    return (lo[:, 0], hi[:, 0]) if squeeze else (lo, hi)


def _polygon_envelopes(edges, x0, y0, c, s, A, B):
    """Envelopes of one polygon (edges (E, 4), ENU m) over windows [A, B] (n, N_o) in x' → (lo, hi)."""
    Xa, Ya, Xb, Yb = (v[:, None, :] for v in _to_local(edges, x0, y0, c, s))  # (n, 1, E)
    A3, B3 = A[:, :, None], B[:, :, None]
    # vertices (every vertex starts an edge) inside the strip
    inside = (Xa >= A3) & (Xa <= B3)
    hi = np.where(inside, Ya, -np.inf).max(axis=2)
    lo = np.where(inside, Ya, np.inf).min(axis=2)
    dX = Xb - Xa
    safe = np.where(dX != 0, dX, 1.0)
    for X in (A3, B3):  # edges crossing a strip edge
        cross = ((Xa - X) * (Xb - X) <= 0) & (dX != 0)
        y = Ya + (X - Xa) / safe * (Yb - Ya)
        hi = np.maximum(hi, np.where(cross, y, -np.inf).max(axis=2))
        lo = np.minimum(lo, np.where(cross, y, np.inf).min(axis=2))
    miss = ~np.isfinite(hi)
    return np.where(miss, np.nan, lo), np.where(miss, np.nan, hi)


def side_bounds(lo_env: np.ndarray, hi_env: np.ndarray, above: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (y_lo, y_hi) (n, N_o), m, for one side choice per (row, zone).

    ``lo_env``, ``hi_env`` (n, k, N_o) envelopes of the k zones of each row;
    ``above`` (n, k) bool: pass zone k above (y' ≥ upper) or below (y' ≤ lower).
    """
    if lo_env.shape[1] == 0:
        shape = (lo_env.shape[0], lo_env.shape[2])
        return np.full(shape, -np.inf), np.full(shape, np.inf)
    up = np.where(above[:, :, None] & ~np.isnan(hi_env), hi_env, -np.inf).max(axis=1)
    dn = np.where(~above[:, :, None] & ~np.isnan(lo_env), lo_env, np.inf).min(axis=1)
    return up, dn
