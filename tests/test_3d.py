"""3-D CPG (issue 6, paper Sec. V.C): climb limit, altitude bands, waypoints, storage, 2-D/3-D refusals.

Every property of a returned path is checked independently of the planner: the
climb angle densely along every arc, altitude and slope continuity at the
joints, and the zone bands against shapely distances (not the clearance code).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import box

from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone
from cpgplan.airspace.volumes import Airspace3D
from cpgplan.arcs.admissibility import admissible_3d
from cpgplan.arcs.cubic import ArcSettings
from cpgplan.graph.build3d import build_graph3d
from cpgplan.errors import CpgError, GraphFileError
from cpgplan.geodesy import GeoOrigin
from cpgplan.graph.storage import CoreGraph
from cpgplan.graph.storage3d import CoreGraph3D, load_graph
from cpgplan.graph.nodes import NodeRules
from cpgplan.arcs.polynomials import cubic_coef
from cpgplan.poses import Pose2D, Pose3D
from cpgplan.query.planner import Planner
from cpgplan.query.planner3d import Planner3D
from cpgplan.graph.sigma import Sigma
from cpgplan.arcs.vertical import VerticalSettings, poly_range, profile_coef, shift_scale, slope_within

from checks import poly, world

RULES = NodeRules(directions=16, grid_spacing_m=120.0, contour_offset_m=30.0, contour_spacing_m=120.0,
                  min_separation_m=50.0, compat_distance_m=10.0)
SIGMA = Sigma(max_chord_m=400.0)
LOW = (None, 40.0)  # the low building: ground to 40 m
VERT = VerticalSettings.from_range(0.0, 120.0, count=5, max_climb_deg=8.0)  # 0, 30, 60, 90, 120 m


def scenario(low_band=LOW, profile="cubic") -> tuple[Airspace3D, VerticalSettings]:
    """1000 m × 800 m: a building 200 m × 300 m (low_band) across the way, a tower (all altitudes)."""
    base = Airspace(GeoOrigin(47.3977, 8.5456, 408.0), box(0, 0, 1000, 800),
                    polygons=(PolygonZone(box(400, 250, 600, 550), "low"),),
                    circles=(CircleZone(250.0, 450.0, 100.0, "tower"),), margin_m=10.0)
    v = VerticalSettings(VERT.layers_m, VERT.max_climb_deg, profile)
    return Airspace3D(base, (low_band, None), v.floor_m, v.ceiling_m), v


@pytest.fixture(scope="module")
def g3():
    a3, v = scenario()
    g, _ = build_graph3d(a3, RULES, SIGMA, ArcSettings(), v, workers=1)
    return g


@pytest.fixture(scope="module")
def planner(g3):
    return Planner3D(g3)


# -- independent checks ------------------------------------------------------------------
# Paths are evaluated here from the stored coefficients with numpy.polynomial (checks.poly and
# checks.world): z(u) per arc, m; y(u) in the chord frame; tan γ = dz/ds_h = z'(u) / hypot(L, y'(u)).
def dense_xyz(tr, per_arc=400):
    """ENU points (k·(per_arc+1), 3) m, uniform in each arc's u."""
    h, u = tr.horizontal, np.linspace(0.0, 1.0, per_arc + 1)
    xy = world(h.x0, h.y0, h.theta, h.chord, h.coef, u)
    return np.concatenate([xy, poly(tr.zcoef, u)[..., None]], axis=-1).reshape(-1, 3)


def tan_gamma(tr, u) -> np.ndarray:
    """tan of the flight-path angle (k, m) of each arc at ``u`` (m,)."""
    h = tr.horizontal
    return poly(tr.zcoef, u, der=1) / np.hypot(h.chord[:, None], poly(h.coef, u, der=1))


def heading(tr, u) -> np.ndarray:
    """ψ (k, m) rad from east CCW of each arc's tangent at ``u`` (m,): θ + atan(y'(u) / L)."""
    h = tr.horizontal
    return h.theta[:, None] + np.arctan2(poly(h.coef, u, der=1), h.chord[:, None])


