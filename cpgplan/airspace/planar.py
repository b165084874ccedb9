"""The operational space Δ: a domain polygon minus (inflated) no-fly zones.

Paper Sec. II: Δ ⊆ R² whose boundary ∂Δ is made by no-fly zones and obstacles.
Here Δ = domain \\ ⋃ zones ⊕ margin, where

* the domain is a shapely polygon (holes allowed) in local ENU metres;
* zones are polygons (convex or not, holes allowed) and exact circles
  (centre, radius): a circle is *not* approximated by a polygon;
* the safety margin (m) inflates every zone and shrinks the domain: a point
  is free when its distance to every zone and to the domain's boundary is
  greater than the margin (a domain is often a fence the autopilot enforces:
  touching it would trip the fence's own failsafe).

The central quantity is the signed *clearance* of a point (m): the distance
to the nearest forbidden point when free, ≤ 0 otherwise. It is 1-Lipschitz,
which is what lets :mod:`cpgplan.arcs.admissibility` certify whole arc stretches.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import Polygon, mapping, shape
from shapely.validation import explain_validity

from cpgplan.airspace._segments import SegmentBuckets, rings_segments
from cpgplan.airspace.circles import circumscribed_polygon
from cpgplan.errors import CpgError
from cpgplan.geodesy import GeoOrigin


# Below this many points a clearance call goes straight to shapely (no kernel set-up cost).
_KERNEL_MIN_POINTS = 64
# Reach of the exact edge kernel, in default grid cells (beyond the margin for zones),
# and the number of levels (each 4x the reach of the previous) tried before shapely.
_KERNEL_REACH_CELLS = 8.0
_KERNEL_LEVELS = 3


@dataclass(frozen=True, slots=True)
class CircleZone:
    """An exact circular no-fly zone, centre in local ENU metres."""

    east_m: float
    north_m: float
    radius_m: float
    name: str = ""


@dataclass(frozen=True, slots=True)
class PolygonZone:
    """A polygonal no-fly zone (local ENU metres; holes allowed)."""

    polygon: Polygon
    name: str = ""


def _check_polygon(poly, what: str) -> Polygon:
    if not isinstance(poly, Polygon):
        raise CpgError(f"{what}: expected a Polygon, got {poly.geom_type}")
    if poly.is_empty or poly.area <= 0.0:
        raise CpgError(f"{what}: polygon is empty or has zero area")
    if not poly.is_valid:
        raise CpgError(f"{what}: invalid polygon ({explain_validity(poly)}); fix the ring order or self-intersection")
    return poly


def zones_near_domain(domain: Polygon, polygons, circles, margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Which zones reach within ``margin_m`` (m) of ``domain``: (n_polygons,) and (n_circles,) bool.

    A zone farther away (a national file's zones hundreds of km off) changes no clearance in Δ: a
    point inside the domain is nearer its boundary than any point outside it. ``polygons``:
    :class:`PolygonZone` s, ``circles``: :class:`CircleZone` s, in the domain's ENU metres.
    """
    polys = np.array([z.polygon for z in polygons], dtype=object)
    centres = shapely.points(np.array([[c.east_m, c.north_m] for c in circles], float).reshape(-1, 2))
    radii = np.array([c.radius_m for c in circles], float)
    near_p = shapely.distance(domain, polys) <= margin_m if len(polys) else np.zeros(0, bool)
    near_c = shapely.distance(domain, centres) - radii <= margin_m if len(radii) else np.zeros(0, bool)
    return np.asarray(near_p, bool), np.asarray(near_c, bool)


