"""GeoJSON (RFC 7946) no-fly zones and domain ↔ the local ENU frame of Δ.

Input is standard GeoJSON in WGS84 with positions ``[lon, lat]`` (or
``[lon, lat, alt]``; the altitude is ignored): a FeatureCollection, a single
Feature or a bare geometry. Every vertex goes through
:meth:`GeoOrigin.to_enu` (pymap3d, ellipsoidal), never a flat-earth formula,
so each vertex is exact however the polygon is drawn; edges stay straight in
the local frame.

Convention for features:

* ``Polygon`` / ``MultiPolygon``: no-fly zones, holes kept, each MultiPolygon
  part its own zone;
* a feature whose properties have ``"role": "domain"`` is the operational
  domain (one Polygon; at most one per file); ``"role": "zone"`` is the
  default;
* a ``Point`` with a numeric ``radius_m`` property > 0 is an exact circular
  zone;
* ``name`` names the zone; ``floor_m`` / ``ceiling_m`` (numbers, floor <
  ceiling; metres above the origin's altitude, the local ENU up axis) are
  kept as an :class:`AltitudeBand` per zone: 3-D graphs use them
  (:mod:`cpgplan.airspace.volumes`), 2-D graphs ignore them. Without them, OpenStreetMap's
  ``height`` / ``min_height`` (m above the ground; numbers or strings like ``"12 m"``) give
  the band [min_height or 0, height], read as metres above the origin's altitude, which
  assumes flat ground at the origin. Other properties are ignored;
* a feature with a numeric ``cost_per_m`` >= 0 (cost units per metre flown inside) is a *soft*
  zone, flown through at that cost (:mod:`cpgplan.graph.cost`), not a no-fly zone: it goes to
  :attr:`GeoZones.soft` and may have no ``role`` nor ``floor_m`` / ``ceiling_m``.

Any other geometry, or a malformed file, raises :class:`ConfigError` naming the
file and the JSON path of the fault, e.g. ``features[3].geometry.coordinates[0]``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import NoReturn

import numpy as np
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone
from cpgplan.errors import ConfigError
from cpgplan.geodesy import GeoOrigin
from cpgplan.airspace.shapecheck import polygon_problem, ring_problem
from cpgplan.airspace.zonefile import (AltitudeBand, GeoZones, SoftArea, _join, _json_type, _show, load_json,
                                      looks_like_ed318)

#: Vertices farther than this (3-D, m) from the origin are refused: the local
#: tangent plane folds the far side of the Earth onto the near side, and a
#: zone that far away is almost always a swapped [lat, lon] or a wrong origin.
MAX_RANGE_M = 1_000_000.0

SUPPORTED = ("supported: Polygon and MultiPolygon (no-fly zones, or the domain with "
             'properties.role = "domain"), and Point with a numeric properties.radius_m > 0 (a circular zone)')
_OTHER_GEOMETRIES = ("LineString", "MultiLineString", "MultiPoint", "GeometryCollection")
_ROLES = ("zone", "domain")


# -- reading --------------------------------------------------------------------------


def read_geojson(path, origin: GeoOrigin) -> GeoZones:
    """Read a GeoJSON file (WGS84 [lon, lat]) into zones in ENU metres about ``origin``."""
    return parse_geojson(load_json(path), origin, str(path))


def parse_geojson(obj, origin: GeoOrigin, source: str = "<geojson>") -> GeoZones:
    """Zones from an already-parsed GeoJSON value; errors name ``source``."""
    return _Reader(source, origin).read(obj)


class _Reader:
    """One pass over one GeoJSON value; collects zones, fails on the first fault."""

    def __init__(self, source: str, origin: GeoOrigin):
        self.source = source
        self.origin = origin
        self.domain: Polygon | None = None
        self.domain_at = ""
        self.polygons: list[PolygonZone] = []
        self.circles: list[CircleZone] = []
        self.polygon_bands: list[AltitudeBand | None] = []
        self.circle_bands: list[AltitudeBand | None] = []
        self.soft: list[SoftArea] = []

    def fail(self, field: str, problem: str) -> NoReturn:
        raise ConfigError(self.source, field or "(root)", problem)

    # -- structure ---------------------------------------------------------------
    def read(self, obj) -> GeoZones:
        if not isinstance(obj, dict):
            self.fail("(root)", "must be a GeoJSON object (FeatureCollection, Feature or geometry), "
                                f"got a JSON {_json_type(obj)}")
        if "type" not in obj:
            if "UASZoneList" in obj:
                self.fail("UASZoneList", "this is a EUROCAE ED-269 UAS geographical zone file, not GeoJSON; "
                                         "read it with cpgplan.airspace.ed269.read_ed269 (read_zones and --zones accept both)")
            self.fail("type", "missing: not a GeoJSON object (expected a FeatureCollection, a Feature or a geometry)")
        t = obj["type"]
        if looks_like_ed318(obj):
            self.fail("features[0].properties", "this is a EUROCAE ED-318 UAS geographical zone file, not plain GeoJSON; "
                                                "read it with cpgplan.airspace.ed318.read_ed318 (read_zones and --zones "
                                                "accept both), which keeps its layers and schedules")
        if t == "FeatureCollection":
            feats = obj.get("features")
            if not isinstance(feats, list):
                self.fail("features", f"must be an array of Features, got {_show(feats)}")
            for i, f in enumerate(feats):
                self.feature(f, f"features[{i}]")
        elif t == "Feature":
            self.feature(obj, "")
        elif isinstance(t, str) and (t in ("Polygon", "MultiPolygon", "Point") or t in _OTHER_GEOMETRIES):
            self.geometry(obj, {}, "", "properties", "(root)")
        else:
            self.fail("type", f"unknown GeoJSON type {_show(t)}; expected FeatureCollection, Feature or a geometry")
        return GeoZones(self.domain, tuple(self.polygons), tuple(self.circles),
                        tuple(self.polygon_bands), tuple(self.circle_bands), soft=tuple(self.soft))

    def feature(self, f, at: str) -> None:
        if not isinstance(f, dict) or f.get("type") != "Feature":
            got = f.get("type") if isinstance(f, dict) else f
            self.fail(at or "type", f'must be a GeoJSON Feature (an object with "type": "Feature"), got {_show(got)}')
        pat = _join(at, "properties")
        props = f.get("properties")
        if props is None:
            props = {}
        elif not isinstance(props, dict):
            self.fail(pat, f"must be an object or null, got {_show(props)}")
        gat = _join(at, "geometry")
        geom = f.get("geometry")
        if geom is None:
            self.fail(gat, f"missing or null: a feature without geometry cannot be a zone; {SUPPORTED}")
        self.geometry(geom, props, gat, pat, at or "(root)")

    def geometry(self, g, props: dict, gat: str, pat: str, feature_at: str) -> None:
        if not isinstance(g, dict):
            self.fail(gat or "(root)", f"must be a GeoJSON geometry object, got {_show(g)}")
        t = g.get("type")
        name = self.name(props, pat)
        cost = self.soft_cost(props, pat)
        role = self.role(props, pat)
        band = self.band(props, pat)
        cat = _join(gat, "coordinates")
        coords = g.get("coordinates")
        if t == "Polygon":
            polys = [self.polygon(coords, cat)]
        elif t == "MultiPolygon":
            if not isinstance(coords, list) or not coords:
                self.fail(cat, f"must be a non-empty array of polygons, got {_show(coords)}")
            polys = [self.polygon(c, f"{cat}[{k}]") for k, c in enumerate(coords)]
        elif t == "Point":
            self.point(coords, cat, props, pat, gat, name, role, band, cost)
            return
        elif t in _OTHER_GEOMETRIES:
            self.fail(gat or "type", f"{t} is not supported; {SUPPORTED}")
        else:
            self.fail(_join(gat, "type"), f"unknown geometry type {_show(t)}; {SUPPORTED}")
        if cost is not None:
            self.soft += [SoftArea(PolygonZone(p, name), cost) for p in polys]
            return
        if role == "domain":
            if len(polys) != 1:
                self.fail(gat or "type", f"the domain must be a single polygon, got a MultiPolygon of {len(polys)} parts")
            if self.domain is not None:
                self.fail(_join(pat, "role"), f"a second role=domain feature (the first is {self.domain_at}); "
                                              "only one domain is allowed")
            self.domain, self.domain_at = polys[0], feature_at
            return
        for p in polys:
            self.polygons.append(PolygonZone(p, name))
            self.polygon_bands.append(band)

    def point(self, coords, cat, props, pat, gat, name, role, band, cost=None) -> None:
        if role == "domain":
            self.fail(_join(pat, "role"), "the domain must be a Polygon, not a Point")
        if props.get("radius_m") is None:
            self.fail(gat or "type", f"a Point without a radius_m property is not a zone; {SUPPORTED}")
        r = self.number(props["radius_m"], _join(pat, "radius_m"))
        if not r > 0:
            self.fail(_join(pat, "radius_m"), f"must be a number > 0 (metres), got {_show(props['radius_m'])}")
        lon, lat = self.position(coords, cat)
        xy = self.to_local([lon], [lat], [cat])
        circle = CircleZone(float(xy[0, 0]), float(xy[0, 1]), r, name)
        if cost is not None:
            self.soft.append(SoftArea(circle, cost))
            return
        self.circles.append(circle)
        self.circle_bands.append(band)

    # -- geometry ----------------------------------------------------------------
    def polygon(self, coords, at: str) -> Polygon:
        if not isinstance(coords, list) or not coords:
            self.fail(at, "must be a non-empty array of linear rings (exterior first, then holes), "
                          f"each an array of [lon, lat] positions; got {_show(coords)}")
        rings = [self.ring(r, f"{at}[{k}]") for k, r in enumerate(coords)]
        poly = Polygon(rings[0], rings[1:])
        problem = polygon_problem(poly)
        if problem:
            self.fail(at, problem + " (coordinates in local ENU metres)")
        return poly

    def ring(self, r, at: str) -> np.ndarray:
        if not isinstance(r, list) or len(r) < 3:
            self.fail(at, "must be an array of [lon, lat] positions with at least 3 distinct vertices "
                          f"(a closed ring has at least 4 positions), got {_show(r)}")
        paths = [f"{at}[{j}]" for j in range(len(r))]
        ll = [self.position(p, path) for p, path in zip(r, paths)]
        xy = self.to_local([p[0] for p in ll], [p[1] for p in ll], paths)
        problem = ring_problem(xy)
        if problem:
            self.fail(at, problem + " (coordinates in local ENU metres)")
        return xy

    def position(self, p, at: str) -> tuple[float, float]:
        if not isinstance(p, list) or len(p) < 2:
            self.fail(at, f"must be a position [lon, lat] (or [lon, lat, alt]), got {_show(p)}")
        vals = [self.number(v, f"{at}[{k}]") for k, v in enumerate(p)]
        lon, lat = vals[0], vals[1]
        if not -90.0 <= lat <= 90.0:
            self.fail(at, f"latitude {lat:g} is outside [-90, 90] (GeoJSON positions are [lon, lat]; are they swapped?)")
        if not -180.0 <= lon <= 180.0:
            self.fail(at, f"longitude {lon:g} is outside [-180, 180]")
        return lon, lat

    def number(self, v, at: str) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(at, f"must be a number, got {_show(v)}")
        try:
            f = float(v)
        except OverflowError:
            self.fail(at, "number is too large")
        if not math.isfinite(f):
            self.fail(at, f"must be a finite number, got {_show(v)}")
        return f

    def to_local(self, lon, lat, paths) -> np.ndarray:
        """ENU metres (n, 2) of WGS84 positions, at the origin's altitude."""
        e, n, u = self.origin.to_enu(np.asarray(lat, float), np.asarray(lon, float))
        e, n, u = (np.atleast_1d(a) for a in (e, n, u))
        rng = np.sqrt(e * e + n * n + u * u)
        far = np.flatnonzero(~(rng <= MAX_RANGE_M))
        if far.size:
            j = int(far[0])
            self.fail(paths[j], f"is {rng[j] / 1000:.0f} km from the origin ({self.origin.lat_deg:g}, "
                                f"{self.origin.lon_deg:g}); zones must lie within {MAX_RANGE_M / 1000:.0f} km of it "
                                "(GeoJSON positions are [lon, lat]; are they swapped, or is the origin wrong?)")
        return np.column_stack([e, n])

    # -- properties --------------------------------------------------------------
    def name(self, props: dict, pat: str) -> str:
        v = props.get("name")
        if v is None:
            return ""
        if not isinstance(v, str):
            self.fail(_join(pat, "name"), f"must be a string, got {_show(v)}")
        return v

    def soft_cost(self, props: dict, pat: str) -> float | None:
        """``cost_per_m`` (cost units per metre, >= 0) of a soft zone; None: a no-fly zone or the domain."""
        v = props.get("cost_per_m")
        if v is None:
            return None
        at = _join(pat, "cost_per_m")
        cost = self.number(v, at)
        if cost < 0:
            self.fail(at, f"must be a number >= 0 (cost per metre flown inside this soft zone), got {_show(v)}")
        if props.get("role") is not None:
            self.fail(_join(pat, "role"), "a feature with cost_per_m is a soft zone (flown through at that cost), "
                                          "which has no role: remove role, or remove cost_per_m to make it a "
                                          "no-fly zone or the domain")
        for k in ("floor_m", "ceiling_m"):
            if props.get(k) is not None:
                self.fail(_join(pat, k), "a soft zone (cost_per_m) has no altitude band: it costs the horizontal "
                                         f"path at every altitude; remove {k}, or remove cost_per_m to make it a "
                                         "no-fly zone with that band")
        return cost

    def role(self, props: dict, pat: str) -> str:
        v = props.get("role", "zone")
        if v is None:
            return "zone"
        if v not in _ROLES:
            self.fail(_join(pat, "role"), f'must be "zone" or "domain", got {_show(v)}')
        return v

    def band(self, props: dict, pat: str) -> AltitudeBand | None:
        floor, ceiling = props.get("floor_m"), props.get("ceiling_m")
        if floor is None and ceiling is None and props.get("height") is not None:
            # OpenStreetMap buildings: height (and min_height) in m above the ground, read as above the
            # origin's altitude (flat ground at the origin); OSM writes numbers or strings ("12", "12 m")
            ceiling = self.osm_metres(props["height"], _join(pat, "height"))
            floor = self.osm_metres(props.get("min_height", 0.0), _join(pat, "min_height"))
            pat_c = _join(pat, "height")
            if not floor < ceiling:
                self.fail(pat_c, f"must be greater than min_height = {floor:g}, got {ceiling:g}")
            return AltitudeBand(floor, ceiling)
        if floor is None and ceiling is None:
            return None
        if floor is not None:
            floor = self.number(floor, _join(pat, "floor_m"))
        if ceiling is not None:
            ceiling = self.number(ceiling, _join(pat, "ceiling_m"))
        if floor is not None and ceiling is not None and not floor < ceiling:
            self.fail(_join(pat, "ceiling_m"), f"must be greater than floor_m = {floor:g}, got {ceiling:g}")
        return AltitudeBand(floor, ceiling)


    def osm_metres(self, value, pat: str) -> float:
        """An OSM length tag: a number, or a string of one with an optional " m" ("12", "12.5 m")."""
        if isinstance(value, str):
            text = value.strip().removesuffix("m").strip()
            try:
                value = float(text)
            except ValueError:
                self.fail(pat, f"must be a length in metres (a number, or e.g. \"12 m\"), got {value!r}")
        return self.number(value, pat)


