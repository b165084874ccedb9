"""The planner's worker (companion.core.worker): a slow or stuck planner delays no setpoint, a stuck one
is said and the loop holds, a result taken late is re-anchored or dropped, and a live flight's replans
(taken whenever the worker finished) replay bit for bit."""

from __future__ import annotations

import threading
import time

import numpy as np

from companion import link as L
from companion import messages as M
from companion.core.base import State
from companion.core.loop import Companion
from companion.core.worker import InlineWorker
from companion.runner import run_live
from companion.settings import CompanionSettings
from companion.sim import WindConfig
from companion.sim.simulator import SimConfig, Simulator, SimThread
from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner
from scenarios import fly_lockstep

TARGET = Pose2D.from_compass(900.0, 700.0, 45.0)
SETPOINTS = (M.SetPositionTargetLocalNed, M.SetPositionTargetGlobalInt)


class SlowPlanner:
    """A planner whose replans take ``delay_s`` longer once ``slow`` is set (after the first plan), or
    block until ``release`` is set when ``block`` is."""

    def __init__(self, planner, delay_s: float = 0.0, block: bool = False):
        self._p, self.delay_s, self.block = planner, delay_s, block
        self.slow = False
        self.release = threading.Event()

    def __getattr__(self, name):
        return getattr(self._p, name)

    def replan(self, *a, **kw):
        if self.slow and self.block:
            self.release.wait(30.0)
        elif self.slow:
            time.sleep(self.delay_s)
        return self._p.replan(*a, **kw)


class Watch:
    """An observer: the wall time of every setpoint sent once the planner is slow, the STATUSTEXTs; the
    first replan makes the planner slow."""

    def __init__(self, planner, inner=None):
        self.planner, self.inner = planner, inner
        self.sent_ns: list[int] = []
        self.texts: list[str] = []

    def on_received(self, env):
        if self.inner:
            self.inner.on_received(env)

    def on_sent(self, msg, raw, t_ns):
        if self.inner:
            self.inner.on_sent(msg, raw, t_ns)
        if isinstance(msg, SETPOINTS) and self.planner.slow:
            self.sent_ns.append(time.monotonic_ns())
        if isinstance(msg, M.StatusText):
            self.texts.append(msg.text)

    def on_event(self, ev):
        if self.inner:
            self.inner.on_event(ev)
        if ev.kind == "replan":
            self.planner.slow = True

    def on_tick(self, t_ns):
        if self.inner:
            self.inner.on_tick(t_ns)


def _fly_live(graph, planner, seconds: float, settings: CompanionSettings, observer=None):
    link = L.open_link("udpin:127.0.0.1:0")
    sim = Simulator.open(f"udpout:127.0.0.1:{link.local_address[1]}", SimConfig(
        origin=graph.airspace.origin, start_east_m=100.0, start_north_m=100.0, start_heading_deg=45.0,
        start_alt_m=30.0))
    comp = Companion(planner, TARGET, settings)
    watch = Watch(planner, observer)
    try:
        with SimThread(sim):
            run_live(comp, link, duration_s=seconds, observer=watch)
    finally:
        planner.release.set()
        sim.close()
        link.close()
    return comp, watch


def test_a_slow_planner_delays_no_setpoint_and_its_live_flight_replays_bit_for_bit(graph, airspace, tmp_path):
    """Replans that take 300 ms (three setpoint periods) on a live run: the setpoints keep their 100 ms
    period (measured here from the send times) while the replans are taken 300-500 ms after they were
    asked; the MCAP of that flight replays with every frame identical (each result taken at the
    recorded tick)."""
    from companion.recorder import open_recorder
    from companion.replay import read_recording, replay

    settings = CompanionSettings(replan_distance_m=10.0)
    path = tmp_path / "slow.mcap"
    rec = open_recorder(path, airspace=airspace, target=TARGET, settings=settings, source="live")
    planner = SlowPlanner(Planner(graph), delay_s=0.3)
    comp, watch = _fly_live(graph, planner, 12.0, settings, observer=rec)
    assert rec.close()
    taken = [e.data for e in comp.events if e.kind == "replan" and "plan_id" in e.data]
    assert len(taken) >= 3 and all(d["latency_ms"] >= 300.0 and d["age_ms"] >= 300.0 for d in taken)
    assert comp.state is State.FLYING
    gaps_ms = np.diff(watch.sent_ns) * 1e-6
    assert len(gaps_ms) > 50
    assert np.percentile(gaps_ms, 50) < 110.0 and np.percentile(gaps_ms, 99) < 150.0, np.percentile(gaps_ms, [50, 99])
    res = replay(path, graph, recording=read_recording(path))
    assert res.identical, res.summary()
    assert [d["plan_id"] for d in res.replans if "plan_id" in d] == [d["plan_id"] for d in taken]


