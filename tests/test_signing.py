"""MAVLink 2 signing and network exposure of companion.link, with pymavlink on the other side.

Real UDP sockets on 127.0.0.1 only, every port chosen by binding port 0. The
signature layout, key derivation and timestamp epoch are recomputed here from
the MAVLink spec (https://mavlink.io/en/guide/message_signing.html), not
taken from companion.link.
"""

from __future__ import annotations

import datetime
import hashlib
import inspect
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import link as L  # first: sets pymavlink's MAVLink 2 / ardupilotmega environment
from companion import messages as M
from companion.errors import LinkError
from cpgplan.errors import ConfigError
from pymavlink import mavutil

KEY = bytes.fromhex("8f1c2b7e4d5a69380c1e2f3a4b5c6d7e8f90a1b2c3d4e5f60718293a4b5c6d7e")
OTHER_KEY = hashlib.sha256(b"not the key").digest()
EPOCH_2015_S = datetime.datetime(2015, 1, 1, tzinfo=datetime.timezone.utc).timestamp()
TICKS_PER_S = 100_000  # the spec's 10 µs units


def ticks_now() -> int:
    return int((time.time() - EPOCH_2015_S) * TICKS_PER_S)


def signature_fields(raw: bytes) -> tuple[int, int, bytes]:
    """(link id, timestamp in 10 µs units, 6 signature bytes) of a signed MAVLink 2 frame, per the spec."""
    assert raw[0] == 0xFD and raw[2] & 0x01, "not a signed MAVLink 2 frame"
    assert len(raw) == 10 + raw[1] + 2 + 13
    return raw[-13], int.from_bytes(raw[-12:-6], "little"), bytes(raw[-6:])


def signed_with(raw: bytes, key: bytes) -> bool:
    """The spec's signature: first 48 bits of SHA-256(key + header + payload + CRC + link id + timestamp)."""
    return hashlib.sha256(key + raw[:-6]).digest()[:6] == raw[-6:]


def sender(port: int, key: bytes | None = None, *, system: int = 1, component: int = 1, link_id: int = 0,
           initial_timestamp: int | None = None):
    """A pymavlink 'autopilot' sending to our udpin link on ``port``; signing with ``key`` if given."""
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=system, source_component=component)
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True, link_id=link_id, initial_timestamp=initial_timestamp)
    return conn


def listener(key: bytes | None):
    """A pymavlink udpin on an ephemeral loopback port, checking signatures with ``key``; (conn, port)."""
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0")
    if key is not None:
        conn.setup_signing(key, sign_outgoing=False, link_id=0)
    return conn, conn.port.getsockname()[1]


def heartbeat(conn) -> bytes:
    """Pack (and sign, if ``conn`` signs) one HEARTBEAT with ``conn``'s own MAVLink state; not sent."""
    msg = conn.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                    M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, M.MAV_STATE_ACTIVE)
    raw = bytes(msg.pack(conn.mav))
    conn.mav.seq = (conn.mav.seq + 1) % 256
    return raw


def statustext(conn, text: str) -> None:
    conn.mav.statustext_send(M.MAV_SEVERITY_INFO, text.encode())


def receive_all(conn, n: int, timeout_s: float = 2.0) -> list:
    """Up to ``n`` HEARTBEAT/STATUSTEXT messages ``conn`` accepts within ``timeout_s``."""
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        m = conn.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=0.1)
        if m is not None:
            out.append(m)
    return out


@pytest.fixture
def signed_link():
    """Our companion link (udpin on an ephemeral loopback port) signing with KEY."""
    link = L.open_link("udpin:127.0.0.1:0", signing_key=KEY)
    yield link
    link.close()


# ---------------------------------------------------------------- (1) what we send is signed


