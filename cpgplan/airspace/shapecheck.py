"""Geometry checks that return a problem sentence instead of raising.

The file readers (:mod:`cpgplan.config`, :mod:`cpgplan.airspace.geojson`) call these
*before* building an :class:`~cpgplan.airspace.planar.Airspace`, so that the error
they raise can name the offending field (``airspace.polygon[2].exterior``,
``features[4].geometry``) rather than the zone's position in a list.
"""

from __future__ import annotations

import numpy as np
from shapely.geometry import Polygon
from shapely.validation import explain_validity


def ring_problem(xy) -> str | None:
    """What is wrong with one ring ``xy`` (n, 2) metres (closed or not), or None.

    A usable ring has at least 3 distinct vertices, does not cross or touch
    itself and encloses a positive area.
    """
    c = np.asarray(xy, float).reshape(-1, 2)
    if len(c) >= 2 and np.array_equal(c[0], c[-1]):
        c = c[:-1]
    n_distinct = len(np.unique(c, axis=0)) if len(c) else 0
    if n_distinct < 3:
        return f"needs at least 3 distinct vertices, got {n_distinct}"
    poly = Polygon(c)
    if not poly.is_valid:
        return (f"is not a simple ring ({explain_validity(poly)}); "
                "its edges must not cross or touch, and the vertices must not all lie on a line")
    if not poly.area > 0.0:
        return "encloses no area"
    return None


def polygon_problem(poly: Polygon) -> str | None:
    """What is wrong with a polygon built from individually valid rings, or None."""
    if poly.is_empty or not poly.area > 0.0:
        return "polygon is empty or encloses no area"
    if not poly.is_valid:
        return (f"invalid polygon ({explain_validity(poly)}); "
                "every hole must lie inside the exterior and holes must not overlap")
    return None
