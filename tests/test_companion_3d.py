"""The companion on 3-D graphs (issue 12): closed-loop flights in lock step with the simulator.

Every check of where the vehicle went or what it was sent is made with :class:`checks.Zones3D`:
the zones read from the config (and its GeoJSON) with tomllib, json, pymap3d and shapely. Setpoints
are read off the wire as ArduCopter reads them (LOCAL_NED about the EKF origin in its Location
arithmetic, :mod:`companion.ap_location`, which the companion's own frames do not use).
"""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest
import shapely

from checks import Zones3D
from companion import messages as M
from companion import sim as S
from companion.core.base import State
from companion.settings import CompanionSettings
from cpgplan.graph.build import cached_graph
from cpgplan.config import load_config
from cpgplan.poses import Pose3D
from scenarios import BLOCK_ORIGIN, CEILING_FLOOR_M, CEILING_ZONE, ROOT, Wire, block_config, fly_lockstep

PAPER_3D = ROOT / "configs" / "paper_3d.toml"
CLIMB_TOLERANCE_DEG = 1.0  # flown flight-path angle over the graph's limit allowed for tracking


@pytest.fixture(scope="module")
def paper3d_file(tmp_path_factory):
    """configs/paper_3d.toml's graph, built once into a file."""
    path = tmp_path_factory.mktemp("g3") / "paper_3d.cpg.npz"
    cached_graph(load_config(PAPER_3D), path, progress=False)
    return path


@pytest.fixture(scope="module")
def paper3d(paper3d_file):
    from cpgplan.graph.storage3d import CoreGraph3D

    return load_config(PAPER_3D), CoreGraph3D.load(paper3d_file)


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    from scenarios import BUILDINGS

    if not BUILDINGS.is_file():
        pytest.skip(f"real-world data file {BUILDINGS} is not present")
    path = block_config(tmp_path_factory.mktemp("block"))
    cfg = load_config(path)
    return path, cfg, cached_graph(cfg, path.parent / "block.cpg.npz", progress=False)


def fly(graph, target, origin, *, start, duration_s, wind=S.WindConfig(), settings=None, waypoints=(), setup=None,
        replanning=True, vehicle="copter"):
    """A lock-step flight from ``start`` (E, N, U m, compass deg); returns (companion, track, wire).

    ``track`` (n, 6): t s, E, N, U m, horizontal and vertical speed m/s, every 0.5 s of sim time."""
    wire = Wire(*origin)
    track = []

    def on_step(sim, link, t):
        if abs(t * 2 - round(t * 2)) < 1e-6:
            s = sim.state
            track.append((t, s.east_m, s.north_m, s.up_m, math.hypot(s.v_east_mps, s.v_north_mps), s.v_up_mps))

    e, n, u, hdg = start
    comp, _ = fly_lockstep(graph, graph.airspace, observer=wire, duration_s=duration_s, target=target,
                           settings=settings or CompanionSettings(cruise_speed_mps=15.0),
                           companion_kw=dict(waypoints=tuple(waypoints), replanning=replanning), on_step=on_step, setup=setup,
                           sim_kw=dict(start_east_m=e, start_north_m=n, start_heading_deg=hdg, start_alt_m=u, wind=wind,
                                       vehicle=vehicle))
    return comp, np.array(track), wire


def climb_deg(track: np.ndarray, min_speed_mps: float = 3.0) -> np.ndarray:
    """Flown flight-path angles (deg) where the horizontal speed is at least ``min_speed_mps``."""
    moving = track[:, 4] >= min_speed_mps
    return np.degrees(np.arctan2(track[moving, 5], track[moving, 4]))


# -- the paper's Fig. 10 mission -------------------------------------------------------------------

