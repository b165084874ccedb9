"""Independent checks of returned paths against the original shapely shapes.

Nothing here uses cpgplan's polynomial, clearance, grid or admissibility code:
arcs are evaluated with numpy.polynomial, paths are sampled densely and tested
with plain shapely predicates and circle distances.
"""

from __future__ import annotations

import numpy as np
import shapely
from numpy.polynomial import polynomial as P


def poly(coef: np.ndarray, u: np.ndarray, der: int = 0) -> np.ndarray:
    """Chord-frame y(u) (or its ``der``-th u-derivative) of arcs ``coef`` (n, l+1), ascending
    powers of u, at ``u`` (m,) → (n, m)."""
    c = np.asarray(coef, float).T
    return P.polyval(np.asarray(u, float), P.polyder(c, der) if der else c)


def world(x0, y0, theta, chord, coef, u) -> np.ndarray:
    """ENU points (n, m, 2), m, of arcs at ``u``: chord-frame (L·u, y(u)) rotated by θ, moved to (x0, y0)."""
    u = np.asarray(u, float)
    y = poly(coef, u)
    xl = np.asarray(chord, float)[:, None] * u[None, :]
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    return np.stack([x0[:, None] + c * xl - s * y, y0[:, None] + s * xl + c * y], axis=-1)


def dense_path(traj, per_arc: int = 400) -> np.ndarray:
    u = np.linspace(0.0, 1.0, per_arc + 1)
    return world(traj.x0, traj.y0, traj.theta, traj.chord, traj.coef, u).reshape(-1, 2)


def violations(airspace, pts: np.ndarray, tol: float = 1e-6) -> dict:
    """Counts of samples ``pts`` (n, 2) ENU m that are not admissible: outside the domain, inside it
    but within the margin of its boundary (outer ring or a hole's: the project's rule, as in
    cpgplan.airspace.planar's clearance, is that the margin shrinks the domain as it grows the zones,
    since a domain is often a fence the autopilot enforces), or within a zone's margin; ``tol`` m."""
    x, y = pts[:, 0], pts[:, 1]
    inside = shapely.contains_xy(airspace.domain, x, y)
    p = shapely.points(x, y)
    edge = shapely.distance(shapely.boundary(airspace.domain), p) < airspace.margin_m - tol
    out = {"outside_domain": int((~inside).sum()), "domain_margin": int((inside & edge).sum())}
    n = 0
    for z in airspace.polygons:
        n += int((shapely.distance(z.polygon, p) < airspace.margin_m - tol).sum())
        n += int(shapely.contains_xy(z.polygon, x, y).sum())
    for c in airspace.circles:
        n += int((np.hypot(x - c.east_m, y - c.north_m) < c.radius_m + airspace.margin_m - tol).sum())
    out["in_zone"] = n
    return out


def joint_errors(traj) -> tuple[float, float]:
    """Largest position gap (m) and tangent angle jump (rad) between consecutive arcs."""
    ends = world(traj.x0, traj.y0, traj.theta, traj.chord, traj.coef, np.array([0.0, 1.0]))
    gap = np.hypot(*(ends[1:, 0] - ends[:-1, 1]).T) if traj.n_arcs > 1 else np.zeros(1)
    d = poly(traj.coef, np.array([0.0, 1.0]), der=1)
    ang = traj.theta[:, None] + np.arctan2(d, traj.chord[:, None])
    jump = np.abs(np.angle(np.exp(1j * (ang[1:, 0] - ang[:-1, 1])))) if traj.n_arcs > 1 else np.zeros(1)
    return float(gap.max()), float(jump.max())


# -- 3-D airspace straight from the files (issue 12) ------------------------------------


class Zones3D:
    """The zones of a 3-D config read here with tomllib, json, pymap3d and shapely: each zone's
    footprint (ENU m, no margin) and band (m above the origin's altitude; the whole altitude
    range when none), the domain, its altitude limits and the margin. GeoJSON zones files
    are read with their ``floor_m``/``ceiling_m`` or OSM ``height``/``min_height``."""

    def __init__(self, config_path):
        import json
        import tomllib
        from pathlib import Path

        import pymap3d
        from shapely.geometry import Point, Polygon

        path = Path(config_path)
        cfg = tomllib.loads(path.read_text())
        o, a, v = cfg["origin"], cfg["airspace"], cfg["vertical"]
        lat0, lon0, alt0 = float(o["lat_deg"]), float(o["lon_deg"]), float(o.get("alt_m", 0.0))
        self.lo_alt, self.hi_alt = float(v["min_alt_m"]), float(v["max_alt_m"])
        self.margin = float(a.get("margin_m", 0.0))
        self.domain = Polygon(a["domain"])
        shapes, bands = [], []
        for p in a.get("polygon", []):
            shapes.append(Polygon(p["exterior"], p.get("holes", [])))
            bands.append((p.get("floor_m", -np.inf), p.get("ceiling_m", np.inf)))
        for c in a.get("circle", []):
            shapes.append(Point(*c["center"]).buffer(c["radius_m"], 512))
            bands.append((c.get("floor_m", -np.inf), c.get("ceiling_m", np.inf)))
        for name in a.get("zones_files", []):
            for f in json.loads((path.parent / name).read_text())["features"]:
                ring = np.array(f["geometry"]["coordinates"][0], float)
                e, n, _ = pymap3d.geodetic2enu(ring[:, 1], ring[:, 0], np.full(len(ring), alt0), lat0, lon0, alt0)
                shapes.append(Polygon(np.column_stack([e, n])))
                pr = f["properties"]
                if "height" in pr:
                    bands.append((float(pr.get("min_height", 0.0)), float(pr["height"])))
                else:
                    bands.append((pr.get("floor_m", -np.inf), pr.get("ceiling_m", np.inf)))
        self.shapes = shapes
        self.bands = np.array(bands, float).reshape(-1, 2)

    def _near(self, xyz, pad: float) -> np.ndarray:
        """(n,) bool: within ``pad`` m of a zone, horizontally and of its band, vertically."""
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        pts = shapely.points(xyz[:, :2])
        out = np.zeros(len(xyz), bool)
        for shp, (lo, hi) in zip(self.shapes, self.bands):
            flat = shapely.distance(shp, pts) <= pad if pad > 0 else shapely.intersects(shp, pts)
            out |= flat & (xyz[:, 2] >= lo - pad) & (xyz[:, 2] <= hi + pad)
        return out

    def inside(self, xyz) -> np.ndarray:
        """(n,) bool: inside a zone (its footprint at an altitude of its band), or outside the domain."""
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        return self._near(xyz, 0.0) | ~shapely.contains(self.domain, shapely.points(xyz[:, :2]))

    def in_margin(self, xyz, tol: float = 1e-6) -> np.ndarray:
        """(n,) bool: within the margin of a zone (horizontally and of its band), within the margin
        of the domain's edge, or beyond the altitude limits (by more than ``tol`` m)."""
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        pts = shapely.points(xyz[:, :2])
        edge = ~shapely.contains(self.domain, pts) | (shapely.distance(self.domain.exterior, pts) < self.margin - tol)
        limits = (xyz[:, 2] < self.lo_alt - tol) | (xyz[:, 2] > self.hi_alt + tol)
        return self._near(xyz, self.margin - tol) | edge | limits
