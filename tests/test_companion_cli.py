"""`companion run` on the command line: negative poses (south, west), --set, one-line errors."""

from __future__ import annotations

import re

import pymap3d
import pytest

from companion.cli import main
from cpgplan.cli import main as cpgplan_main
from scenarios import CLI_CONFIG

CMAC = (-35.363261, 149.165230)  # ArduPilot's default SITL home: south of the equator


@pytest.fixture(scope="module")
def southern(tmp_path_factory):
    d = tmp_path_factory.mktemp("south")
    cfg = d / "cmac.toml"
    cfg.write_text(CLI_CONFIG.format(lat=CMAC[0], lon=CMAC[1]))
    graph = d / "cmac.npz"
    assert cpgplan_main(["build", str(cfg), "-o", str(graph), "--no-progress"]) == 0
    return cfg, graph


def _run(cfg, graph, *extra):
    return main(["run", "--config", str(cfg), "--graph", str(graph), "--connect", "udpin:127.0.0.1:0",
                 "--duration", "0.2", "--no-record", *extra])


def test_a_southern_hemisphere_target_geo_is_taken_and_converted(southern, capsys):
    cfg, graph = southern
    lat, lon = -35.355, 149.155  # 917 m north, 929 m west of the origin, clear of the circle's margin
    assert _run(cfg, graph, "--target-geo", f"{lat},{lon},45") == 0
    out = capsys.readouterr().out
    m = re.search(r"target \(E (-?[\d.]+) m, N (-?[\d.]+) m, hdg 45\.0°\)", out)
    assert m, out
    e, n, _ = pymap3d.geodetic2enu(lat, lon, 0.0, *CMAC, 0.0)
    assert float(m.group(1)) == pytest.approx(e, abs=0.1) and float(m.group(2)) == pytest.approx(n, abs=0.1)
    assert e < -900 and n > 900


def test_negative_local_target_and_set_overrides(southern, capsys):
    cfg, graph = southern
    assert _run(cfg, graph, "--target", "-2000,-1500,270", "--set", "cruise_speed_mps=22",
                "--set", "profile=plane") == 0
    assert "target (E -2000.0 m, N -1500.0 m, hdg 270.0°)" in capsys.readouterr().out


@pytest.mark.parametrize("item, message", [
    ("cruise_speed_mps=fast", "companion.cruise_speed_mps: must be a number, got 'fast'"),
    ("system_id=300", "companion.system_id: must be a whole number 0..255 (a MAVLink id), got 300"),
    ("no_such_key=1", "companion.no_such_key: unknown key"),
    ("cruise_speed_mps", "--set 'cruise_speed_mps': expected KEY=VALUE"),
])
def test_bad_set_is_one_line_and_exit_2(southern, capsys, item, message):
    cfg, graph = southern
    assert _run(cfg, graph, "--target", "-2000,-1500,270", "--set", item) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("companion: error:") and message in err and "\n" not in err


@pytest.mark.parametrize("command", ["demo", "run"])
def test_live_without_the_live_extra_fails_at_once_saying_how_to_install_it(southern, tmp_path, monkeypatch, capsys,
                                                                             command):
    """Issue 27: without foxglove-sdk, `--live` failed only after the graph was built (and the link
    opened). Now it fails first: the demo builds no graph, and run's missing graph is not reached."""
    import sys

    monkeypatch.setitem(sys.modules, "foxglove", None)  # `import foxglove` raises ImportError, as when not installed
    cfg, _ = southern
    out = tmp_path / "out"
    if command == "demo":
        argv = ["demo", "--config", str(cfg), "--out", str(out), "--no-record", "--live"]
    else:
        argv = ["run", "--config", str(cfg), "--graph", str(tmp_path / "missing.npz"), "--connect", "udpin:127.0.0.1:0",
                "--target", "0,2000,90", "--no-record", "--live", "8765"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install 'cpg-companion[live]'" in err and len(err.splitlines()) == 1, err
    assert not list(tmp_path.rglob("*.npz"))  # no graph was built