def test_fig10_mission_with_the_papers_disturbance(paper3d):
    """Through the Fig. 10 waypoints with −0.1 m per metre of drift on east and north (the copter's
    position loop holds the path, as ArduCopter's does): it arrives, climbs within the limit, and
    no sample or setpoint is in a zone (setpoints not even in a margin)."""
    cfg, graph = paper3d
    q = cfg.queries[0]
    zones = Zones3D(PAPER_3D)
    start = (q.start.east_m, q.start.north_m, 10.0, q.start.heading_deg)  # in flight, 10 m above the paper's z = 0
    comp, track, wire = fly(graph, q.goal, (cfg.origin.lat_deg, cfg.origin.lon_deg, cfg.origin.alt_m), start=start,
                            duration_s=2400.0, wind=S.WindConfig.paper(), waypoints=q.via)
    assert comp.state is State.ARRIVED
    goal = np.array([q.goal.east_m, q.goal.north_m, q.goal.up_m])
    assert np.linalg.norm(track[-1, 1:4] - goal) < 3 * comp.s.target_tolerance_m
    # the waypoint at 300 m was passed on the way
    d_via = np.linalg.norm(track[:, 1:4] - [q.via[0].east_m, q.via[0].north_m, q.via[0].up_m], axis=1)
    assert d_via.min() <= comp.s.target_tolerance_m + 1.0
    limit = graph.vertical.max_climb_deg
    gam = climb_deg(track)
    assert np.abs(gam).max() <= limit + CLIMB_TOLERANCE_DEG, np.abs(gam).max()
    assert not zones.inside(track[:, 1:4]).any()
    sps = np.array(wire.setpoints)
    assert len(sps) > 10000
    assert not zones.in_margin(sps, tol=0.01).any()  # 1 cm: float32 on the wire
    print(f"\nfig10: arrived in {track[-1, 0]:.0f} s, {comp.replans} replans, max |climb| {np.abs(gam).max():.2f} deg "
          f"(limit {limit:g}), {len(sps)} setpoints")


def test_a_plane_climbs_the_first_fig10_leg_on_its_carrots(paper3d):
    """ArduPlane's model (L1 towards the DO_REPOSITION point, TECS climb, glide slope down) on the
    first Fig. 10 leg from 100 m to the 300 m waypoint: it arrives (150 m, a plane's tolerance), the
    flown climb within the limit, every carrot outside the margins, nothing in a zone."""
    cfg, graph = paper3d
    q = cfg.queries[0]
    zones = Zones3D(PAPER_3D)
    settings = CompanionSettings(cruise_speed_mps=22.0, target_tolerance_m=150.0)
    comp, track, wire = fly(graph, q.via[0], (cfg.origin.lat_deg, cfg.origin.lon_deg, cfg.origin.alt_m),
                            start=(q.start.east_m, q.start.north_m, 100.0, q.start.heading_deg), duration_s=900.0,
                            settings=settings, vehicle="plane")
    assert comp.state is State.ARRIVED
    assert abs(track[-1, 3] - q.via[0].up_m) < 5.0
    assert np.abs(climb_deg(track)).max() <= graph.vertical.max_climb_deg + CLIMB_TOLERANCE_DEG
    assert not zones.inside(track[:, 1:4]).any()
    carrots = np.array(wire.setpoints)
    assert len(carrots) > 50 and carrots[:, 2].max() > 250.0  # carrots climb with the path
    assert not zones.in_margin(carrots, tol=0.01).any()


def test_a_vehicle_above_the_altitude_limits_holds_and_says_why(paper3d):
    """Measured 560 m on a graph limited to 500 m: a hold announced with the reason, its setpoints
    inside the limits; it descends into them and flies on."""
    cfg, graph = paper3d
    goal = Pose3D.from_compass(1000.0, -2000.0, 450.0, 90.0)
    comp, track, wire = fly(graph, goal, (cfg.origin.lat_deg, cfg.origin.lon_deg, cfg.origin.alt_m),
                            start=(-1000.0, -2000.0, 560.0, 90.0), duration_s=200.0)
    assert wire.texts[0] == "CPG: altitude 560 m outside the graph's altitude l", wire.texts  # (50 characters)
    # said once, not again for each metre it descends (559 m, 558 m, ...)
    assert sum(t.startswith("CPG: altitude ") for t in wire.texts) == 1, wire.texts
    sps = np.array(wire.setpoints)
    assert sps[:, 2].max() <= 500.0 + 1e-3
    assert track[-1, 3] <= 500.0
    assert comp.state is State.FLYING  # (200 s: on its way, the target 2 km off)