def test_a_stuck_planner_is_said_once_and_the_loop_holds_until_it_is_back(graph):
    """A replan that does not return: after planner_stall_s it is said once (event and STATUSTEXT), the
    vehicle holds (hold setpoints at the period, no trajectory flown); released, the flight goes on."""
    settings = CompanionSettings(replan_distance_m=15.0, planner_stall_s=1.0)
    planner = SlowPlanner(Planner(graph), block=True)

    def release_later():
        while not any(e.kind == "planner_stall" for e in comp_box[0].events) if comp_box else True:
            time.sleep(0.05)
        time.sleep(1.5)
        planner.block = False
        planner.release.set()

    comp_box = []
    orig = Companion.__init__

    def init(self, *a, **kw):
        orig(self, *a, **kw)
        comp_box.append(self)

    Companion.__init__ = init
    try:
        threading.Thread(target=release_later, daemon=True).start()
        comp, watch = _fly_live(graph, planner, 14.0, settings)
    finally:
        Companion.__init__ = orig
    stalls = [e for e in comp.events if e.kind == "planner_stall"]
    assert len(stalls) == 1
    assert sum("planner stalled" in t for t in watch.texts) == 1
    held = [e for e in comp.events if e.kind == "state" and e.data.get("to") == "hold"]
    assert held and held[0].t_ns >= stalls[0].t_ns and "planner stalled" in held[0].data["reason"]
    gaps_ms = np.diff(watch.sent_ns) * 1e-6
    assert np.percentile(gaps_ms, 99) < 150.0  # the hold streams at the period too
    back = [e for e in comp.events if e.text.startswith("planner back")]
    assert back and back[0].t_ns > held[0].t_ns
    assert comp.state is State.FLYING  # replanned after the planner came back


class LateWorker(InlineWorker):
    """An inline worker whose results are taken ``late_s`` after they were asked (a slow planner, in lock step)."""

    def __init__(self, late_s: float):
        super().__init__()
        self.late_ns = int(late_s * 1e9)

    def poll(self, t_ns):
        d = self._done
        if d is not None and t_ns >= d.submitted_ns + self.late_ns:
            self._done = None
            return d
        return None


def _late(comp, late_s):
    comp.worker = LateWorker(late_s)


def test_a_result_taken_late_is_flown_from_where_the_vehicle_is_by_then(graph, airspace):
    """Results taken 0.5 s after they were asked (the vehicle flew ~4 m on at 9 m/s): each is re-anchored at
    the vehicle's projection on it (not at its start, behind the vehicle), and the flight arrives."""
    comp, _ = fly_lockstep(graph, airspace, duration_s=160.0, setup=lambda c: _late(c, 0.5))
    taken = [e.data for e in comp.events if e.kind == "replan" and "plan_id" in e.data]
    assert taken and all(abs(d["age_ms"] - 500.0) <= 20.0 for d in taken)
    moved = [d["reanchored_m"] for d in taken if d["status"] == "ok"]
    assert len(moved) == len([d for d in taken if d["status"] == "ok"]) and min(moved) > 1.0 and np.median(moved) > 3.0
    assert not any(e.data.get("dropped") for e in comp.events)
    assert comp.state is State.ARRIVED


