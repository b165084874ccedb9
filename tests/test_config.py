"""Planner TOML loading: values, one error per fault naming file and dotted field, --zones."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon

from cpgplan.airspace.planar import CircleZone
from cpgplan.arcs.cubic import ArcSettings
from cpgplan.config import NamedQuery, PlannerConfig, load_config
from cpgplan.errors import ConfigError
from cpgplan.geodesy import GeoOrigin
from cpgplan.airspace.geojson import local_to_lonlat
from cpgplan.graph.nodes import NodeRules
from cpgplan.graph.sigma import Sigma
from scenarios import SHARED_DATA

DATA = SHARED_DATA / "geojson"

BASE = """\
[origin]
lat_deg = 44.49
lon_deg = 11.34

[airspace]
margin_m = 50.0
domain = [[-4000, -3000], [5000, -3000], [5000, 5000], [-4000, 5000]]

[[airspace.circle]]
name = "A"
center = [0.0, 1000.0]
radius_m = 1200.0

[[airspace.circle]]
name = "A2"
center = [-3000.0, 4000.0]
radius_m = 300.0

[[airspace.polygon]]
name = "B1"
exterior = [[1000, -2500], [4000, -2500], [4000, -500]]
holes = [[[3000, -2300], [3800, -2300], [3800, -1000]]]

[nodes]
directions = 36
grid_spacing_m = 900
min_separation_m = 300
compat_distance_m = 50

[sigma]
max_chord_m = 5000

[[query]]
name = "psi10"
from = [-2000, -1000, 80.0]
to = [3000, 3000, 80.0]

[companion]
rate_hz = 10
[companion.link]
url = "udp:127.0.0.1:14550"
"""


def write(tmp_path: Path, text: str, name: str = "cfg.toml") -> Path:
    p = tmp_path / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def test_valid_config_loads_expected_values(tmp_path):
    cfg = load_config(write(tmp_path, BASE))
    assert isinstance(cfg, PlannerConfig) and cfg.path == tmp_path / "cfg.toml"
    a = cfg.airspace
    assert a.origin == GeoOrigin(44.49, 11.34, 0.0)
    assert a.margin_m == 50.0
    assert a.bounds == (-4000.0, -3000.0, 5000.0, 5000.0) and a.domain.area == 9000.0 * 8000.0
    assert a.circles == (CircleZone(0.0, 1000.0, 1200.0, "A"), CircleZone(-3000.0, 4000.0, 300.0, "A2"))
    (b,) = a.polygons
    assert b.name == "B1" and len(b.polygon.interiors) == 1
    assert b.polygon.area == pytest.approx(3000 * 2000 / 2 - 800 * 1300 / 2)
    # the margin inflates zones (not the domain): 1230 m from A's centre is blocked, 1260 m is free
    assert a.clearance(np.array([[0.0, 1000 + 1230.0], [0.0, 1000 + 1260.0]])) == pytest.approx([-20.0, 10.0])
    assert cfg.nodes == NodeRules(directions=36, grid_spacing_m=900.0, min_separation_m=300.0, compat_distance_m=50.0)
    assert cfg.sigma == Sigma(max_chord_m=5000.0, max_turn_deg=70.0, tangent_margin_deg=10.0)
    assert cfg.arcs == ArcSettings(order=3)
    (q,) = cfg.queries
    assert isinstance(q, NamedQuery) and q.name == "psi10"
    assert (q.start.east_m, q.start.north_m, q.goal.east_m, q.goal.north_m) == (-2000.0, -1000.0, 3000.0, 3000.0)
    assert q.start.psi == pytest.approx(math.radians(10.0)) and q.goal.heading_deg == pytest.approx(80.0)
    assert cfg.companion == {"rate_hz": 10, "link": {"url": "udp:127.0.0.1:14550"}}


def test_optional_sections_and_keys_take_their_defaults(tmp_path):
    text = """
