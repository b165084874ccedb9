"""Geofences (QGroundControl .plan, QGC WPL 110, legacy lists, mission items) → domain and zones.

The real files of ../shared/data are parsed here a second time, with json, csv
and pymap3d only, and their areas and centroids in ENU compared with what
cpgplan read: a fault shared by the reader and the check cannot hide.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pymap3d
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon

from cpgplan.cli import main
from cpgplan.config import load_config
from cpgplan.errors import ConfigError
from cpgplan.airspace.fencefiles import read_legacy_fence, read_qgc_plan, read_wpl_fence
from cpgplan.airspace.fences import CIRCLE_TOLERANCE_M, FenceItem, inscribed_polygon, parse_fence_items
from cpgplan.geodesy import GeoOrigin
from cpgplan.airspace.readers import read_zones

EXPECTED_ERRORS = {  # real files that must give exactly this one error line (field, words)
    "malformed_fence_4_of_5_vertices.waypoints":
        ("item 1", "polygon starting at item 1 declares 5 vertices (param1) but holds 4 (items 1-4; "
                   "the fence ends after item 4)"),
    "mission_only_no_fence.plan":
        ("geoFence", "has no geofence (geoFence.polygons and geoFence.circles are empty): it holds a mission only"),
}


# -- the test's own reading of the files ---------------------------------------------------


def enu(origin: GeoOrigin, latlon) -> np.ndarray:
    """(n, 2) east, north m of [lat, lon] rows, pymap3d directly, at the origin's altitude."""
    ll = np.asarray(latlon, float).reshape(-1, 2)
    e, n, _ = pymap3d.geodetic2enu(ll[:, 0], ll[:, 1], np.full(len(ll), origin.alt_m),
                                   origin.lat_deg, origin.lon_deg, origin.alt_m)
    return np.column_stack([np.atleast_1d(e), np.atleast_1d(n)])


def area_centroid(xy) -> tuple[float, np.ndarray]:
    """Shoelace area (m², unsigned) and centroid (m) of an open ring."""
    x, y = np.asarray(xy, float).T
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    a = cross.sum() / 2
    return abs(a), np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6 * a)


def assert_polygon_matches(poly: Polygon, xy, rel=1e-9, atol=1e-6):
    area, cen = area_centroid(xy)
    assert poly.area == pytest.approx(area, rel=rel)
    np.testing.assert_allclose([poly.centroid.x, poly.centroid.y], cen, atol=atol)
    assert len(poly.interiors) == 0


def plan_json(path: Path) -> dict:
    return json.loads(path.read_text())


def plan_origin(obj: dict) -> GeoOrigin:
    lat, lon, alt = obj["mission"]["plannedHomePosition"]
    return GeoOrigin(lat, lon, alt)


def wpl_rows(path: Path) -> list[list[str]]:
    with path.open(newline="") as f:
        lines = [line for line in f.read().splitlines() if line.strip()]
    assert lines[0].strip() == "QGC WPL 110"
    return [row for row in csv.reader(lines[1:], delimiter="\t")]


def legacy_points(path: Path) -> list[tuple[float, float]]:
    return [tuple(map(float, line.split())) for line in path.read_text().splitlines() if line.strip()]


def origin_for(path: Path) -> GeoOrigin:
    """A nearby origin for any real fence file, found by the test's own parsing."""
    if path.suffix == ".plan":
        return plan_origin(plan_json(path))
    if path.read_text().startswith("QGC WPL"):
        r = wpl_rows(path)[0]
        return GeoOrigin(float(r[8]), float(r[9]), float(r[10]))
    lat, lon = legacy_points(path)[0]
    return GeoOrigin(lat, lon, 0.0)


def real_files(shared_data) -> list[Path]:
    files = sorted((shared_data / "plan").glob("*")) + sorted((shared_data / "fence").glob("*"))
    assert len(files) >= 9
    return files


# -- every real file -------------------------------------------------------------------------


def test_every_real_fence_file_reads_or_gives_its_one_error_line(shared_data):
    read, failed = [], []
    for f in real_files(shared_data):
        try:
            z = read_zones(f, origin_for(f))
        except ConfigError as e:
            failed.append(f.name)
            assert f.name in EXPECTED_ERRORS, f"{f.name} should read: {e}"
            field, words = EXPECTED_ERRORS[f.name]
            assert "\n" not in str(e) and str(e).startswith(f"{f}: {field}: "), str(e)
            assert e.field == field and words in e.problem, str(e)
            continue
        assert f.name not in EXPECTED_ERRORS, f"{f.name} must not read silently"
        assert z.domain is not None and z.domain.is_valid and z.domain.area > 100.0
        assert z.fence is not None and z.fence.n_inclusions == 1
        read.append(f.name)
    assert sorted(failed) == sorted(EXPECTED_ERRORS) and len(read) >= 7


def qgc_plans(shared_data) -> list[Path]:
    plans = sorted((shared_data / "plan").glob("qgroundcontrol_*.plan"))
    assert len(plans) == 4
    return plans


