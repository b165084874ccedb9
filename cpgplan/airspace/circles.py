"""Circles as polygons, on the safe side of the rule they stand for (ENU m).

A shape that must be *avoided* (a no-fly circle) becomes the circumscribed regular polygon: the
circle lies inside it, so a point outside the polygon is outside the circle. A shape that must be
*stayed in* (an inclusion fence) becomes the inscribed one: the polygon lies inside the circle.
Either way the polygon's edges are at most ``tolerance_m`` from the circle, with at least
:data:`CIRCLE_MIN_VERTICES` vertices. Where a circle can stay a circle (the planner's
:class:`~cpgplan.airspace.planar.CircleZone`), it does: these are for the places that need a polygon
(pop-up restrictions, fence domains, drawings).
"""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import Polygon

CIRCLE_TOLERANCE_M = 0.5  #: default gap between a circle and its polygon, m
CIRCLE_MIN_VERTICES = 16


def polygon_vertices(radius_m: float, tolerance_m: float) -> int:
    """Vertices N of a regular polygon whose edges' mid-points are at most ``tolerance_m`` (m) from a
    circle of ``radius_m`` when its vertices are on it: r·(1 − cos(π/N)) ≤ tolerance, N ≥ 16."""
    c = 1.0 - tolerance_m / radius_m
    return CIRCLE_MIN_VERTICES if c <= -1.0 else max(CIRCLE_MIN_VERTICES, math.ceil(math.pi / math.acos(c)))


def inscribed_polygon(east_m: float, north_m: float, radius_m: float,
                      tolerance_m: float = CIRCLE_TOLERANCE_M) -> Polygon:
    """The regular polygon inscribed in a circle: vertices on it, edges at most ``tolerance_m`` inside."""
    n = polygon_vertices(radius_m, tolerance_m)
    return _regular(east_m, north_m, radius_m, n)


def circumscribed_polygon(east_m: float, north_m: float, radius_m: float,
                          tolerance_m: float = CIRCLE_TOLERANCE_M) -> Polygon:
    """The regular polygon circumscribed about a circle: its edges touch the circle, its vertices are at
    most ``tolerance_m`` outside it (r/cos(π/N) − r ≤ tolerance), so the whole circle is inside."""
    # the vertex overshoot r(1/cos − 1) ≥ the inscribed gap r(1 − cos): size N on the overshoot
    n = CIRCLE_MIN_VERTICES
    while radius_m * (1.0 / math.cos(math.pi / n) - 1.0) > tolerance_m:
        n = max(n + 1, int(n * 1.2))
    # a float rounding of the vertices may put an edge a hair inside the circle: push them out by 1 µm
    return _regular(east_m, north_m, radius_m / math.cos(math.pi / n) + 1e-6, n)


def _regular(east_m: float, north_m: float, vertex_radius_m: float, n: int) -> Polygon:
    a = np.arange(n) * (2.0 * math.pi / n)
    return Polygon(np.column_stack([east_m + vertex_radius_m * np.cos(a), north_m + vertex_radius_m * np.sin(a)]))
