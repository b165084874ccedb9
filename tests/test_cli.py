"""The `cpgplan` command line: build with --zones from a GeoJSON file, plan --json, errors."""

import json

import numpy as np
import pymap3d
import pytest

from cpgplan.cli import main
from scenarios import CLI_CONFIG as CONFIG


@pytest.fixture(scope="module")
def openaip_graph(tmp_path_factory, shared_data):
    """A graph around the real ED-R10B restricted area (openAIP), built through --zones."""
    d = tmp_path_factory.mktemp("cli")
    cfg = d / "baltic.toml"
    cfg.write_text(CONFIG.format(lat=54.34, lon=10.775))  # the area is ~14 km x 20 km around it
    g = d / "g.npz"
    rc = main(["build", str(cfg), "--zones", str(shared_data / "geojson" / "openaip_restricted_polygon.geojson"),
               "-o", str(g), "--no-progress"])
    assert rc == 0
    return cfg, g


def test_build_with_zones_replaces_the_config_zones(openaip_graph, capsys):
    from cpgplan.graph.storage import CoreGraph

    cfg, g = openaip_graph
    graph = CoreGraph.load(g)
    assert graph.airspace.circles == ()  # the config's circle was replaced
    assert len(graph.airspace.polygons) == 1 and "ED-R10B" in graph.airspace.polygons[0].name
    assert graph.n_arcs > 1000


def test_plan_json_path_avoids_the_real_restricted_area(openaip_graph, capsys):
    import shapely
    from cpgplan.graph.storage import CoreGraph

    cfg, g = openaip_graph
    capsys.readouterr()
    # from west of the area to east of it, across its longitude band
    rc = main(["plan", str(g), "--from", "-15000,0,90", "--to", "15000,2000,90", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0, out
    assert out["status"] == "ok" and out["length_m"] > 30000
    path, geo = np.array(out["path"]), np.array(out["path_geo"])
    assert np.hypot(*np.diff(path, axis=0).T).max() <= 5.0 + 1e-6
    lat0, lon0, alt0 = out["origin"]
    # path_geo are the points of the local plane up = 0; read back at height 0 they differ by the
    # tilt of the vertical: 15 km from the origin the plane is 18 m up, 18 m x 2.4 mrad = 4 cm
    e, n, _ = pymap3d.geodetic2enu(geo[:, 0], geo[:, 1], 0.0, lat0, lon0, alt0)
    np.testing.assert_allclose(np.column_stack([e, n]), path, atol=0.1)
    # independent check against the area as published (lon/lat polygon), on the WGS84 samples
    zone = CoreGraph.load(g).airspace.polygons[0].polygon
    assert not shapely.intersects(zone.buffer(100.0 - 1e-6), shapely.linestrings(path))


def test_plan_refuses_a_graph_for_another_config(openaip_graph, tmp_path, capsys):
    cfg, g = openaip_graph
    capsys.readouterr()
    rc = main(["plan", str(g), "--from", "-15000,0,90", "--to", "15000,2000,90", "--config", str(cfg)])
    err = capsys.readouterr().err  # the config alone (without --zones) has another airspace
    assert rc == 2 and "built for airspace" in err and "rebuild" in err


def test_bad_input_gives_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[origin]\nlat_deg = 95\nlon_deg = 0\n")
    assert main(["build", str(bad), "-o", str(tmp_path / "g.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.toml" in err and "origin.lat_deg" in err
    assert main(["plan", str(tmp_path / "missing.npz"), "--from", "0,0,0", "--to", "1,1,0"]) == 2
    assert "no such graph file" in capsys.readouterr().err
    (tmp_path / "g.npz").write_bytes(b"PK\x03\x04garbage")
    assert main(["plan", str(tmp_path / "g.npz"), "--from", "0,0,0", "--to", "1,1,0"]) == 2
    assert "truncated or corrupted" in capsys.readouterr().err


def test_a_malformed_pose_is_named(graph, tmp_path, capsys):
    g = graph.save(tmp_path / "g.npz")
    assert main(["plan", str(g), "--from", "0,0", "--to", "1,1,0"]) == 2
    assert "EAST,NORTH,HEADING" in capsys.readouterr().err


def test_plan_reports_a_blocked_goal_with_exit_1(graph, tmp_path, capsys):
    g = graph.save(tmp_path / "g.npz")
    rc = main(["plan", str(g), "--from", "50,60,45", "--to", "300,450,0"])
    out = capsys.readouterr().out
    assert rc == 1 and "goal blocked" in out and "zone" in out


def test_plan_turns_back_through_a_fan_unless_told_not_to(graph, tmp_path, capsys):
    """From (150, 150) heading south-west into the corner the graph alone finds no way to the north-east
    goal; the default plan turns through the start's fan, --no-fans reports it unreachable, and a fan
    radius of 0 m is refused with one line."""
    g = graph.save(tmp_path / "g.npz")
    pose = ["--from", "150,150,225", "--to", "950,740,0", "--fan-radius", "40"]
    assert main(["plan", str(g), *pose, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "ok"
    assert main(["plan", str(g), *pose, "--no-fans"]) == 1
    assert "unreachable" in capsys.readouterr().out
    assert main(["plan", str(g), "--from", "150,150,225", "--to", "950,740,0", "--fan-radius", "0"]) == 2
    assert "fan_radius_m must be > 0 m" in capsys.readouterr().err