def test_qgc_plans_give_their_inclusion_as_domain_and_exclusion_as_zone(shared_data):
    for path in qgc_plans(shared_data):
        obj = plan_json(path)
        o = plan_origin(obj)
        polys = obj["geoFence"]["polygons"]
        incl = [p["polygon"] for p in polys if p["inclusion"] is True]
        excl = [p["polygon"] for p in polys if p["inclusion"] is False]
        assert len(incl) == 1 and len(excl) == 1 and obj["geoFence"]["circles"] == []
        z = read_qgc_plan(path, o)
        assert_polygon_matches(z.domain, enu(o, incl[0]))
        np.testing.assert_allclose(np.asarray(z.domain.exterior.coords)[:-1], enu(o, incl[0]), atol=1e-9)
        assert len(z.polygons) == 1 and z.circles == ()
        assert_polygon_matches(z.polygons[0].polygon, enu(o, excl[0]))
        assert z.polygons[0].name == "exclusion polygon (geoFence.polygons[1].polygon)"
        area, _ = area_centroid(enu(o, incl[0]))
        assert 900.0 < area < 960.0  # ~30 m x 30 m fields
        assert z.fence.format == "qgc-plan" and z.fence.rally_points == () and z.fence.return_point is None
        assert z.bands == (None,)


@pytest.mark.parametrize("name, km2", [("cmac_fence.txt", 1.2055), ("dalby_obc2016_fence.txt", 15.219)])
def test_legacy_fence_lists(shared_data, name, km2):
    path = shared_data / "fence" / name
    pts = legacy_points(path)
    assert pts[1] == pts[-1]  # closed, after the return point
    o = GeoOrigin(pts[0][0] + 0.01, pts[0][1] - 0.01, 100.0)
    z = read_legacy_fence(path, o)
    verts = enu(o, pts[1:-1])
    assert_polygon_matches(z.domain, verts)
    assert z.domain.area / 1e6 == pytest.approx(km2, rel=1e-3)
    assert z.polygons == () and z.circles == ()
    rp = z.fence.return_point
    assert (rp.lat_deg, rp.lon_deg, rp.alt_m, rp.label) == (pts[0][0], pts[0][1], None, "line 1")
    np.testing.assert_allclose([rp.east_m, rp.north_m], enu(o, pts[0])[0], atol=1e-9)
    assert z.domain.contains(Point(rp.east_m, rp.north_m))
    assert z.fence.format == "ardupilot-legacy"


def test_mission_planner_fence_export(shared_data):
    path = shared_data / "fence" / "mission_planner_fence.waypoints"
    rows = wpl_rows(path)
    home = rows[0]
    assert home[3] == "16"
    verts = [(float(r[8]), float(r[9])) for r in rows if r[3] == "5001"]
    assert len(verts) == 5 and all(float(r[4]) == 5 for r in rows if r[3] == "5001")
    o = GeoOrigin(38.53, -77.74, 80.0)
    z = read_wpl_fence(path, o)
    assert_polygon_matches(z.domain, enu(o, verts))
    assert z.polygons == () and z.circles == ()
    h = z.fence.home
    assert (h.lat_deg, h.lon_deg, h.alt_m) == (float(home[8]), float(home[9]), float(home[10]))
    np.testing.assert_allclose([h.east_m, h.north_m], enu(o, [h.lat_deg, h.lon_deg])[0], atol=1e-9)
    # row 1 is a mission waypoint before the fence items: left out, and said so
    assert z.fence.skipped == ("item 1: command 16 (NAV_WAYPOINT)",)
    assert z.fence.format == "qgc-wpl-110"


def test_malformed_fence_gives_one_line_naming_the_run(shared_data):
    path = shared_data / "fence" / "malformed_fence_4_of_5_vertices.waypoints"
    rows = wpl_rows(path)
    assert [r[3] for r in rows[1:]] == ["5001"] * 4 and {float(r[4]) for r in rows[1:]} == {5.0}
    with pytest.raises(ConfigError) as e:
        read_zones(path, origin_for(path))
    assert str(e.value) == (f"{path}: item 1: polygon starting at item 1 declares 5 vertices (param1) but holds 4 "
                            "(items 1-4; the fence ends after item 4); add the missing vertex or set param1 to 4 "
                            "on each of its vertices, or export the fence again from the ground station")
    # the same fault is found whatever the origin: it is in the file, not in the configuration
    with pytest.raises(ConfigError, match="declares 5 vertices"):
        read_zones(path, GeoOrigin(0.0, 0.0))


def test_mission_only_plan_gives_one_line(shared_data):
    path = shared_data / "plan" / "mission_only_no_fence.plan"
    obj = plan_json(path)
    assert obj["geoFence"]["polygons"] == [] and obj["geoFence"]["circles"] == [] and obj["mission"]["items"]
    with pytest.raises(ConfigError) as e:
        read_zones(path, origin_for(path))
    assert "\n" not in str(e.value) and e.value.field == "geoFence"
    assert "draw the fence in QGroundControl" in e.value.problem


# -- the command line ------------------------------------------------------------------------

PLAN_CONFIG = """\
[origin]
lat_deg = {lat}
lon_deg = {lon}
alt_m = {alt}
{airspace}
[nodes]
directions = 8
grid_spacing_m = 5
contour_offset_m = 1
contour_spacing_m = 5
min_separation_m = 2
compat_distance_m = 1

[sigma]
max_chord_m = 25
"""