def test_frames_we_send_are_signed_and_only_the_key_holder_accepts_them():
    good, good_port = listener(KEY)
    bad, bad_port = listener(OTHER_KEY)
    ours_good = L.open_link(f"udpout:127.0.0.1:{good_port}", signing_key=KEY, signing_link_id=7)
    ours_bad = L.open_link(f"udpout:127.0.0.1:{bad_port}", signing_key=KEY, signing_link_id=7)
    try:
        sent = [ours_good.send_heartbeat(), ours_good.send(M.StatusText(M.MAV_SEVERITY_INFO, "signed"))]
        for raw in sent:
            assert raw[0] == 0xFD and raw[2] & 0x01  # MAVLink 2, incompat flag SIGNED
            assert len(raw) == 10 + raw[1] + 2 + 13  # the 13-byte signature block follows the CRC
            link_id, _, _ = signature_fields(raw)
            assert link_id == 7 and signed_with(raw, KEY) and not signed_with(raw, OTHER_KEY)
        got = receive_all(good, 2)
        assert [m.get_type() for m in got] == ["HEARTBEAT", "STATUSTEXT"]
        assert all(m._signed for m in got) and [bytes(m.get_msgbuf()) for m in got] == sent
        assert good.mav.signing.goodsig_count == 2

        ours_bad.send_heartbeat()
        ours_bad.send(M.StatusText(M.MAV_SEVERITY_INFO, "signed"))
        assert receive_all(bad, 1, timeout_s=0.5) == []
        assert bad.mav.signing.badsig_count == 2  # it saw two signed frames and refused both
    finally:
        for c in (ours_good, ours_bad, good, bad):
            c.close()


def test_without_a_key_nothing_is_signed():
    lst, port = listener(None)
    try:
        with L.open_link(f"udpout:127.0.0.1:{port}") as ours:
            raw = ours.send_heartbeat()
            assert raw[2] & 0x01 == 0 and len(raw) == 10 + raw[1] + 2 and ours.signing_link_id is None
    finally:
        lst.close()


# ---------------------------------------------------------------- (2) what we accept


def test_signed_frames_are_accepted_and_unsigned_ones_dropped_whole_and_counted(signed_link):
    port = signed_link.local_address[1]
    ap = sender(port, KEY, link_id=1)
    plain = sender(port, None)
    try:
        ap.write(heartbeat(ap))
        env = signed_link.recv(1.0)
        assert isinstance(env.msg, M.Heartbeat) and env.from_target
        assert signed_link.autopilot is not None and signed_link.autopilot.mode == "GUIDED"

        unsigned = heartbeat(plain)
        assert unsigned[2] & 0x01 == 0
        mav1 = bytes(plain.mav.statustext_encode(6, b"mavlink one").pack(plain.mav, force_mavlink1=True))
        assert mav1[0] == 0xFE  # MAVLink 1 cannot be signed at all
        plain.write(unsigned)
        plain.write(mav1)
        statustext(ap, "after")  # signed, sent after the unsigned ones: it arrives, they do not
        env = signed_link.recv(1.0)
        assert env.msg == M.StatusText(6, "after")
        assert signed_link.drain() == []
        st_ = signed_link.stats
        assert st_.unsigned_rejected == 2 and st_.bad_signature == 0 and st_.old_timestamp == 0
        assert st_.frames_received == 2 and st_.frames_rejected == 0  # intact frames: not "corrupt"
        assert st_.bytes_dropped == len(unsigned) + len(mav1)  # each refused frame dropped whole
    finally:
        ap.close()
        plain.close()


def test_frames_signed_with_another_key_are_dropped_and_counted(signed_link):
    port = signed_link.local_address[1]
    ap = sender(port, KEY, link_id=0)
    intruder = sender(port, OTHER_KEY, system=1, component=1, link_id=0)
    try:
        statustext(ap, "first")
        assert signed_link.recv(1.0).msg == M.StatusText(6, "first")
        forged = heartbeat(intruder)
        assert signed_with(forged, OTHER_KEY)
        intruder.write(forged)
        statustext(ap, "second")
        assert signed_link.recv(1.0).msg == M.StatusText(6, "second")
        assert signed_link.drain() == []
        assert signed_link.stats.bad_signature == 1 and signed_link.stats.unsigned_rejected == 0
        assert signed_link.autopilot is None  # the forged HEARTBEAT never reached the state
    finally:
        ap.close()
        intruder.close()


