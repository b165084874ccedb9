"""Closed-loop fixtures: graphs built once per session, and a lock-step flight harness."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from companion import messages as M
from companion.core.loop import Companion
from companion.link.connection import open_link
from companion.runner import run_lockstep
from companion.settings import CompanionSettings
from companion.sim.simulator import SimConfig, Simulator
from companion.sim.vehicles import CopterParams
from companion.sim.wind import WindConfig
from cpgplan.graph.build import build_graph
from cpgplan.config import load_config
from cpgplan.query.planner import Planner

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def urban():
    cfg = load_config(ROOT / "configs" / "urban.toml")
    graph, _ = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, cfg.arcs)
    return cfg, graph


@pytest.fixture(scope="session")
def paper2d_r300():
    """paper_2d with the paper's case 2 arcs: order 6, turn radius >= 300 m (a plane can fly them)."""
    from dataclasses import replace

    cfg = load_config(ROOT / "configs" / "paper_2d.toml")
    arcs = replace(cfg.arcs, order=6, min_radius_m=300.0)
    graph, _ = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, arcs)
    return cfg, graph


@dataclass
class Flight:
    companion: Companion
    sim: Simulator
    track: np.ndarray  # (n, 3): sim time s, east m, north m (truth)
    sent: list = field(default_factory=list)  # messages the companion sent
    sent_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # when each was sent, sim time s
    # per message in ``sent``: the last GLOBAL_POSITION_INT the companion had received before it (or None)
    seen: list = field(default_factory=list)

    def setpoint_times(self) -> np.ndarray:
        """Sim times (s) of the position setpoints sent (SET_POSITION_TARGET_*, DO_REPOSITION)."""
        return np.array([t for t, m in zip(self.sent_t, self.sent) if is_setpoint(m)])

    def events(self, kind: str):
        return [e for e in self.companion.events if e.kind == kind]


def is_setpoint(msg) -> bool:
    """A position setpoint: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, or a plane's DO_REPOSITION."""
    return isinstance(msg, (M.SetPositionTargetLocalNed, M.SetPositionTargetGlobalInt)) or (
        isinstance(msg, M.CommandInt) and msg.command == M.MAV_CMD_DO_REPOSITION)


class Capture:
    """An observer keeping every message the companion sent (in ``sent``), when (``t_ns``, sim ns) and,
    beside each, the last GLOBAL_POSITION_INT it had received from the autopilot (in ``seen``)."""

    def __init__(self, sent: list | None = None):
        self.sent = [] if sent is None else sent
        self.t_ns: list[int] = []
        self.seen: list = []
        self._position = None

    def on_received(self, env):
        if env.from_target and isinstance(env.msg, M.GlobalPositionInt):
            self._position = env.msg

    def on_sent(self, msg, raw, t_ns):
        self.sent.append(msg)
        self.t_ns.append(t_ns)
        self.seen.append(self._position)

    def on_event(self, ev):
        pass


def fly(cfg, graph, *, vehicle="copter", wind=WindConfig(), copter=CopterParams(), settings=None,
        replanning=True, duration_s=200.0, setup=None, start=None, goal=None, dt_s=0.02,
        during=None, ekf_origin=None) -> Flight:
    """Fly the config's first query in lock step with the simulator over loopback UDP."""
    q = cfg.queries[0]
    start, goal = start or q.start, goal or q.goal
    settings = settings or CompanionSettings()
    holder = {}
    link = open_link("udpin:127.0.0.1:0", clock=lambda: int(round(holder["sim"].t_s * 1e9)) if "sim" in holder else 0)
    sim = Simulator.open(f"udpout:127.0.0.1:{link.local_address[1]}", SimConfig(
        vehicle=vehicle, origin=graph.airspace.origin, start_east_m=start.east_m, start_north_m=start.north_m,
        start_heading_deg=start.heading_deg, start_alt_m=60.0 if vehicle == "plane" else 30.0,
        wind=wind, copter=copter, ekf_origin=ekf_origin))
    holder["sim"] = sim
    if setup is not None:
        setup(sim)
    sim.step(0.0)
    comp = Companion(Planner(graph), goal, settings, replanning=replanning)
    track = []
    cap = Capture()

    def on_step(t):
        track.append((t, sim.state.east_m, sim.state.north_m))
        if during is not None:
            during(sim, t)

    try:
        run_lockstep(comp, link, sim, dt_s=dt_s, duration_s=duration_s, observer=cap,
                     on_step=on_step)
    finally:
        sim.close()
        link.close()
    return Flight(comp, sim, np.array(track), cap.sent, np.array(cap.t_ns) * 1e-9, cap.seen)


def in_zone(config_path, pts: np.ndarray) -> int:
    """Samples (ENU m about the config's origin, the simulator's truth frame) inside a zone or
    outside the domain, with the zones parsed from the config file by ``oracle.py``, not cpgplan."""
    from oracle import read_zones

    return int(read_zones(config_path).inside(pts).sum())


def statustexts(flight: Flight) -> list[str]:
    return [m.text for m in flight.sent if isinstance(m, M.StatusText)]