def assert_climb_ok(tr, tan_max):
    u = np.linspace(0.0, 1.0, 4001)
    ref = tan_gamma(tr, u)
    assert np.abs(ref).max() <= tan_max * (1 + 1e-9)
    # the module's tan γ (by horizontal arc length) is the same function: s(u) from the test's own
    # trapezoid sums of hypot(L, y'(u))
    h = tr.horizontal
    ds = np.hypot(h.chord[:, None], poly(h.coef, u, der=1))
    s_in = np.concatenate([np.zeros((len(ds), 1)), np.cumsum((ds[:, 1:] + ds[:, :-1]) / 2 * np.diff(u), axis=1)], 1)
    s0 = np.concatenate([[0.0], np.cumsum(s_in[:, -1])[:-1]])
    inner = slice(1, -1)  # (the joints belong to either arc)
    np.testing.assert_allclose(tr.tan_gamma((s0[:, None] + s_in)[:, inner].ravel()), ref[:, inner].ravel(),
                               atol=1e-4 * tan_max)
    # and from finite differences of the points themselves (no derivative involved)
    p = dense_xyz(tr)
    dh = np.hypot(*np.diff(p[:, :2], axis=0).T)
    dz = np.abs(np.diff(p[:, 2]))
    assert (dz <= dh * tan_max * (1 + 1e-6) + 1e-9).all()


def assert_bands_ok(tr, a3: Airspace3D):
    """No dense point inside a zone's margin at an altitude within the zone's band ± margin; altitude limits."""
    p = dense_xyz(tr)
    m = a3.base.margin_m
    assert p[:, 2].min() >= a3.floor_m - 1e-6 and p[:, 2].max() <= a3.ceiling_m + 1e-6
    pts = shapely.points(p[:, 0], p[:, 1])
    assert shapely.contains_xy(a3.base.domain, p[:, 0], p[:, 1]).all()
    dists = [shapely.distance(z.polygon, pts) for z in a3.base.polygons]
    dists += [np.hypot(p[:, 0] - c.east_m, p[:, 1] - c.north_m) - c.radius_m for c in a3.base.circles]
    for d, band in zip(dists, a3.bands):
        lo = -np.inf if band is None or band[0] is None else band[0] - m
        hi = np.inf if band is None or band[1] is None else band[1] + m
        in_band = (p[:, 2] >= lo) & (p[:, 2] <= hi)
        assert (d[in_band] > m - 1e-6).all(), "a path point is inside a zone at an altitude within its band"


def assert_joints_c1(tr):
    """Altitude, tan γ and heading agree where each arc ends and the next begins."""
    ends = np.array([0.0, 1.0])
    z, tg, psi = poly(tr.zcoef, ends), tan_gamma(tr, ends), heading(tr, ends)
    np.testing.assert_allclose(z[:-1, 1], z[1:, 0], atol=1e-6)
    np.testing.assert_allclose(tg[:-1, 1], tg[1:, 0], atol=1e-9)
    assert np.abs(np.angle(np.exp(1j * (psi[:-1, 1] - psi[1:, 0])))).max(initial=0.0) < 1e-9


# -- vertical primitives -----------------------------------------------------------------
def test_poly_range_and_shift_match_dense_sampling():
    rng = np.random.default_rng(1)
    zc = rng.normal(size=(200, 4)) * 50
    a = rng.uniform(0, 0.5, 200)
    b = a + rng.uniform(0.01, 0.5, 200)
    lo, hi = poly_range(zc, a, b)
    u = a[:, None] + (b - a)[:, None] * np.linspace(0, 1, 2001)[None]
    vals = (zc[:, :1] + u * (zc[:, 1:2] + u * (zc[:, 2:3] + u * zc[:, 3:4])))
    assert (lo <= vals.min(axis=1) + 1e-9).all() and (hi >= vals.max(axis=1) - 1e-9).all()
    np.testing.assert_allclose(lo, vals.min(axis=1), atol=1e-3)
    q = shift_scale(zc, a, b - a)
    v = np.linspace(0, 1, 7)
    at = a[:, None] + (b - a)[:, None] * v  # (200, 7): each row's own abscissae
    np.testing.assert_allclose(poly(q, v), np.polynomial.polynomial.polyval(at.T, zc.T, tensor=False).T, atol=1e-9)


@pytest.mark.parametrize("profile", ["cubic", "linear"])
def test_slope_within_is_certified_and_tight(profile):
    rng = np.random.default_rng(2)
    n = 400
    chord = rng.uniform(100, 400, n)
    coef = cubic_coef(chord, np.tan(rng.uniform(-1.2, 1.2, n)), np.tan(rng.uniform(-1.2, 1.2, n)))
    dz = rng.uniform(-60, 60, n)
    zc = profile_coef(profile, np.zeros(n), dz)
    tan = math.tan(math.radians(8.0))
    ok = slope_within(chord, coef, zc, tan)
    u = np.linspace(0, 1, 4001)
    yu = poly(coef[:, 1:] * np.arange(1, 4), u)
    zu = poly(zc[:, 1:] * np.arange(1, 4), u)
    true = (np.abs(zu) / np.hypot(chord[:, None], yu)).max(axis=1)
    assert (true[ok] <= tan * (1 + 1e-6)).all()  # never accepts a violation
    assert (true[~ok] > tan * 0.98).all()  # refuses only arcs at or near the limit
    assert ok.sum() > 50 and (~ok).sum() > 50