def test_a_forged_frame_from_the_future_does_not_lock_the_real_sender_out(signed_link):
    """pymavlink alone records a stream's timestamp before checking the signature; we check it first."""
    port = signed_link.local_address[1]
    ap = sender(port, KEY, link_id=2)
    future = ap.mav.signing.timestamp + 3600 * TICKS_PER_S
    intruder = sender(port, OTHER_KEY, link_id=2, initial_timestamp=future)  # same (link, sys, comp) stream
    try:
        intruder.write(heartbeat(intruder))
        statustext(ap, "still heard")
        assert signed_link.recv(1.0).msg == M.StatusText(6, "still heard")
        assert signed_link.stats.bad_signature == 1 and signed_link.stats.old_timestamp == 0
    finally:
        ap.close()
        intruder.close()


def test_a_replayed_frame_is_dropped_and_counted(signed_link):
    port = signed_link.local_address[1]
    ap = sender(port, KEY, link_id=3)
    try:
        raw = heartbeat(ap)
        ap.write(raw)
        env = signed_link.recv(1.0)
        assert env and env.raw == raw
        ap.write(raw)  # the very same bytes again: a replay
        statustext(ap, "fresh")
        assert signed_link.recv(1.0).msg == M.StatusText(6, "fresh")
        assert signed_link.drain() == []
        assert signed_link.stats.old_timestamp == 1 and signed_link.stats.bad_signature == 0
    finally:
        ap.close()


def test_streams_are_told_apart_by_link_id_system_and_component(signed_link):
    """Per (link id, system, component): another stream with an older timestamp is still accepted."""
    port = signed_link.local_address[1]
    now = ticks_now()
    ahead = sender(port, KEY, link_id=4, initial_timestamp=now + 1000)
    behind_other_link = sender(port, KEY, link_id=5, initial_timestamp=now)
    behind_other_comp = sender(port, KEY, link_id=4, component=2, initial_timestamp=now)
    try:
        for conn in (ahead, behind_other_link, behind_other_comp):
            statustext(conn, "hello")
        got = [signed_link.recv(1.0) for _ in range(3)]
        assert all(got) and [e.src_component for e in got] == [1, 1, 2]
        assert signed_link.stats.old_timestamp == 0
    finally:
        for c in (ahead, behind_other_link, behind_other_comp):
            c.close()


def test_a_new_stream_more_than_a_minute_behind_is_refused(signed_link):
    port = signed_link.local_address[1]
    stale = sender(port, KEY, link_id=6, initial_timestamp=ticks_now() - 120 * TICKS_PER_S)
    fresh = sender(port, KEY, link_id=7)
    try:
        statustext(stale, "two minutes late")
        statustext(fresh, "on time")
        assert signed_link.recv(1.0).msg == M.StatusText(6, "on time")
        assert signed_link.drain() == [] and signed_link.stats.old_timestamp == 1
    finally:
        stale.close()
        fresh.close()


def test_without_a_key_signed_frames_are_still_decoded():
    """No key, no check (recorded or foreign signed traffic stays readable)."""
    with L.open_link("udpin:127.0.0.1:0") as link:
        ap = sender(link.local_address[1], KEY)
        try:
            raw = heartbeat(ap)
            ap.write(raw)
            env = link.recv(1.0)
            assert env and env.raw == raw and raw[2] & 0x01
            assert L.decode(raw) == [env.msg]
        finally:
            ap.close()


# ---------------------------------------------------------------- (3) timestamps


def test_timestamps_start_at_the_wall_clock_and_increase_on_every_frame():
    lst, port = listener(KEY)
    try:
        with L.open_link(f"udpout:127.0.0.1:{port}", signing_key=KEY) as ours:
            before = ticks_now()
            sent = [ours.send(M.StatusText(6, f"m{i}")) for i in range(20)]
            after = ticks_now()
        got = receive_all(lst, 20)
        assert [bytes(m.get_msgbuf()) for m in got] == sent  # pymavlink accepted every one
        stamps = [signature_fields(raw)[1] for raw in sent]
        assert all(b > a for a, b in zip(stamps, stamps[1:]))
        assert before - TICKS_PER_S <= stamps[0] <= after + TICKS_PER_S  # within a second of the wall clock
    finally:
        lst.close()