[origin]
lat_deg = -33.9
lon_deg = 151.2
alt_m = 12.5
[airspace]
domain = [[0, 0], [100, 0], [100, 100], [0, 100], [0, 0]]
[nodes]
directions = 8
contour_offset_m = 0
contour_spacing_m = 40
explicit = [[10, 10], [90, 90.5]]
[sigma]
max_chord_m = 60
max_turn_deg = 180
tangent_margin_deg = 0
[arcs]
order = 5
"""
    cfg = load_config(write(tmp_path, text))
    assert cfg.airspace.origin == GeoOrigin(-33.9, 151.2, 12.5)
    assert cfg.airspace.margin_m == 0.0 and cfg.airspace.n_zones == 0
    assert cfg.nodes == NodeRules(directions=8, contour_offset_m=0.0, contour_spacing_m=40.0,
                                  explicit=((10.0, 10.0), (90.0, 90.5)))
    assert cfg.sigma == Sigma(60.0, 180.0, 0.0)
    assert cfg.arcs.order == 5 and cfg.queries == () and cfg.companion == {}


def sub(old: str, new: str):
    def f(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, 1)
    return f


def add(extra: str):
    return lambda text: text + extra


ORIGIN = "[origin]\nlat_deg = 44.49\nlon_deg = 11.34\n"


BAD = [
    ("unknown top-level section", add("\n[planner]\nx = 1\n"), "planner", "unknown key"),
    ("unknown nested key", sub("max_chord_m = 5000", "max_chord_m = 5000\nmax_chord = 4"), "sigma.max_chord",
     "allowed in sigma: max_chord_m"),
    ("unknown key in array table", sub('radius_m = 300.0', 'radius_m = 300.0\nradius = 3'),
     "airspace.circle[1].radius", "unknown key"),
    ("missing origin", sub(ORIGIN, ""), "origin", "missing"),
    ("missing lat", sub("lat_deg = 44.49\n", ""), "origin.lat_deg", "missing; must be a number in [-90, 90]"),
    ("lat out of range", sub("lat_deg = 44.49", "lat_deg = 95"), "origin.lat_deg", "got 95"),
    ("radius mistyped", sub("radius_m = 300.0", 'radius_m = "12"'), "airspace.circle[1].radius_m",
     'must be a number > 0, got "12"'),
    ("radius negative", sub("radius_m = 300.0", "radius_m = -5"), "airspace.circle[1].radius_m",
     "must be a number > 0, got -5"),
    ("radius zero", sub("radius_m = 1200.0", "radius_m = 0"), "airspace.circle[0].radius_m", "got 0"),
    ("centre infinite", sub("center = [0.0, 1000.0]", "center = [inf, 1000.0]"), "airspace.circle[0].center",
     "finite"),
    ("bow-tie polygon", sub("exterior = [[1000, -2500], [4000, -2500], [4000, -500]]",
                            "exterior = [[1000, -2500], [4000, -500], [4000, -2500], [1000, -500]]"),
     "airspace.polygon[0].exterior", "Self-intersection"),
    ("polygon point with 3 numbers", sub("[4000, -2500], [4000, -500]]", "[4000, -2500, 0], [4000, -500]]"),
     "airspace.polygon[0].exterior[1]", "[east_m, north_m]"),
    ("hole outside exterior", sub("holes = [[[3000, -2300], [3800, -2300], [3800, -1000]]]",
                                  "holes = [[[0, 0], [10, 0], [10, 10]]]"), "airspace.polygon[0]", "hole"),
    ("domain of 2 points", sub("domain = [[-4000, -3000], [5000, -3000], [5000, 5000], [-4000, 5000]]",
                               "domain = [[-4000, -3000], [5000, -3000]]"), "airspace.domain",
     "at least 3 distinct vertices, got 2"),
    ("domain and domain_geojson", sub("margin_m = 50.0", 'margin_m = 50.0\ndomain_geojson = "d.geojson"'),
     "airspace.domain_geojson", "not both"),
    ("no domain at all", sub("domain = [[-4000, -3000], [5000, -3000], [5000, 5000], [-4000, 5000]]", ""),
     "airspace.domain", "missing"),
    ("missing zones file", sub("margin_m = 50.0", 'margin_m = 50.0\nzones_geojson = ["nope.geojson"]'),
     "airspace.zones_geojson[0]", "no such file"),
    ("zones_geojson not a list", sub("margin_m = 50.0", 'margin_m = 50.0\nzones_geojson = "z.geojson"'),
     "airspace.zones_geojson", "list of file names"),
    ("negative margin", sub("margin_m = 50.0", "margin_m = -1"), "airspace.margin_m", ">= 0"),
    ("float directions", sub("directions = 36", "directions = 36.0"), "nodes.directions",
     "must be an integer >= 1, got 36.0"),
    ("boolean spacing", sub("grid_spacing_m = 900", "grid_spacing_m = true"), "nodes.grid_spacing_m", "got true"),
    ("contour offset alone", sub("grid_spacing_m = 900", "contour_offset_m = 100"), "nodes.contour_spacing_m",
     "needs nodes.contour_spacing_m"),
    ("no position rule", sub("grid_spacing_m = 900\n", ""), "nodes", "no node positions"),
    ("NaN chord", sub("max_chord_m = 5000", "max_chord_m = nan"), "sigma.max_chord_m", "got nan"),
    ("turn zero", sub("max_chord_m = 5000", "max_chord_m = 5000\nmax_turn_deg = 0"), "sigma.max_turn_deg",
     "(0, 180]"),
    ("tangent margin 90", sub("max_chord_m = 5000", "max_chord_m = 5000\ntangent_margin_deg = 90"),
     "sigma.tangent_margin_deg", "[0, 90)"),
    ("order 2", add("\n[arcs]\norder = 2\n"), "arcs.order", ">= 3"),
    ("query as a table", sub("[[query]]", "[query]"), "query", "[[query]]"),
    ("query start inside a zone", sub("from = [-2000, -1000, 80.0]", "from = [100, 900, 80.0]"), "query[0].from",
     "inside no-fly zone 'A'"),
    ("query start inside the margin", sub("from = [-2000, -1000, 80.0]", "from = [0, 2230, 80.0]"),
     "query[0].from", "inflated by margin_m = 50 m"),
    ("query start inside a polygon zone", sub("from = [-2000, -1000, 80.0]", "from = [2000, -2000, 0]"),
     "query[0].from", "'B1'"),
    ("query goal outside the domain", sub("to = [3000, 3000, 80.0]", "to = [6000, 3000, 80.0]"), "query[0].to",
     "outside the domain"),
    ("query pose of 2 numbers", sub("to = [3000, 3000, 80.0]", "to = [3000, 3000]"), "query[0].to",
     "[east_m, north_m, heading_deg]"),
    ("query missing to", sub("to = [3000, 3000, 80.0]\n", ""), "query[0].to", "missing"),
    ("duplicate query name", add('\n[[query]]\nname = "psi10"\nfrom = [-2000, -1000, 0]\nto = [3000, 3000, 0]\n'),
     "query[1].name", "duplicate"),
    ("companion not a table",
     lambda t: "companion = 3\n" + sub('[companion]\nrate_hz = 10\n[companion.link]\nurl = "udp:127.0.0.1:14550"\n',
                                      "")(t), "companion", "must be a table"),
    ("bad TOML syntax", sub("directions = 36", "directions = = 36"), "line 25, column 14", "TOML syntax error"),
    ("duplicate TOML key", sub("directions = 36", "directions = 36\ndirections = 37"), "line 26, column 16",
     "TOML syntax error"),
]


@pytest.mark.parametrize("mutate, field, words", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_config_names_file_and_field(tmp_path, mutate, field, words):
    path = write(tmp_path, mutate(BASE))
    with pytest.raises(ConfigError) as e:
        load_config(path)
    assert str(e.value).startswith(f"{path}: {field}: "), str(e.value)
    assert e.value.source == str(path) and e.value.field == field
    assert words in e.value.problem, str(e.value)


def test_missing_config_file(tmp_path):
    path = tmp_path / "configs" / "nope.toml"
    with pytest.raises(ConfigError) as e:
        load_config(path)
    assert str(e.value).startswith(f"{path}: file: no such file")


def test_error_message_example_format(tmp_path):
    path = write(tmp_path, sub("radius_m = 300.0", "radius_m = -5")(BASE), "x.toml")
    with pytest.raises(ConfigError) as e:
        load_config(path)
    assert str(e.value) == f"{path}: airspace.circle[1].radius_m: must be a number > 0, got -5"


# -- GeoJSON zones and --zones ---------------------------------------------------------------

O = GeoOrigin(44.49, 11.34, 0.0)


def ring_ll(xy) -> list:
    xy = np.asarray(xy, float)
    return local_to_lonlat(O, xy[:, 0], xy[:, 1]).tolist()


def poly_feature(xy, **props) -> dict:
    return {"type": "Feature", "properties": props, "geometry": {"type": "Polygon", "coordinates": [ring_ll(xy)]}}


def write_json(path: Path, *features) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"type": "FeatureCollection", "features": list(features)}))
    return path


ZONE_C = [(-1000, 3500), (0, 3500), (0, 4500), (-1000, 4500)]
BIG_DOMAIN = [(-6000, -6000), (7000, -6000), (7000, 7000), (-6000, 7000)]


def test_zones_files_replace_the_configured_zones(tmp_path):
    cfg_path = write(tmp_path, BASE)
    z = write_json(tmp_path / "z.geojson", poly_feature(ZONE_C, name="C"))
    cfg = load_config(cfg_path, zones_files=[z])
    a = cfg.airspace
    assert a.circles == () and [p.name for p in a.polygons] == ["C"]
    assert a.polygons[0].polygon.area == pytest.approx(1e6, rel=1e-6)
    assert a.domain.area == 9000.0 * 8000.0  # no role=domain feature: the configured domain stays
    assert a.margin_m == 50.0


def test_zones_file_with_a_domain_replaces_the_domain_too(tmp_path):
    cfg_path = write(tmp_path, BASE)
    z1 = write_json(tmp_path / "z1.geojson", poly_feature(ZONE_C, name="C"))
    z2 = write_json(tmp_path / "z2.geojson", poly_feature(BIG_DOMAIN, role="domain"),
                    {"type": "Feature", "properties": {"name": "P", "radius_m": 100.0},
                     "geometry": {"type": "Point", "coordinates": ring_ll([(6000, 6000)])[0]}})
    a = load_config(cfg_path, zones_files=[z1, z2]).airspace
    assert a.domain.area == pytest.approx(13000.0 ** 2, rel=1e-6)
    assert [p.name for p in a.polygons] == ["C"] and [c.name for c in a.circles] == ["P"]
    assert math.hypot(a.circles[0].east_m - 6000, a.circles[0].north_m - 6000) < 1e-3


def test_two_zones_files_with_domains_are_refused(tmp_path):
    cfg_path = write(tmp_path, BASE)
    z1 = write_json(tmp_path / "z1.geojson", poly_feature(BIG_DOMAIN, role="domain"))
    z2 = write_json(tmp_path / "z2.geojson", poly_feature(BIG_DOMAIN, role="domain"))
    with pytest.raises(ConfigError) as e:
        load_config(cfg_path, zones_files=[z1, z2])
    assert str(e.value).startswith(f"{z2}: ") and str(z1) in str(e.value)


def test_replaced_zones_still_check_the_queries(tmp_path):
    cfg_path = write(tmp_path, BASE)
    z = write_json(tmp_path / "z.geojson", poly_feature([(-2500, -1500), (-1500, -1500), (-1500, -500)], name="Q"))
    with pytest.raises(ConfigError) as e:
        load_config(cfg_path, zones_files=[z])
    assert str(e.value).startswith(f"{cfg_path}: query[0].from: ") and "'Q'" in str(e.value)


def test_zones_file_errors_name_the_zones_file(tmp_path):
    cfg_path = write(tmp_path, BASE)
    z = write_json(tmp_path / "z.geojson", {"type": "Feature", "properties": {},
                                            "geometry": {"type": "LineString", "coordinates": [[11.3, 44.4]] * 2}})
    with pytest.raises(ConfigError) as e:
        load_config(cfg_path, zones_files=[z])
    assert str(e.value).startswith(f"{z}: features[0].geometry: LineString is not supported")


def test_zones_geojson_adds_zones_relative_to_the_config(tmp_path, monkeypatch):
    cfg_path = write(tmp_path, sub("margin_m = 50.0", 'margin_m = 50.0\nzones_geojson = ["zones/c.geojson"]')(BASE),
                     "sub/cfg.toml")
    write_json(tmp_path / "sub" / "zones" / "c.geojson", poly_feature(ZONE_C, name="C"))
    monkeypatch.chdir(tmp_path)
    a = load_config(Path("sub/cfg.toml")).airspace
    assert [c.name for c in a.circles] == ["A", "A2"] and [p.name for p in a.polygons] == ["B1", "C"]
    assert cfg_path.exists()


def test_domain_geojson(tmp_path):
    no_domain = sub("domain = [[-4000, -3000], [5000, -3000], [5000, 5000], [-4000, 5000]]",
                    'domain_geojson = "area.geojson"')(BASE)
    cfg_path = write(tmp_path, no_domain)
    write_json(tmp_path / "area.geojson", poly_feature(BIG_DOMAIN, role="domain"))
    assert load_config(cfg_path).airspace.domain.area == pytest.approx(13000.0 ** 2, rel=1e-6)

    # a domain file that also holds zones must be listed in zones_geojson, or the zones would be dropped
    write_json(tmp_path / "area.geojson", poly_feature(BIG_DOMAIN, role="domain"), poly_feature(ZONE_C, name="C"))
    with pytest.raises(ConfigError) as e:
        load_config(cfg_path)
    assert str(e.value).startswith(f"{cfg_path}: airspace.domain_geojson: ") and "zones_geojson" in str(e.value)
    both = sub('domain_geojson = "area.geojson"', 'domain_geojson = "area.geojson"\nzones_geojson = ["area.geojson"]')
    a = load_config(write(tmp_path, both(no_domain))).airspace
    assert a.domain.area == pytest.approx(13000.0 ** 2, rel=1e-6) and [p.name for p in a.polygons] == ["B1", "C"]

    write_json(tmp_path / "area.geojson", poly_feature(ZONE_C, name="C"))
    with pytest.raises(ConfigError, match=r"airspace\.domain_geojson: area\.geojson has no feature"):
        load_config(write(tmp_path, no_domain))


def test_zones_geojson_with_a_domain_feature_is_refused(tmp_path):
    cfg_path = write(tmp_path, sub("margin_m = 50.0", 'margin_m = 50.0\nzones_geojson = ["z.geojson"]')(BASE))
    write_json(tmp_path / "z.geojson", poly_feature(BIG_DOMAIN, role="domain"))
    with pytest.raises(ConfigError) as e:
        load_config(cfg_path)
    assert str(e.value).startswith(f"{cfg_path}: airspace.zones_geojson[0]: ") and "domain_geojson" in str(e.value)


def test_ed269_file_as_zones_file(tmp_path):
    path = DATA / "swiss_uas_zones_ed269_sample.json"
    if not path.exists():
        pytest.skip(f"real-world data file {path} is not present (CPG_SHARED_DATA, tests/scenarios.py)")
    text = sub(ORIGIN, "[origin]\nlat_deg = 46.215\nlon_deg = 6.168\n")(BASE)
    a = load_config(write(tmp_path, text), zones_files=[path]).airspace
    assert [p.name for p in a.polygons] == ["LSXX City Sample"] and a.circles == ()
    assert Polygon(a.polygons[0].polygon.exterior).contains(Polygon([(0, 0), (1, 0), (0, 1)]))


# -- issue 27: zones far outside the domain (a national file about a small site) ---------------------------------
from scenarios import SMALL_RULES_TOML  # noqa: E402

FAR_ORIGIN = (47.3977, 8.5456, 408.0)
FAR_CONFIG = f"""
[origin]
lat_deg = {FAR_ORIGIN[0]}
lon_deg = {FAR_ORIGIN[1]}
alt_m = {FAR_ORIGIN[2]}

