"""The loop under hostile MAVLink (``tools/fuzz.py``): a short seeded run of each regime, the fuzzer's
own checks shown to catch what they claim to, and a regression test for every bug it found.

The full run is ``python -m tools.fuzz --frames 100000 --seed 1`` (figures in docs/fuzzing.md).
"""

from __future__ import annotations

import collections
import math
import re
import socket
from pathlib import Path

import numpy as np
import pymap3d
import pytest

from companion import ap_location as AL
from companion import frames as F
from companion import link as L
from companion import messages as M
from companion.core.base import PARAM_RANGES, State
from companion.core.loop import Companion
from companion.errors import FrameError
from companion.settings import CompanionSettings
from cpgplan.query.planner import Planner
from tools import fuzz as FZ

ROOT = Path(__file__).resolve().parents[1]
ARDUCOPTER_GUIDED, ARDUPLANE_GUIDED = 4, 15
ARMED_CUSTOM = M.MAV_MODE_FLAG_SAFETY_ARMED | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


@pytest.fixture(scope="module")
def world():
    return FZ.load_world()


@pytest.fixture
def fuzzer(world):
    made = []

    def make(seed: int, **kw) -> FZ.Fuzzer:
        fz = FZ.Fuzzer(seed, world, **kw)
        made.append(fz)
        return fz

    yield make
    for fz in made:
        fz.close()


# ---------------------------------------------------------------- the documented case tables


def _table(text: str) -> dict[str, str]:
    """case → behaviour from the first ``====`` table (docstring) or ``| `case` | ... | behaviour |`` table."""
    rows = {}
    for line in text.splitlines():
        m = re.match(r"^([a-z0-9_]+)\s{2,}.*\s{2,}(\S.*?)\s*$", line)
        if m and not line.startswith("case "):
            rows[m.group(1)] = m.group(2)
        m = re.match(r"^\| `([a-z0-9_]+)` \|.*\| (.+?) \|$", line)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


def test_the_docstring_and_the_readme_list_every_case_with_its_behaviour():
    expected = {c.name: c.behaviour for c in FZ.CASES}
    assert _table(FZ.__doc__) == expected
    readme = (ROOT / "README.md").read_text()
    section = readme.split("### Fuzzing the loop", 1)[1].split("\n## ", 1)[0]
    assert _table(section) == expected


# ---------------------------------------------------------------- the oracle catches what it should


def _ll(world, east, north, up=FZ.FLIGHT_UP_M):
    z = world.zones
    lat, lon, alt = pymap3d.enu2geodetic(east, north, up, z.lat0, z.lon0, z.alt0)
    return float(lat), float(lon), float(alt)


def _local_ned(world, east, north, up=FZ.FLIGHT_UP_M, **fields):
    """LOCAL_NED wire bytes for an ENU point, north/east from ArduPilot's arithmetic about EKF_ORIGIN."""
    o = FZ.EKF_ORIGIN
    lat, lon, alt = _ll(world, east, north, up)
    n, e = AL.distance_ne((round(o.lat_deg * 1e7), round(o.lon_deg * 1e7)), (round(lat * 1e7), round(lon * 1e7)))
    msg = M.SetPositionTargetLocalNed(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0, n, e, o.alt_m - alt, **fields)
    return L.encode(msg)


