"""The companion on 3-D graphs (issue 12): closed-loop flights in lock step with the simulator.

Every check of where the vehicle went or what it was sent is made with :class:`checks.Zones3D`:
the zones read from the config (and its GeoJSON) with tomllib, json, pymap3d and shapely. Setpoints
are read off the wire as ArduCopter reads them (LOCAL_NED about the EKF origin in its Location
arithmetic, :mod:`companion.ap_location`, which the companion's own frames do not use).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pymap3d
import pytest
import shapely

from checks import Zones3D
from companion import ap_location as AL
from companion import messages as M
from companion import sim as S
from companion.core import State
from companion.settings import CompanionSettings
from cpgplan.build import cached_graph
from cpgplan.config import load_config
from cpgplan.poses import Pose3D
from scenarios import BLOCK_ORIGIN, CEILING_FLOOR_M, CEILING_ZONE, ROOT, block_config, fly_lockstep

PAPER_3D = ROOT / "configs" / "paper_3d.toml"
CLIMB_TOLERANCE_DEG = 1.0  # flown flight-path angle over the graph's limit allowed for tracking


@pytest.fixture(scope="module")
def paper3d(tmp_path_factory):
    cfg = load_config(PAPER_3D)
    return cfg, cached_graph(cfg, tmp_path_factory.mktemp("g3") / "paper_3d.cpg.npz", progress=False)


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    path = block_config(tmp_path_factory.mktemp("block"))
    cfg = load_config(path)
    return path, cfg, cached_graph(cfg, path.parent / "block.cpg.npz", progress=False)


class Wire:
    """An observer: every position setpoint the companion sent, as ENU (E, N, U) m about ``origin``
    (lat, lon, alt), read as ArduCopter reads it; and the STATUSTEXTs."""

    def __init__(self, lat0: float, lon0: float, alt0: float):
        self.o = (lat0, lon0, alt0)
        self.setpoints: list[tuple[float, float, float]] = []
        self.texts: list[str] = []

    def on_received(self, env) -> None:
        pass

    def on_event(self, ev) -> None:
        pass

    def on_sent(self, msg, raw: bytes, t_ns: int) -> None:
        lat0, lon0, alt0 = self.o
        if isinstance(msg, M.SetPositionTargetLocalNed):  # x north, y east of the EKF origin (= the origin here)
            lat_e7, lon_e7 = AL.offset((round(lat0 * 1e7), round(lon0 * 1e7)), float(msg.x), float(msg.y))
            e, n, u = pymap3d.geodetic2enu(lat_e7 * 1e-7, lon_e7 * 1e-7, alt0 - float(msg.z), lat0, lon0, alt0)
            self.setpoints.append((float(e), float(n), float(u)))
        elif isinstance(msg, M.SetPositionTargetGlobalInt):
            e, n, u = pymap3d.geodetic2enu(msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt, lat0, lon0, alt0)
            self.setpoints.append((float(e), float(n), float(u)))
        elif isinstance(msg, M.StatusText):
            self.texts.append(msg.text)


def fly(graph, target, origin, *, start, duration_s, wind=S.WindConfig(), settings=None, waypoints=(), setup=None,
        replanning=True):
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
                           sim_kw=dict(start_east_m=e, start_north_m=n, start_heading_deg=hdg, start_alt_m=u, wind=wind))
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


def test_a_vehicle_above_the_altitude_limits_holds_and_says_why(paper3d):
    """Measured 560 m on a graph limited to 500 m: a hold announced with the reason, its setpoints
    inside the limits; it descends into them and flies on."""
    cfg, graph = paper3d
    goal = Pose3D.from_compass(1000.0, -2000.0, 450.0, 90.0)
    comp, track, wire = fly(graph, goal, (cfg.origin.lat_deg, cfg.origin.lon_deg, cfg.origin.alt_m),
                            start=(-1000.0, -2000.0, 560.0, 90.0), duration_s=200.0)
    assert any(t.startswith("CPG: altitude 560 m outside the graph's altitude") for t in wire.texts), wire.texts
    sps = np.array(wire.setpoints)
    assert sps[:, 2].max() <= 500.0 + 1e-3
    assert track[-1, 3] <= 500.0
    assert comp.state in (State.FLYING, State.ARRIVED)


def test_a_trajectory_through_a_band_never_reaches_the_vehicle(paper3d):
    """A fault upstream: the trajectory being flown runs through ridge R at 60 m (band 0–100 m). With
    replanning off (nothing else steers it away) it is held at the margin: its setpoints stop there
    (refused by the gate, or the vehicle, a metre behind them, is found at the margin first)."""
    from cpgplan.graph3d import Trajectory3D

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
    assert any(t.startswith(("CPG: trajectory leads into a zone margin", "CPG: in a zone margin")) for t in wire.texts)
    assert not zones.in_margin(np.array(wire.setpoints), tol=0.01).any()
    assert not zones.inside(track[:, 1:4]).any()


# -- a city block: real footprints with heights ----------------------------------------------------

def block_zones(path: Path) -> Zones3D:
    return Zones3D(path)


def low_building(z: Zones3D):
    """The block's 11.1 m building (footprint, height) as the oracle read it."""
    k = int(np.argmin(np.abs(z.bands[:, 1] - 11.1)))
    return z.shapes[k], float(z.bands[k, 1])


def test_flies_over_a_low_building_and_under_a_ceiling(block):
    """From west to east across the block at 25 m: over the 11.1 m building (a 2-D graph, whose
    zones block at every altitude, must go round it), under the approach volume whose floor is
    40 m; no sample in a zone, no setpoint in a margin, the climb within 12°."""
    path, cfg, graph = block
    zones = block_zones(path)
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
    it replans from below the margin (or holds there), is never sent a setpoint in the margin, and
    arrives."""
    path, cfg, graph = block
    zones = block_zones(path)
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
    assert any(e.kind == "replan" and e.data["trigger"] in ("margin", "retry") for e in comp.events) or \
        any(e.kind == "state" and e.data.get("to") == "hold" for e in comp.events)


def test_the_gate_refuses_a_setpoint_in_a_band_and_sends_one_outside(paper3d):
    """Every setpoint passes the gate: one inside ridge R's band (at 60 m, 20 m from its face) is
    replaced by a hold outside the margin, at the nearest free point (above the band or beside it)."""
    from companion.core import Companion
    from companion.streamer import hold_setpoint
    from cpgplan.query3d import Planner3D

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