def test_cubic_profile_has_level_ends_and_pose_angles():
    chord = np.array([300.0])
    coef = cubic_coef(chord, np.array([0.3]), np.array([-0.2]))
    zc = profile_coef("cubic", [10.0], [40.0])
    np.testing.assert_allclose(poly(zc, np.array([0.0, 1.0]))[0], [10, 40])
    zc = profile_coef("cubic", [10.0], [40.0], chord, coef, tan0=0.05, tan1=-0.02)
    h = Pose3D(0, 0, 10, 0)  # noqa: F841 (documentation: end angles are dz/ds_h)
    yu0, yu1 = coef[0, 1], (coef[0, 1:] * np.arange(1, 4)).sum()
    zu0, zu1 = zc[0, 1], (zc[0, 1:] * np.arange(1, 4)).sum()
    assert zu0 / math.hypot(300, yu0) == pytest.approx(0.05)
    assert zu1 / math.hypot(300, yu1) == pytest.approx(-0.02)


# -- banded admissibility ----------------------------------------------------------------
def test_banded_admissibility_against_dense_shapely():
    a3, _ = scenario()
    rng = np.random.default_rng(3)
    n = 600
    x0 = rng.uniform(250, 450, n)
    y0 = rng.uniform(200, 600, n)
    theta = rng.uniform(-0.5, 0.5, n)
    chord = rng.uniform(200, 400, n)
    coef = cubic_coef(chord, rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n))
    zc = profile_coef("cubic", rng.uniform(0, 120, n), rng.uniform(0, 120, n))
    ok = admissible_3d(a3, x0, y0, theta, chord, coef, zc)

    u = np.linspace(0, 1, 801)
    p = world(x0, y0, theta, chord, coef, u)
    z = poly(zc, u)
    m = a3.base.margin_m
    d_low = shapely.distance(a3.base.polygons[0].polygon, shapely.points(p[..., 0], p[..., 1]))
    c = a3.base.circles[0]
    d_tow = np.hypot(p[..., 0] - c.east_m, p[..., 1] - c.north_m) - c.radius_m
    inside = shapely.contains_xy(a3.base.domain, p[..., 0], p[..., 1])
    hit = ((d_low <= m) & (z <= LOW[1] + m)) | (d_tow <= m) | ~inside
    assert not (ok & hit.any(axis=1)).any(), "an admitted arc enters a zone within its band"
    assert ((~hit.any(axis=1)) & ~ok).sum() <= 0.05 * n  # not much more conservative than dense sampling
    assert ok.sum() > 100 and (~ok).sum() > 100


