"""Small scenarios shared by the tests (importable: conftest modules are not)."""

from __future__ import annotations

from pathlib import Path

from shapely.geometry import Polygon, box

from cpgplan.airspace import Airspace, CircleZone, PolygonZone
from cpgplan.geodesy import GeoOrigin
from cpgplan.nodes import NodeRules
from cpgplan.sigma import Sigma

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"


def small_airspace(margin_m: float = 10.0) -> Airspace:
    """1000 m x 800 m domain, a circle and a non-convex (L-shaped) building with a courtyard."""
    ell = Polygon([(550, 150), (800, 150), (800, 300), (650, 300), (650, 600), (550, 600)])
    return Airspace(
        origin=GeoOrigin(47.3977, 8.5456, 408.0),
        domain=box(0, 0, 1000, 800),
        polygons=(PolygonZone(ell, "L"),),
        circles=(CircleZone(300.0, 450.0, 120.0, "C"),),
        margin_m=margin_m,
    )


SMALL_RULES = NodeRules(directions=16, grid_spacing_m=120.0, contour_offset_m=30.0, contour_spacing_m=120.0,
                        min_separation_m=50.0, compat_distance_m=10.0)
SMALL_SIGMA = Sigma(max_chord_m=400.0, max_turn_deg=70.0, tangent_margin_deg=10.0)
