"""Asking the autopilot for telemetry (companion.telemetry), alone and against the simulator.

The simulator answers as ArduPilot does on a secondary port: nothing but
HEARTBEAT (and one origin and home) until asked, SET_MESSAGE_INTERVAL acked,
REQUEST_DATA_STREAM not acked, and firmware that refuses SET_MESSAGE_INTERVAL.
"""

from __future__ import annotations

import numpy as np

from companion import link as L
from companion import messages as M
from companion.core.base import State
from companion.core.loop import Companion
from companion.runner import run_lockstep
from companion.settings import CompanionSettings
from companion.sim.simulator import SimConfig, Simulator
from companion.telemetry import TelemetryRequests
from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner

AP = L.AutopilotState(system_id=1, component_id=1)
S = 1_000_000_000  # ns


def _env(msg, t_s: float) -> M.Envelope:
    return M.Envelope(msg, 1, 1, int(t_s * S))


def _kinds(msgs) -> list:
    out = []
    for m in msgs:
        if isinstance(m, M.CommandLong):
            out.append((m.command, int(m.param1), m.param2))
        else:
            out.append((type(m).__name__, m.req_stream_id, m.req_message_rate))
    return out


def test_first_tick_asks_for_the_streams_and_the_one_off_messages_by_their_mavlink_ids():
    t = TelemetryRequests(rate_hz=20.0)
    msgs, notes = t.tick(0, AP)
    # common.xml: GLOBAL_POSITION_INT 33, ATTITUDE 30, GPS_GLOBAL_ORIGIN 49, HOME_POSITION 242;
    # MAV_CMD_SET_MESSAGE_INTERVAL 511 (param2 µs), MAV_CMD_REQUEST_MESSAGE 512
    assert _kinds(msgs) == [(511, 33, 50_000.0), (511, 30, 50_000.0), (512, 49, 0.0), (512, 242, 0.0)]
    assert all(m.target_system == 1 and m.target_component == 1 for m in msgs)
    assert notes == []


def test_requests_repeat_while_missing_and_stop_once_the_messages_come():
    t = TelemetryRequests(rate_hz=20.0, stale_s=1.0)
    t.tick(0, AP)
    assert t.tick(int(0.5 * S), AP)[0] == []  # not yet: once a second
    assert len(t.tick(int(1.0 * S), AP)[0]) == 2  # the two streams again (the one-offs every 2 s)
    for msg in (M.GlobalPositionInt(0, 1, 1, 0, 0, 0, 0, 0, 0), M.Attitude(0, 0, 0, 0),
                M.GpsGlobalOrigin(1, 1, 0), M.HomePosition(1, 1, 0), M.Wind(0.0, 1.0, 0.0)):
        t.observe(_env(msg, 1.5))
    assert t.tick(int(2.0 * S), AP)[0] == []
    # the streams stop (an autopilot reboot forgets intervals): asked again, the one-offs not
    msgs, _ = t.tick(int(4.0 * S), AP)
    assert _kinds(msgs) == [(511, 33, 50_000.0), (511, 30, 50_000.0)]


def test_a_refused_interval_falls_back_to_request_data_stream():
    t = TelemetryRequests(rate_hz=10.0)
    t.tick(0, AP)
    # acks come in the order sent: the first SET_MESSAGE_INTERVAL (GLOBAL_POSITION_INT) is refused
    t.observe(_env(M.CommandAck(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_UNSUPPORTED), 0.1))
    t.observe(_env(M.CommandAck(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_ACCEPTED), 0.1))
    msgs, _ = t.tick(int(1.0 * S), AP)
    assert _kinds(msgs) == [("RequestDataStream", M.MAV_DATA_STREAM_POSITION, 10), (511, 30, 100_000.0)]
    assert t.wants["GLOBAL_POSITION_INT"].answer == "UNSUPPORTED"


def test_unanswered_intervals_fall_back_after_three_tries():
    t = TelemetryRequests(rate_hz=10.0)
    kinds = [_kinds(t.tick(int(i * S), AP)[0])[0] for i in range(4)]
    assert kinds[:3] == [(511, 33, 100_000.0)] * 3
    assert kinds[3] == ("RequestDataStream", M.MAV_DATA_STREAM_POSITION, 10)


