"""companion.link: framing, typed conversion, real logs, live UDP behaviour."""

from __future__ import annotations

import collections
import dataclasses
import math
import socket

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import link as L
from companion import messages as M
from companion.errors import CompanionError, LinkError
from scenarios import SHARED_DATA

TLOG = SHARED_DATA / "tlog"


def f32(x: float) -> float:
    """The value a float32 wire field carries back."""
    return float(np.float32(x))


SAMPLES = [
    M.Heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 217, 4, M.MAV_STATE_ACTIVE, 3),
    M.GlobalPositionInt(123456, 473977420, 85455940, 538123, 50123, -120, 345, -7, 35999),
    M.Attitude(99, 0.125, -0.5, 3.140625, 0.25, -0.75, 1.5),
    M.Wind(247.5, 6.25, -0.5),
    M.WindCov(123456789, 3.5, -4.25, 0.125, 0.5, 0.25, 612.5, 0.75, 1.25),
    M.GpsGlobalOrigin(473977420, 85455940, 488000, 1234567890123),
    M.HomePosition(473977420, 85455940, 488000, 1.5, -2.25, 0.5),
    M.SetPositionTargetLocalNed(1000, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b0000_1100_0000, 10.5, -20.25, -30.0,
                                1.0, 2.0, -0.5, 0.0, 0.0, 0.0, 1.25, 0.0),
    M.SetPositionTargetGlobalInt(1000, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b1101_1111_1000,
                                 473977420, 85455940, 50.5, 3.0, -4.0, 0.25, 0.5, 0.0, -0.5, -1.0, 0.125),
    M.CommandInt(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
                 -1.0, 1.0, 80.0, 0.0, 473977420, 85455940, 100.0),
    M.CommandLong(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    M.CommandAck(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED, 0, 0, 1, 191),
    M.SetMode(1, 1, 4),
    M.StatusText(M.MAV_SEVERITY_WARNING, "Replan: start pose blocked"),
    M.RequestDataStream(1, 1, M.MAV_DATA_STREAM_POSITION, 20, 1),
    M.ParamRequestRead(1, 1, "WP_LOITER_RAD", -1),
    M.ParamValue("NAVL1_PERIOD", 15.0, M.MAV_PARAM_TYPE_REAL32, 1200, 731),
    M.TrajectoryRepresentationBezier(123_456_789, [1.0, 2.0, 3.0, 4.0, 0.0], [-1.0, -2.0, -3.0, -4.0, 0.0],
                                     [-30.0] * 5, [2.5] * 5, [0.0] * 5, 4),
    M.MissionRequestList(1, 1, M.MAV_MISSION_TYPE_FENCE),
    M.MissionCount(255, 190, 7, M.MAV_MISSION_TYPE_FENCE),
    M.MissionRequestInt(1, 1, 3, M.MAV_MISSION_TYPE_MISSION),
    M.MissionRequest(1, 1, 2, M.MAV_MISSION_TYPE_MISSION),
    M.MissionItemInt(1, 1, 4, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 2.0, 0.0, 90.0,
                     473977420, 85455940, 40.0, M.MAV_MISSION_TYPE_MISSION),
    M.MissionAck(255, 190, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_FENCE),
    M.MissionItemReached(3),
]


def test_samples_cover_every_modelled_type():
    assert {type(m) for m in SAMPLES} == set(L.MODELLED_TYPES)


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_encode_decode_round_trip_equal(msg):
    raw = L.encode(msg, src_system=7, src_component=191, seq=42)
    assert raw[0] == 0xFD  # MAVLink 2 on the wire
    [frame] = L.decode_frames(raw).frames
    assert frame.msg == msg
    assert (frame.src_system, frame.src_component) == (7, 191)
    assert frame.raw == raw