[airspace]
margin_m = 50.0
domain = [[0, 0], [1000, 0], [1000, 800], [0, 800]]
""" + SMALL_RULES_TOML
FAR_DOMAIN = Polygon([(0, 0), (1000, 0), (1000, 800), (0, 800)])
# name → (ENU m box (e0, n0, e1, n1) or circle (e, n, radius)): inside, across the east edge, 30 m and
# 80 m outside it (the margin is 50 m), 500 km east, a circle across the west edge and one 300 km north
FAR_ZONES = {"inside": (400, 300, 500, 400), "edge": (950, 350, 1100, 450), "near": (1030, 100, 1200, 200),
             "beyond": (1080, 600, 1200, 700), "far": (500_000, 0, 500_500, 500), "edge circle": (-50, 400, 100),
             "far circle": (0, 300_000, 2000)}


def _lonlat_of(e, n) -> list:
    """[lon, lat] deg of the local ENU point (e, n) m on the origin's tangent plane (pymap3d)."""
    import pymap3d

    lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, *FAR_ORIGIN)
    return [float(lon), float(lat)]


def far_zones_file(path: Path) -> Path:
    feats = []
    for name, z in FAR_ZONES.items():
        if len(z) == 4:
            e0, n0, e1, n1 = z
            ring = [_lonlat_of(e, n) for e, n in [(e0, n0), (e1, n0), (e1, n1), (e0, n1), (e0, n0)]]
            feats.append({"type": "Feature", "properties": {"name": name},
                          "geometry": {"type": "Polygon", "coordinates": [ring]}})
        else:
            feats.append({"type": "Feature", "properties": {"name": name, "radius_m": z[2]},
                          "geometry": {"type": "Point", "coordinates": _lonlat_of(z[0], z[1])}})
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    return path