def test_missing_position_is_announced_once_with_what_was_asked_and_answered_then_its_return():
    t = TelemetryRequests(rate_hz=20.0, timeout_s=5.0)
    t.tick(0, AP)
    t.observe(_env(M.CommandAck(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_DENIED), 0.1))
    notes = [n for i in range(1, 12) for n in t.tick(int(i * S), AP)[1]]
    assert len(notes) == 1
    assert notes[0].status == "CPG: no position telemetry after 5 s" and len(notes[0].status) <= 50
    assert "GLOBAL_POSITION_INT: asked" in notes[0].text and "answer DENIED" in notes[0].text
    assert "REQUEST_DATA_STREAM" in notes[0].text  # what it fell back to
    t.observe(_env(M.GlobalPositionInt(0, 1, 1, 0, 0, 0, 0, 0, 0), 11.5))
    assert [n.status for n in t.tick(12 * S, AP)[1]] == ["CPG: position telemetry streaming"]


# ---------------------------------------------------------------- against the simulator


def _flight(graph, *, request: bool, message_interval: bool = True, seconds: float = 8.0):
    """The small scenario's copter (start 100, 100) flown for a few seconds; (companion, sim, sent)."""
    holder = {}
    link = L.open_link("udpin:127.0.0.1:0", clock=lambda: int(round(holder["sim"].t_s * 1e9)) if "sim" in holder else 0)
    sim = Simulator.open(f"udpout:127.0.0.1:{link.local_address[1]}", SimConfig(
        origin=graph.airspace.origin, start_east_m=100.0, start_north_m=100.0, start_heading_deg=45.0,
        start_alt_m=30.0, message_interval=message_interval))
    holder["sim"] = sim
    settings = CompanionSettings(request_telemetry=request, telemetry_timeout_s=3.0)
    comp = Companion(Planner(graph), Pose2D.from_compass(900.0, 700.0, 45.0), settings)
    sent = []

    class Capture:
        def on_received(self, env): pass
        def on_sent(self, msg, raw, t_ns): sent.append(msg)
        def on_event(self, ev): pass

    try:
        run_lockstep(comp, link, sim, dt_s=0.02, duration_s=seconds, observer=Capture(), until_arrived=False)
    finally:
        sim.close()
        link.close()
    return comp, sim, sent


def test_a_companion_that_does_not_ask_never_sees_a_position_and_never_flies(graph):
    comp, sim, _ = _flight(graph, request=False)
    assert comp.pose is None and comp.state is State.WAITING
    assert comp.sent_setpoints == 0
    assert np.hypot(sim.state.east_m - 100.0, sim.state.north_m - 100.0) < 0.5


def test_a_companion_that_asks_gets_the_streams_and_flies(graph):
    comp, sim, sent = _flight(graph, request=True)
    assert comp.state is State.FLYING and comp.sent_setpoints > 30
    assert np.hypot(sim.state.east_m - 100.0, sim.state.north_m - 100.0) > 10.0  # it moved
    asked = [m for m in sent if isinstance(m, M.CommandLong) and m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert {int(m.param1) for m in asked} == {33, 30, 168}  # and ArduPilot's WIND (companion.core.wind)
    assert comp.ekf_origin is not None  # the boot GPS_GLOBAL_ORIGIN (or the REQUEST_MESSAGE answer)


def test_firmware_that_refuses_message_interval_is_served_through_request_data_stream(graph):
    comp, sim, sent = _flight(graph, request=True, message_interval=False)
    assert any(isinstance(m, M.RequestDataStream) and m.req_stream_id == M.MAV_DATA_STREAM_POSITION for m in sent)
    assert comp.telemetry.wants["GLOBAL_POSITION_INT"].answer == "UNSUPPORTED"
    assert comp.state is State.FLYING and comp.sent_setpoints > 30


def test_duration_on_the_autopilot_clock_counts_the_loop_time_not_the_autopilots_uptime(graph):
    """`companion run --clock autopilot --duration D` beside an autopilot up for longer than D (a SITL
    that flew before): the clock jumps from its own start to the autopilot's time since boot at the
    first time_boot_ms; the loop still runs D seconds of it (it used to stop at once)."""
    from companion.runner import run_live
    from companion.sim.simulator import SimThread

    link = L.open_link("udpin:127.0.0.1:0")
    sim = Simulator.open(f"udpout:127.0.0.1:{link.local_address[1]}", SimConfig(
        origin=graph.airspace.origin, start_east_m=100.0, start_north_m=100.0, start_alt_m=30.0))
    try:
        sim.step(40.0)  # up for 40 s before the companion starts
        comp = Companion(Planner(graph), Pose2D.from_compass(900.0, 700.0, 45.0), CompanionSettings())
        with SimThread(sim):
            t0 = sim.t_s
            stats = run_live(comp, link, clock="autopilot", duration_s=3.0)
            flown = sim.t_s - t0
    finally:
        sim.close()
        link.close()
    assert 2.7 <= flown <= 3.5
    assert 25 <= stats.ticks <= 36  # 3 s of 10 Hz ticks (on a loaded machine the autopilot's clock runs unevenly)