def test_the_setpoint_oracle_flags_zones_margins_the_domain_altitude_and_nan(world):
    chk = FZ.SetpointCheck(world.zones, flight_up_m=FZ.FLIGHT_UP_M)
    o = FZ.EKF_ORIGIN
    assert chk.check(_local_ned(world, 100.0, 100.0), o) is None
    assert "inside a zone" in chk.check(_local_ned(world, 300.0, 450.0), o)  # the circle's centre
    assert "inside a zone" in chk.check(_local_ned(world, 600.0, 400.0), o)  # in the L
    assert "inside a zone" in chk.check(_local_ned(world, -5.0, 100.0), o)  # outside the domain
    assert "margin" in chk.check(_local_ned(world, 545.0, 400.0), o)  # 5 m west of the L
    assert "altitude" in chk.check(_local_ned(world, 100.0, 100.0, up=45.0), o)
    assert "non-finite" in chk.check(_local_ned(world, 100.0, 100.0, vx=math.nan), o)
    assert "before any plausible" in chk.check(_local_ned(world, 100.0, 100.0), None)
    # the same point about another EKF origin is somewhere else: the origin must be the autopilot's
    assert chk.check(_local_ned(world, 100.0, 100.0), F.GeoOrigin(o.lat_deg + 0.01, o.lon_deg, o.alt_m)) is not None
    lat, lon, alt = _ll(world, 300.0, 450.0)
    glob = M.SetPositionTargetGlobalInt(0, 1, 1, M.MAV_FRAME_GLOBAL_INT, 0, round(lat * 1e7), round(lon * 1e7), alt)
    assert "inside a zone" in chk.check(L.encode(glob), o)
    rep = L.reposition_command(L.AutopilotState(), round(lat * 1e7), round(lon * 1e7), alt, frame=M.MAV_FRAME_GLOBAL_INT)
    assert "inside a zone" in chk.check(L.encode(rep), o)
    lat, lon, alt = _ll(world, 100.0, 100.0)
    ok = L.reposition_command(L.AutopilotState(), round(lat * 1e7), round(lon * 1e7), alt, frame=M.MAV_FRAME_GLOBAL_INT)
    assert chk.check(L.encode(ok), o) is None  # param4 = NaN (keep yaw) is allowed


def test_the_fuzzer_catches_a_companion_that_does_not_reanchor(fuzzer, monkeypatch):
    real = Companion.on_message

    def stuck(self, env):  # keeps its first EKF origin
        if isinstance(env.msg, M.GpsGlobalOrigin) and self.ekf_origin is not None:
            return
        real(self, env)

    monkeypatch.setattr(Companion, "on_message", stuck)
    fz = fuzzer(3, cap_s=20.0)
    with pytest.raises(FZ.FuzzFailure, match=r"seed 3, episode 0 \(mixed\).*EKF origin"):  # two: the first may be
        fz.run(1, regimes=["mixed"], schedule=[(2.0, "origin_reanchor", 0.0), (6.0, "origin_reanchor", 0.0)])


def test_the_fuzzer_catches_a_setpoint_outside_the_domain_and_an_exception(fuzzer, monkeypatch):
    real = F.setpoint_local_ned

    def shifted(position_enu, *a, **kw):  # 2 km north: outside the domain
        e, n, u = position_enu
        return real((e, n + 2000.0, u), *a, **kw)

    monkeypatch.setattr(F, "setpoint_local_ned", shifted)
    with pytest.raises(FZ.FuzzFailure, match="outside the domain"):
        fuzzer(1, cap_s=10.0).run(1, regimes=["clean"])
    monkeypatch.setattr(F, "setpoint_local_ned", real)

    real_tick = Companion.tick

    def broken(self, t_ns):  # an exception out of the loop, 3 s into the flight
        if t_ns > 3e9:
            raise ZeroDivisionError("planted")
        return real_tick(self, t_ns)

    monkeypatch.setattr(Companion, "tick", broken)
    with pytest.raises(FZ.FuzzFailure, match=r"tick raised ZeroDivisionError: planted"):
        fuzzer(1, cap_s=10.0).run(1, regimes=["clean"])


# ---------------------------------------------------------------- short seeded runs (the CI fuzz)


def test_garbage_leaves_the_flight_exactly_as_it_was(fuzzer):
    # seed 1: no mutated frame of the autopilot's passes the CRC by chance, so the output is compared
    # with the clean flight's (with seed 11 one COMMAND_ACK did, and the comparison is not made)
    res = fuzzer(1).run(1, regimes=["garbage"])
    (ep,) = res.episodes
    assert ep.final_state == "arrived"
    assert ep.hostile_frames > 5000 and ep.setpoints > 500
    assert ep.accidental == 0 and ep.identical_to_clean is True
    assert ep.link["bytes_dropped"] > 0 and ep.link["frames_rejected"] > 0 and ep.link["unknown_ids"] > 0
    assert ep.link["from_other"] > 0