def plan_config(tmp_path: Path, o: GeoOrigin, airspace: str = "", name: str = "fence.toml") -> Path:
    p = tmp_path / name
    p.write_text(PLAN_CONFIG.format(lat=o.lat_deg, lon=o.lon_deg, alt=o.alt_m, airspace=airspace))
    return p


@pytest.mark.parametrize("airspace", ["", "[airspace]\nmargin_m = 0.5\n"], ids=["no airspace table", "margin only"])
def test_cli_build_from_a_real_plan_uses_its_fence_as_the_airspace(shared_data, tmp_path, capsys, airspace):
    from cpgplan.graph.storage import CoreGraph

    path = shared_data / "plan" / "qgroundcontrol_custom_ce_geofence_home_base.plan"
    obj = plan_json(path)
    o = plan_origin(obj)
    cfg = plan_config(tmp_path, o, airspace)
    g = tmp_path / "g.npz"
    assert main(["build", str(cfg), "--zones", str(path), "-o", str(g), "--no-progress", "--workers", "1"]) == 0
    assert "airspace: 1 zones" in capsys.readouterr().out
    graph = CoreGraph.load(g)
    a = graph.airspace
    incl, excl = (enu(o, p["polygon"]) for p in obj["geoFence"]["polygons"])
    np.testing.assert_allclose(np.asarray(a.domain.exterior.coords)[:-1], incl, atol=1e-6)
    assert_polygon_matches(a.domain, incl, rel=1e-6)
    assert len(a.polygons) == 1 and a.circles == ()
    assert_polygon_matches(a.polygons[0].polygon, excl, rel=1e-6)
    assert a.margin_m == (0.5 if airspace else 0.0)
    assert graph.n_arcs > 100 and a.is_free(graph.nodes.xy).all()
    # every node is in the plan's inclusion polygon and outside its exclusion, by the test's own geometry
    pts = shapely.points(graph.nodes.xy)
    assert shapely.contains(Polygon(incl), pts).all() and not shapely.intersects(Polygon(excl), pts).any()


def test_cli_build_errors_are_one_line_and_exit_2(shared_data, tmp_path, capsys):
    for name in EXPECTED_ERRORS:
        path = next(f for f in real_files(shared_data) if f.name == name)
        cfg = plan_config(tmp_path, origin_for(path))
        assert main(["build", str(cfg), "--zones", str(path), "-o", str(tmp_path / "g.npz")]) == 2
        err = capsys.readouterr().err.strip()
        field, words = EXPECTED_ERRORS[name]
        assert err.count("\n") == 0 and err.startswith(f"cpgplan: error: {path}: {field}: ") and words in err
        assert "Traceback" not in err
    assert not (tmp_path / "g.npz").exists()


def test_a_fence_far_from_the_origin_is_a_wrong_origin(shared_data, tmp_path, capsys):
    path = shared_data / "fence" / "cmac_fence.txt"
    o = GeoOrigin(-34.0, 149.16)  # ~150 km north of CMAC
    with pytest.raises(ConfigError) as e:
        read_zones(path, o)
    assert e.value.field == "line 1" and "km from the origin" in e.value.problem and "[origin]" in e.value.problem
    cfg = plan_config(tmp_path, o)
    assert main(["build", str(cfg), "--zones", str(path), "-o", str(tmp_path / "g.npz")]) == 2
    assert "km from the origin" in capsys.readouterr().err


# -- configuration keys ----------------------------------------------------------------------


def test_config_keys_read_a_fence_file(shared_data, tmp_path):
    path = shared_data / "plan" / "qgroundcontrol_custom_ce_geofence_rd_134.plan"
    o = plan_origin(plan_json(path))
    both = f'[airspace]\ndomain_file = "{path}"\nzones_files = ["{path}"]\n'
    a = load_config(plan_config(tmp_path, o, both)).airspace
    assert a.domain.area == pytest.approx(read_qgc_plan(path, o).domain.area) and len(a.polygons) == 1
    # the older names are the same keys
    old = f'[airspace]\ndomain_geojson = "{path}"\nzones_geojson = ["{path}"]\n'
    assert load_config(plan_config(tmp_path, o, old)).airspace.fingerprint() == a.fingerprint()

    # zones_files only adds zones: a fence's domain there must be named as the domain too
    with pytest.raises(ConfigError) as e:
        load_config(plan_config(tmp_path, o, f'[airspace]\nzones_files = ["{path}"]\n'))
    assert e.value.field == "airspace.zones_files[0]" and "inclusion fence" in e.value.problem
    assert "airspace.domain_file" in e.value.problem
    # domain_file alone would drop the exclusion zone
    with pytest.raises(ConfigError) as e:
        load_config(plan_config(tmp_path, o, f'[airspace]\ndomain_file = "{path}"\n'))
    assert e.value.field == "airspace.domain_file" and "airspace.zones_files" in e.value.problem
    with pytest.raises(ConfigError) as e:
        load_config(plan_config(tmp_path, o, f'[airspace]\nzones_files = []\nzones_geojson = ["{path}"]\n'))
    assert e.value.field == "airspace.zones_geojson" and "not both" in e.value.problem
    # no airspace at all, and no --zones: the domain is missing
    with pytest.raises(ConfigError) as e:
        load_config(plan_config(tmp_path, o))
    assert e.value.field == "airspace.domain" and "--zones" in e.value.problem


