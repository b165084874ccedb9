"""The wind limit (issue 29, companion.core.wind): a route is not started in a wind above
``max_wind_mps``, said before the flight, not after.

The copter is the simulator's ArduCopter in lock step over loopback UDP. Its EKF reports the wind in
WIND only with drag fusion (EK3_DRAG_BCOEF_X > 0, as ArduPilot's EKF3), and otherwise exactly 0 m/s.
The winds here have no height profile, so the speed the companion must judge is the test's own number;
setpoints are read off the wire as ArduCopter reads them (``scenarios.Wire``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from companion import messages as M
from companion.link.commands import AutopilotState
from companion.settings import CompanionSettings
from companion.sim import SimConfig
from companion.sim.wind import WindConfig
from companion.telemetry import TelemetryRequests
from scenarios import Wire, fly_lockstep

START = (100.0, 100.0)  # fly_lockstep's copter starts here, ENU m
LIMIT = 5.0
S = 1_000_000_000


def _wind(speed: float, from_deg: float = 250.0) -> WindConfig:
    """A steady wind of ``speed`` m/s from compass ``from_deg``, the same at every height."""
    w = math.radians(from_deg)
    return WindConfig(constant_enu_mps=(-speed * math.sin(w), -speed * math.cos(w)))


def _params(drag_fusion: bool) -> dict:
    """The simulator's ArduCopter parameters, with EKF3 drag fusion on or off."""
    c = SimConfig().copter
    p = {"WPNAV_SPEED": c.max_speed_mps * 100.0, "WPNAV_ACCEL": c.max_accel_mps2 * 100.0}
    if drag_fusion:  # the values of ArduPilot's own autotest for its SITL quad
        p.update(EK3_DRAG_BCOEF_X=9.5, EK3_DRAG_BCOEF_Y=9.5, EK3_DRAG_MCOEF=0.082)
    return p


def _fly(graph, airspace, *, wind: WindConfig, drag_fusion: bool = True, seconds: float = 12.0, winds=(), **settings):
    """Fly for ``seconds``; ``winds``: (t_s, WindConfig) changes of the simulated wind. Returns
    (companion, wire, [(t_s, distance from START m) of each setpoint])."""
    o = airspace.origin
    wire = Wire(o.lat_deg, o.lon_deg, o.alt_m)
    changes = sorted(winds, key=lambda c: c[0])

    def on_step(sim, link, t_s):
        while changes and t_s >= changes[0][0]:
            sim.cfg = dataclasses.replace(sim.cfg, wind=changes.pop(0)[1])

    comp, _ = fly_lockstep(graph, airspace, observer=wire, duration_s=seconds, on_step=on_step,
                           settings=CompanionSettings(**{"cruise_speed_mps": 15.0, "max_wind_mps": LIMIT, **settings}),
                           sim_kw=dict(wind=wind, params=_params(drag_fusion)))
    far = [(t * 1e-9, math.dist(sp[:2], START)) for t, sp in zip(wire.times, wire.setpoints)]
    return comp, wire, far


def test_a_route_is_not_started_in_a_wind_above_the_limit_and_it_is_said_before(graph, airspace):
    comp, wire, far = _fly(graph, airspace, wind=_wind(8.0))
    assert far, "no hold point sent"
    assert max(d for _, d in far) < 5.0, "the copter was sent away from where it hovers"
    assert comp.state.name == "HOLD" and comp.replans == 0
    said = [t for t in wire.texts if t.startswith("CPG: wind")]
    assert said == ["CPG: wind 8.0 m/s > 5.0 m/s limit: not flying"]  # once, with the test's own speed
    ev = [e for e in comp.events if e.kind == "wind"]
    assert ev and "from 250°" in ev[0].text and ev[0].data["source"] == "autopilot"