def test_a_mixed_flight_keeps_every_invariant_and_arrives(fuzzer):
    # seed 6: late EKF origin (GLOBAL_INT setpoints first), re-anchors, a reboot and a GPS loss window
    res = fuzzer(6).run(1, regimes=["mixed"])
    (ep,) = res.episodes
    assert ep.final_state in {s.value for s in State}
    assert ep.final_state == "arrived"
    assert ep.hostile_frames > 10000
    assert ep.origin_late_s > 0 and ep.reanchors >= 1
    assert ep.setpoint_kinds.get("SET_POSITION_TARGET_GLOBAL_INT", 0) > 0
    assert ep.setpoint_kinds.get("SET_POSITION_TARGET_LOCAL_NED", 0) > 0
    drawn = {c.name for c in FZ.CASES if c.weight > 0.5}
    assert drawn <= set(res.case_frames)
    assert ep.events.get("status: position dropped", 0) > 0
    assert ep.events.get("status: EKF origin ignored", 0) > 0
    assert any(k.endswith("telemetry stale: holding") for k in ep.events)  # the GPS loss window


def test_a_stream_of_implausible_positions_ends_in_a_stale_hold(fuzzer):
    res = fuzzer(3).run(1, regimes=["implausible"])
    (ep,) = res.episodes
    assert ep.final_state == "hold" and "telemetry stale" in ep.reason
    assert ep.events.get("status: position dropped", 0) >= 150  # 20 Hz for 10 s


def test_a_seeded_run_is_reproducible(fuzzer):
    a = fuzzer(21, cap_s=25.0).run(1, regimes=["mixed", "implausible"], max_episodes=2).summary()
    b = fuzzer(21, cap_s=25.0).run(1, regimes=["mixed", "implausible"], max_episodes=2).summary()
    for s in (a, b):
        s.pop("wall_s")
    assert a == b
    c = fuzzer(22, cap_s=25.0).run(1, regimes=["mixed"], max_episodes=1).summary()
    assert c["cases"] != a["cases"]


# ---------------------------------------------------------------- regressions: bugs the fuzzer found


