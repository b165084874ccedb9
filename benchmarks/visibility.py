"""Visibility-graph lower bound L_vis: the shortest collision-free polyline, ignoring smoothness.

Zones are inflated by the margin and approximated by *inscribed* polygons
(vertices on the true boundary, edges inside it), so the polyline is never
longer than the true shortest path: L_vis is a lower bound of any admissible
path's length.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import Point

from cpgplan.airspace.planar import Airspace


def obstacles(airspace: Airspace, poly_quad_segs: int = 4, circle_quad_segs: int = 64):
    """Inflated zones as inscribed polygons (list of shapely Polygons)."""
    m = airspace.margin_m
    polys = [z.polygon.buffer(m, quad_segs=poly_quad_segs) if m > 0 else z.polygon for z in airspace.polygons]
    polys += [Point(c.east_m, c.north_m).buffer(c.radius_m + m, quad_segs=circle_quad_segs)
              for c in airspace.circles]
    out = []
    for p in polys:
        out += list(getattr(p, "geoms", [p]))
    return out


def lower_bound(airspace: Airspace, start_xy, goal_xy) -> float:
    """Length (m) of the shortest polyline from ``start_xy`` to ``goal_xy`` avoiding the zones."""
    obs = obstacles(airspace)
    union = shapely.union_all(obs) if obs else None
    verts = [np.asarray(start_xy, float)[None], np.asarray(goal_xy, float)[None]]
    for p in obs:
        for ring in [p.exterior, *p.interiors]:
            verts.append(np.asarray(ring.coords)[:-1, :2])
    for ring in [airspace.domain.exterior, *airspace.domain.interiors]:
        verts.append(np.asarray(ring.coords)[:-1, :2])
    V = np.concatenate(verts)
    i, j = np.triu_indices(len(V), 1)
    lines = shapely.linestrings(np.stack([V[i], V[j]], axis=1))
    ok = shapely.covers(airspace.domain.buffer(1e-6), lines)
    if union is not None:
        inner = union.buffer(-1e-6)
        ok &= ~shapely.intersects(inner, lines)
    w = np.hypot(*(V[i] - V[j]).T)
    n = len(V)
    g = coo_matrix((w[ok], (i[ok], j[ok])), shape=(n, n)).tocsr()
    d = dijkstra(g, directed=False, indices=0)
    return float(d[1])