def test_a_refused_route_starts_only_once_the_wind_is_half_a_metre_per_second_below_the_limit(graph, airspace):
    # 8 m/s, then 4.8 m/s (below the limit, within its hysteresis) from 3 s, then 4.2 m/s from 14 s
    comp, wire, far = _fly(graph, airspace, wind=_wind(8.0), seconds=28.0, winds=((3.0, _wind(4.8)), (14.0, _wind(4.2))))
    assert max(d for t, d in far if t < 14.0) < 5.0, "started in the hysteresis band"
    left = next((t for t, d in far if d > 5.0), None)
    # WIND comes at 2 Hz, the strongest of 5 s judged, the hold ends after its dwell and retry, the
    # copter speeds up from a hover: 5 m from the start within 11 s of the drop
    assert left is not None and 14.0 < left < 25.0, f"left the start at {left} s"
    assert comp.state.name == "FLYING"
    assert sum(t.startswith("CPG: wind") for t in wire.texts) == 1


def test_a_route_in_a_wind_within_the_limit_starts_after_two_seconds_of_the_autopilots_estimates(graph, airspace):
    comp, wire, far = _fly(graph, airspace, wind=_wind(4.0), seconds=8.0)
    assert comp.state.name == "FLYING" and comp.replans >= 1
    first = comp.events.index(next(e for e in comp.events if e.kind == "replan"))
    t_first = comp.events[first].t_ns * 1e-9
    assert 2.0 <= t_first < 3.0, f"first plan at {t_first:.2f} s"  # WIND_WINDOW_S of estimates at 2 Hz
    assert max(d for _, d in far) > 5.0
    assert not [t for t in wire.texts if t.startswith("CPG: wind")]
    ev = [e for e in comp.events if e.kind == "wind"]
    assert len(ev) == 1 and "4.0 m/s from 250° (autopilot) within the 5.0 m/s limit" in ev[0].text


def test_without_a_wind_estimate_the_limit_is_said_unchecked_and_a_declared_wind_is_judged(graph, airspace):
    # no drag fusion: the EKF's WIND is exactly 0 m/s, which is no estimate; the copter flies, told once
    comp, wire, far = _fly(graph, airspace, wind=_wind(8.0), drag_fusion=False, seconds=6.0)
    assert comp.state.name == "FLYING" and max(d for _, d in far) > 10.0
    assert [t for t in wire.texts if "wind" in t] == ["CPG: wind unknown, limit not checked"]
    assert "EK3_DRAG_BCOEF_X" in next(e.text for e in comp.events if e.kind == "wind")
    # the same with the operator's 7 m/s from the west declared: refused
    comp, wire, far = _fly(graph, airspace, wind=_wind(8.0), drag_fusion=False, seconds=6.0, wind_mps=7.0,
                           wind_from_deg=270.0)
    assert comp.state.name == "HOLD" and max(d for _, d in far) < 5.0
    assert "CPG: wind 7.0 m/s > 5.0 m/s limit: not flying" in wire.texts
    assert "7.0 m/s from 270° (declared)" in next(e.text for e in comp.events if e.kind == "wind")


def test_a_wind_that_rises_above_the_limit_in_flight_holds_the_copter_until_it_drops(graph, airspace):
    # 2 m/s, 7 m/s from 5 s, 3 m/s from 11 s
    comp, wire, far = _fly(graph, airspace, wind=_wind(2.0), seconds=20.0, winds=((5.0, _wind(7.0)), (11.0, _wind(3.0))))
    said = [t for t in wire.texts if t.startswith("CPG: wind")]
    assert said == ["CPG: wind 7.0 m/s > 5.0 m/s limit: holding"]  # once, with the test's own speed
    held = [(t, sp) for t, sp in zip(np.array(wire.times) * 1e-9, wire.setpoints) if 6.5 <= t < 11.0]
    assert held and np.ptp([sp[0] for _, sp in held]) < 1.0 and np.ptp([sp[1] for _, sp in held]) < 1.0
    assert comp.state.name == "FLYING"  # and flying again once the wind dropped
    assert [e for e in comp.events if e.kind == "wind" and "rose above" in e.text]