def test_timestamps_never_go_back_when_the_wall_clock_does():
    wall = [time.time()]
    lst, port = listener(None)
    try:
        with L.open_link(f"udpout:127.0.0.1:{port}", signing_key=KEY, wall_clock=lambda: wall[0]) as ours:
            stamps = []
            for step_s in (0.0, 10.0, -3600.0, 0.0, 5.0):
                wall[0] += step_s
                stamps.append(signature_fields(ours.send_heartbeat())[1])
        assert all(b > a for a, b in zip(stamps, stamps[1:]))
        assert stamps[1] >= stamps[0] + 10 * TICKS_PER_S  # follows the wall clock forward
    finally:
        lst.close()


def test_an_accepted_newer_incoming_timestamp_moves_ours_on(signed_link):
    ahead_ticks = ticks_now() + 3600 * TICKS_PER_S  # a peer whose clock is an hour ahead
    ap = sender(signed_link.local_address[1], KEY, link_id=1, initial_timestamp=ahead_ticks)
    try:
        statustext(ap, "from the future")
        assert signed_link.recv(1.0)  # accepted: its peer is now known, and its timestamp
        raw = signed_link.send_heartbeat()
        assert signature_fields(raw)[1] >= ahead_ticks  # not behind the newest accepted timestamp (spec)
        m = ap.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        assert m is not None and m._signed
    finally:
        ap.close()


# ---------------------------------------------------------------- (4) key files


def test_key_file_with_64_hex_digits(tmp_path):
    f = tmp_path / "key.hex"
    f.write_text(KEY.hex().upper() + "\n")
    assert L.read_signing_key(f) == KEY


def test_key_file_with_a_passphrase_is_hashed_as_mavproxy_does(tmp_path):
    f = tmp_path / "passphrase.txt"
    f.write_text("  correct horse battery staple \n")
    assert L.read_signing_key(f) == hashlib.sha256(b"correct horse battery staple").digest()


@pytest.mark.parametrize("content, expected", [
    ("", "is empty"),
    ("  \n\n", "is empty"),
    ("first line\nsecond line\n", "several lines"),
])
def test_bad_key_file_content_names_the_file_and_what_to_put_in_it(tmp_path, content, expected):
    f = tmp_path / "key.txt"
    f.write_text(content)
    with pytest.raises(LinkError, match=expected) as e:
        L.read_signing_key(f)
    assert str(f) in str(e.value) and "64 hex digits" in str(e.value) and "passphrase" in str(e.value)


def test_missing_unreadable_or_binary_key_files_name_the_file(tmp_path):
    for path in (tmp_path / "missing.key", tmp_path):  # no such file; a folder
        with pytest.raises(LinkError, match="cannot read signing key file") as e:
            L.read_signing_key(path)
        assert str(path) in str(e.value) and "64 hex digits" in str(e.value)
    binary = tmp_path / "binary.key"
    binary.write_bytes(KEY)  # the raw 32 bytes: not one of the accepted forms
    with pytest.raises(LinkError, match="not text") as e:
        L.read_signing_key(binary)
    assert str(binary) in str(e.value)


@settings(max_examples=100, deadline=None)
@given(key=st.binary(min_size=32, max_size=32), upper=st.booleans(), pad=st.sampled_from(["", " ", "\n", "\r\n"]))
def test_hex_keys_read_back_exactly_property(key, upper, pad):
    text = key.hex().upper() if upper else key.hex()
    assert L.parse_signing_key(pad + text + pad) == key


@settings(max_examples=150, deadline=None)
@given(st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"),
               min_size=1, max_size=80))
def test_passphrases_are_sha256_of_the_stripped_line_property(line):
    phrase = line.strip()
    if not phrase or (len(phrase) == 64 and all(c in "0123456789abcdefABCDEF" for c in phrase)):
        return  # empty (an error) or a hex key (read as hex): covered above
    assert L.parse_signing_key(line + "\n") == hashlib.sha256(phrase.encode("utf-8")).digest()


def test_open_link_refuses_bad_keys_and_link_ids():
    with pytest.raises(LinkError, match="32 bytes, got 16"):
        L.open_link("udpin:127.0.0.1:0", signing_key=KEY[:16])
    with pytest.raises(LinkError, match="0..255"):
        L.open_link("udpin:127.0.0.1:0", signing_key=KEY, signing_link_id=256)


# ---------------------------------------------------------------- (5) settings, CLI, simulator