def test_two_zones_files_with_domains_are_refused(shared_data, tmp_path):
    a, b = qgc_plans(shared_data)[:2]
    cfg = plan_config(tmp_path, plan_origin(plan_json(a)))
    with pytest.raises(ConfigError) as e:
        load_config(cfg, zones_files=[a, b])
    assert e.value.source == str(b) and "one --zones file only" in e.value.problem


# -- mission items: the semantics --------------------------------------------------------------

O = GeoOrigin(46.5, 7.5, 500.0)


def latlon(east, north) -> tuple[float, float]:
    lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, O.lat_deg, O.lon_deg, O.alt_m)
    return float(lat), float(lon)


def polygon_items(cmd: int, ring_enu, group: float = 0.0, label0: int | None = None) -> list[FenceItem]:
    n = len(ring_enu)
    out = []
    for k, (e, nn) in enumerate(ring_enu):
        la, lo = latlon(e, nn)
        out.append(FenceItem(cmd, float(n), group, 0.0, 0.0, la, lo, 6,
                             "" if label0 is None else f"item {label0 + k}"))
    return out


def square(cx, cy, h):
    return [(cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h)]


def test_two_inclusions_intersect_into_the_domain():
    items = polygon_items(5001, square(0, 0, 500)) + polygon_items(5001, square(300, 200, 500))
    items += polygon_items(5002, square(100, 100, 50))
    z = parse_fence_items(items, O)
    a = enu(O, [(it.lat_deg, it.lon_deg) for it in items[:4]])
    b = enu(O, [(it.lat_deg, it.lon_deg) for it in items[4:8]])
    expected = Polygon(a).intersection(Polygon(b))
    assert expected.area == pytest.approx(700 * 800, rel=1e-3)
    assert z.domain.symmetric_difference(expected).area < 1e-6 * expected.area
    assert z.fence.n_inclusions == 2 and len(z.polygons) == 1
    assert z.polygons[0].name == "exclusion polygon (items 8-11)"


def test_inclusions_without_common_area_are_an_error():
    items = polygon_items(5001, square(0, 0, 100)) + polygon_items(5001, square(1000, 0, 100))
    with pytest.raises(ConfigError) as e:
        parse_fence_items(items, O, "f")
    assert e.value.field == "(fence)" and "no area in common" in e.value.problem
    assert "items 0-3, items 4-7" in e.value.problem
    # touching along an edge only: no area either
    items = polygon_items(5001, square(0, 0, 100)) + polygon_items(5001, square(200, 0, 100))
    with pytest.raises(ConfigError, match="no area in common"):
        parse_fence_items(items, O)
    # an inclusion circle far from the polygon
    la, lo = latlon(5000, 0)
    with pytest.raises(ConfigError, match="no area in common"):
        parse_fence_items(polygon_items(5001, square(0, 0, 100)) + [FenceItem(5003, 50, 0, 0, 0, la, lo)], O)


def test_inclusions_overlapping_in_two_pieces_are_an_error():
    u = [(-500, -500), (500, -500), (500, 500), (300, 500), (300, -300), (-300, -300), (-300, 500), (-500, 500)]
    bar = [(-600, 350), (600, 350), (600, 450), (-600, 450)]
    with pytest.raises(ConfigError) as e:
        parse_fence_items(polygon_items(5001, u) + polygon_items(5001, bar), O)
    assert "2 separate pieces" in e.value.problem


def test_inclusion_circle_becomes_an_inscribed_polygon_within_tolerance():
    la, lo = latlon(200.0, -100.0)
    z = parse_fence_items([FenceItem(5003, 800.0, 0, 0, 0, la, lo)], O)
    c = enu(O, [la, lo])[0]
    ring = np.asarray(z.domain.exterior.coords)
    r = np.hypot(ring[:, 0] - c[0], ring[:, 1] - c[1])
    np.testing.assert_allclose(r, 800.0, atol=1e-6)  # vertices on the circle ...
    # ... and no point of the circle farther than the tolerance from the domain
    gap = Point(*c).buffer(800.0, quad_segs=1024).exterior.hausdorff_distance(z.domain.exterior)
    assert gap <= CIRCLE_TOLERANCE_M + 1e-3 and gap > CIRCLE_TOLERANCE_M / 2
    assert Point(*c).buffer(800.0 + 1e-3, quad_segs=1024).contains(z.domain)
    assert z.fence.circle_tolerance_m == CIRCLE_TOLERANCE_M and z.circles == ()


@settings(max_examples=60, deadline=None)
@given(r=st.floats(0.1, 100_000.0), tol=st.floats(0.01, 10.0))
def test_inscribed_polygon_gap_is_within_tolerance(r, tol):
    p = inscribed_polygon(10.0, -20.0, r, tol)
    n = len(p.exterior.coords) - 1
    assert n >= 16
    assert r * (1 - math.cos(math.pi / n)) <= tol * (1 + 1e-9)