@settings(max_examples=60, deadline=None)
@given(
    t=st.integers(0, 2**32 - 1), lat=st.integers(-900000000, 900000000), lon=st.integers(-1800000000, 1800000000),
    alt=st.integers(-2**31, 2**31 - 1), v=st.lists(st.integers(-32768, 32767), min_size=3, max_size=3),
    hdg=st.integers(0, 65535),
)
def test_global_position_int_round_trip_property(t, lat, lon, alt, v, hdg):
    msg = M.GlobalPositionInt(t, lat, lon, alt, alt // 2, v[0], v[1], v[2], hdg)
    assert L.decode(L.encode(msg)) == [msg]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(width=32, allow_nan=False, allow_infinity=False), min_size=11, max_size=11),
       st.integers(0, 4095))
def test_local_ned_setpoint_round_trip_property(vals, mask):
    msg = M.SetPositionTargetLocalNed(5, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, *vals)
    assert L.decode(L.encode(msg)) == [msg]


def test_unmodelled_messages_are_kept_with_their_fields():
    vfr = M.Unmodelled("VFR_HUD", {"airspeed": 21.5, "groundspeed": 19.25, "heading": 271, "throttle": 55,
                                   "alt": 100.5, "climb": -0.25})
    [got] = L.decode(L.encode(vfr))
    assert got == vfr
    [again] = L.decode(L.encode(got))  # replay of a recorded unmodelled message
    assert again == vfr


def test_float_fields_come_back_as_their_float32_value():
    [att] = L.decode(L.encode(M.Attitude(1, 0.1, 0.2, 0.3)))
    assert att.roll == f32(0.1) and att.yaw == f32(0.3)


def test_encode_rejects_out_of_range_and_foreign_types_with_advice():
    with pytest.raises(LinkError, match="ints in range"):
        L.encode(M.GlobalPositionInt(0, 47.5, 8, 0, 0, 0, 0, 0, 0))  # lat as float degrees
    with pytest.raises(LinkError, match="only the types"):
        L.encode(object())
    with pytest.raises(LinkError, match="50"):
        L.encode(M.StatusText(6, "x" * 51))
    with pytest.raises(LinkError, match="no field"):
        L.encode(M.Unmodelled("VFR_HUD", {"speed": 1.0}))


def test_corrupt_and_truncated_frames_are_dropped_and_counted():
    a = L.encode(SAMPLES[1])
    b = bytearray(L.encode(SAMPLES[2]))
    b[12] ^= 0xFF  # payload byte: CRC fails
    c = L.encode(SAMPLES[0])
    truncated = L.encode(SAMPLES[4])[:-5]
    res = L.decode_frames(b"\x00garbage" + a + bytes(b) + c + truncated)
    assert res.messages == [SAMPLES[1], SAMPLES[0]]
    assert res.frames_rejected == 1  # the bad CRC (the garbage and the truncated frame: bytes dropped)
    assert res.bytes_dropped == len(b"\x00garbage") + len(b) + len(truncated)


def test_a_corrupt_length_byte_does_not_swallow_the_next_frame():
    bad = bytearray(L.encode(SAMPLES[1]))
    bad[1] = 200  # claims a 200-byte payload that would cover the good frame behind it
    good = L.encode(SAMPLES[2])
    assert L.decode(bytes(bad) + good) == [SAMPLES[2]]


@settings(max_examples=80, deadline=None)
@given(st.binary(max_size=600), st.integers(0, 2))
def test_arbitrary_bytes_never_raise(noise, where):
    frame = L.encode(SAMPLES[where])
    res = L.decode_frames(noise + frame + noise)
    assert SAMPLES[where] in res.messages
    for f in res.frames:  # whatever was accepted decodes again to itself
        assert L.decode(f.raw) == [f.msg]


def _tlog(name: str) -> bytes:
    path = TLOG / name
    if not path.exists():
        pytest.skip(f"real-world data file {path} is not present (CPG_SHARED_DATA, tests/scenarios.py)")
    return path.read_bytes()