def test_a_trajectory_through_a_band_never_reaches_the_vehicle(paper3d):
    """A fault upstream: the trajectory being flown runs through ridge R at 60 m (band 0–100 m). With
    replanning off (nothing else steers it away) it is held at the margin: its setpoints stop there
    (the vehicle, a metre behind them, is found in the margin before the gate has to refuse one)."""
    from cpgplan.query.trajectory import Trajectory3D

    cfg, graph = paper3d
    zones = Zones3D(PAPER_3D)

    def inject(comp):
        orig = comp._replan

        def replan_once(t_ns, **kw):
            out = orig(t_ns, **kw)
            if comp.replans == 1:  # replace the first plan by a level line east through the ridge
                p = comp.pose
                bad = Trajectory3D([p.east_m], [p.north_m], [0.0], [1500.0], np.zeros((1, 4)),
                                   np.array([[60.0, 0.0, 0.0, 0.0]]))
                comp.streamer.set_trajectory(bad, t_ns, np.array([p.east_m, p.north_m]))
            return out
        comp._replan = replan_once

    goal = Pose3D.from_compass(-1500.0, 4000.0, 60.0, 90.0)
    comp, track, wire = fly(graph, goal, (cfg.origin.lat_deg, cfg.origin.lon_deg, cfg.origin.alt_m),
                            start=(-3500.0, 4000.0, 60.0, 90.0), duration_s=120.0, setup=inject, replanning=False)
    assert comp.state is State.HOLD
    # (the simulator's ArduCopter has no drag fusion: its EKF estimates no wind, which is said first)
    assert wire.texts == ["CPG: wind unknown, limit not checked",
                          "CPG: in a zone margin, replanning off: holding out"]  # (50 characters)
    assert not any(e.kind == "setpoint_blocked" for e in comp.events)
    assert not zones.in_margin(np.array(wire.setpoints), tol=0.01).any()
    assert not zones.inside(track[:, 1:4]).any()


# -- a city block: real footprints with heights ----------------------------------------------------

def low_building(z: Zones3D):
    """The block's 11.1 m building (footprint, height) as the oracle read it."""
    k = int(np.argmin(np.abs(z.bands[:, 1] - 11.1)))
    return z.shapes[k], float(z.bands[k, 1])


def test_flies_over_a_low_building_and_under_a_ceiling(block):
    """From west to east across the block at 25 m: over the 11.1 m building (a 2-D graph, whose
    zones block at every altitude, must go round it), under the approach volume whose floor is
    40 m; no sample in a zone, no setpoint in a margin, the climb within 12°."""
    path, cfg, graph = block
    zones = Zones3D(path)
    foot, height = low_building(zones)
    ceiling = shapely.Polygon(CEILING_ZONE)
    start, goal = (10.0, 65.0, 25.0, 90.0), Pose3D.from_compass(190.0, 65.0, 25.0, 90.0)
    settings = CompanionSettings(cruise_speed_mps=6.0, target_tolerance_m=3.0)
    comp, track, wire = fly(graph, goal, BLOCK_ORIGIN, start=start, duration_s=150.0, settings=settings)
    assert comp.state is State.ARRIVED
    pts = shapely.points(track[:, 1:3])
    over = shapely.contains(foot, pts)
    under = shapely.contains(ceiling, pts)
    assert over.sum() >= 10 and under.sum() >= 10  # straight across both, not round
    margin = zones.margin
    assert track[over, 3].min() >= height + margin - 0.5
    assert track[under, 3].max() <= CEILING_FLOOR_M - margin + 0.5
    assert not zones.inside(track[:, 1:4]).any()
    assert not zones.in_margin(np.array(wire.setpoints), tol=0.01).any()
    assert np.abs(climb_deg(track, 2.0)).max() <= graph.vertical.max_climb_deg + CLIMB_TOLERANCE_DEG + 1.0


def test_blown_up_into_the_ceilings_margin_it_rejoins_below(block):
    """A 12 m updraught under the approach volume puts the copter into the margin under its floor:
    it replans once from below the margin (no hold), is never sent a setpoint in the margin, and
    arrives."""
    path, cfg, graph = block
    zones = Zones3D(path)
    start, goal = (10.0, 65.0, 25.0, 90.0), Pose3D.from_compass(190.0, 65.0, 25.0, 90.0)
    settings = CompanionSettings(cruise_speed_mps=6.0, target_tolerance_m=3.0)
    pushed = {}

    def setup(comp):
        pushed["comp"] = comp

    wire = Wire(*BLOCK_ORIGIN)
    track = []

    def on_step(sim, link, t):
        c = pushed["comp"]
        if not pushed.get("done") and c.pose is not None and c.pose.east_m > 135.0:
            sim.push(0.0, 0.0, up_m=12.0)  # 25 m -> 37 m: in the margin under the 40 m floor
            pushed["done"], pushed["t"] = True, t
        if abs(t * 2 - round(t * 2)) < 1e-6:
            s = sim.state
            track.append((t, s.east_m, s.north_m, s.up_m))

    comp, _ = fly_lockstep(graph, graph.airspace, observer=wire, duration_s=150.0, target=goal, settings=settings,
                           on_step=on_step, setup=setup,
                           sim_kw=dict(start_east_m=start[0], start_north_m=start[1], start_heading_deg=start[3],
                                       start_alt_m=start[2]))
    assert pushed.get("done")
    tr = np.array(track)
    assert zones.in_margin(tr[:, 1:4]).any()  # it was in the margin
    assert comp.state is State.ARRIVED
    assert not zones.in_margin(np.array(wire.setpoints), tol=0.01).any()
    rejoins = [e for e in comp.events if e.kind == "replan" and e.data["trigger"] == "margin"]
    assert len(rejoins) == 1 and rejoins[0].t_ns * 1e-9 >= pushed["t"]
    assert rejoins[0].data["start_up_m"] <= CEILING_FLOOR_M - zones.margin  # from below the margin
    assert not any(e.kind == "state" and e.data.get("to") == "hold" for e in comp.events)
    assert wire.texts == ["CPG: wind unknown, limit not checked", "CPG: target reached, holding"]