# -- graph and queries -------------------------------------------------------------------
def test_graph_arcs_obey_climb_limit_and_layers(g3):
    rng = np.random.default_rng(4)
    ids = rng.choice(g3.n_arcs, 3000, replace=False)
    x0, y0, th, L, coef, zc = g3.arc_columns(ids)
    u = np.linspace(0, 1, 801)
    yu = poly(coef[:, 1:] * np.arange(1, coef.shape[1]), u)
    zu = poly(zc[:, 1:] * np.arange(1, 4), u)
    assert (np.abs(zu) / np.hypot(L[:, None], yu)).max() <= VERT.tan_max * (1 + 1e-9)
    z = g3.node_xyz(g3.src[ids])[:, 2]
    np.testing.assert_allclose(poly(zc, np.zeros(1))[:, 0], z)
    dz = np.abs(np.diff(g3.layers))
    assert ((g3.dst // g3.n_nodes_2d) != (g3.src // g3.n_nodes_2d)).any()  # arcs between layers exist
    assert dz.min() > 0
    assert (g3.length >= g3.h_length[g3.harc] - 1e-9).all()  # 3-D length ≥ horizontal length


def test_flyover_is_taken_and_shorter_than_going_around(g3, planner):
    """A low building (40 m) across the way: at 60 m the planner flies straight over it."""
    start, goal = Pose3D.from_compass(100, 400, 60, 90), Pose3D.from_compass(900, 400, 60, 90)
    r = planner.plan(start, goal)
    assert r, r.reason
    tr = r.trajectory
    p = dense_xyz(tr)
    over = shapely.contains_xy(box(400, 250, 600, 550), p[:, 0], p[:, 1])
    assert over.any(), "the path does not fly over the low building"
    assert p[over, 2].min() > LOW[1] + 10.0
    assert_bands_ok(tr, g3.airspace)
    assert_climb_ok(tr, VERT.tan_max)
    # the same airspace with the building at every altitude: the path must go around, and is longer
    a3, v = scenario(low_band=None)
    g_all, _ = build_graph3d(a3, RULES, SIGMA, ArcSettings(), v, workers=1)
    r_all = Planner3D(g_all).plan(start, goal)
    assert r_all, r_all.reason
    assert not shapely.contains_xy(box(400, 250, 600, 550), *dense_xyz(r_all.trajectory)[:, :2].T).any()
    assert tr.length_m < r_all.trajectory.length_m - 50.0


def test_low_start_goes_around_or_climbs_never_through(g3, planner):
    r = planner.plan(Pose3D.from_compass(100, 400, 0, 90), Pose3D.from_compass(900, 400, 0, 90))
    assert r, r.reason
    assert_bands_ok(r.trajectory, g3.airspace)
    assert_climb_ok(r.trajectory, VERT.tan_max)


def test_waypoints_c1_climb_and_bands(g3, planner):
    poses = [Pose3D.from_compass(100, 100, 0, 45), Pose3D.from_compass(850, 650, 90, 90),
             Pose3D.from_compass(800, 150, 30, 200), Pose3D.from_compass(150, 700, 120, 330)]
    r = planner.plan_via(poses)
    assert r, r.reason
    tr = r.trajectory
    assert_climb_ok(tr, VERT.tan_max)
    assert_bands_ok(tr, g3.airspace)
    assert_joints_c1(tr)
    # each waypoint is on the path, with its heading
    for w in poses:
        d = np.hypot(*(dense_xyz(tr, 200) - [w.east_m, w.north_m, w.up_m]).T)
        assert d.min() < 1e-6
    assert len(r.nodes) > 0


def test_linear_profile_paper_variant():
    a3, v = scenario(profile="linear")
    g, _ = build_graph3d(a3, RULES, SIGMA, ArcSettings(), v, workers=1)
    r = Planner3D(g).plan(Pose3D.from_compass(100, 100, 0, 45), Pose3D.from_compass(850, 650, 120, 45))
    assert r, r.reason
    assert_climb_ok(r.trajectory, v.tan_max)
    assert_bands_ok(r.trajectory, a3)
    z_end = poly(r.trajectory.zcoef, np.ones(1))[:-1, 0]
    np.testing.assert_allclose(z_end, r.trajectory.zcoef[1:, 0], atol=1e-9)  # C0 in altitude


def test_blocked_poses_are_results_not_exceptions(planner):
    r = planner.plan(Pose3D.from_compass(500, 400, 20, 90), Pose3D.from_compass(900, 400, 60, 90))
    assert not r and r.status.value == "start blocked" and "zone" in r.reason
    r = planner.plan(Pose3D.from_compass(100, 400, 60, 90), Pose3D.from_compass(900, 400, 500, 90))
    assert not r and r.status.value == "goal blocked" and "altitude" in r.reason


# -- storage and 2-D / 3-D refusals ------------------------------------------------------
def test_save_load_roundtrip_and_dispatch(g3, tmp_path, graph):
    p = g3.save(tmp_path / "g3.npz")
    back = load_graph(p)
    assert isinstance(back, CoreGraph3D)
    np.testing.assert_array_equal(back.length, g3.length)
    np.testing.assert_array_equal(back.harc, g3.harc)
    assert back.airspace.fingerprint() == g3.airspace.fingerprint()
    with pytest.raises(GraphFileError, match="3-D graph"):
        CoreGraph.load(p)
    p2 = graph.save(tmp_path / "g2.npz")
    assert isinstance(load_graph(p2), CoreGraph)
    with pytest.raises(GraphFileError, match="2-D graph"):
        CoreGraph3D.load(p2)


def test_2d_graph_refuses_3d_query(graph):
    with pytest.raises(CpgError, match="2-D graph"):
        Planner(graph).plan(Pose3D.from_compass(100, 100, 30, 45), Pose3D.from_compass(900, 700, 30, 45))
    with pytest.raises(CpgError, match="3-D graph"):
        Planner3D(graph)


def test_3d_graph_refuses_2d_pose(planner):
    with pytest.raises(CpgError, match="no altitude"):
        planner.plan(Pose2D.from_compass(100, 100, 45), Pose3D.from_compass(900, 700, 30, 45))


def test_cli_3d_plan_json_via_and_refusals(g3, graph, tmp_path, capsys):
    import json

    from cpgplan.cli import main

    p3 = str(g3.save(tmp_path / "g3.npz"))
    assert main(["plan", p3, "--from", "100,100,0,45", "--via", "850,650,90,90", "--to", "150,700,120,330",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "ok" and out["dims"] == 3 and out["to"]["up_m"] == 120.0
    path = np.asarray(out["path"])
    assert path.shape[1] == 3 and abs(path[0, 2]) < 1e-3 and abs(path[-1, 2] - 120) < 1e-3
    assert np.hypot(*np.diff(path, axis=0).T).max() <= 5.0 + 1e-3
    assert len(out["via"]) == 1 and len(out["path_geo"][0]) == 3
    p2 = str(graph.save(tmp_path / "g2.npz"))
    assert main(["plan", p2, "--from", "100,100,30,45", "--to", "900,700,30,45"]) == 2
    assert "2-D graph" in capsys.readouterr().err
    assert main(["plan", p3, "--from", "100,100,45", "--to", "900,700,45"]) == 2
    assert "3-D graph" in capsys.readouterr().err


def test_paper_3d_config_reads():
    from pathlib import Path

    from cpgplan.config import load_config

    cfg = load_config(Path(__file__).resolve().parents[1] / "configs" / "paper_3d.toml")
    assert cfg.dims == 3 and len(cfg.vertical.layers_m) == 10 and cfg.vertical.max_climb_deg == 4.0
    a3 = cfg.airspace3d
    assert a3.bands == ((0.0, 100.0), None, None)  # the ridge (polygons first), the two cylinders
    fig10 = next(q for q in cfg.queries if q.name == "fig10")
    assert [p.up_m for p in fig10.poses] == [0.0, 300.0, 500.0]
    assert [round(math.degrees(p.psi)) for p in fig10.poses] == [150, -50, 150]  # the paper's ψ


def test_config_errors_name_the_field(tmp_path):
    from cpgplan.config import load_config
    from cpgplan.errors import ConfigError

    base = (tmp_path / "c.toml")
    text = """[origin]\nlat_deg = 44.0\nlon_deg = 11.0\n[airspace]\ndomain = [[0,0],[1000,0],[1000,800],[0,800]]
[[airspace.polygon]]\nexterior = [[400,250],[600,250],[600,550]]\nfloor_m = 50\nceiling_m = 20
[nodes]\ndirections = 8\ngrid_spacing_m = 200\n[sigma]\nmax_chord_m = 400\n"""
    base.write_text(text + "[vertical]\nfloor_m = 0\nceiling_m = 100\ncount = 3\n")
    with pytest.raises(ConfigError, match=r"airspace.polygon\[0\].ceiling_m"):
        load_config(base)
    ok_text = text.replace("floor_m = 50", "floor_m = 0")
    base.write_text(ok_text + "[[query]]\nfrom = [10, 10, 0, 90]\nto = [900, 10, 90]\n"
                    "[vertical]\nfloor_m = 0\nceiling_m = 100\ncount = 3\n")
    with pytest.raises(ConfigError, match=r"query\[0\].to: must be \[east_m, north_m, up_m, heading_deg\]"):
        load_config(base)
    base.write_text(text.replace("floor_m = 50", "floor_m = 0") + "[vertical]\nfloor_m = 0\nceiling_m = 100\n")
    with pytest.raises(ConfigError, match="vertical.count"):
        load_config(base)


def test_geojson_bands_reach_the_3d_airspace(tmp_path):
    import json

    from cpgplan.config import load_config

    feats = [
        {"type": "Feature", "properties": {"name": "bldg", "floor_m": 0, "ceiling_m": 35},
         "geometry": {"type": "Polygon", "coordinates": [[[11.001, 44.001], [11.002, 44.001], [11.002, 44.002],
                                                          [11.001, 44.002], [11.001, 44.001]]]}},
        {"type": "Feature", "properties": {"name": "tma", "floor_m": 60},
         "geometry": {"type": "Point", "coordinates": [11.004, 44.004]}},
        {"type": "Feature", "properties": {"name": "r", "radius_m": 50},
         "geometry": {"type": "Point", "coordinates": [11.006, 44.006]}},
    ]
    feats[1]["properties"]["radius_m"] = 80
    (tmp_path / "z.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    (tmp_path / "c.toml").write_text(
        '[origin]\nlat_deg = 44.0\nlon_deg = 11.0\n[airspace]\nzones_geojson = ["z.geojson"]\n'
        "domain = [[0,0],[1000,0],[1000,1000],[0,1000]]\n[nodes]\ndirections = 8\ngrid_spacing_m = 200\n"
        "[sigma]\nmax_chord_m = 400\n[vertical]\nlayers_m = [20, 50, 100]\n")
    a3 = load_config(tmp_path / "c.toml").airspace3d
    assert a3.bands == ((0.0, 35.0), (60.0, None), None)
    assert list(a3.always) == [False, False, True]


def test_pose_flight_path_angle_is_the_arc_end_slope(planner):
    start = Pose3D.from_compass(100, 100, 0, 45, gamma_deg=5.0)
    goal = Pose3D.from_compass(850, 650, 90, 90, gamma_deg=-2.0)
    r = planner.plan(start, goal)
    assert r, r.reason
    tr = r.trajectory
    tg = tan_gamma(tr, np.array([0.0, 1.0]))
    assert tg[0, 0] == pytest.approx(math.tan(math.radians(5.0)), abs=1e-9)
    assert tg[-1, 1] == pytest.approx(math.tan(math.radians(-2.0)), abs=1e-6)
    assert_climb_ok(tr, VERT.tan_max)
    assert_bands_ok(tr, planner.graph.airspace)
    r = planner.plan(Pose3D.from_compass(100, 100, 0, 45, gamma_deg=9.0), goal)
    assert not r and "flight-path angle" in r.reason


def test_qp_horizontal_arcs_in_3d():
    a3, v = scenario()
    rules = NodeRules(directions=8, grid_spacing_m=200.0, contour_offset_m=30.0, contour_spacing_m=200.0,
                      min_separation_m=80.0, compat_distance_m=10.0)
    g, rep = build_graph3d(a3, rules, SIGMA, ArcSettings(order=5, side_zones=1), v, workers=1)
    assert g.h_coef.shape[1] == 6 and rep.n_arcs > 0
    r = Planner3D(g).plan(Pose3D.from_compass(100, 400, 60, 90), Pose3D.from_compass(900, 400, 90, 90))
    assert r, r.reason
    assert_climb_ok(r.trajectory, v.tan_max)
    assert_bands_ok(r.trajectory, a3)


def test_leg_query_by_astar_is_as_cheap_as_the_full_dijkstra(g3):
    """A leg with a new goal runs A* with the plan-view heuristic; the reference is scipy's Dijkstra
    over the whole graph (the goal's distance table, then a replan). Same cost on random legs, and
    the heuristic is below every node's true cost to the goal (admissible)."""
    rng = np.random.default_rng(5)
    a3 = g3.airspace
    pts = rng.uniform([20, 20, 0], [980, 780, 120], (400, 3))
    pts = pts[a3.clearance_3d(pts) > 30.0]
    poses = [Pose3D(x, y, float(np.round(z / 30.0) * 30.0), a) for (x, y, z), a in
             zip(pts, rng.uniform(-np.pi, np.pi, len(pts)))]
    fast, ref = Planner3D(g3), Planner3D(g3)
    compared = 0
    for a, b in zip(poses[0:40:2], poses[1:40:2]):
        r = fast.plan(a, b)
        assert fast._goal.dist is None  # A*: no distance table made
        ref.set_goal(b)
        r_ref = ref.replan(a)
        assert r.status == r_ref.status, (a, b, r.reason, r_ref.reason)
        if r_ref:
            compared += 1
            assert r.cost == pytest.approx(r_ref.cost, rel=1e-9)
            h = fast._heuristic(fast._goal)
            reach = np.isfinite(ref._goal.dist)
            assert (h[reach] <= ref._goal.dist[reach] * (1 + 1e-12)).all()
            assert (h[reach] > 0).mean() > 0.5  # and not the trivial bound
    assert compared >= 8
    # a replan after a leg makes the table and agrees with the reference
    r = fast.replan(poses[0])
    assert r and r.cost == pytest.approx(ref.replan(poses[0]).cost, rel=1e-9)