def test_exclusion_circle_return_point_and_labels():
    la, lo = latlon(100.0, 50.0)
    rla, rlo = latlon(-10.0, -20.0)
    items = ([FenceItem(5000, 0, 0, 0, 0, rla, rlo)] + polygon_items(5001, square(0, 0, 400))
             + [FenceItem(5004, 25.0, 0, 0, 0, la, lo)])
    z = parse_fence_items(items, O, "downloaded")
    (c,) = z.circles
    np.testing.assert_allclose([c.east_m, c.north_m], enu(O, [la, lo])[0], atol=1e-9)
    assert c.radius_m == 25.0 and c.name == "exclusion circle (item 5)"
    rp = z.fence.return_point
    assert rp.label == "item 0" and (rp.east_m, rp.north_m) == pytest.approx((-10.0, -20.0), abs=1e-6)
    assert z.fence.format == "mavlink-items" and z.fence.n_inclusions == 1


def test_from_int_reads_mission_item_int_fields():
    it = FenceItem.from_int(7, 5001, 4, 0, 0, 0, 465_000_123, 75_000_456, frame=6)
    assert (it.command, it.param1, it.lat_deg, it.lon_deg, it.frame, it.label) == (
        5001, 4.0, 46.5000123, 7.5000456, 6, "item 7")


BAD_ITEMS = [
    ("not a fence command", [FenceItem(16, 0, 0, 0, 0, 46.5, 7.5)], "item 0", "16 (NAV_WAYPOINT) is not a fence item"),
    ("local frame", [FenceItem(5003, 10, 0, 0, 0, 46.5, 7.5, frame=1)], "item 0", "not a global frame"),
    ("lat swapped", [FenceItem(5003, 10, 0, 0, 0, 146.5, 7.5)], "item 0", "latitude 146.5"),
    ("radius 0", [FenceItem(5004, 0, 0, 0, 0, 46.5, 7.5)], "item 0", "radius (param1)"),
    ("radius nan", [FenceItem(5004, math.nan, 0, 0, 0, 46.5, 7.5)], "item 0", "finite"),
    ("count 2", [FenceItem(5002, 2, 0, 0, 0, 46.5, 7.5)] * 2, "item 0", "whole number >= 3, got 2"),
    ("count 3.5", [FenceItem(5002, 3.5, 0, 0, 0, 46.5, 7.5)] * 4, "item 0", "got 3.5"),
    ("nothing", [], "(fence)", "holds no fence items"),
    ("return point only", [FenceItem(5000, 0, 0, 0, 0, 46.5, 7.5)], "(fence)", "only a return point"),
    ("two return points", [FenceItem(5000, 0, 0, 0, 0, 46.5, 7.5)] * 2, "item 1", "second return point"),
]


@pytest.mark.parametrize("items, field, words", [b[1:] for b in BAD_ITEMS], ids=[b[0] for b in BAD_ITEMS])
def test_bad_items_name_the_item(items, field, words):
    with pytest.raises(ConfigError) as e:
        parse_fence_items(items, O, "src")
    assert str(e.value).startswith(f"src: {field}: ") and words in e.value.problem, str(e.value)


def test_polygon_run_faults():
    sq = polygon_items(5001, square(0, 0, 100))
    ex = polygon_items(5002, square(0, 0, 10))
    with pytest.raises(ConfigError) as e:  # a vertex of another kind inside the run
        parse_fence_items(sq[:2] + ex + sq[2:], O)
    assert e.value.field == "item 0" and "holds 2 (items 0-1; item 2 is command 5002" in e.value.problem
    other = list(sq)
    other[2] = FenceItem(5001, 5.0, 0, 0, 0, sq[2].lat_deg, sq[2].lon_deg)
    with pytest.raises(ConfigError) as e:  # a vertex declaring another count
        parse_fence_items(other, O)
    assert "item 2 declares 5 vertices" in e.value.problem
    bowtie = polygon_items(5002, [(0, 0), (100, 100), (100, 0), (0, 100)])
    with pytest.raises(ConfigError) as e:
        parse_fence_items(sq + bowtie, O)
    assert e.value.field == "items 4-7" and "exclusion polygon of 4 vertices is not a simple ring" in e.value.problem
    with pytest.raises(ConfigError) as e:  # groups
        parse_fence_items(sq + polygon_items(5001, square(0, 0, 50), group=1.0), O)
    assert e.value.field == "items 4-7" and "inclusion group 1" in e.value.problem
    mixed = sq[:3] + [FenceItem(5001, 4.0, 2.0, 0, 0, sq[3].lat_deg, sq[3].lon_deg)]
    with pytest.raises(ConfigError, match="every vertex of a polygon carries the same group"):
        parse_fence_items(mixed, O)


# -- properties ----------------------------------------------------------------------------------


@st.composite
def star(draw, max_r: float):
    """A star-shaped ring (ENU m) about its centre: sorted angles with gaps < 180°, radii in [0.3, 1]·max_r."""
    n = draw(st.integers(3, 9))
    gaps = draw(st.lists(st.floats(0.2, 1.0), min_size=n, max_size=n))
    total = sum(gaps)
    if max(gaps) / total >= 0.45:
        gaps = [1.0] * n
        total = float(n)
    a0 = draw(st.floats(0, 2 * math.pi))
    ang = a0 + np.cumsum([0.0] + gaps[:-1]) * (2 * math.pi / total)
    rad = draw(st.lists(st.floats(0.3, 1.0), min_size=n, max_size=n))
    return [(float(max_r * r * math.cos(a)), float(max_r * r * math.sin(a))) for a, r in zip(ang, rad)]