@pytest.mark.parametrize("action", ["hold", "stop"])
def test_stale_telemetry_on_a_3d_graph_holds_at_the_vehicles_altitude_or_stops(block, action):
    """Positions stop for 4 s while the copter climbs from 10 m to 25 m across the block (over the
    11.1 m building). Hold: from
    1 s (stale_telemetry_s) after the last one, one fixed point at zero velocity, at the vehicle's
    altitude then (not the start's or the target's), within the graph's altitude limits, announced
    once; stop: no setpoint at all until positions come back. Either way the flight goes on."""
    path, cfg, graph = block
    settings = CompanionSettings(cruise_speed_mps=6.0, target_tolerance_m=3.0, stale_action=action)
    goal = Pose3D.from_compass(190.0, 65.0, 25.0, 90.0)
    pause, stale_s = (14.0, 4.0), settings.stale_telemetry_s  # (start s, duration s): in the climb
    wire, track = Wire(*BLOCK_ORIGIN), []

    def on_step(sim, link, t):
        if not track:
            sim.telemetry_pause(*pause)
        track.append((t, sim.state.up_m))

    comp, _ = fly_lockstep(graph, graph.airspace, observer=wire, duration_s=150.0, target=goal, settings=settings,
                           on_step=on_step, sim_kw=dict(start_east_m=10.0, start_north_m=65.0, start_heading_deg=90.0,
                                                        start_alt_m=10.0))
    t, sps, vel = np.array(wire.times) * 1e-9, np.array(wire.setpoints), np.array(wire.velocities)
    tr = np.array(track)
    t0, back = pause[0] + stale_s, pause[0] + pause[1]  # stale after this (within a 10 Hz tick); positions back
    late = (t > t0 + 0.1) & (t < back)
    text = {"hold": "CPG: telemetry stale, holding", "stop": "CPG: telemetry stale, setpoints stopped"}[action]
    assert wire.texts.count(text) == 1 and not any("telemetry stale" in x for x in wire.texts if x != text)
    assert ((t > pause[0] - 0.5) & (t < pause[0])).sum() >= 4  # streaming before the pause
    if action == "hold":
        assert late.sum() >= 25  # 10 Hz for the ~2.9 s of stale telemetry
        held = sps[late]
        assert np.ptp(held, axis=0).max() < 0.01  # one fixed point (float32 on the wire)
        assert (vel[late] == 0.0).all()
        up_then = tr[np.searchsorted(tr[:, 0], pause[0]), 1]  # the vehicle's altitude at its last position
        assert 14.0 < up_then < 22.0  # (climbing, from 10 m to 25 m)
        assert abs(held[0, 2] - up_then) < 1.5
        lo, hi = graph.vertical.floor_m, graph.vertical.ceiling_m
        assert lo <= held[0, 2] <= hi
    else:
        assert not late.any()
    assert ((t >= back) & (t < back + 3.0)).sum() >= 20  # setpoints again once positions are back
    assert comp.state is State.ARRIVED
    assert not Zones3D(path).in_margin(sps, tol=0.01).any()


