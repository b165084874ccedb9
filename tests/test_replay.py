"""companion.replay: recorded flights reproduce bit-exactly; other settings show where plans differ; tlogs."""

from __future__ import annotations

import dataclasses
import json

import pytest

from companion import link as L
from companion import messages as M
from companion.cli_mcap import convert_main, replay_main
from companion.errors import RecordingError
from companion.replay import ReplayLink, convert, normalized, read_recording, replay
from cpgplan.poses import Pose2D

SMALLEST_TLOG = "sitl_quadplane_mission_cmac.tlog"


def test_replay_reproduces_every_setpoint_bit_exactly(recorded_flight, graph):
    path, companion, stats = recorded_flight
    res = replay(path, graph)
    recorded, replayed = res.compared
    setpoint_id = L.message_id("SET_POSITION_TARGET_LOCAL_NED")
    n_setpoints = sum(1 for _, raw in read_recording(path).outbound if raw[7] == setpoint_id)
    assert n_setpoints > 100
    assert res.identical and recorded == replayed
    assert res.ticks == stats.ticks and len(res.replans) == companion.replans
    assert [e.text for e in res.events if e.kind != "replan"] == [e.text for e in companion.events if e.kind != "replan"]
    assert "outputs identical" in res.summary()


def test_other_settings_report_where_plans_differ(recorded_flight, graph):
    path, *_ = recorded_flight
    rec = read_recording(path)
    res = replay(path, graph, settings=dataclasses.replace(rec.settings, replan_distance_m=30.0), recording=rec)
    assert not res.identical
    assert res.first_divergence_ns is not None and res.first_divergence_ns > rec.inbound[0][0]
    assert len(res.replans) > len(res.recorded_replans)
    diffs = res.replan_diffs()
    assert diffs and any(d.delta_m for d in diffs)
    text = res.summary()
    assert "first divergence at t =" in text and "replans changed" in text


def test_replay_writes_a_replayable_mcap(recorded_flight, graph, tmp_path):
    out = tmp_path / "replayed.mcap"
    res = replay(recorded_flight[0], graph, out=out)
    assert res.recorder_status
    again = read_recording(out)
    assert again.metadata["source"] == "replay" and not again.truncated
    assert replay(out, graph, recording=again).identical


def test_replay_link_speaks_the_live_link_interface():
    hb = M.Heartbeat(2, 3, 81, 4)
    envs = [M.Envelope(hb, 1, 1, t, L.encode(hb)) for t in (10, 20, 30)]
    link = ReplayLink(envs)
    assert not link.wait_readable(1.0) and link.drain() == []
    link.advance(20, 2)
    assert link.wait_readable(0.0) and link.drain() == envs[:2] and not link.wait_readable(0.0)
    assert link.heartbeat_tick(20) and not link.heartbeat_tick(500_000_000)
    raw = link.send(M.StatusText(6, "hi"))
    assert L.decode(raw) == [M.StatusText(6, "hi")]
    assert normalized(raw) == normalized(L.encode(M.StatusText(6, "hi"), seq=77))


def test_tlog_round_trip_equals_the_decoders_reading(shared_data, tmp_path):
    tlog = shared_data / "tlog" / SMALLEST_TLOG
    out = tmp_path / "flight.mcap"
    res = convert(tlog, out)
    assert res and res.frames > 1000
    rec = read_recording(out)
    assert rec.metadata["source"] == "tlog"
    assert rec.inbound == list(L.read_tlog(tlog))
    whole = L.decode_frames(tlog.read_bytes())  # the decoder over the raw file, timestamps as garbage
    assert [raw for _, raw in rec.inbound] == [fr.raw for fr in whole.frames]
    assert [e.msg for e in rec.envelopes()] == whole.messages
    assert "/vehicle/fix" in rec.json and "/mavlink/heartbeat" in rec.json


def test_tlog_replay_needs_a_target_then_reports_planner_events(shared_data, tmp_path, graph):
    out = tmp_path / "flight.mcap"
    assert convert(shared_data / "tlog" / SMALLEST_TLOG, out)
    with pytest.raises(RecordingError, match="--target"):
        replay(out, graph)
    rec = read_recording(out)
    rec.inbound = rec.inbound[:4000]  # the first part of the flight is enough here (keeps the test fast)
    res = replay(out, graph, target=Pose2D.from_compass(900, 700, 0), recording=rec)
    assert res.ticks > 50 and res.events  # mode events; positions far from this graph are dropped or block plans
    assert "nothing was sent in the recording" in res.summary()


def test_cli_convert_and_replay(shared_data, tmp_path, recorded_flight, graph, capsys):
    gpath = graph.save(tmp_path / "small.cpg.npz")
    assert replay_main([str(recorded_flight[0]), "--graph", str(gpath), "--expect-identical"]) == 0
    assert "outputs identical" in capsys.readouterr().out
    assert replay_main([str(recorded_flight[0]), "--graph", str(gpath), "--set", "replan_distance_m=30",
                        "--expect-identical", "--json"]) == 1
    summary = json.loads(capsys.readouterr().out)
    assert summary["identical"] is False and summary["first_divergence_s"] > 0
    assert replay_main([str(shared_data / "mcap" / "foreign_ros2_bag.mcap"), "--graph", str(gpath)]) == 2
    assert "not a companion recording" in capsys.readouterr().err
    assert convert_main([str(tmp_path / "missing.tlog"), "-o", str(tmp_path / "x.mcap")]) == 2
    assert "cannot read" in capsys.readouterr().err