class Pilot:
    """Feeds a Companion the envelopes an autopilot would, at a loop time it advances."""

    def __init__(self, world, profile: str = "auto", **settings):
        s = CompanionSettings(request_mode=True, arm=True, ned_model="ardupilot", profile=profile, **settings)
        self.c = Companion(Planner(world.graph), world.config.queries[0].goal, s)
        self.world = world
        self.t_ns = 0

    def send(self, msg, src=(1, 1)):
        self.c.on_message(M.Envelope(msg, src[0], src[1], self.t_ns))

    def heartbeat(self, mav_type=M.MAV_TYPE_QUADROTOR, autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                  base=ARMED_CUSTOM, mode=ARDUCOPTER_GUIDED):
        self.send(M.Heartbeat(mav_type, autopilot, base, mode))

    def position(self, east=100.0, north=100.0, v_east=0.0, v_north=0.0, hdg=4500):
        lat, lon, alt = _ll(self.world, east, north)
        self.send(M.GlobalPositionInt(self.t_ns // 1_000_000, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                                      30000, round(v_north * 100), round(v_east * 100), 0, hdg))

    def tick(self, dt_s: float = 0.1) -> list:
        self.t_ns += int(dt_s * 1e9)
        return self.c.tick(self.t_ns)


def test_a_heartbeat_of_a_vehicle_without_a_mode_table_does_not_crash_the_mode_request(world):
    # was: LinkError "no ArduPilot mode table for MAV_TYPE 6" out of tick (set_mode_command)
    p = Pilot(world)
    p.heartbeat(mav_type=M.MAV_TYPE_GCS, mode=4)
    p.position()
    p.tick()
    assert any(e.text.startswith("cannot request mode GUIDED") for e in p.c.events)


def test_arming_a_px4_sends_no_takeoff_and_does_not_crash(world):
    # was: LinkError "PX4 takes off to an AMSL altitude" out of tick (takeoff_command without home)
    p = Pilot(world)
    p.heartbeat(autopilot=M.MAV_AUTOPILOT_PX4, base=M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode=6 << 16)  # OFFBOARD
    p.position()
    out = p.tick()
    cmds = [m.command for m in out if isinstance(m, M.CommandLong)]
    assert M.MAV_CMD_COMPONENT_ARM_DISARM in cmds and M.MAV_CMD_NAV_TAKEOFF not in cmds


@pytest.mark.parametrize("lat, lon, alt", [(0, 0, 408_000), (2**31 - 1, 85_456_000, 408_000),
                                           (473_977_000, -2**31, 408_000), (473_977_000, 85_456_000, 2**31 - 1),
                                           (473_977_000, 85_456_000, -2_000_000)])
def test_an_ekf_origin_no_autopilot_can_have_is_ignored(world, lat, lon, alt):
    # was: taken, so LOCAL_NED setpoints were about lat 214° (or 2147 km up)
    p = Pilot(world)
    p.heartbeat()
    good = M.GpsGlobalOrigin(473_960_000, 85_440_000, 401_500)
    p.send(good)
    p.send(M.GpsGlobalOrigin(lat, lon, alt))
    assert p.c.ekf_origin == F.origin_from_gps_global_origin(good)
    assert any(e.text.startswith("EKF origin ignored") for e in p.c.events)
    with pytest.raises(FrameError):
        F.origin_from_gps_global_origin(M.GpsGlobalOrigin(lat, lon, alt))


@pytest.mark.parametrize("lat, lon, alt", [(900_000_001, 85_456_000, 438_000), (-2**31, 85_456_000, 438_000),
                                           (473_977_000, 1_800_000_001, 438_000), (473_977_000, 85_456_000, -2**31),
                                           (473_977_000, 85_456_000, 60_000_000)])
def test_a_position_out_of_range_is_dropped(lat, lon, alt):
    # was: pymap3d turned lat 214° into a pose 8000 km away (or 2147 km up: the flight altitude of a first pose)
    with pytest.raises(FrameError, match="out of range|altitude"):
        F.measured_pose(M.GlobalPositionInt(0, lat, lon, alt, 30000, 0, 0, 0, 0), FZ.load_world().graph.airspace.origin)


def _flying(world, profile: str) -> Pilot:
    p = Pilot(world, profile=profile, cruise_speed_mps=15.0)
    for _ in range(3):
        if profile == "plane":
            p.heartbeat(mav_type=M.MAV_TYPE_FIXED_WING, mode=ARDUPLANE_GUIDED)
        else:
            p.heartbeat()
    p.send(M.GpsGlobalOrigin(473_960_000, 85_440_000, 401_500))
    for _ in range(5):
        p.position(v_east=10.6, v_north=10.6)
        p.tick()
    assert p.c.state is State.FLYING
    return p


HOSTILE_VALUES = (math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, -17.0, 1e-30, 1e6, 1e30, 3.4e38, -3.4e38)


def test_implausible_parameters_are_ignored_and_the_profiles_stay_sane(world):
    # was: NAVL1_PERIOD = 0 (or NAVL1_DAMPING = 0) → ZeroDivisionError in carrot_point; ±inf → an infinite
    # carrot distance; a huge WP_LOITER_RAD → a carrot tens of km away (so: the target, straight through zones)
    p = _flying(world, "plane")
    for name in FZ.PARAM_NAMES:
        for v in HOSTILE_VALUES:
            if name != "WP_LOITER_RAD" or abs(v) > 1000.0 or v != v:  # a loiter radius of 0..1 km either way is fine
                p.send(M.ParamValue(name, v))
    assert p.c.autopilot_params == {}
    assert sum(e.text.startswith("autopilot parameter") and "ignored" in e.text for e in p.c.events) == 4 * 12 + 7
    assert p.c.carrot_distance_m() == pytest.approx(
        1.5 * (80.0 + 15.0 * 0.75 * 17.0 / math.pi))  # the settings' defaults
    p.send(M.ParamValue("NAVL1_PERIOD", 20.0))
    p.send(M.ParamValue("NAVL1_PERIOD", 25.0))  # the first plausible answer stays
    assert p.c.autopilot_params == {"NAVL1_PERIOD": 20.0}
    c = _flying(world, "copter")
    c.send(M.ParamValue("WPNAV_SPEED", math.inf))
    c.send(M.ParamValue("WPNAV_ACCEL", -250.0))
    assert c.c.speed_limits() == c.c.streamer.limits  # still the settings'
    c.send(M.ParamValue("WPNAV_SPEED", 500.0))
    c.send(M.ParamValue("WPNAV_ACCEL", 100.0))
    lim = c.c.speed_limits()
    assert (lim.cruise_mps, lim.accel_max_mps2, lim.lat_accel_max_mps2) == pytest.approx((4.5, 0.4, 0.6))


def test_random_plane_parameters_keep_the_carrot_finite_and_near(world):
    """A property run: 300 random PARAM_VALUE sets (hostile and plausible) on a flying plane profile."""
    rng = np.random.default_rng(5)
    z = world.zones
    p = None
    for i in range(300):
        if i % 100 == 0:
            p = _flying(world, "plane")
        p.c.autopilot_params.clear()
        for name in ("WP_LOITER_RAD", "NAVL1_PERIOD", "NAVL1_DAMPING"):
            lo, hi = PARAM_RANGES[name]
            v = HOSTILE_VALUES[rng.integers(len(HOSTILE_VALUES))] if rng.random() < 0.5 else rng.uniform(lo, hi)
            p.send(M.ParamValue(name, float(v)))
        d = p.c.carrot_distance_m()
        xy = p.c.carrot_point()
        assert math.isfinite(d) and 150.0 <= d <= 1.5 * (1000.0 + 15.0 * 1.0 * 60.0 / math.pi) + 1e-9
        assert np.all(np.isfinite(xy)) and np.hypot(*(xy - [p.c.pose.east_m, p.c.pose.north_m])) <= d + 5.0
        sent = p.c._checked_carrot(0)  # what goes out: the carrot through the gate, or nothing
        assert sent is None or (np.all(np.isfinite(sent)) and not z.inside(sent[None, :2])[0])


def test_a_heartbeat_of_another_autopilot_is_ignored_once_three_agreed(world):
    p = Pilot(world)
    p.heartbeat(autopilot=M.MAV_AUTOPILOT_PX4, mode=6 << 16)  # before the lock: taken
    assert p.c.autopilot.autopilot == "px4"
    for _ in range(3):
        p.heartbeat()
    p.heartbeat(autopilot=M.MAV_AUTOPILOT_PX4, mode=6 << 16)
    p.heartbeat(mav_type=M.MAV_TYPE_FIXED_WING, mode=ARDUPLANE_GUIDED)
    assert (p.c.autopilot.autopilot, p.c.autopilot.vehicle, p.c.autopilot.mode) == ("ardupilot", "copter", "GUIDED")
    assert sum(e.text.startswith("HEARTBEAT ignored") for e in p.c.events) == 2
    p.heartbeat(mode=5)  # the same autopilot in LOITER is still taken
    assert p.c.autopilot.mode == "LOITER"


def test_empty_datagrams_do_not_hold_back_the_datagrams_behind_them():
    link = L.open_link("udpin:127.0.0.1:0")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        hb = L.encode(M.Heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0), src_system=1, src_component=1)
        got = collections.Counter()
        for i in range(10):
            sock.sendto(b"", link.local_address)
            sock.sendto(b"", link.local_address)
            sock.sendto(hb, link.local_address)
            got[i] = len(link.drain())
        assert all(n == 1 for n in got.values()), dict(got)
    finally:
        sock.close()
        link.close()


def test_a_speed_profile_started_at_the_end_of_its_trajectory_is_finite(world):
    from companion.profile import SpeedLimits, speed_profile
    from cpgplan.poses import Pose2D

    planner = Planner(world.graph)
    planner.set_goal(world.config.queries[0].goal)
    traj = planner.replan(Pose2D(100.0, 100.0, math.radians(45.0))).trajectory
    with np.errstate(invalid="raise", divide="raise"):
        prof = speed_profile(traj, SpeedLimits(), 5.0, 0.0, s_start=traj.length_m)
    assert np.all(np.isfinite(prof.a)) and np.all(np.isfinite(prof.v)) and np.all(np.isfinite(prof.t))