def test_the_gate_refuses_a_setpoint_in_a_band_and_sends_one_outside(paper3d):
    """Every setpoint passes the gate: one inside ridge R's band (at 60 m, 20 m from its face) is
    replaced by a hold outside the margin, at the nearest free point (above the band or beside it)."""
    from companion.core.loop import Companion
    from companion.streamer import hold_setpoint
    from cpgplan.query.planner3d import Planner3D

    cfg, graph = paper3d
    o = cfg.origin
    comp = Companion(Planner3D(graph), Pose3D.from_compass(-1500.0, 4000.0, 60.0, 90.0), CompanionSettings())
    lat, lon, alt = pymap3d.enu2geodetic(-3400.0, 4000.0, 60.0, o.lat_deg, o.lon_deg, o.alt_m)
    for msg in (M.Heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                            | M.MAV_MODE_FLAG_SAFETY_ARMED, 4),
                M.GlobalPositionInt(1000, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 60000, 0, 0, 0, 9000)):
        comp.on_message(M.Envelope(msg, 1, 1, 1_000_000_000))
    wire = Wire(o.lat_deg, o.lon_deg, o.alt_m)
    bad = (-3180.0, 4000.0, 60.0)  # 20 m inside the ridge's footprint, in its band
    zones = Zones3D(PAPER_3D)
    assert zones.inside(np.array([bad])).all()
    for m in comp._emit(1_000_000_000, hold_setpoint(1_000_000_000, *bad, 0.0)):
        wire.on_sent(m, b"", 0)
    assert any(e.kind == "setpoint_blocked" for e in comp.events)
    assert len(wire.setpoints) == 1
    sent = np.array(wire.setpoints)
    assert not zones.in_margin(sent, tol=0.01).any()
    assert np.linalg.norm(sent[0] - bad) < 120.0  # the nearest free point, not somewhere else