@st.composite
def fences(draw):
    """The items of a valid random fence near O: 0-3 inclusion polygons (star-shaped about O, so that they
    overlap), exclusion polygons and circles anywhere within 8 km, a return point, in a random order."""
    incl = [draw(star(3000.0)) for _ in range(draw(st.integers(0, 3)))]
    excl = []
    for _ in range(draw(st.integers(0 if incl else 1, 3))):
        cx, cy = draw(st.floats(-8000, 8000)), draw(st.floats(-8000, 8000))
        excl.append([(cx + e, cy + n) for e, n in draw(star(800.0))])
    circ = [(draw(st.floats(-8000, 8000)), draw(st.floats(-8000, 8000)), draw(st.floats(1.0, 900.0)))
            for _ in range(draw(st.integers(0, 2)))]
    pieces = ([("incl", r) for r in incl] + [("excl", r) for r in excl] + [("circ", c) for c in circ]
              + [("ret", None)] * draw(st.integers(0, 1)))
    order = draw(st.permutations(range(len(pieces))))
    items = []
    for k in order:
        kind, g = pieces[k]
        if kind in ("incl", "excl"):
            items += polygon_items(5001 if kind == "incl" else 5002, g)
        elif kind == "circ":
            items.append(FenceItem(5004, g[2], 0, 0, 0, *latlon(g[0], g[1])))
        else:
            items.append(FenceItem(5000, 0, 0, 0, 0, *latlon(10.0, 10.0)))
    return items


def runs(items, cmd):
    """The test's own split of items into runs of ``cmd`` vertices (consecutive, param1 each)."""
    out, i = [], 0
    while i < len(items):
        if items[i].command == cmd:
            n = int(items[i].param1)
            out.append(items[i:i + n])
            i += n
        else:
            i += 1
    return out


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(f=fences())
def test_random_valid_fences_round_trip(f):
    items = f
    z = parse_fence_items(items, O)
    ex = runs(items, 5002)
    assert len(z.polygons) == len(ex)
    for zone, run in zip(z.polygons, ex):
        ring = enu(O, [(it.lat_deg, it.lon_deg) for it in run])
        np.testing.assert_allclose(np.asarray(zone.polygon.exterior.coords)[:-1], ring, atol=1e-6)
    circ = [it for it in items if it.command == 5004]
    assert [c.radius_m for c in z.circles] == [it.param1 for it in circ]
    for c, it in zip(z.circles, circ):
        np.testing.assert_allclose([c.east_m, c.north_m], enu(O, [it.lat_deg, it.lon_deg])[0], atol=1e-6)
    inc = [Polygon(enu(O, [(it.lat_deg, it.lon_deg) for it in run])) for run in runs(items, 5001)]
    assert z.fence.n_inclusions == len(inc)
    if not inc:
        assert z.domain is None
    else:  # star-shaped about one centre: the intersection is one polygon around it
        expected = shapely.intersection_all(inc)
        assert z.domain.symmetric_difference(expected).area <= 1e-6 * expected.area
        assert z.domain.contains(Point(0.0, 0.0))
    assert (z.fence.return_point is None) == (not any(it.command == 5000 for it in items))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(f=fences(), data=st.data())
def test_a_truncated_polygon_run_always_errors(f, data):
    items = f
    vertex_at = [i for i, it in enumerate(items) if it.command in (5001, 5002)]
    if not vertex_at:
        return
    drop = data.draw(st.sampled_from(vertex_at))
    with pytest.raises(ConfigError) as e:
        parse_fence_items(items[:drop] + items[drop + 1:], O)
    assert "declares" in e.value.problem and "vertices (param1) but holds" in e.value.problem


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(f=fences(), data=st.data())
def test_a_wrong_vertex_count_always_errors(f, data):
    items = f
    vertex_at = [i for i, it in enumerate(items) if it.command in (5001, 5002)]
    if not vertex_at:
        return
    k = data.draw(st.sampled_from(vertex_at))
    it = items[k]
    wrong = data.draw(st.integers(3, 12).filter(lambda n: n != it.param1))
    bad = list(items)
    bad[k] = FenceItem(it.command, float(wrong), it.param2, 0, 0, it.lat_deg, it.lon_deg)
    with pytest.raises(ConfigError, match="declares"):
        parse_fence_items(bad, O)


junk_number = st.floats(allow_nan=True, allow_infinity=True) | st.integers(-10, 10).map(float)
junk_item = st.builds(FenceItem, st.sampled_from([5000, 5001, 5002, 5003, 5004, 16, -1]),
                      junk_number, junk_number, junk_number, junk_number,
                      st.floats(46.4, 46.6) | junk_number, st.floats(7.4, 7.6) | junk_number,
                      st.sampled_from([None, 0, 3, 1]))


@settings(max_examples=300, deadline=None)
@given(items=st.lists(junk_item, max_size=12))
def test_junk_items_raise_only_config_error(items):
    try:
        parse_fence_items(items, O)
    except ConfigError as e:
        assert "\n" not in str(e)


# -- file formats: faults and sniffing -------------------------------------------------------------


def write(tmp_path: Path, name: str, content) -> Path:
    p = tmp_path / name
    p.write_text(content if isinstance(content, str) else json.dumps(content, indent=1))
    return p


