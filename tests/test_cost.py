"""The paper's general cost (eq. 5, issue 15): soft zones, proximity, stored weights, every query.

The costs a query reports are checked against costs computed here by hand: the trajectory is
evaluated with numpy.polynomial (``checks.dense_path``) and the length inside a soft zone is
shapely's intersection of that dense polyline with the zone's own circle.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
from shapely.geometry import Point

from checks import dense_path
from cpgplan.graph.build import build_graph
from cpgplan.graph.cost import CostSettings, circle_zone
from cpgplan.errors import AirspaceMismatchError, ConfigError
from cpgplan.graph.storage import CoreGraph
from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner
from scenarios import SMALL_RULES, SMALL_RULES_TOML, SMALL_SIGMA, small_airspace

# Along the top of small_airspace (the L-building's margin ends at 610 m, the domain's at 790 m),
# a crowd of 40 m radius sits on the straight line between the two poses.
START, GOAL = Pose2D.from_compass(50.0, 750.0, 90.0), Pose2D.from_compass(950.0, 750.0, 90.0)
CROWD = (500.0, 730.0, 40.0)


def crowd(cost_per_m: float) -> CostSettings:
    return CostSettings(soft_zones=(circle_zone(*CROWD, cost_per_m, "crowd"),))


def plan(cost: CostSettings | None, airspace=None):
    g, _ = build_graph(airspace or small_airspace(), SMALL_RULES, SMALL_SIGMA, workers=1, cost=cost)
    return g, Planner(g).plan(START, GOAL, improve=False)  # the search's optimum (improve is time-budgeted)


def inside_m(traj) -> float:
    """Length (m) of the trajectory inside the crowd, from a dense numpy.polynomial polyline."""
    pts = dense_path(traj, 2000)
    return float(shapely.intersection(shapely.LineString(pts), Point(CROWD[:2]).buffer(CROWD[2], 1024)).length)


def test_without_extra_terms_the_weights_are_the_lengths_and_the_paths_todays():
    base, r0 = plan(None)
    zero, r1 = plan(CostSettings(soft_zones=(circle_zone(*CROWD, 0.0),), proximity_m=50.0, proximity_per_m=0.0))
    assert base.cost is None and zero.cost is None  # nothing stored: the graph is today's
    assert "cost" not in zero.settings
    assert np.array_equal(r0.trajectory.coef, r1.trajectory.coef) and np.array_equal(r0.trajectory.x0, r1.trajectory.x0)
    assert r0.cost == pytest.approx(r0.length_m, rel=1e-9)


def test_a_dear_crowd_is_flown_round_and_a_cheap_one_crossed_at_the_hand_computed_cost():
    _, free = plan(None)
    crossed_free = inside_m(free.trajectory)
    assert crossed_free > 50.0  # the shortest path crosses the crowd
    _, cheap = plan(crowd(0.05))
    _, dear = plan(crowd(5.0))
    # cheap: still through it, at length + 0.05 per metre inside
    assert inside_m(cheap.trajectory) > 50.0
    hand = cheap.length_m + 0.05 * inside_m(cheap.trajectory)
    assert cheap.cost == pytest.approx(hand, rel=1e-3)
    # dear: round it, at its length only, which is less than crossing would cost
    assert inside_m(dear.trajectory) < 0.5
    assert dear.cost == pytest.approx(dear.length_m + 5.0 * inside_m(dear.trajectory), rel=1e-3)
    assert dear.length_m > free.length_m
    assert dear.cost < free.length_m + 5.0 * crossed_free


def test_a_proximity_cost_keeps_the_path_further_from_the_zones():
    """From the south-west to the north-east corner past circle C and the L-building: the pure-length
    path grazes a margin; with a proximity cost its least clearance (shapely, the zones drawn here)
    is larger."""
    zones = shapely.union_all([Point(300, 450).buffer(120.0, 256), shapely.Polygon(
        [(550, 150), (800, 150), (800, 300), (650, 300), (650, 600), (550, 600)])])
    a = small_airspace()
    start, goal = Pose2D.from_compass(100.0, 100.0, 45.0), Pose2D.from_compass(900.0, 700.0, 45.0)

    def clearance(cost):
        g, _ = build_graph(a, SMALL_RULES, SMALL_SIGMA, workers=1, cost=cost)
        r = Planner(g).plan(start, goal)
        assert r
        return float(shapely.distance(zones, shapely.points(dense_path(r.trajectory, 400))).min()), r

    c0, r0 = clearance(None)
    c1, r1 = clearance(CostSettings(proximity_m=60.0, proximity_per_m=3.0))
    assert c0 < a.margin_m + 5.0  # the shortest path runs along a margin
    assert c1 > c0 + 10.0
    assert r1.length_m > r0.length_m and r1.cost > r1.length_m


def test_a_graph_built_with_other_costs_is_refused_and_its_costs_survive_the_file(tmp_path):
    g, r = plan(crowd(5.0))
    path = g.save(tmp_path / "c.cpg.npz")
    back = CoreGraph.load(path)
    assert np.array_equal(back.cost, g.cost) and back.cost_settings == g.cost_settings
    assert Planner(back).plan(START, GOAL).cost == pytest.approx(r.cost)
    back.check_cost(crowd(5.0))
    with pytest.raises(AirspaceMismatchError, match=r"other \[cost\] settings"):
        back.check_cost(crowd(4.0))
    with pytest.raises(AirspaceMismatchError, match=r"other \[cost\] settings"):
        back.check_cost(CostSettings())


COST_CONFIG = """
[origin]
lat_deg = 47.3977
lon_deg = 8.5456