def copter_at(comp, origin, east_m: float, north_m: float, up_m: float, t_ns: int) -> list:
    """The test's autopilot: a HEARTBEAT (ArduCopter, GUIDED, armed) and a GLOBAL_POSITION_INT at
    (E, N, U) m about ``origin`` (pymap3d), at rest, then one tick; what the companion sent."""
    lat, lon, alt = pymap3d.enu2geodetic(east_m, north_m, up_m, origin.lat_deg, origin.lon_deg, origin.alt_m)
    for msg in (M.Heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                            | M.MAV_MODE_FLAG_SAFETY_ARMED, 4),
                M.GlobalPositionInt(t_ns // 1_000_000, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                                    round(up_m * 1000), 0, 0, 0, 0)):
        comp.on_message(M.Envelope(msg, 1, 1, t_ns))
    return comp.tick(t_ns) + comp.after_tick(t_ns)


def test_an_arrival_in_3d_needs_the_targets_altitude_too(paper3d):
    """Right above or below the Fig. 10 waypoint (4 tolerances off in altitude, none across): no
    arrival, however many positions come; at it (within the tolerance in 3-D), two positions arrive."""
    from companion.core.loop import Companion
    from cpgplan.query.planner3d import Planner3D

    cfg, graph = paper3d
    via = cfg.queries[0].via[0]
    settings = CompanionSettings()
    comp = Companion(Planner3D(graph), via, settings)
    off = 4 * settings.target_tolerance_m
    sent = []
    for k in range(20):
        sent += copter_at(comp, cfg.origin, via.east_m, via.north_m, via.up_m + (off if k % 2 else -off), (k + 1) * 10**8)
        assert comp.state is not State.ARRIVED
    assert not any(isinstance(m, M.StatusText) and "target reached" in m.text for m in sent)
    for k in range(2):
        copter_at(comp, cfg.origin, via.east_m + 1.0, via.north_m, via.up_m - 1.0, (21 + k) * 10**8)
    assert comp.state is State.ARRIVED


def test_a_stale_hold_in_3d_is_where_the_stream_stopped_at_its_altitude(paper3d):
    """Telemetry lost on the climb of the first Fig. 10 leg: the hold is the last setpoint streamed, in
    3-D, at the altitude the stream had reached (41 m above the start here), not at the flight's first."""
    cfg, graph = paper3d
    q = cfg.queries[0]
    o = cfg.origin
    pause_s, start_up = 120.0, 10.0
    wire = Wire(o.lat_deg, o.lon_deg, o.alt_m)

    def on_step(sim, link, t):
        if t < 0.03:
            sim.telemetry_pause(pause_s, 4.0)

    comp, _ = fly_lockstep(graph, graph.airspace, observer=wire, duration_s=pause_s + 3.5, target=q.via[0],
                           on_step=on_step, sim_kw=dict(start_east_m=q.start.east_m, start_north_m=q.start.north_m,
                                                        start_heading_deg=q.start.heading_deg, start_alt_m=start_up))
    held = [e.t_ns for e in comp.events if e.kind == "state" and e.data.get("to") == "hold" and e.t_ns > pause_s * 1e9]
    assert held, "no hold after the telemetry stopped"
    sps, times = np.array(wire.setpoints), np.array(wire.times)
    before, hold = sps[times < held[0]], sps[times >= held[0]]
    assert len(hold) >= 10 and before[-1, 2] > start_up + 10.0  # it holds, and had climbed
    np.testing.assert_allclose(hold, np.broadcast_to(before[-1], hold.shape), atol=0.05)  # float32 on the wire


def test_a_recorded_3d_flight_replays_bit_exactly(block, tmp_path):
    """The recorder keeps the 3-D target (E, N, ψ, U, γ) and replay plans on the 3-D graph again."""
    from companion.recorder import open_recorder
    from companion.replay import read_recording, replay

    path, cfg, graph = block
    goal = Pose3D.from_compass(190.0, 65.0, 25.0, 90.0)
    settings = CompanionSettings(cruise_speed_mps=6.0, target_tolerance_m=3.0)
    mcap = tmp_path / "flight3d.mcap"
    rec = open_recorder(mcap, airspace=graph.airspace, target=goal, settings=settings, source="lockstep")
    comp, stats = fly_lockstep(graph, graph.airspace, observer=rec, settings=settings, target=goal, duration_s=20.0,
                               sim_kw=dict(start_east_m=10.0, start_north_m=65.0, start_heading_deg=90.0, start_alt_m=25.0))
    assert rec.close()
    recording = read_recording(mcap)
    assert recording.target == goal
    # the 3D panel's scene draws each zone at its band: the building's roof at 11.1 m, the volume's floor
    scene = recording.json["/airspace/scene"][0][1]
    zs = {round(p["z"], 2) for line in scene["entities"][0]["lines"] for p in line["points"]}
    assert {11.1, CEILING_FLOOR_M, 60.0} <= zs  # 60 m: the volume's ceiling clipped to max_alt_m
    res = replay(mcap, graph)
    assert res.identical and len(res.replans) == comp.replans >= 2
    assert not res.airspace_changed


# -- the pieces -------------------------------------------------------------------------------------

def _climb_traj(length_m: float, dz_m: float):
    """A straight arc east of length ``length_m`` climbing ``dz_m`` on a smooth-step z(u) = dz·(3u² − 2u³)."""
    from cpgplan.query.trajectory import Trajectory3D

    return Trajectory3D([0.0], [0.0], [0.0], [length_m], np.zeros((1, 4)), np.array([[20.0, 0.0, 3 * dz_m, -2 * dz_m]]))


def test_speed_profile_keeps_the_vertical_limits():
    """On a straight climb, with the slope and its rate from numpy.polynomial: v·tanγ within the climb
    rate, v²·|d tanγ/ds| within the vertical acceleration, and the horizontal speed at cruise where flat."""
    from numpy.polynomial import polynomial as P

    from companion.profile import SpeedLimits, speed_profile

    L, dz = 300.0, 40.0
    traj = _climb_traj(L, dz)
    lim = SpeedLimits(cruise_mps=10.0, accel_max_mps2=2.0, lat_accel_max_mps2=3.0, climb_max_mps=1.5,
                      descent_max_mps=1.0, vert_accel_max_mps2=0.05)
    pr = speed_profile(traj, lim, 10.0, None)
    zc = np.array([20.0, 0.0, 3 * dz, -2 * dz])
    u = pr.s / L
    tan = P.polyval(u, P.polyder(zc)) / L
    dtan = P.polyval(u, P.polyder(zc, 2)) / L**2
    assert (pr.v * tan <= lim.climb_max_mps + 1e-6).all()
    assert (pr.v**2 * np.abs(dtan) <= lim.vert_accel_max_mps2 + 1e-6).all()
    assert (pr.v * np.sqrt(1 + tan**2) <= lim.cruise_mps + 1e-6).all()
    assert pr.v.min() < 0.8 * lim.cruise_mps  # the climb limit bites in the middle
    down = speed_profile(_climb_traj(L, -dz), lim, 10.0, None)
    tan_d = -P.polyval(down.s / L, P.polyder(zc)) / L
    assert (-down.v * tan_d <= lim.descent_max_mps + 1e-6).all()


def test_streamer_setpoints_follow_the_trajectorys_altitude_and_climb():
    """3-D setpoints: z on the trajectory (numpy.polynomial at the setpoint's u), v_up = tanγ times the
    vehicle's speed along the path, and z never behind the vehicle's projection."""
    from numpy.polynomial import polynomial as P

    from companion.profile import SpeedLimits
    from companion.streamer import Streamer

    L, dz = 300.0, 40.0
    traj = _climb_traj(L, dz)
    zc = np.array([20.0, 0.0, 3 * dz, -2 * dz])
    st = Streamer(SpeedLimits(cruise_mps=8.0, climb_max_mps=5.0))
    st.set_trajectory(traj, 0, np.array([0.0, 0.0]), 8.0)
    x = 0.0
    for k in range(1, 200):
        t_ns = k * 100_000_000
        v_along = 6.0  # the vehicle makes 6 m/s over the ground, the profile says 8
        x += v_along * 0.1
        sp = st.sample(t_ns, 0.0, np.array([x, 0.0]), np.array([v_along, 0.0]))
        u = sp.east_m / L
        assert sp.up_m == pytest.approx(P.polyval(u, zc), abs=1e-6)
        tan = P.polyval(u, P.polyder(zc)) / L
        assert sp.v_up_mps == pytest.approx(tan * v_along, abs=1e-9)
        assert sp.east_m >= x - 1e-6 and sp.east_m <= x + 10.0 + 1e-6
        if sp.east_m >= L - 1.0:
            break


def test_signed_distance_agrees_with_the_config_read_by_shapely():
    """Airspace3D.signed_distance against the zones read straight from configs/paper_3d.toml: its sign
    is "not in a margin", and a ball of that radius around a free point holds no point in a margin."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    a3 = load_config(PAPER_3D).airspace3d
    zones = Zones3D(PAPER_3D)
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(64, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)

    @settings(max_examples=150, deadline=None)
    @given(st.floats(-4000, 5000), st.floats(-3000, 5000), st.floats(-20, 520))
    def check(e, n, u):
        p = np.array([e, n, u])
        d = float(a3.signed_distance(p[None])[0])
        assert (d > 1e-6) == (not zones.in_margin(p[None], tol=-1e-6)[0]) or abs(d) < 1e-3
        if d > 0.5:
            assert not zones.in_margin(p + 0.98 * d * dirs, tol=1e-6).any()

    check()
    # around the ridge R (band 0..100 m, margin 50): 10 m over its top margin, 10 m into it
    assert a3.signed_distance(np.array([[-3000.0, 3000.0, 160.0], [-3000.0, 3000.0, 140.0]])) == \
        pytest.approx([10.0, -10.0], abs=1e-6)


def test_osm_heights_become_bands_and_bad_ones_are_named(tmp_path, shared_data):
    """OSM ``height`` / ``min_height`` (numbers or "12 m") give a zone's band; a height that is not a
    length is refused with the JSON path of the fault."""
    import json

    from cpgplan.errors import ConfigError
    from cpgplan.geodesy import GeoOrigin
    from cpgplan.airspace.geojson import read_geojson
    from scenarios import block_features

    feats = block_features()
    assert len(feats) >= 5
    path = tmp_path / "b.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    z = read_geojson(path, GeoOrigin(*BLOCK_ORIGIN))
    assert [b.ceiling_m for b in z.polygon_bands] == [float(f["properties"]["height"]) for f in feats]
    assert all(b.floor_m == 0.0 for b in z.polygon_bands)
    feats[1] = dict(feats[1], properties={"height": "12 m", "min_height": "3"})
    feats[2] = dict(feats[2], properties={"height": "tall"})
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats[:2]}))
    b = read_geojson(path, GeoOrigin(*BLOCK_ORIGIN)).polygon_bands[1]
    assert (b.floor_m, b.ceiling_m) == (3.0, 12.0)
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats[:3]}))
    with pytest.raises(ConfigError, match=r"features\[2\]\.properties\.height.*metres"):
        read_geojson(path, GeoOrigin(*BLOCK_ORIGIN))


def test_a_missions_altitudes_become_3d_legs(paper3d, shared_data):
    """A QGroundControl .plan flown on a 3-D graph: items at 50 m above home become poses 50 m above
    the home's altitude over the origin's; on a 3-D graph a waypoint without one is refused."""
    import json

    from companion import preflight as P
    from companion.errors import CompanionError
    from cpgplan.geodesy import GeoOrigin

    plan = shared_data / "plan" / "mission_only_no_fence.plan"
    home = json.loads(plan.read_text())["mission"]["plannedHomePosition"]
    origin = GeoOrigin(home[0], home[1], 400.0)
    wps = P.mission_file_waypoints(plan, origin)
    assert len(wps) >= 2
    assert all(w.up_m == pytest.approx(50.0 + home[2] - 400.0) for w in wps)
    cfg, graph = paper3d
    from cpgplan.query.planner3d import Planner3D

    planner = Planner3D(graph)
    bad = [P.Waypoint(0.0, -2500.0, None, 1, "item 1", None)]
    with pytest.raises(CompanionError, match="no altitude"):
        P.check_waypoints(planner, bad, False)
    legs = P.route(planner, None, [P.Waypoint(-1000.0, -2000.0, None, 1, "a", 100.0),
                                   P.Waypoint(1000.0, -2000.0, None, 2, "b", 150.0)], 8)
    assert [type(p).__name__ for p in legs] == ["Pose3D", "Pose3D"] and legs[1].up_m == 150.0


def test_a_ground_station_target_keeps_its_altitude_above_home(block):
    """DO_REPOSITION (COMMAND_INT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, z = 40 m above home) on the block's
    3-D graph: accepted, and flown to at 40 m (home is the start, at the origin's altitude); one with
    a terrain frame is denied with the reason. The simulator's copter lags its setpoints as ArduCopter
    does: when the setpoint reaches the end of the trajectory the copter is still metres behind, which
    is no trajectory ending short of the target (the loop took it for one, held and replanned every
    ~50 s, and never arrived)."""
    from pymavlink import mavutil

    path, cfg, graph = block
    settings = CompanionSettings(cruise_speed_mps=6.0, target_tolerance_m=3.0)
    lat0, lon0, alt0 = BLOCK_ORIGIN
    gs, wire = {}, Wire(*BLOCK_ORIGIN)

    def send(m, link, e, n, frame, z):
        lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, lat0, lon0, alt0)
        m.mav.command_int_send(1, 191, frame, M.MAV_CMD_DO_REPOSITION, 0, 0, -1.0, 0, 0, math.nan,
                               int(round(lat * 1e7)), int(round(lon * 1e7)), z)

    def ground_station(sim, link, t):
        if "m" not in gs:
            gs["m"] = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.local_address[1]}", source_system=255,
                                                 source_component=190, dialect="ardupilotmega")
        if abs(t - 3.0) < 0.011:
            send(gs["m"], link, 180.0, 20.0, 10, 40.0)  # MAV_FRAME_GLOBAL_TERRAIN_ALT: no terrain model
        if abs(t - 5.0) < 0.011:
            send(gs["m"], link, 180.0, 20.0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 40.0)

    try:
        comp, _ = fly_lockstep(graph, graph.airspace, observer=wire, duration_s=150.0, settings=settings,
                               target=Pose3D.from_compass(190.0, 65.0, 25.0, 90.0), on_step=ground_station,
                               sim_kw=dict(start_east_m=10.0, start_north_m=65.0, start_heading_deg=90.0,
                                           start_alt_m=25.0))
    finally:
        if "m" in gs:
            gs["m"].close()
    assert comp.state is State.ARRIVED
    # the copter lags its setpoint at every trajectory's end: held at the target, never taken for short
    assert not [e for e in comp.events if e.kind == "state" and "end of trajectory short" in e.text]
    assert comp.target.up_m == pytest.approx(40.0, abs=0.01)
    assert comp.pose.up_m == pytest.approx(40.0, abs=comp.s.target_tolerance_m)
    assert "CPG: target not understood" in wire.texts and "CPG: new target accepted" in wire.texts
    assert not Zones3D(path).in_margin(np.array(wire.setpoints), tol=0.01).any()


def test_companion_run_wants_poses_of_the_graphs_dimension(paper3d_file, capsys):
    """`companion run` on a 3-D graph: a 2-D target, a 2-D graph for a 3-D config and the reverse are
    refused with the form expected (exit 2, before anything is flown)."""
    from companion.cli import main

    base = ["run", "--config", str(PAPER_3D), "--graph", str(paper3d_file), "--connect", "udpin:127.0.0.1:0",
            "--duration", "0.1", "--no-record"]
    assert main(base + ["--target", "1000,2000,90"]) == 2
    assert "this is a 3-D graph: expected EAST,NORTH,UP,HEADING" in capsys.readouterr().err
    assert main(base + ["--target-geo", "44.5,11.35,90"]) == 2
    assert "give LAT,LON,ALT,HEADING (degrees, ALT m above sea level" in capsys.readouterr().err
    urban = ROOT / "configs" / "urban.toml"
    assert main(["run", "--config", str(urban), "--graph", str(paper3d_file), "--connect", "udpin:127.0.0.1:0",
                 "--target", "600,400,45", "--no-record"]) == 2
    assert "describes a 2-D airspace but" in capsys.readouterr().err