# -- writing --------------------------------------------------------------------------


def local_to_lonlat(origin: GeoOrigin, east_m, north_m) -> np.ndarray:
    """WGS84 (lon, lat) (n, 2) deg whose local ENU position at the origin's altitude is (east, north).

    The exact inverse of what the reader does (``to_enu(lat, lon)`` at the
    origin's altitude): ``to_geodetic(e, n, 0)`` alone would lift each point
    onto the tangent plane and shift it back by about d³/2R² (12 mm at 10 km).
    """
    e = np.atleast_1d(np.asarray(east_m, float))
    n = np.atleast_1d(np.asarray(north_m, float))
    u = np.zeros_like(e)
    for _ in range(4):  # alt(u) ≈ alt0 + u + d²/2R: converges to < 1 µm in 2-3 steps
        lat, lon, alt = origin.to_geodetic(e, n, u)
        u = u - (np.atleast_1d(alt) - origin.alt_m)
    lat, lon, _ = origin.to_geodetic(e, n, u)
    return np.column_stack([np.atleast_1d(lon), np.atleast_1d(lat)])


def _polygon_geometry(origin: GeoOrigin, poly: Polygon) -> dict:
    poly = orient(poly, 1.0)  # RFC 7946 right-hand rule: exterior CCW, holes CW
    rings = []
    for ring in [poly.exterior, *poly.interiors]:
        c = np.asarray(ring.coords)[:, :2]
        rings.append(local_to_lonlat(origin, c[:, 0], c[:, 1]).tolist())
    return {"type": "Polygon", "coordinates": rings}