@dataclass(frozen=True)
class Airspace:
    """Δ: domain, no-fly zones and safety margin, with its geodetic origin."""

    origin: GeoOrigin
    domain: Polygon
    polygons: tuple[PolygonZone, ...] = ()
    circles: tuple[CircleZone, ...] = ()
    margin_m: float = 0.0
    _zones_union: object = field(init=False, repr=False, compare=False)
    _circle_arr: np.ndarray = field(init=False, repr=False, compare=False)
    _domain_boundary: object = field(init=False, repr=False, compare=False)
    _edge_kernel: object = field(init=False, repr=False, compare=False, default=None)
    _zone_tree: object = field(init=False, repr=False, compare=False, default=None)

    def __post_init__(self):
        _check_polygon(self.domain, "domain")
        for i, z in enumerate(self.polygons):
            _check_polygon(z.polygon, f"zone {z.name or i}")
        for i, c in enumerate(self.circles):
            if not (np.isfinite(c.radius_m) and c.radius_m > 0):
                raise CpgError(f"circle zone {c.name or i}: radius must be > 0 m, got {c.radius_m}")
        if not (np.isfinite(self.margin_m) and self.margin_m >= 0):
            raise CpgError(f"margin_m must be >= 0, got {self.margin_m}")
        union = shapely.union_all([z.polygon for z in self.polygons]) if self.polygons else None
        if union is not None:
            shapely.prepare(union)
        shapely.prepare(self.domain)
        object.__setattr__(self, "_zones_union", union)
        circ = np.array([[c.east_m, c.north_m, c.radius_m] for c in self.circles], float).reshape(-1, 3)
        object.__setattr__(self, "_circle_arr", circ)
        object.__setattr__(self, "_domain_boundary", self.domain.boundary)

    # -- the one geometric primitive everything else builds on ---------------
    def clearance(self, xy: np.ndarray) -> np.ndarray:
        """Exact signed clearance (m) of points ``xy`` (n, 2) ENU metres → (n,).

        Positive: distance to the nearest point that is within ``margin_m`` of a
        zone or of the domain's boundary (or outside the domain). Zero or
        negative: not free.

        Distances to the domain boundary and to the zones are computed from
        the few polygon edges near each point (:mod:`cpgplan.airspace._segments`)
        wherever that decides the minimum exactly; the other points (far from
        every edge, outside the domain, or few calls) go through shapely.
        """
        xy = np.asarray(xy, float).reshape(-1, 2)
        if len(xy) < _KERNEL_MIN_POINTS:
            return self._clearance_shapely(xy)
        x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
        m = self.margin_m
        dom, zones = self._kernel(0)
        inside = dom.contains(self.domain, x, y)
        val = np.full(len(x), np.inf)  # the minimum of the terms known so far
        for cx, cy, r in self._circle_arr:
            val = np.minimum(val, np.sqrt((x - cx) ** 2 + (y - cy) ** 2) - (r + m))
        # Level 0, on all points at once.
        d_d, k_d, fallback = dom.distance(x, y)
        val = np.minimum(val, np.where(k_d, np.where(inside, d_d, -d_d) - m, np.inf))
        if zones is not None:
            in_z = zones.contains(self._zones_union, x, y)
            d_z, k_z, unindexed = zones.distance(x, y)
            k_z |= in_z
            d_z[in_z] = 0.0
            val = np.minimum(val, np.where(k_z, d_z - m, np.inf))
            fallback |= unindexed
            # A term still unknown exceeds the reach (its floor): it matters only when that
            # floor is below the known minimum.
            pz = np.flatnonzero(~k_z & ~unindexed & (zones.reach_m - m < val))
        else:
            pz = np.zeros(0, np.intp)
        # Outside the domain an unknown domain term is < -reach - m: always the minimum, always wanted.
        pd = np.flatnonzero(~k_d & ~fallback & (~inside | (dom.reach_m - m < val)))
        # Wider levels for the few points left.
        for level in range(1, _KERNEL_LEVELS):
            if not len(pd) and not len(pz):
                break
            dom, zones = self._kernel(level)
            if len(pd):
                d, k, unindexed = dom.distance(x[pd], y[pd])
                i = pd[k]
                val[i] = np.minimum(val[i], np.where(inside[i], d[k], -d[k]) - m)
                fallback[pd[unindexed]] = True
                pd = pd[~k & ~unindexed]
            if len(pz):
                d, k, unindexed = zones.distance(x[pz], y[pz])
                i = pz[k]
                val[i] = np.minimum(val[i], d[k] - m)
                fallback[pz[unindexed]] = True
                pz = pz[~k & ~unindexed]
            pd = pd[~inside[pd] | (dom.reach_m - m < val[pd])]
            pz = pz[zones.reach_m - m < val[pz]] if len(pz) else pz
        fallback[pd] = True
        fallback[pz] = True
        if fallback.any():
            val[fallback] = self._clearance_shapely(xy[fallback])
        return val

    def _clearance_shapely(self, xy: np.ndarray) -> np.ndarray:
        """The reference evaluation of :meth:`clearance`, all in shapely."""
        x, y = xy[:, 0], xy[:, 1]
        pts = shapely.points(x, y)
        inside = shapely.contains_xy(self.domain, x, y)
        d = shapely.distance(self._domain_boundary, pts)
        d = np.where(inside, d, -d) - self.margin_m
        if self._zones_union is not None:
            d = np.minimum(d, self._zones_distance(x, y, pts) - self.margin_m)
        for cx, cy, r in self._circle_arr:
            d = np.minimum(d, np.hypot(x - cx, y - cy) - (r + self.margin_m))
        return d

    def _zones_distance(self, x: np.ndarray, y: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """``shapely.distance(zones union, pts)`` (m) for points ``pts`` at (x, y), in bulk.

        The distance to a multipolygon is the least of its polygons' (0 inside one), so it is the
        least GEOS distance to the polygons whose bounding boxes come within u of the point, u
        being the distance to the nearest vertex (>= the distance, guarded for rounding): the same
        value, with each point measured against one or two polygons instead of all of them.
        """
        if self._zone_tree is None:
            parts = shapely.get_parts(self._zones_union)
            object.__setattr__(self, "_zone_tree", (parts, shapely.STRtree(parts),
                                                    cKDTree(shapely.get_coordinates(parts))))
        parts, tree, vertices = self._zone_tree
        if len(x) == 0:
            return np.zeros(0)
        u = vertices.query(np.column_stack([x, y]))[0]
        u += 1e-9 * (np.abs(x) + np.abs(y) + u)
        i, j = tree.query(shapely.box(x - u, y - u, x + u, y + u))
        out = np.full(len(x), np.inf)
        np.minimum.at(out, i, shapely.distance(parts[j], pts[i]))
        return out

    def _kernel(self, level: int = 0):
        """Edge buckets (domain boundary, zones or None) of reach 8·4^level cells, built on first use."""
        levels = self._edge_kernel
        if levels is None:
            levels = []
            object.__setattr__(self, "_edge_kernel", levels)
        while len(levels) <= level:
            # Exact clearances are wanted near the free-space boundary: a reach of a few
            # default grid cells beyond the margin covers them; wider levels serve the rest.
            xmin, ymin, xmax, ymax = self.domain.bounds
            scale = float(np.sqrt((xmax - xmin) * (ymax - ymin) / 400_000))
            reach = _KERNEL_REACH_CELLS * scale * 4 ** len(levels)
            status = scale if not levels else None
            dom = SegmentBuckets(rings_segments(self.domain), reach, reach / 2, status)
            zones = None
            if self._zones_union is not None:
                rz = reach + self.margin_m
                zones = SegmentBuckets(rings_segments(self._zones_union), rz, rz / 2, status)
            levels.append((dom, zones))
        return levels[level]

    def is_free(self, xy: np.ndarray) -> np.ndarray:
        """Whether points ``xy`` (n, 2) are in Δ (strictly positive clearance)."""
        return self.clearance(xy) > 0.0

    # -- shapes for plotting and for independent checks ---------------------
    def zone_shapes(self, inflated: bool = True, quad_segs: int = 64) -> list:
        """Zones as shapely geometries, optionally inflated by the margin (``quad_segs`` per quarter
        circle at polygon corners); circles as circumscribed polygons (the whole circle inside, vertices
        within 0.5 m of it), so that a point outside a shape is outside its zone."""
        m = self.margin_m if inflated else 0.0
        shapes = [z.polygon.buffer(m, quad_segs=quad_segs) if m > 0 else z.polygon for z in self.polygons]
        shapes += [circumscribed_polygon(c.east_m, c.north_m, c.radius_m + m) for c in self.circles]
        return shapes

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(min_e, min_n, max_e, max_n) of the domain, metres."""
        return tuple(self.domain.bounds)

    @property
    def n_zones(self) -> int:
        return len(self.polygons) + len(self.circles)

    def smallest_feature_m(self) -> float:
        """A length scale of the finest zone detail (shortest edge, smallest radius), m."""
        lengths = []
        for z in self.polygons:
            for ring in [z.polygon.exterior, *z.polygon.interiors]:
                c = np.asarray(ring.coords)
                lengths.append(np.min(np.hypot(*np.diff(c, axis=0).T)))
        lengths += [c.radius_m for c in self.circles]
        return float(min(lengths)) if lengths else float(np.sqrt(self.domain.area))

    # -- storage -------------------------------------------------------------
    def to_dict(self) -> dict:
        """A JSON-ready description in local metres (what graph files store)."""
        return {
            "origin": self.origin.as_list(),
            "margin_m": float(self.margin_m),
            "domain": mapping(self.domain),
            "polygons": [{"name": z.name, "geometry": mapping(z.polygon)} for z in self.polygons],
            "circles": [
                {"name": c.name, "center": [c.east_m, c.north_m], "radius_m": c.radius_m} for c in self.circles
            ],
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Airspace":
        return cls(
            origin=GeoOrigin(*d["origin"]),
            domain=shape(d["domain"]),
            polygons=tuple(PolygonZone(shape(p["geometry"]), p.get("name", "")) for p in d["polygons"]),
            circles=tuple(
                CircleZone(c["center"][0], c["center"][1], c["radius_m"], c.get("name", "")) for c in d["circles"]
            ),
            margin_m=d["margin_m"],
        )

    def fingerprint(self) -> str:
        """SHA-256 of the airspace rounded to millimetres: equal airspaces, equal hash."""
        return hashlib.sha256(canonical_json(self.to_dict()).encode()).hexdigest()


def _round(obj, nd=3):
    if isinstance(obj, float):
        r = round(obj, nd)
        return 0.0 if r == 0 else r
    if isinstance(obj, (list, tuple)):
        return [_round(v, nd) for v in obj]
    if isinstance(obj, dict):
        return {k: _round(v, nd) for k, v in obj.items()}
    return obj


def canonical_json(obj) -> str:
    """Deterministic JSON (sorted keys, floats rounded to 1e-3) for hashing."""
    return json.dumps(_round(obj), sort_keys=True, separators=(",", ":"))