def plan(polygons=(), circles=(), **geofence) -> dict:
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl", "mission": {"items": []},
            "geoFence": {"version": 2, "polygons": list(polygons), "circles": list(circles), **geofence},
            "rallyPoints": {"points": [], "version": 2}}


def qpoly(ring_enu, inclusion=True) -> dict:
    return {"inclusion": inclusion, "version": 1, "polygon": [list(latlon(e, n)) for e, n in ring_enu]}


def test_plan_with_circles_two_inclusions_breach_return_and_rally_points(tmp_path):
    la, lo = latlon(0.0, 0.0)
    obj = plan([qpoly(square(0, 0, 600)), qpoly(square(200, 0, 30), inclusion=False)],
               [{"inclusion": True, "version": 1, "circle": {"center": [la, lo], "radius": 500.0}},
                {"inclusion": False, "version": 1, "circle": {"center": list(latlon(-100, 0)), "radius": 40}}],
               breachReturn=[*latlon(5, 5), 50.0])
    obj["rallyPoints"]["points"] = [[*latlon(-50.0, 20.0), 30.0]]
    z = read_zones(write(tmp_path, "x.json", obj), O)  # a .plan by content, whatever its name
    assert z.fence.format == "qgc-plan" and z.fence.n_inclusions == 2
    # the inscribed polygon of the circle (inside the square): (n/2)·r²·sin(2π/n), a 0.13 % deficit at r = 500 m
    n = len(z.domain.exterior.coords) - 1
    assert z.domain.area == pytest.approx(n / 2 * 500.0 ** 2 * math.sin(2 * math.pi / n), rel=1e-6)
    assert 0.998 * math.pi * 500.0 ** 2 < z.domain.area < math.pi * 500.0 ** 2
    assert len(z.polygons) == 1 and len(z.circles) == 1 and z.circles[0].radius_m == 40.0
    assert z.circles[0].name == "exclusion circle (geoFence.circles[1])"
    assert z.fence.return_point.label == "geoFence.breachReturn"
    (rally,) = z.fence.rally_points
    assert rally.alt_m == 30.0 and (rally.east_m, rally.north_m) == pytest.approx((-50.0, 20.0), abs=1e-6)


BAD_PLANS = [
    ("plan version 2", lambda p: p.update(version=2), "version", "must be 1"),
    ("geofence version 1", lambda p: p["geoFence"].update(version=1), "geoFence.version", "old QGroundControl"),
    ("geofence version 3", lambda p: p["geoFence"].update(version=3), "geoFence.version", "must be 2, got 3"),
    ("no geofence key", lambda p: p.pop("geoFence"), "geoFence", "is missing"),
    ("polygon version 2", lambda p: p["geoFence"]["polygons"][0].update(version=2), "geoFence.polygons[0].version",
     "must be 1"),
    ("inclusion missing", lambda p: p["geoFence"]["polygons"][0].pop("inclusion"), "geoFence.polygons[0].inclusion",
     "must be true"),
    ("lon first", lambda p: p["geoFence"]["polygons"][0]["polygon"][1].reverse(),
     "geoFence.polygons[0].polygon[1]", "km from the origin"),
    ("two vertices", lambda p: p["geoFence"]["polygons"][0]["polygon"].pop() and
     p["geoFence"]["polygons"][0]["polygon"].pop(), "geoFence.polygons[0].polygon", "at least 3"),
    ("vertex not a number", lambda p: p["geoFence"]["polygons"][0]["polygon"][2].__setitem__(0, "46.5"),
     "geoFence.polygons[0].polygon[2][0]", "must be a number"),
    ("home-centred circle", lambda p: p["geoFence"]["circles"].append(
        {"inclusion": True, "version": 2, "homeCentered": True, "circle": {"center": [46.5, 7.5], "radius": 9}}),
     "geoFence.circles[0].version", "centred on the vehicle's home"),
    ("circle radius 0", lambda p: p["geoFence"]["circles"].append(
        {"inclusion": False, "version": 1, "circle": {"center": [46.5, 7.5], "radius": 0}}),
     "geoFence.circles[0].circle.radius", "(0, 100000]"),
    ("file type", lambda p: p.update(fileType="GeoFence"), "fileType", 'must be "Plan"'),
    ("self-crossing", lambda p: p["geoFence"]["polygons"][0]["polygon"].__setitem__(
        slice(None), [list(latlon(e, n)) for e, n in [(0, 0), (100, 100), (100, 0), (0, 100)]]),
     "geoFence.polygons[0].polygon", "inclusion polygon of 4 vertices is not a simple ring"),
]


@pytest.mark.parametrize("mutate, field, words", [b[1:] for b in BAD_PLANS], ids=[b[0] for b in BAD_PLANS])
def test_bad_plans_name_the_json_path(tmp_path, mutate, field, words):
    obj = plan([qpoly(square(0, 0, 300))])
    mutate(obj)
    path = write(tmp_path, "bad.plan", obj)
    with pytest.raises(ConfigError) as e:
        read_zones(path, O)
    assert str(e.value).startswith(f"{path}: {field}: ") and words in e.value.problem, str(e.value)