def test_an_estimate_just_over_the_limit_in_flight_does_not_stop_the_copter(graph, airspace):
    """The route was accepted: in flight the copter holds only 0.5 m/s above the limit (ArduCopter SITL's
    estimate of 4.2 m/s wandered up to 5.0 m/s in turbulence and held a copter for the rest of its flight)."""
    comp, wire, far = _fly(graph, airspace, wind=_wind(2.0), seconds=12.0, winds=((5.0, _wind(5.3)),))
    assert comp.state.name == "FLYING"
    assert not [t for t in wire.texts if t.startswith("CPG: wind")]


def test_no_limit_no_wait(graph, airspace):
    """max_wind_mps = 0 turns the limit off: 8 m/s is flown, nothing said."""
    comp, wire, far = _fly(graph, airspace, wind=_wind(8.0), seconds=4.0, max_wind_mps=0.0)
    assert comp.state.name == "FLYING" and not [t for t in wire.texts if "wind" in t]


# ---------------------------------------------------------------- asking for it (companion.telemetry)

ARDUPILOT = AutopilotState(system_id=1, component_id=1)
PX4 = dataclasses.replace(ARDUPILOT, autopilot="px4", mav_autopilot=M.MAV_AUTOPILOT_PX4)
WIND_ID, WIND_COV_ID = 168, 231  # ardupilotmega.xml WIND, common.xml WIND_COV


def _asked(msgs) -> list[int]:
    return [int(m.param1) for m in msgs if isinstance(m, M.CommandLong) and m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL]


def _position(t: TelemetryRequests, t_s: float) -> None:
    t.observe(M.Envelope(M.GlobalPositionInt(0, 1, 1, 0, 0, 0, 0, 0, 0), 1, 1, int(t_s * S)))


def test_the_wind_is_asked_of_the_autopilot_that_has_it_once_the_position_streams_at_2_hz():
    for ap, want, other in ((ARDUPILOT, WIND_ID, WIND_COV_ID), (PX4, WIND_COV_ID, WIND_ID)):
        t = TelemetryRequests(rate_hz=20.0)
        assert want not in _asked(t.tick(0, ap)[0])  # not before the position
        _position(t, 0.5)
        msgs = t.tick(int(0.6 * S), ap)[0]
        assert want in _asked(msgs) and other not in _asked(msgs)
        req = next(m for m in msgs if int(m.param1) == want)
        assert req.param2 == 500_000.0  # µs: 2 Hz


def test_a_refused_wind_request_is_given_up_and_never_announced():
    t = TelemetryRequests(rate_hz=20.0, timeout_s=5.0)
    _position(t, 0.0)
    msgs = t.tick(int(0.1 * S), ARDUPILOT)[0]
    # the acks come in the order asked: GLOBAL_POSITION_INT is streaming, so the rest are ATTITUDE, ..., WIND
    for m in msgs:
        if isinstance(m, M.CommandLong):
            result = M.MAV_RESULT_DENIED if int(m.param1) == WIND_ID else M.MAV_RESULT_ACCEPTED
            t.observe(M.Envelope(M.CommandAck(m.command, result), 1, 1, int(0.2 * S)))
    later = []
    for k in range(2, 30):
        _position(t, k * 0.5)
        msgs, notes = t.tick(int(k * 0.5 * S), ARDUPILOT)
        later += _asked(msgs)
        assert notes == []
    assert WIND_ID not in later and t.wants["WIND"].given_up


def test_an_unanswered_wind_request_is_tried_three_times():
    t = TelemetryRequests(rate_hz=20.0)
    asked = []
    for k in range(24):
        _position(t, k * 0.5)
        asked += _asked(t.tick(int(k * 0.5 * S), ARDUPILOT)[0])
    assert asked.count(WIND_ID) == 3