def write_geojson(airspace: Airspace) -> dict:
    """The domain and zones of ``airspace`` as a GeoJSON FeatureCollection in WGS84.

    The domain carries ``role = "domain"``; circles are Points with ``radius_m``.
    :func:`parse_geojson` of the result with ``airspace.origin`` gives back the
    same local geometry (to well under a millimetre). The margin is not written.
    """
    o = airspace.origin
    feats = [{"type": "Feature", "properties": {"role": "domain"}, "geometry": _polygon_geometry(o, airspace.domain)}]
    for z in airspace.polygons:
        props = {"role": "zone", **({"name": z.name} if z.name else {})}
        feats.append({"type": "Feature", "properties": props, "geometry": _polygon_geometry(o, z.polygon)})
    for c in airspace.circles:
        lon, lat = local_to_lonlat(o, c.east_m, c.north_m)[0]
        props = {"role": "zone", **({"name": c.name} if c.name else {}), "radius_m": float(c.radius_m)}
        feats.append({"type": "Feature", "properties": props,
                      "geometry": {"type": "Point", "coordinates": [float(lon), float(lat)]}})
    return {"type": "FeatureCollection", "features": feats}


def save_geojson(airspace: Airspace, path) -> None:
    """Write :func:`write_geojson` to ``path`` (UTF-8 JSON)."""
    Path(path).write_text(json.dumps(write_geojson(airspace), indent=1) + "\n", encoding="utf-8")
