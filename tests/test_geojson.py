"""GeoJSON / ED-269 import and GeoJSON export against independent geodesy."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone
from cpgplan.airspace.ed269 import parse_ed269, read_ed269
from cpgplan.errors import ConfigError
from cpgplan.geodesy import GeoOrigin
from cpgplan.airspace.geojson import AltitudeBand, parse_geojson, read_geojson, write_geojson
from cpgplan.airspace.readers import read_zones
from scenarios import SHARED_DATA

DATA = SHARED_DATA / "geojson"

# WGS84
A = 6378137.0
F = 1 / 298.257223563
E2 = F * (2 - F)


def meridian_radius(lat_deg: float) -> float:
    s = math.sin(math.radians(lat_deg))
    return A * (1 - E2) / (1 - E2 * s * s) ** 1.5


def prime_vertical_radius(lat_deg: float) -> float:
    s = math.sin(math.radians(lat_deg))
    return A / math.sqrt(1 - E2 * s * s)


def equal_area_m2(lonlat) -> float:
    """Area (m²) of a lon/lat ring on the WGS84 ellipsoid via the cylindrical equal-area
    projection (Snyder 1987, eqs. 3-12 and 10-15), independent of pymap3d."""
    lonlat = np.asarray(lonlat, float)
    lam, phi = np.radians(lonlat[:, 0]), np.radians(lonlat[:, 1])
    e = math.sqrt(E2)
    s = np.sin(phi)
    q = (1 - E2) * (s / (1 - E2 * s * s) - np.log((1 - e * s) / (1 + e * s)) / (2 * e))
    x, y = A * (lam - lam.mean()), A * q / 2
    return abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))) / 2


def fc(*features) -> dict:
    return {"type": "FeatureCollection", "features": list(features)}


def feat(geometry, **props) -> dict:
    return {"type": "Feature", "properties": props, "geometry": geometry}


def write(tmp_path, obj, name="z.geojson") -> Path:
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return p


# -- hand-computed local coordinates ---------------------------------------------------


def test_point_north_of_origin_is_one_meridian_arc_north(tmp_path):
    o = GeoOrigin(44.49, 11.34, 0.0)
    p = write(tmp_path, fc(feat({"type": "Point", "coordinates": [11.34, 44.491]}, radius_m=5)))
    c = read_geojson(p, o).circles[0]
    e_ref, n_ref, _ = pymap3d.geodetic2enu(44.491, 11.34, 0.0, 44.49, 11.34, 0.0)
    arc = meridian_radius(44.4905) * math.radians(0.001)
    assert c.east_m == pytest.approx(e_ref, abs=1e-6) and abs(c.east_m) < 1e-6
    assert c.north_m == pytest.approx(n_ref, abs=1e-6)
    assert c.north_m == pytest.approx(arc, abs=0.5)
    assert c.north_m == pytest.approx(111.2, abs=0.2)
    assert c.radius_m == 5.0


def test_polygon_vertices_east_at_45_deg_are_parallel_arc(tmp_path):
    o = GeoOrigin(45.0, 7.0, 300.0)
    ring = [[7.0, 45.0], [7.001, 45.0], [7.001, 45.001], [7.0, 45.0]]
    z = read_geojson(write(tmp_path, fc(feat({"type": "Polygon", "coordinates": [ring]}, name="tri"))), o)
    xy = np.asarray(z.polygons[0].polygon.exterior.coords)
    e_ref, n_ref, _ = pymap3d.geodetic2enu(45.0, 7.001, 300.0, 45.0, 7.0, 300.0)
    parallel_arc = prime_vertical_radius(45.0) * math.cos(math.radians(45.0)) * math.radians(0.001)
    assert xy[1] == pytest.approx([e_ref, n_ref], abs=1e-6)
    assert xy[1, 0] == pytest.approx(parallel_arc, abs=0.5)
    assert xy[1, 0] == pytest.approx(78.8, abs=0.1)
    assert xy[0] == pytest.approx([0.0, 0.0], abs=1e-9)
    assert z.polygons[0].name == "tri"


# -- real files -----------------------------------------------------------------------


def _real(name: str) -> Path:
    p = DATA / name
    if not p.exists():
        pytest.skip(f"real-world data file {p} is not present (CPG_SHARED_DATA, tests/scenarios.py)")
    return p


def _origin_at(path: Path) -> tuple[GeoOrigin, np.ndarray]:
    ring = np.asarray(json.loads(path.read_text())["features"][0]["geometry"]["coordinates"][0], float)
    return GeoOrigin(float(ring[:, 1].mean()), float(ring[:, 0].mean())), ring


@pytest.mark.parametrize("name, zone_name, km2", [
    ("openaip_restricted_polygon.geojson", "ED-R10B Todendorf-Putlos MON-SAT+", (150, 300)),
    ("openaip_restricted_circle.geojson", "ED-R3 Geesthacht H24", (10, 16)),
])
def test_openaip_files_load_as_named_polygons_of_true_area(name, zone_name, km2):
    path = _real(name)
    origin, ring = _origin_at(path)
    z = read_geojson(path, origin)
    assert len(z.polygons) == 1 and z.circles == () and z.domain is None
    assert z.polygons[0].name == zone_name
    assert z.bands == (None,)  # openAIP's own ceiling objects are not floor_m/ceiling_m
    area = z.polygons[0].polygon.area
    assert km2[0] < area / 1e6 < km2[1]
    assert area == pytest.approx(equal_area_m2(ring), rel=1e-3)


def test_openaip_circle_is_round():
    path = _real("openaip_restricted_circle.geojson")
    origin, _ = _origin_at(path)
    poly = read_geojson(path, origin).polygons[0].polygon
    r = np.hypot(*(np.asarray(poly.exterior.coords) - poly.centroid.coords[0]).T)
    assert r.std() / r.mean() < 0.01
    assert poly.area == pytest.approx(math.pi * r.mean() ** 2, rel=0.01)


def test_ed269_file_is_refused_as_geojson_with_a_clear_message():
    path = _real("swiss_uas_zones_ed269_sample.json")
    with pytest.raises(ConfigError) as e:
        read_geojson(path, GeoOrigin(46.2, 6.17))
    msg = str(e.value)
    assert msg.startswith(f"{path}: ") and "not GeoJSON" in msg and "ED-269" in msg


def test_ed269_file_reads_as_a_banded_polygon_zone():
    path = _real("swiss_uas_zones_ed269_sample.json")
    ring = json.loads(path.read_text())["UASZoneList"][0]["geometry"][0]["horizontalProjection"]["coordinates"][0]
    origin = GeoOrigin(46.215, 6.168)
    for z in (read_ed269(path, origin), read_zones(path, origin)):
        assert [p.name for p in z.polygons] == ["LSXX City Sample"]
        assert z.polygon_bands == (AltitudeBand(0.0, None, "AGL", "AGL"),)
        assert z.polygons[0].polygon.area == pytest.approx(equal_area_m2(ring), rel=1e-3)


def test_ed269_limits_in_feet_become_metres():
    ring = [[6.16, 46.21], [6.17, 46.21], [6.17, 46.22], [6.16, 46.21]]
    obj = {"UASZoneList": [{"identifier": "X1", "geometry": [{
        "uomDimensions": "FT", "lowerLimit": "100", "lowerVerticalReference": "AGL",
        "upperLimit": 400, "upperVerticalReference": "AMSL",
        "horizontalProjection": {"type": "Polygon", "coordinates": [ring]}}]}]}
    z = parse_ed269(obj, GeoOrigin(46.215, 6.165))
    assert z.polygons[0].name == "X1"
    assert z.polygon_bands[0] == AltitudeBand(pytest.approx(30.48), pytest.approx(121.92), "AGL", "AMSL")
    obj["UASZoneList"][0]["geometry"][0]["upperLimit"] = "50"
    with pytest.raises(ConfigError, match=r"UASZoneList\[0\]\.geometry\[0\]\.upperLimit: must be above"):
        parse_ed269(obj, GeoOrigin(46.215, 6.165))


# -- conventions ---------------------------------------------------------------------------

O = GeoOrigin(44.49, 11.34, 50.0)
SQ = [[11.34, 44.49], [11.35, 44.49], [11.35, 44.50], [11.34, 44.50], [11.34, 44.49]]
HOLE = [[11.343, 44.493], [11.343, 44.495], [11.345, 44.495], [11.345, 44.493], [11.343, 44.493]]
BIG = [[11.30, 44.45], [11.40, 44.45], [11.40, 44.55], [11.30, 44.55], [11.30, 44.45]]


def test_multipolygon_parts_domain_circle_and_bands():
    far = [[[11.36, 44.49], [11.37, 44.49], [11.37, 44.50], [11.36, 44.49]]]
    obj = fc(
        feat({"type": "MultiPolygon", "coordinates": [[SQ, HOLE], far]}, name="M", floor_m=0, ceiling_m=120),
        feat({"type": "Polygon", "coordinates": [BIG]}, role="domain", floor_m=3),
        feat({"type": "Point", "coordinates": [11.33, 44.48, 99.0]}, name="C", radius_m=250, floor_m=10),
        feat({"type": "Polygon", "coordinates": [far[0]]}, role="zone"),
    )
    z = parse_geojson(obj, O)
    assert [p.name for p in z.polygons] == ["M", "M", ""]
    assert len(z.polygons[0].polygon.interiors) == 1 and len(z.polygons[1].polygon.interiors) == 0
    assert z.domain is not None and z.domain.contains(z.polygons[0].polygon)
    assert z.circles[0].name == "C" and z.circles[0].radius_m == 250.0 and z.circles[0].east_m < 0
    assert z.polygon_bands == (AltitudeBand(0.0, 120.0), AltitudeBand(0.0, 120.0), None)
    assert z.circle_bands == (AltitudeBand(10.0, None),)
    assert z.bands == z.polygon_bands + z.circle_bands


def test_bare_feature_and_bare_geometry():
    g = {"type": "Polygon", "coordinates": [SQ]}
    a = parse_geojson(g, O).polygons[0].polygon
    b = parse_geojson(feat(g, name="x"), O).polygons[0].polygon
    assert a.equals_exact(b, 0.0) and a.area == pytest.approx(equal_area_m2(SQ), rel=1e-3)


BOWTIE = [[11.34, 44.49], [11.35, 44.50], [11.35, 44.49], [11.34, 44.50], [11.34, 44.49]]


@pytest.mark.parametrize("obj, field, words", [
    (fc(feat({"type": "LineString", "coordinates": SQ})), "features[0].geometry", "supported: Polygon"),
    (fc(feat({"type": "Polygon", "coordinates": [SQ]}), feat({"type": "Point", "coordinates": [11.3, 44.4]})),
     "features[1].geometry", "radius_m"),
    (fc(feat({"type": "Polygon", "coordinates": [BOWTIE]})), "features[0].geometry.coordinates[0]", "Self-intersection"),
    (fc(feat({"type": "Polygon", "coordinates": [SQ[:2] + [[11.35, "44.5"]] + SQ[3:]]})),
     "features[0].geometry.coordinates[0][2][1]", "must be a number"),
    (fc(feat({"type": "Polygon", "coordinates": [SQ[:2] + [[44.5, 95.0]] + SQ[3:]]})),
     "features[0].geometry.coordinates[0][2]", "swapped"),
    (fc(feat({"type": "Polygon", "coordinates": [SQ[:2]]})), "features[0].geometry.coordinates[0]", "at least 3"),
    (fc(feat({"type": "Polygon", "coordinates": [SQ[:2] * 2]})), "features[0].geometry.coordinates[0]",
     "3 distinct vertices, got 2"),
    (fc(feat({"type": "Polygon", "coordinates": [SQ, [[11.0, 44.0], [11.01, 44.0], [11.01, 44.01], [11.0, 44.0]]]})),
     "features[0].geometry.coordinates", "hole"),
    (fc(feat({"type": "Polygon", "coordinates": [SQ]}, floor_m=100, ceiling_m=50)),
     "features[0].properties.ceiling_m", "greater than floor_m"),
    (fc(feat({"type": "Polygon", "coordinates": [SQ]}, floor_m="low")), "features[0].properties.floor_m", "number"),
    (fc(feat({"type": "Polygon", "coordinates": [BIG]}, role="domain"),
        feat({"type": "Polygon", "coordinates": [SQ]}, role="domain")), "features[1].properties.role", "second"),
    (fc(feat({"type": "Polygon", "coordinates": [SQ]}, role="domian")), "features[0].properties.role", '"domain"'),
    (fc(feat({"type": "Point", "coordinates": [11.3, 44.4]}, radius_m=-3)), "features[0].properties.radius_m", "> 0"),
    (fc(feat({"type": "Point", "coordinates": [11.3, 44.4]}, radius_m=True)), "features[0].properties.radius_m", "number"),
    (fc(feat({"type": "Point", "coordinates": [-168.66, -44.49]}, radius_m=3)), "features[0].geometry.coordinates",
     "km from the origin"),
    (fc(feat(None)), "features[0].geometry", "null"),
    (fc({"type": "Polygon", "coordinates": [SQ]}), "features[0]", "Feature"),
    ({"type": "FeatureCollection"}, "features", "array"),
    ({"features": []}, "type", "missing"),
    ([1, 2], "(root)", "array"),
])
def test_bad_geojson_names_file_and_field(tmp_path, obj, field, words):
    path = write(tmp_path, obj)
    with pytest.raises(ConfigError) as e:
        read_geojson(path, O)
    assert str(e.value).startswith(f"{path}: {field}: "), str(e.value)
    assert e.value.field == field and words in e.value.problem


@pytest.mark.parametrize("text, field, words", [
    ("", "file", "empty"),
    ("  \n", "file", "empty"),
    ('{"type": "FeatureCollection",\n "features": [,]}', "line 2, column 15", "invalid JSON"),
])
def test_bad_json_files(tmp_path, text, field, words):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        read_geojson(path, O)
    assert str(e.value).startswith(f"{path}: {field}: ") and words in str(e.value)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.geojson"
    with pytest.raises(ConfigError, match=r"nope\.geojson: file: no such file"):
        read_geojson(path, O)


# -- export and round trips ---------------------------------------------------------------


def _airspace() -> Airspace:
    dom = Polygon([(-9000, -8000), (9000, -8000), (9000, 9000), (-9000, 9000)])
    b = Polygon([(1000, 1000), (1000, 4000), (5000, 4000), (5000, 1000)], [[(2000, 2000), (3000, 2000), (3000, 3000)]])
    return Airspace(origin=GeoOrigin(47.4, 8.55, 430.0), domain=dom,
                    polygons=(PolygonZone(b, "B"),), circles=(CircleZone(-7000.0, 6500.0, 800.0, "C"),), margin_m=20.0)


def test_write_geojson_round_trip_is_sub_millimetre():
    a = _airspace()
    out = write_geojson(a)
    z = parse_geojson(json.loads(json.dumps(out)), a.origin)
    assert z.domain.hausdorff_distance(a.domain) < 1e-3
    assert len(z.polygons) == 1 and z.polygons[0].name == "B"
    assert z.polygons[0].polygon.hausdorff_distance(a.polygons[0].polygon) < 1e-3
    assert len(z.polygons[0].polygon.interiors) == 1
    (c,) = z.circles
    assert (c.name, c.radius_m) == ("C", 800.0)
    assert math.hypot(c.east_m + 7000.0, c.north_m - 6500.0) < 1e-3
    # RFC 7946 right-hand rule: exterior counter-clockwise in lon/lat.
    ext = np.asarray(out["features"][1]["geometry"]["coordinates"][0])
    assert np.sum(ext[:-1, 0] * ext[1:, 1] - ext[1:, 0] * ext[:-1, 1]) > 0


# -- properties ---------------------------------------------------------------------------

origins = st.builds(GeoOrigin, st.floats(-79.9, 79.9), st.floats(-180.0, 180.0), st.floats(-400.0, 4000.0))


@st.composite
def star_rings(draw):
    """Simple rings (n, 2) ENU m: star-shaped about a centre, strictly increasing angles."""
    n = draw(st.integers(3, 10))
    cx, cy = draw(st.floats(-20000, 20000)), draw(st.floats(-20000, 20000))
    r = draw(st.floats(20.0, 3000.0))
    gaps = np.array(draw(st.lists(st.floats(0.3, 1.0), min_size=n, max_size=n)))
    ang = draw(st.floats(0, 2 * np.pi)) + 2 * np.pi * (np.cumsum(gaps) - gaps) / gaps.sum()
    rad = r * np.array(draw(st.lists(st.floats(0.4, 1.0), min_size=n, max_size=n)))
    return np.column_stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)])


@settings(max_examples=60, deadline=None)
@given(origin=origins, rings=st.lists(star_rings(), min_size=1, max_size=3),
       circles=st.lists(st.tuples(st.floats(-30000, 30000), st.floats(-30000, 30000), st.floats(1.0, 5000.0)),
                        max_size=3))
def test_written_geometry_reads_back_vertex_for_vertex(origin, rings, circles):
    features, expected = [], []
    for xy in rings:
        lat, lon, _ = origin.to_geodetic(xy[:, 0], xy[:, 1], 0.0)
        coords = np.column_stack([lon, lat])
        features.append(feat({"type": "Polygon", "coordinates": [np.vstack([coords, coords[:1]]).tolist()]}))
        e, n, _ = origin.to_enu(lat, lon)
        expected.append(np.column_stack([e, n]))
    for e0, n0, r in circles:
        lat, lon, _ = origin.to_geodetic(e0, n0, 0.0)
        features.append(feat({"type": "Point", "coordinates": [float(lon), float(lat)]}, radius_m=r))
    z = parse_geojson(json.loads(json.dumps(fc(*features))), origin)
    assert len(z.polygons) == len(rings) and len(z.circles) == len(circles)
    for zone, exp, xy in zip(z.polygons, expected, rings):
        got = np.asarray(zone.polygon.exterior.coords)[:-1]
        assert np.abs(got - exp).max() < 1e-3
        assert np.abs(got - xy).max() < 0.5  # to_geodetic(·, 0) lifts onto the tangent plane: ≲ d³/2R²
    for c, (e0, n0, r) in zip(z.circles, circles):
        lat, lon, _ = origin.to_geodetic(e0, n0, 0.0)
        e, n, _ = origin.to_enu(lat, lon)
        assert math.hypot(c.east_m - e, c.north_m - n) < 1e-3 and c.radius_m == r


@settings(max_examples=30, deadline=None)
@given(origin=origins, ring=star_rings(), circle=st.tuples(st.floats(-20000, 20000), st.floats(-20000, 20000)))
def test_write_then_read_returns_the_airspace(origin, ring, circle):
    dom = Polygon([(-40000, -40000), (40000, -40000), (40000, 40000), (-40000, 40000)])
    a = Airspace(origin=origin, domain=dom, polygons=(PolygonZone(Polygon(ring), "p"),),
                 circles=(CircleZone(circle[0], circle[1], 100.0, "c"),))
    z = parse_geojson(json.loads(json.dumps(write_geojson(a))), origin)
    assert z.domain.hausdorff_distance(dom) < 1e-3
    assert z.polygons[0].polygon.hausdorff_distance(a.polygons[0].polygon) < 1e-3
    assert math.hypot(z.circles[0].east_m - circle[0], z.circles[0].north_m - circle[1]) < 1e-3


scalars = (st.none() | st.booleans() | st.integers(-10**400, 10**400) | st.text(max_size=6)
           | st.floats(allow_nan=True, allow_infinity=True) | st.floats(-200, 200))
junk = st.recursive(scalars, lambda ch: st.lists(ch, max_size=5) | st.dictionaries(st.text(max_size=6), ch, max_size=4),
                    max_leaves=25)
near = st.tuples(st.floats(11.335, 11.345), st.floats(44.485, 44.495)).map(list)  # positions about O
rings = st.lists(near, max_size=7)
coords = (st.recursive(st.floats(-181, 181) | scalars, lambda ch: st.lists(ch, max_size=6), max_leaves=40)
          | near | st.lists(rings, max_size=3) | st.lists(st.lists(rings, max_size=3), max_size=3))
geometry = st.fixed_dictionaries(
    {"type": st.sampled_from(["Polygon", "MultiPolygon", "Point", "LineString", "GeometryCollection", "Bogus"])},
    optional={"coordinates": coords})
props = st.dictionaries(st.sampled_from(["name", "role", "radius_m", "floor_m", "ceiling_m"]),
                        scalars | st.sampled_from(["domain", "zone"]), max_size=5)
feature = st.fixed_dictionaries({"type": st.sampled_from(["Feature", "feature"])},
                                optional={"geometry": geometry | junk, "properties": props | junk})
geojsonish = (st.fixed_dictionaries({"type": st.just("FeatureCollection")},
                                    optional={"features": st.lists(feature | junk, max_size=4)})
              | feature | geometry | junk
              | st.fixed_dictionaries({"UASZoneList": junk}))


@settings(max_examples=300, deadline=None)
@given(obj=geojsonish)
def test_junk_json_raises_only_config_error(obj):
    for parse in (parse_geojson, parse_ed269):
        try:
            parse(obj, O)
        except ConfigError:
            pass


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_junk_files_raise_only_config_error(tmp_path, data):
    p = tmp_path / "junk.geojson"
    p.write_bytes(data)
    try:
        read_zones(p, O)
    except ConfigError:
        pass