def wpl(*rows) -> str:
    lines = ["QGC WPL 110"]
    for i, (cmd, p1, la, lo) in enumerate(rows):
        lines.append("\t".join(map(str, [i, int(i == 0), 0 if cmd == 16 else 3, cmd, p1, 0, 0, 0, la, lo, 0, 1])))
    return "\r\n".join(lines) + "\r\n"


def wpl_square(h=200.0, cmd=5001):
    return [(cmd, 4, *latlon(e, n)) for e, n in square(0, 0, h)]


def test_wpl_circles_return_point_and_rally(tmp_path):
    home = (16, 0, *latlon(1, 1))
    rows = [home, (5000, 0, *latlon(2, 2)), *wpl_square(), (5004, 30.0, *latlon(50, 50)), (5100, 0, *latlon(3, 3))]
    z = read_zones(write(tmp_path, "f.txt", wpl(*rows)), O)
    assert z.fence.home.label == "item 0 (home)" and z.fence.return_point.label == "item 1"
    assert len(z.circles) == 1 and z.circles[0].name == "exclusion circle (item 6)"
    assert len(z.fence.rally_points) == 1 and z.fence.skipped == ()
    assert z.domain.area == pytest.approx(400.0 ** 2, rel=1e-6)


BAD_WPL = [
    ("waypoint between fence items", wpl((16, 0, 46.5, 7.5), *wpl_square()[:2], (16, 0, 46.5, 7.5),
                                         *wpl_square()[2:]), "item 3", "lies between fence items"),
    ("mission only", wpl((16, 0, 46.5, 7.5), (22, 0, 46.5, 7.5), (16, 0, 46.51, 7.5)), "file", "no fence items"),
    ("index gap", wpl(*wpl_square()).replace("\n2\t", "\n5\t"), "line 4", "item index 5 follows 1"),
    ("version", "QGC WPL 120\n", "line 1", "only 'QGC WPL 110'"),
    ("columns", "QGC WPL 110\n0\t0\t3\t5001\t4\n", "line 2", "has 5 columns, expected 12"),
    ("bad number", wpl(*wpl_square()).replace("\t4\t", "\tfour\t", 1), "line 2", "column param1"),
    ("local frame", wpl(*wpl_square()).replace("\t3\t5001", "\t1\t5001"), "item 0", "not a global frame"),
    ("header only", "QGC WPL 110\n", "file", "holds no items"),
]


@pytest.mark.parametrize("text, field, words", [b[1:] for b in BAD_WPL], ids=[b[0] for b in BAD_WPL])
def test_bad_wpl_files(tmp_path, text, field, words):
    path = write(tmp_path, "f.waypoints", text)
    with pytest.raises(ConfigError) as e:
        read_zones(path, O)
    assert str(e.value).startswith(f"{path}: {field}: ") and words in e.value.problem, str(e.value)


def legacy(points) -> str:
    return "".join(f"{la:.7f}\t{lo:.7f}\n" for la, lo in points)


def test_legacy_comments_and_blank_lines(tmp_path):
    ring = [latlon(e, n) for e, n in square(0, 0, 300)]
    text = "# a fence\n\n" + legacy([latlon(0, 0), *ring, ring[0]]).replace("\t", "  ")
    z = read_zones(write(tmp_path, "f.fence", text), O)
    assert z.domain.area == pytest.approx(600.0 ** 2, rel=1e-5) and z.fence.return_point.label == "line 3"


BAD_LEGACY = [
    ("not closed", lambda r: legacy([latlon(0, 0), *r]), "line 5", "is not closed"),
    # a plain closed vertex list without a return point: its first vertex would be taken for one
    ("no return point", lambda r: legacy([*r, r[0]]), "line 5", "is not closed"),
    ("too few", lambda r: legacy([latlon(0, 0), r[0], r[1], r[0]]), "file", "holds 4 point(s)"),
    ("bad line", lambda r: legacy([latlon(0, 0), *r, r[0]]) + "46.5 7.5 100\n", "line 7", "expected 'lat lon'"),
]


@pytest.mark.parametrize("make, field, words", [b[1:] for b in BAD_LEGACY], ids=[b[0] for b in BAD_LEGACY])
def test_bad_legacy_lists(tmp_path, make, field, words):
    ring = [latlon(e, n) for e, n in square(0, 0, 300)]
    path = write(tmp_path, "f.txt", make(ring))
    with pytest.raises(ConfigError) as e:
        read_zones(path, O)
    assert str(e.value).startswith(f"{path}: {field}: ") and words in e.value.problem, str(e.value)


def test_text_that_is_no_airspace_file_is_named(tmp_path):
    path = write(tmp_path, "z.geojson", "lat,lon\n46.5,7.5\n")
    with pytest.raises(ConfigError) as e:
        read_zones(path, O)
    assert e.value.field == "line 1" and "not an airspace file" in e.value.problem


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(head=st.sampled_from(["QGC WPL 110\n", "46.5 7.5\n", '{"fileType": "Plan", "version": 1, ']),
       body=st.text(alphabet="0123456789.-\t \n5#", max_size=200))
def test_junk_fence_text_raises_only_config_error(tmp_path, head, body):
    p = tmp_path / "junk.txt"
    p.write_text(head + body)
    try:
        read_zones(p, O)
    except ConfigError as e:
        assert "\n" not in str(e)