def test_real_corrupt_ardusub_tlog_decodes_without_crashing():
    res = L.decode_frames(_tlog("real_ardusub_no_gps_corrupt_packets.tlog"))
    counts = collections.Counter(type(m).__name__ if not isinstance(m, M.Unmodelled) else m.name
                                 for m in res.messages)
    # pymavlink's own tlog reader finds 50 136 valid messages and 1 967 corrupt packets.
    assert len(res.frames) == 50136
    assert counts["GlobalPositionInt"] == 938 and counts["Heartbeat"] == 1257 and counts["MANUAL_CONTROL"] == 7463
    assert res.frames_rejected > 1000
    assert all(m.lat == 0 and m.lon == 0 for m in res.messages if isinstance(m, M.GlobalPositionInt))


def test_real_mavlink1_copter_tlog_decodes_global_position_int():
    res = L.decode_frames(_tlog("real_copter_berkeley_2014.tlog"))
    assert all(f.raw[0] == 0xFE for f in res.frames)  # MAVLink 1 frames
    gpi = [m for m in res.messages if isinstance(m, M.GlobalPositionInt)]
    assert len(gpi) == 1181
    lat = np.array([m.lat for m in gpi]) / 1e7
    lon = np.array([m.lon for m in gpi]) / 1e7
    assert np.all(np.abs(lat - 37.871) < 0.01) and np.all(np.abs(lon + 122.318) < 0.01)  # Berkeley, CA
    assert res.frames_rejected < 1000 and res.unknown_ids < 100


# ---------------------------------------------------------------- connection strings


@pytest.mark.parametrize("conn, kind", [
    ("udpin:127.0.0.1:14550", "udpin"), ("udpout:10.0.0.2:14550", "udpout"), ("tcp:127.0.0.1:5760", "tcp"),
    ("/dev/ttyACM0", "serial"), ("/dev/ttyUSB1,57600", "serial"), ("udpin:0.0.0.0:0", "udpin"),
])
def test_parse_connection_accepts_the_documented_forms(conn, kind):
    ep = L.parse_connection(conn)
    assert ep.kind == kind
    if conn.endswith(",57600"):
        assert ep.baud == 57600


FORMS = ("use udpin:HOST:PORT (listen, e.g. udpin:127.0.0.1:14550), udpout:HOST:PORT (send to, e.g. "
         "udpout:127.0.0.1:14550), tcp:HOST:PORT (connect, e.g. tcp:127.0.0.1:5760), or a serial device "
         "/dev/ttyX[,BAUD] (e.g. /dev/ttyACM0,115200)")


@pytest.mark.parametrize("conn", ["udp:127.0.0.1:14550", "udpin:127.0.0.1", "tcp:host:99999", "ttyS0",
                                  "udpout:127.0.0.1:0", "", "/dev/ttyS0,fast"])
def test_parse_connection_rejects_with_the_accepted_forms(conn):
    with pytest.raises(LinkError) as err:
        L.parse_connection(conn)
    assert isinstance(err.value, CompanionError)
    if conn in ("tcp:host:99999", "udpout:127.0.0.1:0"):
        assert str(err.value) == f"bad port in {conn!r}: use 1..65535 (0 = any free port, udpin only)"
    else:
        assert str(err.value) == f"cannot understand connection {conn!r}; {FORMS}"


def test_serial_without_device_says_what_to_do():
    with pytest.raises(LinkError, match="pyserial|device"):
        L.open_link("/dev/ttyDOES_NOT_EXIST,115200")


def test_tcp_refused_says_what_to_do():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens there now
    with pytest.raises(LinkError, match="listening"):
        L.open_link(f"tcp:127.0.0.1:{port}")


# ---------------------------------------------------------------- live links


@pytest.fixture
def pair():
    """A companion (udpin, ephemeral port) and an 'autopilot' link (udpout, sys 1 comp 1)."""
    comp = L.open_link("udpin:127.0.0.1:0")
    ap = L.open_link(f"udpout:127.0.0.1:{comp.local_address[1]}", source_system=1, source_component=1,
                     target_system=1, target_component=191)
    yield comp, ap
    comp.close()
    ap.close()


