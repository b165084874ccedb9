"""Shared fixtures: a small airspace and graph that build in well under a second."""

from __future__ import annotations

import os

import pytest

# The builds of the tests run without the warm-up child of cpgplan.query.warm (a compiler process
# per `cpgplan build`); tests/test_warm.py runs it on purpose.
os.environ.setdefault("CPGPLAN_NO_WARM", "1")

from cpgplan.graph.build import build_graph
from scenarios import (BUILDINGS, SHARED_DATA, SMALL_RULES, SMALL_SIGMA, city_airspace, fly_lockstep,
                       generated_airspace, small_airspace)


@pytest.fixture(scope="session")
def airspace():
    return small_airspace()


@pytest.fixture(scope="session")
def graph(airspace):
    g, _ = build_graph(airspace, SMALL_RULES, SMALL_SIGMA)
    return g


@pytest.fixture(scope="session", params=["real", "generated"])
def stage_airspace(request):
    """The node and clearance-grid stages' airspaces: real footprints (skipped without the data file)
    and a generated city."""
    if request.param == "generated":
        return generated_airspace()
    if not BUILDINGS.is_file():
        pytest.skip(f"real-world data file {BUILDINGS} is not present")
    a = city_airspace()
    assert len(a.polygons) > 100
    return a


@pytest.fixture(scope="session")
def shared_data():
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real-world data folder {SHARED_DATA} is not present")
    return SHARED_DATA


@pytest.fixture(scope="session")
def recorded_flight(tmp_path_factory, graph, airspace):
    """(path, companion, stats) of one recorded lock-step flight, shared by the MCAP tests."""
    from companion.recorder import open_recorder
    from companion.settings import CompanionSettings
    from cpgplan.poses import Pose2D

    path = tmp_path_factory.mktemp("mcap") / "flight.mcap"
    settings = CompanionSettings(cruise_speed_mps=15.0)
    target = Pose2D.from_compass(900.0, 700.0, 45.0)
    rec = open_recorder(path, airspace=airspace, target=target, settings=settings, source="lockstep")
    companion, stats = fly_lockstep(graph, airspace, observer=rec, settings=settings, target=target)
    status = rec.close()
    assert status, status.error
    return path, companion, stats
