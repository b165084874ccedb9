"""The wind grid (issue 29) in CI: the simulator's ArduCopter flies two city routes whose corners turn
along building edges in wind from 8 directions at 4 and 6 m/s (SIM_WIND_SPD, with SITL's height profile; 8 and 10 m/s: the
benchmark, benchmarks/wind_grid.py, see its GRID),
in calm air and in issue 29's 6 and 8 m/s from 100°, with gusts, in lock step over 127.0.0.1 UDP
(``harness.fly``); one test per wind, both routes in it.

Judged by ``oracle.py`` (the zones read from the TOML with tomllib and shapely, positions with pymap3d;
nothing of cpgplan's clearance or the companion): no sample of the truth track inside a building, and
no margin entry deeper than half the 8 m margin. The figures of every flight (least distance, margin
entries, hold <-> fly changes and STATUSTEXTs, setpoints whose straight way from the vehicle crosses
a margin) are printed as a table at the end (``pytest -s``); ``python -m benchmarks.wind_grid`` prints
the same table and writes it to benchmarks/results/wind_grid.json.

``test_a_setpoint_across_a_building_from_the_vehicle_is_never_sent``: the copter, beside a building
and far off its path (pushed there), must never be sent a setpoint whose straight way from where it
measures itself crosses a zone or its margin.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
import shapely

from harness import ROOT, fly
from oracle import read_zones

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import wind_grid as W  # noqa: E402
from companion import messages as M  # noqa: E402
from companion.core.base import State  # noqa: E402
from cpgplan.config import load_config  # noqa: E402
from cpgplan.graph.build import build_graph  # noqa: E402
from cpgplan.poses import Pose2D  # noqa: E402


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    """(config path, config, graph, oracle zones) of the wind grid's city, the graph built once."""
    path = W.write_city(tmp_path_factory.mktemp("wind_city"))
    cfg = load_config(path)
    graph, _ = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, cfg.arcs)
    return path, cfg, graph, read_zones(path)


@pytest.fixture(scope="module")
def flown(city, request):
    """The flights of every wind selected in this session, flown up front in two processes (the
    machine's two cores; each flight is deterministic, whichever process flies it): {(speed, from): rows}.
    The table of them all is printed when the module ends."""
    path, _, graph, _ = city
    grid = [w for w in W.GRID if any(getattr(item, "callspec", None) is not None and item.originalname == "test_wind_grid"
                                     and (item.callspec.params["speed"], item.callspec.params["from_deg"]) == w
                                     for item in request.session.items)]
    out = W.fly_grid(path, graph, grid)
    yield out
    print("\n\nwind grid (internal simulator, lock step):\n" + W.table([r for w in grid for r in out[w]]))


@pytest.mark.parametrize("speed, from_deg", W.GRID, ids=[W.wind_id(*w) for w in W.GRID])
def test_wind_grid(flown, city, speed, from_deg):
    zones = city[3]
    rows = flown[(speed, from_deg)]
    print("\n" + W.table(rows))
    bad = [f"{r['route']}: {why}" for r in rows for why in W.failures(r, zones.margin_m)]
    assert not bad, f"wind {W.wind_id(speed, from_deg)}: " + "; ".join(bad)


# the winds the companion's limit (max_wind_mps) must refuse: SIM_WIND_SPD 8 and 10 m/s are 5.7 and 7.1 m/s
# at the 30 m the copter flies (SITL's height profile). With EKF3 drag fusion the simulator's ArduCopter
# reports that wind in WIND, as SITL's did (8 m/s from 100°: 5.8-6.0 m/s from 107°)
STRONG = [(v, d) for v in (8.0, 10.0) for d in W.DIRECTIONS_DEG]


@pytest.mark.parametrize("speed, from_deg", STRONG, ids=[W.wind_id(*w) for w in STRONG])
def test_a_wind_above_the_limit_is_refused_before_the_flight(city, speed, from_deg):
    """Without a wind estimate these winds are flown (the benchmark: at 10 m/s two flights of 16 enter a
    building); with one, the route is not started: said over STATUSTEXT, the copter left where it hovers."""
    path, cfg, graph, _ = city
    start = W.ROUTES["north"][0]
    f = W.fly_route(cfg, graph, "north", speed, from_deg, setup=lambda sim: sim.params.update(W.DRAG_FUSION),
                    duration_s=10.0)
    texts = [m.text for m in f.sent if isinstance(m, M.StatusText)]
    wind = f"{speed * np.sqrt(0.5):.1f} m/s"  # the wind at 30 m, where SITL's blows sqrt(30 / 60) of it
    assert f"CPG: wind {wind} > {f.companion.s.max_wind_mps:.1f} m/s limit: not flying" in texts
    moved = np.hypot(f.track[:, 1] - start[0], f.track[:, 2] - start[1])  # (the gust at t = 0 moves it 3 m)
    assert moved.max() < 5.0 and f.companion.replans == 0


# the jump: route 'north' flies north on x ~ 150 beside building b10's west wall, turns east round its
# north-west corner (160, 104) and flies east along y ~ 113. Once it is well into that eastward leg it
# is moved (its velocity, east at cruise speed, kept) to PUSHED_TO, down in the south street beside the
# same building, 21 m from its south wall, clear of every margin, flying along the street; its position
# controller's target moves with it (as after an EKF position reset), so where it goes next is what the
# companion sends. Its path, and where its setpoint was, are now on the far side of the building: the
# straight way from the vehicle to any point of that eastward leg crosses the building
JUMP_ROUTE = "north"
PUSH_WHEN_EAST_OF_M = 185.0
PUSHED_TO = (180.0, 15.0)


def test_a_setpoint_across_a_building_from_the_vehicle_is_never_sent(city):
    _, cfg, graph, zones = city
    pushed = {}

    def push(sim, t):
        s = sim.state
        if not pushed and s.east_m > PUSH_WHEN_EAST_OF_M and s.north_m > 104.0:
            pushed.update(t=t, frm=(s.east_m, s.north_m))
            sim.push(PUSHED_TO[0] - s.east_m, PUSHED_TO[1] - s.north_m, target_follows=True)

    a, b = W.ROUTES[JUMP_ROUTE]
    f = fly(cfg, graph, start=Pose2D.from_compass(*a), goal=Pose2D.from_compass(*b), duration_s=W.FLIGHT_LIMIT_S,
            during=push)
    assert pushed, "the copter never reached the eastward leg"
    # the set-up does what it says: the vehicle lands clear of every margin, and the straight way from it
    # to where it was (on its path) crosses the building
    assert zones.distance(np.array([PUSHED_TO]))[0] > zones.margin_m + 5.0
    assert shapely.intersects(zones.zones, shapely.linestrings([PUSHED_TO, pushed["frm"]]))
    row = W.figures(f, zones, JUMP_ROUTE, 0.0, 0.0)
    print("\n" + W.table([{**row, "wind": "pushed"}]))
    veh, sp = W.ways(f, zones)
    crossing, way = W.way_crossings(zones.zones, zones.margin_m, veh, sp)
    bad = []
    if crossing.any():
        k = int(np.flatnonzero(crossing)[0])
        bad.append(f"{int(crossing.sum())} setpoints sent whose straight way from the vehicle crosses a zone or its margin, "
                   f"the first from {veh[k].round(1)} to {sp[k].round(1)} ({way[k]:.2f} m from a building)")
    bad += W.failures(row, zones.margin_m)
    if f.companion.state is not State.ARRIVED:  # refusing the jump must not end the flight
        bad.append(f"not arrived ({f.companion.state.value}, {row['final_to_goal_m']} m from the goal)")
    assert not bad, "; ".join(bad)