def shapes_in_file(path: Path) -> dict:
    """name → the zone as a shapely shape in local ENU m, parsed here (shapely.geometry.shape, pymap3d),
    not by cpgplan: circles as 1024-gons."""
    import pymap3d
    import shapely
    from shapely.geometry import shape

    def to_enu(lonlat):  # (k, 2) [lon, lat] deg → (k, 2) ENU m at the origin's altitude
        e, n, _u = pymap3d.geodetic2enu(lonlat[:, 1], lonlat[:, 0], FAR_ORIGIN[2], *FAR_ORIGIN)
        return np.column_stack([e, n])

    out = {}
    for f in json.loads(path.read_text())["features"]:
        g = shapely.transform(shape(f["geometry"]), to_enu)
        out[f["properties"]["name"]] = g.buffer(f["properties"]["radius_m"], 256) if "radius_m" in f["properties"] else g
    return out


def test_zones_wholly_outside_the_domain_with_their_margin_are_dropped_and_counted(tmp_path):
    zones = far_zones_file(tmp_path / "national.geojson")
    cfg = load_config(write(tmp_path, FAR_CONFIG), zones_files=[zones])
    shapes = shapes_in_file(zones)
    want = {name for name, s in shapes.items() if FAR_DOMAIN.distance(s) <= 50.0}
    assert want == {"inside", "edge", "near", "edge circle"}  # the file is what this test means it to be
    a = cfg.airspace
    assert {z.name for z in a.polygons} | {c.name for c in a.circles} == want
    assert cfg.far_zones == 3
    assert cfg.far_zones_note == ("dropped 3 of 7 zones: wholly outside the domain (farther than margin_m = 50 m "
                                  "from it), they cannot touch a path")
    # and nothing changes inside the domain: its clearance is the one to every zone of the file, computed
    # here with shapely (clipped at -margin: inside a zone, cpgplan gives circles their depth, polygons 0)
    import shapely

    g = np.stack(np.meshgrid(np.linspace(5, 995, 100), np.linspace(5, 795, 80)), -1).reshape(-1, 2)
    pts = shapely.points(g)
    ref = np.minimum(shapely.distance(FAR_DOMAIN.boundary, pts), shapely.distance(shapely.union_all(list(shapes.values())),
                                                                                    pts)) - 50.0
    np.testing.assert_allclose(np.maximum(a.clearance(g), -50.0), ref, atol=1e-3)  # 1024-gon circles here


