"""Shared fixtures: a small airspace and graph that build in well under a second."""

from __future__ import annotations

import pytest

from cpgplan.build import build_graph
from scenarios import SHARED_DATA, SMALL_RULES, SMALL_SIGMA, small_airspace


@pytest.fixture(scope="session")
def airspace() -> Airspace:
    return small_airspace()


@pytest.fixture(scope="session")
def graph(airspace):
    g, _ = build_graph(airspace, SMALL_RULES, SMALL_SIGMA)
    return g


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real-world data folder {SHARED_DATA} is not present")
    return SHARED_DATA


# -- a recorded lock-step flight (recorder / replay tests) ------------------------------

FLIGHT_S = 25.0  # simulated seconds: enough for several replans, ~1 s of CPU


def fly_lockstep(graph, airspace, *, observer=None, duration_s: float = FLIGHT_S, settings=None, target=None):
    """A copter simulator and a Companion in lock step over loopback UDP; returns (companion, stats)."""
    from companion import link as L
    from companion import sim as S
    from companion.core import Companion
    from companion.runner import run_lockstep
    from companion.settings import CompanionSettings
    from cpgplan.poses import Pose2D
    from cpgplan.query import Planner

    settings = settings or CompanionSettings(cruise_speed_mps=15.0)
    target = target or Pose2D.from_compass(900.0, 700.0, 45.0)
    cfg = S.SimConfig(origin=airspace.origin, start_east_m=100.0, start_north_m=100.0, start_heading_deg=45.0,
                      start_alt_m=30.0, position_rate_hz=20.0)
    clock = {"t": 0}
    link = L.open_link("udpin:127.0.0.1:0", clock=lambda: clock["t"])
    sim = S.Simulator.open(f"udpout:127.0.0.1:{link.local_address[1]}", cfg)
    step = sim.step

    def stepped(dt):  # envelopes are stamped with the simulated time of the step that sent them
        step(dt)
        clock["t"] = int(round(sim.t_s * 1e9))

    sim.step = stepped
    try:
        companion = Companion(Planner(graph), target, settings)
        stats = run_lockstep(companion, link, sim, dt_s=0.02, duration_s=duration_s, observer=observer)
    finally:
        sim.close()
        link.close()
    return companion, stats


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