def test_a_result_too_old_or_too_far_is_dropped_and_asked_again_and_a_worker_never_in_time_holds(graph, airspace):
    """Results older than planner_max_age_s, or with the vehicle farther from them than planner_reanchor_m,
    are dropped and asked again from where the vehicle is; when none is ever in time, the stall rule holds."""
    comp, _ = fly_lockstep(graph, airspace, duration_s=20.0, setup=lambda c: _late(c, 1.5))
    dropped = [e.data for e in comp.events if e.data.get("dropped")]
    assert dropped and "old" in dropped[0]["dropped"]
    assert all("old" in d["dropped"] or "state changed" in d["dropped"] for d in dropped)
    assert not [e for e in comp.events if e.kind == "replan" and "plan_id" in e.data]  # none flown
    assert any(e.kind == "planner_stall" for e in comp.events) and comp.state is State.HOLD

    tight = CompanionSettings(cruise_speed_mps=15.0, planner_reanchor_m=0.01)
    comp, _ = fly_lockstep(graph, airspace, duration_s=20.0, settings=tight, setup=lambda c: _late(c, 0.5))
    dropped = [e.data for e in comp.events if e.data.get("dropped")]
    assert dropped and "off it" in dropped[0]["dropped"]
    again = [e for e in comp.events if "asked again" in e.text]
    assert len(again) == len([d for d in dropped if "state changed" not in d["dropped"]])


def test_the_setpoint_keeps_its_lead_over_the_vehicle_across_the_workers_replans_and_a_leg_switch(graph, airspace):
    """A two-waypoint mission in lock step in the paper's drift (the vehicle lags its setpoints), a replan
    every 15 m, each taken at the tick after it was asked (re-anchored): at every tick that takes one, the
    setpoint keeps the lead over the vehicle it had at the tick before, give or take what the vehicle
    gains in a tick. (It lost a tick's advance, ~0.8 m, at each: the setpoint fell back onto the vehicle,
    which in the paper's drift went off its course; the Fig. 10 mission took 2309 s instead of 1743 s.)
    The waypoint's leg is taken over like any replan, and the flight arrives."""
    ticks = []

    def setup(comp):
        tick = comp.tick

        def recorded(t_ns):
            out = tick(t_ns)
            st = comp.streamer
            if comp.state is State.FLYING and st.traj is not None and st.last is not None and not st.last.hold:
                lead = st.last.s_m - st.nearest_s(np.array([comp.pose.east_m, comp.pose.north_m]))
                ticks.append((comp.replans, lead, comp.leg))
            return out

        comp.tick = recorded

    settings = CompanionSettings(cruise_speed_mps=15.0, replan_distance_m=15.0)
    comp, _ = fly_lockstep(graph, airspace, duration_s=200.0, settings=settings, setup=setup,
                           companion_kw=dict(waypoints=(Pose2D.from_compass(450.0, 150.0, 90.0),)),
                           sim_kw=dict(wind=WindConfig.paper()))
    assert comp.state is State.ARRIVED and comp.leg == 1
    taken = [(a, b) for a, b in zip(ticks, ticks[1:]) if b[0] == a[0] + 1]
    assert len(taken) > 30 and any(b[2] == 1 and a[2] == 0 for a, b in zip(ticks, ticks[1:]))
    assert not [e for e in comp.events if e.data.get("dropped")]
    losses = [a[1] - b[1] for a, b in taken]
    assert max(losses) < 0.4 and np.median(losses) < 0.1, (max(losses), np.median(losses))  # (0.8, 0.7 lost)


def test_staleness_rules_scale_with_a_fast_loop_clock():
    """A loop clock at N × wall time (the demo's --time-scale, SITL's --speedup) scales the worker's
    staleness rules N-fold, and only those; a clock at or below real time leaves them."""
    s = CompanionSettings(planner_max_age_s=1.5, planner_stall_s=2.5, replan_distance_m=40.0)
    fast = s.for_clock_rate(10.0)
    assert (fast.planner_max_age_s, fast.planner_stall_s) == (15.0, 25.0)
    assert fast.replan_distance_m == 40.0 and fast.planner_reanchor_m == s.planner_reanchor_m
    assert s.for_clock_rate(1.0) == s and s.for_clock_rate(0.5) == s