def test_a_graph_built_with_the_far_zones_still_loads_and_is_refused_with_the_rebuild_message(tmp_path, capsys):
    """A graph built before zones were dropped (its airspace holds the far ones) opens as before;
    `cpgplan plan --config` and `companion run` refuse it with the message that says to rebuild, and
    accept the graph built now, whose zones they check against the same config."""
    from companion.cli import main as companion_main
    from cpgplan.airspace.planar import Airspace
    from cpgplan.cli import main
    from cpgplan.graph.build import build_graph
    from cpgplan.graph.storage import CoreGraph
    from scenarios import SMALL_RULES, SMALL_SIGMA

    zones = far_zones_file(tmp_path / "national.geojson")
    cfg_path = write(tmp_path, FAR_CONFIG)
    cfg = load_config(cfg_path, zones_files=[zones])
    a = cfg.airspace
    with_far = Airspace(origin=a.origin, domain=a.domain, margin_m=a.margin_m,
                        polygons=a.polygons + tuple(z for z in _all_zones(cfg_path, zones).polygons
                                                    if z.name in ("beyond", "far")),
                        circles=a.circles + tuple(c for c in _all_zones(cfg_path, zones).circles if c.name == "far circle"))
    old, _ = build_graph(with_far, SMALL_RULES, SMALL_SIGMA, workers=1)
    old_path = old.save(tmp_path / "old.npz")
    back = CoreGraph.load(old_path)
    back.verify()
    assert back.airspace.n_zones == 7
    new_path = tmp_path / "new.npz"
    assert main(["build", str(cfg_path), "--zones", str(zones), "-o", str(new_path), "--no-progress",
                 "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "dropped 3 of 7 zones: wholly outside the domain" in out and "airspace: 4 zones" in out
    pose = ["--from", "100,700,90", "--to", "900,700,90"]
    assert main(["plan", str(old_path), "--config", str(cfg_path), "--zones", str(zones), *pose]) == 2
    assert "rebuild it with `cpgplan build CONFIG -o GRAPH`" in capsys.readouterr().err
    assert main(["plan", str(new_path), "--config", str(cfg_path), "--zones", str(zones), *pose]) == 0
    run = ["run", "--config", str(cfg_path), "--zones", str(zones), "--connect", "udpin:127.0.0.1:0",
           "--duration", "0.2", "--no-record", "--target", "900,700,90"]
    assert companion_main([*run, "--graph", str(old_path)]) == 2
    err = capsys.readouterr().err
    assert "refusing to fly" in err and "rebuild it" in err
    assert companion_main([*run, "--graph", str(new_path)]) == 0
    assert "dropped 3 of 7 zones" in capsys.readouterr().out


def _all_zones(cfg_path, zones):
    from cpgplan.airspace.readers import read_zones

    return read_zones(zones, load_config(cfg_path).origin)


def test_the_plan_view_frames_the_domain_not_the_far_zones(tmp_path, monkeypatch):
    """`cpgplan plot` of a graph whose airspace still holds a zone 500 km away: the axes are the
    domain's bounds and a 3 % pad, read from the figure as it is saved."""
    import matplotlib.figure

    from cpgplan.airspace.planar import Airspace
    from cpgplan.cli import main
    from cpgplan.graph.build import build_graph
    from scenarios import SMALL_RULES, SMALL_SIGMA

    zones = far_zones_file(tmp_path / "national.geojson")
    cfg_path = write(tmp_path, FAR_CONFIG)
    every = _all_zones(cfg_path, zones)
    a = load_config(cfg_path).airspace
    g, _ = build_graph(Airspace(origin=a.origin, domain=a.domain, margin_m=a.margin_m, polygons=every.polygons,
                                circles=every.circles), SMALL_RULES, SMALL_SIGMA, workers=1)
    path = g.save(tmp_path / "g.npz")
    seen = []
    save = matplotlib.figure.Figure.savefig

    def record(fig, *args, **kw):
        seen.append([(ax.get_xlim(), ax.get_ylim()) for ax in fig.axes])
        return save(fig, *args, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", record)
    assert main(["plot", str(path), "--from", "100,700,90", "--to", "900,700,90", "-o", str(tmp_path / "p.png")]) == 0
    ((xlim, ylim),) = seen[0]
    pad = 0.03 * 1000.0
    assert xlim == pytest.approx((-pad, 1000.0 + pad)) and ylim == pytest.approx((-pad, 800.0 + pad))
    assert (tmp_path / "p.png").stat().st_size > 10_000