def test_companion_heartbeat_identity_fields(pair):
    comp, ap = pair
    ap.send(M.Heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 1, 4))
    assert comp.recv(1.0)  # the companion now knows its peer
    raw = comp.send_heartbeat(t_ns=0)
    env = ap.recv(1.0)
    assert env.raw == raw
    assert isinstance(env.msg, M.Heartbeat)
    assert (env.msg.type, env.msg.autopilot, env.src_component) == (18, 8, 191)
    assert env.src_system == 1 and env.from_target


def test_heartbeat_is_due_once_a_second():
    with L.open_link("udpin:127.0.0.1:0") as comp:
        assert comp.heartbeat_due(5)
        comp.send_heartbeat(t_ns=1_000)
        assert not comp.heartbeat_due(1_000 + 999_999_999)
        assert comp.heartbeat_due(1_000 + 1_000_000_000)
        assert comp.heartbeat_tick(1_000 + 500_000_000) == b""  # not due: nothing sent


def test_udpin_without_peer_sends_nothing_and_counts_it():
    with L.open_link("udpin:127.0.0.1:0") as comp:
        assert comp.send_heartbeat() == b""
        assert comp.stats.send_failures == 1 and comp.stats.frames_sent == 0


def test_recv_times_out_with_a_typed_falsy_result():
    with L.open_link("udpin:127.0.0.1:0") as comp:
        got = comp.recv(0.02)
        assert isinstance(got, L.Timeout) and not got and got.waited_s == 0.02


def test_autopilot_state_from_target_heartbeat_and_envelope_fields(pair):
    comp, ap = pair
    hb = M.Heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                     M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED, 4)
    raw = ap.send(hb)
    env = comp.recv(1.0)
    assert env.msg == hb and env.raw == raw and env.from_target and env.t_ns > 0
    assert L.decode(env.raw) == [env.msg]  # replay gives the same typed message
    st_ = comp.autopilot
    assert (st_.autopilot, st_.vehicle, st_.mode, st_.armed) == ("ardupilot", "copter", "GUIDED", True)
    assert st_.t_ns == env.t_ns


def test_other_senders_are_flagged_and_do_not_change_the_autopilot_state(pair):
    comp, ap = pair
    ap.send(M.Heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 1, 4))
    comp.recv(1.0)
    with L.open_link(f"udpout:127.0.0.1:{comp.local_address[1]}", source_system=255, source_component=190) as gcs:
        gcs.send(M.Heartbeat(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0))
        env = comp.recv(1.0)
    assert not env.from_target and env.src_system == 255
    assert comp.autopilot.mode == "GUIDED" and comp.stats.from_other == 1


def test_corrupt_datagrams_on_a_live_link_are_counted_not_raised(pair):
    comp, ap = pair
    raw = bytearray(L.encode(SAMPLES[1], src_system=1, src_component=1))
    raw[-1] ^= 0x55
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.sendto(b"\xfd\x05junk" + bytes(raw), comp.local_address)
    sock.close()
    ap.send(SAMPLES[2])
    env = comp.recv(1.0)
    assert env.msg == SAMPLES[2]
    assert comp.stats.frames_rejected == 2 and comp.stats.bytes_dropped == len(b"\xfd\x05junk") + len(raw)


def test_drain_returns_everything_already_received_in_order(pair):
    comp, ap = pair
    sent = [M.StatusText(6, f"m{i}") for i in range(20)]
    ap.send_all(sent)
    assert [e.msg for e in comp.drain()] == sent


# ---------------------------------------------------------------- modes and commands

COPTER = L.AutopilotState()
PLANE = L.AutopilotState(vehicle="plane", mav_type=M.MAV_TYPE_FIXED_WING)
PX4 = L.AutopilotState(autopilot="px4", mav_autopilot=M.MAV_AUTOPILOT_PX4,
                       base_mode=M.MAV_MODE_FLAG_SAFETY_ARMED | 1)