def test_signing_settings_are_validated():
    from companion.settings import CompanionSettings

    s = CompanionSettings.from_dict({"signing_key_file": "keys/link.key", "signing_link_id": 3}, source="c.toml")
    assert (s.signing_key_file, s.signing_link_id) == ("keys/link.key", 3)
    assert (CompanionSettings().signing_key_file, CompanionSettings().signing_link_id) == ("", 0)
    with pytest.raises(ConfigError, match="companion.signing_key_file: must be a string"):
        CompanionSettings.from_dict({"signing_key_file": 42}, source="c.toml")
    with pytest.raises(ConfigError, match=r"companion.signing_link_id: must be a whole number 0\.\.255 \(a MAVLink id\), got 256"):
        CompanionSettings.from_dict({"signing_link_id": 256}, source="c.toml")
    with pytest.raises(ConfigError, match="companion.profile: must be one of"):  # the choice fields still checked
        CompanionSettings.from_dict({"profile": "rover"}, source="c.toml")


@pytest.fixture(scope="module")
def cli_files(tmp_path_factory):
    """A config, its graph and a key file (hex) in one folder."""
    from cpgplan.cli import main as cpgplan_main
    from scenarios import CLI_CONFIG

    d = tmp_path_factory.mktemp("signing_cli")
    cfg = d / "plain.toml"
    cfg.write_text(CLI_CONFIG.format(lat=-35.363261, lon=149.165230))
    graph = d / "plain.npz"
    assert cpgplan_main(["build", str(cfg), "-o", str(graph), "--no-progress"]) == 0
    (d / "link.key").write_text(KEY.hex() + "\n")
    return d, cfg, graph


def _run_cli(cfg, graph, port, *extra) -> int:
    from companion.cli import main

    return main(["run", "--config", str(cfg), "--graph", str(graph), "--connect", f"udpout:127.0.0.1:{port}",
                 "--duration", "0.3", "--no-record", "--target", "-2000,-1500,270", *extra])


def _companion_frames(lst, timeout_s: float = 2.0) -> list:
    """What `companion run` sent to the listener (it has exited: everything is in the socket)."""
    out, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = lst.recv_match(blocking=True, timeout=0.1)
        if m is None:
            if out:
                break
            continue
        if m.get_type() != "BAD_DATA":
            out.append(m)
    return out


def test_cli_signing_key_flag_reaches_the_link(cli_files, capsys):
    d, cfg, graph = cli_files
    lst, port = listener(KEY)
    try:
        assert _run_cli(cfg, graph, port, "--signing-key", str(d / "link.key")) == 0
        got = _companion_frames(lst)
    finally:
        lst.close()
    assert "signed (link id 0), unsigned refused" in capsys.readouterr().out
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191 for m in got)
    assert got and all(m._signed and signed_with(bytes(m.get_msgbuf()), KEY) for m in got)


def test_config_signing_key_file_relative_to_the_config_reaches_the_link(cli_files):
    d, cfg, graph = cli_files
    signed_cfg = d / "signed.toml"  # same airspace (the graph fits), key file named relative to it
    signed_cfg.write_text(cfg.read_text() + '\n[companion]\nsigning_key_file = "link.key"\nsigning_link_id = 9\n')
    lst, port = listener(KEY)
    try:
        assert _run_cli(signed_cfg, graph, port) == 0
        got = _companion_frames(lst)
    finally:
        lst.close()
    assert got and all(m._signed and signature_fields(bytes(m.get_msgbuf()))[0] == 9 for m in got)


def test_cli_without_signing_sends_unsigned(cli_files):
    _, cfg, graph = cli_files
    lst, port = listener(None)
    try:
        assert _run_cli(cfg, graph, port) == 0
        got = _companion_frames(lst)
    finally:
        lst.close()
    assert got and not any(bytes(m.get_msgbuf())[2] & 0x01 for m in got)