[airspace]
margin_m = 10.0
domain = [[0, 0], [1000, 0], [1000, 800], [0, 800]]

""" + SMALL_RULES_TOML + """
{cost}
"""


def write_config(tmp_path, cost: str, files: dict | None = None):
    for name, obj in (files or {}).items():
        (tmp_path / name).write_text(json.dumps(obj))
    p = tmp_path / "c.toml"
    p.write_text(COST_CONFIG.format(cost=cost))
    return p


def feature(props: dict, geometry: dict | None = None) -> dict:
    geometry = geometry or {"type": "Polygon", "coordinates": [[[8.55, 47.40], [8.551, 47.40], [8.551, 47.401],
                                                                [8.55, 47.40]]]}
    return {"type": "Feature", "properties": props, "geometry": geometry}


@pytest.mark.parametrize("cost, files, field, problem", [
    ("[cost]\n[[cost.circle]]\ncenter = [500, 700]\nradius_m = 40\ncost_per_m = -1", None,
     "cost.circle[0].cost_per_m", "must be a number >= 0, got -1"),
    ("[cost]\nproximity_per_m = 2.0", None, "cost.proximity_m", "must be > 0 when cost.proximity_per_m is"),
    ("[cost]\nzones_files = ['soft.geojson']", {"soft.geojson": {"type": "FeatureCollection", "features": [
        feature({"cost_per_m": 1.0}), feature({"cost_per_m": float("nan")})]}},
     "features[1].properties.cost_per_m", "must be a number >= 0"),
    ("[cost]\nzones_files = ['soft.geojson']", {"soft.geojson": {"type": "FeatureCollection", "features": [
        feature({"cost_per_m": 1.0, "role": "zone"})]}}, "features[0].properties.role", "no role"),
])
def test_bad_cost_settings_give_one_clear_error(tmp_path, cost, files, field, problem):
    from cpgplan.config import load_config

    with pytest.raises(ConfigError) as e:
        load_config(write_config(tmp_path, cost, files))
    assert field in str(e.value) and problem in str(e.value)
    assert len(str(e.value).splitlines()) == 1


def test_geojson_soft_zones_and_plan_json_report_the_cost(tmp_path, capsys):
    """A GeoJSON soft zone (a Point with radius_m) in [cost], `cpgplan build` and `cpgplan plan
    --json`: the plan reports its length and its cost; a graph given another [cost] is refused."""
    from cpgplan.cli import main
    from cpgplan.geodesy import GeoOrigin

    lat, lon, _ = GeoOrigin(47.3977, 8.5456, 0.0).to_geodetic(500.0, 730.0, 0.0)
    soft = {"type": "FeatureCollection", "features": [feature(
        {"cost_per_m": 0.05, "radius_m": 40.0, "name": "crowd"},
        {"type": "Point", "coordinates": [float(lon), float(lat)]})]}
    cfg = write_config(tmp_path, "[cost]\nzones_files = ['soft.geojson']", {"soft.geojson": soft})
    graph = tmp_path / "g.cpg.npz"
    assert main(["build", str(cfg), "-o", str(graph), "--no-progress", "--workers", "1"]) == 0
    capsys.readouterr()
    assert main(["plan", str(graph), "--config", str(cfg), "--from", "50,750,90", "--to", "950,750,90", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["cost"] > out["length_m"] + 1.0  # it crosses the cheap crowd and pays for it
    other = write_config(tmp_path, "[cost]\nlength_per_m = 1.0")
    assert main(["plan", str(graph), "--config", str(other), "--from", "50,750,90", "--to", "950,750,90"]) == 2
    assert "other [cost] settings" in capsys.readouterr().err


def test_a_climb_cost_sends_a_3d_path_round_a_low_building_it_would_fly_over():
    """test_3d's scenario (a building to 40 m across the way, 10 m margin; layers 0–120 m, 8°): from 30 m
    to 30 m the shortest path climbs over it; at 20 per metre of ascent it goes round at 30 m, and
    that costs less than the climb would (ascent summed here from the densely evaluated profile)."""
    from shapely.geometry import box

    from cpgplan.arcs.cubic import ArcSettings
    from cpgplan.graph.build3d import build_graph3d
    from cpgplan.poses import Pose3D
    from cpgplan.query.planner3d import Planner3D
    from test_3d import RULES, SIGMA, dense_xyz, scenario

    a3, v = scenario()
    start, goal = Pose3D.from_compass(100, 400, 30, 90), Pose3D.from_compass(900, 400, 30, 90)
    foot = box(400, 250, 600, 550)
    g0, _ = build_graph3d(a3, RULES, SIGMA, ArcSettings(), v, workers=1)
    over = Planner3D(g0).plan(start, goal)
    p = dense_xyz(over.trajectory)
    assert shapely.contains_xy(foot, p[:, 0], p[:, 1]).any()  # flies over
    ascent = float(np.clip(np.diff(p[:, 2]), 0, None).sum())
    assert ascent > 25.0
    climb = CostSettings(climb_per_m=20.0)
    g1, _ = build_graph3d(a3, RULES, SIGMA, ArcSettings(), v, workers=1, cost=climb)
    assert g1.cost is not None and g1.settings["cost"]["climb_per_m"] == 20.0
    around = Planner3D(g1).plan(start, goal)
    q = dense_xyz(around.trajectory)
    assert not shapely.contains_xy(foot, q[:, 0], q[:, 1]).any()
    assert q[:, 2].max() <= 30.0 + 1e-6
    assert around.cost == pytest.approx(around.length_m, rel=1e-6)  # level: no ascent to pay
    assert around.cost < over.length_m + 20.0 * ascent


def test_the_companion_flies_the_cheapest_path_round_the_crowd():
    """In lock step with the simulator on a graph with the dear crowd: the flight goes round it
    (no sample of the simulator's own track inside the crowd) and arrives; without the cost term
    the same flight crosses it."""
    from scenarios import fly_lockstep

    def track_inside(cost):
        g, _ = build_graph(small_airspace(), SMALL_RULES, SMALL_SIGMA, workers=1, cost=cost)
        pts = []
        comp, _ = fly_lockstep(g, g.airspace, target=GOAL, duration_s=150.0,
                               sim_kw=dict(start_east_m=START.east_m, start_north_m=START.north_m,
                                           start_heading_deg=90.0),
                               on_step=lambda sim, link, t: pts.append((sim.state.east_m, sim.state.north_m)))
        inside = shapely.contains_xy(Point(CROWD[:2]).buffer(CROWD[2], 256), *np.array(pts).T)
        return comp, int(inside.sum())

    comp, n_in = track_inside(crowd(5.0))
    assert comp.state.value == "arrived" and n_in == 0
    comp0, n_in0 = track_inside(None)
    assert comp0.state.value == "arrived" and n_in0 > 10


def test_a_preferred_altitude_band_keeps_a_3d_path_in_it(tmp_path):
    """test_3d's scenario from 60 m to 60 m: with 5 per metre flown outside the band [80, 120] m the
    path climbs into it (to the 90 m layer) for most of the way; its cost counts the rest, at least
    what a dense profile says is outside, and the share inside grows."""
    from cpgplan.arcs.cubic import ArcSettings
    from cpgplan.graph.build3d import build_graph3d
    from cpgplan.poses import Pose3D
    from cpgplan.query.planner3d import Planner3D
    from test_3d import RULES, SIGMA, dense_xyz, scenario

    a3, v = scenario()
    start, goal = Pose3D.from_compass(100, 400, 60, 90), Pose3D.from_compass(900, 400, 60, 90)

    def fly(cost):
        g, _ = build_graph3d(a3, RULES, SIGMA, ArcSettings(), v, workers=1, cost=cost)
        r = Planner3D(g).plan(start, goal)
        assert r, r.reason
        p = dense_xyz(r.trajectory)
        d = np.linalg.norm(np.diff(p, axis=0), axis=1)
        mid = (p[1:, 2] + p[:-1, 2]) / 2
        return r, float(d[(mid >= 80) & (mid <= 120)].sum()), float(d[(mid < 80) | (mid > 120)].sum())

    r0, in0, _ = fly(None)
    band = CostSettings(preferred_band_m=(80.0, 120.0), outside_band_per_m=5.0)
    r1, in1, out1 = fly(band)
    assert in1 > in0 + 200.0 and in1 > 0.5 * r1.trajectory.horizontal_length_m
    assert r1.cost >= r1.length_m + 5.0 * out1 * 0.9  # 17 samples per arc: within a tenth of it
    from cpgplan.config import load_config

    with pytest.raises(ConfigError, match="cost.preferred_band_m: missing"):
        load_config(write_config(tmp_path, "[cost]\noutside_band_per_m = 2.0"))


def _lonlat(east_m: float, north_m: float) -> list:
    """[lon, lat] deg of a local ENU point (m) about COST_CONFIG's origin."""
    from cpgplan.geodesy import GeoOrigin

    lat, lon, _ = GeoOrigin(47.3977, 8.5456, 0.0).to_geodetic(east_m, north_m, 0.0)
    return [float(lon), float(lat)]


def _square(e0, n0, e1, n1) -> dict:
    return {"type": "Polygon", "coordinates": [[_lonlat(e0, n0), _lonlat(e1, n0), _lonlat(e1, n1), _lonlat(e0, n1),
                                                _lonlat(e0, n0)]]}


# issue 27: a no-fly square, the cheap crowd as a Point with radius_m and cost_per_m, a dear soft square
MIXED_ZONES = {"type": "FeatureCollection", "features": [
    feature({"name": "depot"}, _square(100.0, 100.0, 200.0, 200.0)),
    feature({"cost_per_m": 0.05, "radius_m": CROWD[2], "name": "crowd"},
            {"type": "Point", "coordinates": _lonlat(*CROWD[:2])}),
    feature({"cost_per_m": 3.0, "name": "yard"}, _square(700.0, 300.0, 800.0, 400.0)),
]}


@pytest.mark.parametrize("how", ["--zones", "airspace.zones_files"])
def test_a_zone_file_feature_with_cost_per_m_is_a_soft_zone_not_a_no_fly_zone(tmp_path, how):
    """Issue 27: cost_per_m in a zones file (--zones or airspace.zones_files) made a hard no-fly zone;
    it is a soft zone of that cost, added to [cost]'s own (here one config circle)."""
    from cpgplan.config import load_config

    (tmp_path / "mixed.geojson").write_text(json.dumps(MIXED_ZONES))
    own = "[cost]\n[[cost.circle]]\nname = 'school'\ncenter = [300, 200]\nradius_m = 30\ncost_per_m = 2"
    path = write_config(tmp_path, own)
    if how == "--zones":
        cfg = load_config(path, zones_files=[tmp_path / "mixed.geojson"])
    else:
        path.write_text(path.read_text().replace("margin_m = 10.0", "margin_m = 10.0\nzones_files = ['mixed.geojson']"))
        cfg = load_config(path)
    a = cfg.airspace
    assert [z.name for z in a.polygons] == ["depot"] and a.circles == ()
    assert a.is_free(np.array([CROWD[:2], [750.0, 350.0]])).all()  # no margin round the soft zones
    soft = {z.name: z for z in cfg.cost.soft_zones}
    assert sorted(soft) == ["crowd", "school", "yard"]
    assert (soft["crowd"].cost_per_m, soft["yard"].cost_per_m, soft["school"].cost_per_m) == (0.05, 3.0, 2.0)
    assert soft["crowd"].polygon.area == pytest.approx(np.pi * CROWD[2] ** 2, rel=1e-3)
    assert soft["yard"].polygon.area == pytest.approx(100.0 * 100.0, rel=1e-3)


def test_a_soft_zone_from_zones_is_crossed_at_its_cost_by_build_and_plan(tmp_path, capsys):
    """`cpgplan build --zones` and `cpgplan plan --config --zones` with the cheap crowd in the file:
    the path crosses it and pays for it; without the file the graph is refused."""
    from cpgplan.cli import main

    zones = tmp_path / "mixed.geojson"
    zones.write_text(json.dumps(MIXED_ZONES))
    cfg = write_config(tmp_path, "")
    graph = tmp_path / "g.cpg.npz"
    assert main(["build", str(cfg), "--zones", str(zones), "-o", str(graph), "--no-progress", "--workers", "1"]) == 0
    assert "airspace: 1 zones, 2 soft zones (cost_per_m)" in capsys.readouterr().out
    assert main(["plan", str(graph), "--config", str(cfg), "--zones", str(zones), "--from", "50,750,90",
                 "--to", "950,750,90", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    inside = shapely.intersection(shapely.LineString(out["path"]), Point(CROWD[:2]).buffer(CROWD[2], 256)).length
    assert inside > 50.0
    assert out["cost"] == pytest.approx(out["length_m"] + 0.05 * inside, abs=0.05)
    assert main(["plan", str(graph), "--config", str(cfg), "--from", "50,750,90", "--to", "950,750,90"]) == 2
    assert "rebuild it" in capsys.readouterr().err


@pytest.mark.parametrize("props, field, problem", [
    ({"cost_per_m": -1.0}, "features[0].properties.cost_per_m", "must be a number >= 0"),
    ({"cost_per_m": "high"}, "features[0].properties.cost_per_m", "must be a number"),
    ({"cost_per_m": 1.0, "role": "zone"}, "features[0].properties.role", "remove role, or remove cost_per_m"),
    ({"cost_per_m": 1.0, "role": "domain"}, "features[0].properties.role", "a soft zone"),
    ({"cost_per_m": 1.0, "floor_m": 20.0}, "features[0].properties.floor_m", "no altitude band"),
])
def test_a_bad_soft_zone_in_a_zones_file_is_one_clear_error(tmp_path, props, field, problem):
    from cpgplan.config import load_config

    (tmp_path / "z.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": [feature(props)]}))
    with pytest.raises(ConfigError) as e:
        load_config(write_config(tmp_path, ""), zones_files=[tmp_path / "z.geojson"])
    assert field in str(e.value) and problem in str(e.value) and len(str(e.value).splitlines()) == 1


def test_a_soft_zone_in_a_pop_up_file_is_reported_and_left_out(tmp_path):
    """Pop-up zones close arcs; a cost_per_m feature cannot reweigh a built graph, so it is named as
    left out, and the file's no-fly zone still pops up."""
    from companion.popups import PopupFolder
    from cpgplan.geodesy import GeoOrigin

    (tmp_path / "tfr.geojson").write_text(json.dumps(MIXED_ZONES))
    change = PopupFolder(tmp_path, GeoOrigin(47.3977, 8.5456, 0.0)).poll()
    assert list(change.added) == ["tfr"]
    assert change.added["tfr"].area == pytest.approx(100.0 * 100.0, rel=1e-3)
    (problem,) = change.problems
    assert "2 soft zone(s) (cost_per_m) left out" in problem and "remove cost_per_m" in problem