def test_mode_names_from_heartbeats():
    assert L.mode_name(M.Heartbeat(M.MAV_TYPE_QUADROTOR, 3, 1, 5)) == "LOITER"
    assert L.mode_name(M.Heartbeat(M.MAV_TYPE_FIXED_WING, 3, 1, 15)) == "GUIDED"
    assert L.mode_name(M.Heartbeat(M.MAV_TYPE_QUADROTOR, 12, 1, 6 << 16)) == "OFFBOARD"
    assert L.mode_name(M.Heartbeat(M.MAV_TYPE_QUADROTOR, 12, 1, (4 << 16) | (3 << 24))) == "LOITER"
    assert L.vehicle_kind(M.MAV_TYPE_HEXAROTOR) == "copter" and L.vehicle_kind(M.MAV_TYPE_GCS) == "other"


def test_set_mode_ardupilot_copter_and_plane():
    c = L.set_mode_command(COPTER, "guided")
    assert (c.command, c.param1, c.param2) == (M.MAV_CMD_DO_SET_MODE, 1.0, 4.0)
    p = L.set_mode_command(PLANE, "LOITER")
    assert p.param2 == 12.0
    assert L.set_mode_message(PLANE, "GUIDED") == M.SetMode(1, 1, 15)


def test_set_mode_px4_main_sub_encoding():
    off = L.set_mode_command(PX4, "OFFBOARD")
    assert (off.param2, off.param3) == (6.0, 0.0)
    assert int(off.param1) & M.MAV_MODE_FLAG_SAFETY_ARMED  # keeps the vehicle armed
    hold = L.set_mode_command(PX4, "AUTO.LOITER")
    assert (hold.param2, hold.param3) == (4.0, 3.0)
    msg = L.set_mode_message(PX4, "AUTO.LOITER")
    assert msg.custom_mode == (4 << 16) | (3 << 24)
    hb = M.Heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, msg.base_mode, msg.custom_mode)
    assert L.mode_name(hb) == "LOITER"


def test_unknown_mode_lists_the_valid_ones():
    with pytest.raises(LinkError, match="GUIDED"):
        L.set_mode_command(COPTER, "OFFBORD")
    with pytest.raises(LinkError, match="OFFBOARD"):
        L.set_mode_command(PX4, "GUIDED")


def test_arm_takeoff_reposition_interval_commands():
    assert L.arm_command(COPTER).param1 == 1.0 and L.arm_command(COPTER, False, force=True).param2 == 21196.0
    assert L.takeoff_command(COPTER, 20.0).param7 == 20.0
    assert L.takeoff_command(PX4, 20.0, home_alt_msl_m=488.0).param7 == 508.0
    with pytest.raises(LinkError, match="home_alt_msl_m"):
        L.takeoff_command(PX4, 20.0)
    r = L.reposition_command(PLANE, 473977420, 85455940, 80.0, loiter_radius_m=60.0)
    assert (r.command, r.frame, r.param2, r.param3, r.x) == (192, 6, 1.0, 60.0, 473977420) and math.isnan(r.param4)
    i = L.message_interval_command(COPTER, "GLOBAL_POSITION_INT", 20.0)
    assert (i.command, i.param1, i.param2) == (511, 33.0, 50000.0)
    for cmd in (r, i):  # all of them survive the wire
        [back] = L.decode(L.encode(cmd))
        assert dataclasses.astuple(back)[:4] == dataclasses.astuple(cmd)[:4]


def test_tcp_stream_reassembles_frames_split_across_reads():
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    with L.open_link(f"tcp:127.0.0.1:{server.getsockname()[1]}") as comp:
        peer, _ = server.accept()
        a, b = L.encode(SAMPLES[1], src_system=1, src_component=1), L.encode(SAMPLES[0], src_system=1, src_component=1)
        peer.sendall(b"\x01\x02" + a[:7])
        assert not comp.recv(0.05)  # half a frame: nothing yet, nothing dropped but the 2 junk bytes
        peer.sendall(a[7:] + b)
        got = [comp.recv(1.0).msg, comp.recv(1.0).msg]
        assert got == [SAMPLES[1], SAMPLES[0]] and comp.stats.bytes_dropped == 2
        comp.send(SAMPLES[10])
        assert L.decode(peer.recv(1000)) == [SAMPLES[10]]
        peer.close()
        with pytest.raises(LinkError, match="closed"):
            comp.recv(1.0)
    server.close()