def test_cli_missing_key_file_is_one_line_and_exit_2(cli_files, capsys):
    d, cfg, graph = cli_files
    missing = d / "no_such.key"
    assert _run_cli(cfg, graph, 9, "--signing-key", str(missing)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("companion: error:") and str(missing) in err and "64 hex digits" in err
    assert "\n" not in err


def test_sim_signs_with_its_signing_key_flag(cli_files, capsys):
    from companion.sim.cli import sim_main

    d, _, _ = cli_files
    lst, port = listener(KEY)
    try:
        assert sim_main(["--connect", f"udpout:127.0.0.1:{port}", "--duration", "1.5", "--time-scale", "10",
                         "--signing-key", str(d / "link.key")]) == 0
        got = _companion_frames(lst)
    finally:
        lst.close()
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in got)
    assert all(m._signed for m in got)
    assert sim_main(["--connect", f"udpout:127.0.0.1:{port}", "--signing-key", str(d / "absent.key")]) == 2
    assert str(d / "absent.key") in capsys.readouterr().err


def test_signed_sim_and_companion_talk_and_a_wrong_key_hears_nothing():
    from companion.sim.simulator import SimConfig, Simulator

    for comp_key, heard in ((KEY, True), (OTHER_KEY, False)):
        with L.open_link("udpin:127.0.0.1:0", signing_key=comp_key) as comp, \
                Simulator.open(f"udpout:127.0.0.1:{comp.local_address[1]}", SimConfig(), signing_key=KEY) as sim:
            sim.step(1.2)  # boot announcements and a heartbeat
            envs = comp.drain()
            assert bool(envs) is heard and (comp.autopilot is not None) is heard
            assert (comp.stats.bad_signature > 0) is not heard


# ---------------------------------------------------------------- exposure and senders


def test_the_default_connection_listens_on_loopback_only():
    assert inspect.signature(L.open_link).parameters["conn"].default == L.DEFAULT_CONNECTION
    host_part, _, port = L.DEFAULT_CONNECTION.rpartition(":")
    assert host_part == "udpin:127.0.0.1" and port == "14550"
    with L.open_link(f"{host_part}:0") as link:  # the default's form on a free port
        assert link.local_address[0] == "127.0.0.1"

    from companion.cli import build_parser
    from companion.sim.cli import build_parser as sim_parser

    assert build_parser().parse_args(["run", "--config", "c", "--graph", "g"]).connect == L.DEFAULT_CONNECTION
    assert sim_parser().parse_args([]).connect == "udpout:127.0.0.1:14550"  # the sim sends to loopback


def test_all_interfaces_only_when_given():
    ep = L.parse_connection("udpin:0.0.0.0:14550")
    assert (ep.kind, ep.host, ep.port, str(ep)) == ("udpin", "0.0.0.0", 14550, "udpin:0.0.0.0:14550")
    assert L.parse_connection(L.DEFAULT_CONNECTION).host == "127.0.0.1"


def test_other_systems_and_components_reach_neither_the_link_state_nor_the_companion(graph):
    from companion.core.loop import Companion
    from cpgplan.poses import Pose2D
    from cpgplan.query.planner import Planner

    comp = Companion(Planner(graph), Pose2D.from_compass(900.0, 700.0, 45.0))
    lat, lon, _ = graph.airspace.origin.to_geodetic(100.0, 100.0, 0.0)
    lat_e7, lon_e7 = int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7))

    def send_telemetry(conn):
        conn.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED, 4,
                                M.MAV_STATE_ACTIVE)
        conn.mav.global_position_int_send(1000, lat_e7, lon_e7, 30_000, 30_000, 500, 500, 0, 4500)

    with L.open_link("udpin:127.0.0.1:0") as link:  # target system 1, component 1
        port = link.local_address[1]
        for system, component in ((2, 1), (1, 50), (255, 190)):
            other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=system,
                                               source_component=component)
            try:
                send_telemetry(other)
            finally:
                other.close()
        envs = [link.recv(1.0) for _ in range(6)]
        assert all(envs) and not any(e.from_target for e in envs)
        for env in envs:
            comp.on_message(env)
        assert link.autopilot is None and link.stats.from_other == 6
        assert comp.autopilot is None and comp.pose is None

        target = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        try:
            send_telemetry(target)
        finally:
            target.close()
        envs = [link.recv(1.0) for _ in range(2)]
        assert all(e.from_target for e in envs)
        for env in envs:
            comp.on_message(env)
        assert link.autopilot.armed and comp.autopilot is not None and comp.autopilot.mode == "GUIDED"
        assert comp.pose is not None and comp.pose.east_m == pytest.approx(100.0, abs=0.5)
