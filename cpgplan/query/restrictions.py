"""Pop-up no-fly zones on a stored graph, without a rebuild.

A temporary restriction (a polygon in local ENU metres) closes the graph's arcs
it may touch, with the airspace's margin, in two steps:

1. **close** (:func:`arcs_near`): the candidates are the arcs of the nodes within
   reach of the zone (a k-d tree on the node positions, then each node's CSR row),
   the hits those whose stored certified box (:meth:`CoreGraph.boxes`) meets the
   zone's box grown by the margin. Every hit is closed at once: conservative (no
   arc that may enter the zone stays open) and fast, so the first replan can
   follow within milliseconds;
2. **reopen** (:func:`proven_clear`): the certified admissibility test of the
   build (:func:`cpgplan.arcs.admissibility.admissible`) on an airspace made of the
   zone alone, over a domain that holds every candidate arc, proves which hits
   keep the margin after all; they are opened again. This can run in a thread.

Arcs are counted closed per restriction (``Planner._closed``: how many active
restrictions close each arc), so overlapping zones and their expiry compose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon, box

from cpgplan.arcs.admissibility import admissible
from cpgplan.airspace.planar import Airspace, PolygonZone
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.errors import CpgError

PROOF_GRID_NODES = 4_096  # clearance grid of a zone's proof airspace: coarse (fast to make), the proof refines


@dataclass
class Restriction:
    """One active pop-up zone: its polygon (ENU m), the arcs it keeps closed (ids: shrinks as
    :meth:`Planner.reopen` proves some clear), and the airspace (the zone alone, over a domain that
    holds those arcs) that proves arcs clear of it."""

    name: str
    polygon: Polygon
    closed: np.ndarray  # (k,) int64 ids of the arcs this zone closes
    proof: Airspace
    grid: ClearanceGrid

    def clearance(self, xy: np.ndarray) -> np.ndarray:
        """Signed clearance (n,) m of ENU points (n, 2) from this zone and the margin (> 0: free)."""
        xy = np.atleast_2d(np.asarray(xy, float))
        pts = shapely.points(xy)
        inside = shapely.contains_xy(self.polygon, xy[:, 0], xy[:, 1])
        # outside: the distance to the polygon; inside: minus the depth, the distance to its boundary
        # (the distance to the polygon itself is 0 there, which would read every depth as the margin's)
        d = np.where(inside, -shapely.distance(self.polygon.boundary, pts), shapely.distance(self.polygon, pts))
        return d - self.proof.margin_m


def check_polygon(polygon, name: str) -> Polygon:
    """A valid, non-empty polygon or a CpgError that says what is wrong."""
    if not isinstance(polygon, Polygon) or polygon.is_empty or not polygon.is_valid or polygon.area <= 0:
        raise CpgError(f"pop-up zone {name!r}: not a valid polygon with an area (check its ring's order and "
                       "self-intersections)")
    return polygon


def arcs_near(graph, tree, pos_start: np.ndarray, polygon: Polygon, margin_m: float, reach_m: float) -> np.ndarray:
    """Ids (int64, sorted) of the arcs whose certified box meets ``polygon``'s box grown by ``margin_m``.

    ``tree``: a cKDTree on the graph's positions (``pos_start`` as in :func:`cpgplan.query.enlargement.nodes_within`);
    ``reach_m``: how far from its source node an arc's box can reach (Σ's longest chord plus bulge)."""
    from cpgplan.query.enlargement import nodes_within

    x0, y0, x1, y1 = polygon.bounds
    x0, y0, x1, y1 = x0 - margin_m, y0 - margin_m, x1 + margin_m, y1 + margin_m
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    near = np.sort(nodes_within(tree, pos_start, centre, reach_m + 0.5 * np.hypot(x1 - x0, y1 - y0)))
    return graph.arcs_meeting(near, x0, y0, x1, y1)


def proof_airspace(template: Airspace, polygon: Polygon, name: str, reach_m: float) -> Airspace:
    """The zone alone, with ``template``'s origin and margin, over a domain reaching ``reach_m`` (m)
    beyond the zone's box plus room for the margin: every arc whose box meets the zone grown by the
    margin lies inside it (its box is within reach of a source node that is itself within reach), so
    only the zone can make such an arc inadmissible."""
    pad = reach_m + template.margin_m + 10.0
    x0, y0, x1, y1 = polygon.bounds
    return Airspace(template.origin, box(x0 - pad, y0 - pad, x1 + pad, y1 + pad), (PolygonZone(polygon, name),), (),
                    template.margin_m)


def proven_clear(graph, r: Restriction, ids: np.ndarray) -> np.ndarray:
    """(k,) bool: which arcs ``ids`` are proven (certified test) to keep the margin from ``r``'s zone."""
    if len(ids) == 0:
        return np.zeros(0, bool)
    return admissible(r.proof, r.grid, *graph.arc_columns(ids))


def proven_clear_columns(r: Restriction, x0, y0, theta, chord, coef) -> np.ndarray:
    """:func:`proven_clear` for arcs given as columns (the enlargement's start and goal arcs), after a
    cheap box test: arcs whose box misses the grown zone box pass without the test."""
    from cpgplan.arcs.polynomials import arc_boxes

    n = len(chord)
    if n == 0:
        return np.zeros(0, bool)
    lo, hi = arc_boxes(x0, y0, theta, chord, coef)
    m = r.proof.margin_m
    bx0, by0, bx1, by1 = r.polygon.bounds
    hit = (lo[:, 0] <= bx1 + m) & (hi[:, 0] >= bx0 - m) & (lo[:, 1] <= by1 + m) & (hi[:, 1] >= by0 - m)
    ok = np.ones(n, bool)
    if hit.any():
        inside = ((lo[hit] >= np.array(r.proof.domain.bounds[:2]) + m).all(1)
                  & (hi[hit] <= np.array(r.proof.domain.bounds[2:]) - m).all(1))
        res = np.zeros(hit.sum(), bool)  # an arc reaching past the proof's domain is not proven: closed
        if inside.any():
            h = np.nonzero(hit)[0][inside]
            res[inside] = admissible(r.proof, r.grid, x0[h], y0[h], theta[h], chord[h], coef[h])
        ok[hit] = res
    return ok
