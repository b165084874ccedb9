"""companion.recorder: what goes into the MCAP, crash safety, and a recorder that never stops a flight."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from companion import topics as T
from companion.errors import RecordingError
from companion.recorder import McapRecorder
from companion.replay import read_recording

ROOT = Path(__file__).resolve().parents[1]


def _schemas_in_file(path) -> dict:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return {ch.topic: (ch.message_encoding, summary.schemas.get(ch.schema_id)) for ch in summary.channels.values()}


def test_recording_has_every_topic_with_its_schema(recorded_flight):
    path, companion, stats = recorded_flight
    chans = _schemas_in_file(path)
    assert set(chans) == {t.name for t in T.ALL_TOPICS}
    for topic in T.ALL_TOPICS:
        enc, schema = chans[topic.name]
        assert enc == topic.message_encoding
        if topic.schema is None:
            assert schema is None
        else:
            assert (schema.name, schema.encoding) == (topic.schema_name, "jsonschema")
            assert json.loads(schema.data) == topic.schema
    assert chans["/vehicle/fix"][1].name == "foxglove.LocationFix"
    assert chans["/planner/path_geojson"][1].name == "foxglove.GeoJSON"
    assert chans["/airspace/scene"][1].name == "foxglove.SceneUpdate"
    rec = read_recording(path)
    assert len(rec.inbound) == stats.received and len(rec.outbound) >= stats.sent
    assert len(rec.ticks) == stats.ticks
    assert rec.metadata["source"] == "lockstep" and rec.airspace is not None
    assert rec.topics["/planner/replan"] == companion.replans >= 2


def test_json_channels_validate_against_their_schemas(recorded_flight):
    rec = read_recording(recorded_flight[0])
    assert rec.json, "no JSON channels recorded"
    for topic, msgs in rec.json.items():
        validator = jsonschema.Draft202012Validator(T.BY_NAME[topic].schema)
        for _, obj in msgs:
            validator.validate(obj)
    for _, obj in rec.json["/planner/path_geojson"] + rec.json["/airspace/geojson"]:
        assert json.loads(obj["geojson"])["type"] == "FeatureCollection"
    replan = rec.json["/planner/replan"][0][1]
    assert replan["status"] == "ok" and len(replan["path"]) > 2 and replan["latency_ms"] > 0


def _rechunked(tmp_path, source, n_msgs=600) -> tuple[Path, list[tuple[int, int]]]:
    """A copy of the flight's inbound frames with a chunk closed every few messages (fake clock)."""
    now = [0]

    def clock():
        now[0] += 150_000_000  # 0.15 s per call: a chunk every ~7 messages
        return now[0]

    rec = read_recording(source)
    out = tmp_path / "chunked.mcap"
    r = McapRecorder(out, source="lockstep", clock=clock, compression="lz4")
    from companion import link as L
    for t_ns, raw in rec.inbound[:n_msgs]:
        fr = L.decode_frames(raw).frames[0]
        r.record_frame(t_ns, raw, fr.msg, fr.src_system, fr.src_component)
    assert r.close()
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader

    bounds, count = [], 0
    with open(out, "rb") as f:
        reader = StreamReader(f, emit_chunks=True)
        for record in reader.records:
            if isinstance(record, Chunk):
                # every message of a chunk is readable once the chunk record is complete
                from mcap.stream_reader import breakup_chunk
                count += sum(isinstance(x, Message) for x in breakup_chunk(record))
                bounds.append((reader._stream.count, count))
    return out, bounds


@pytest.fixture(scope="module")
def chunked(tmp_path_factory, recorded_flight):
    return _rechunked(tmp_path_factory.mktemp("chunks"), recorded_flight[0])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frac=st.floats(0.0, 1.0))
def test_truncated_file_yields_its_complete_chunks(chunked, tmp_path, frac):
    path, bounds = chunked
    data = path.read_bytes()
    cut = int(frac * len(data))
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(data[:cut])
    expected = max([n for end, n in bounds if end <= cut], default=0)
    try:
        rec = read_recording(bad)
    except RecordingError as e:  # cut before the header or the companion metadata record
        assert expected == 0, e
        return
    assert sum(rec.topics.values()) == expected
    assert rec.truncated == (cut < len(data))


_CHILD = r"""
import sys, time
from companion.recorder import McapRecorder
from companion import messages as M, link as L
r = McapRecorder(sys.argv[1], source="live", flush_period_s=0.2)
raw = L.encode(M.Heartbeat(2, 3, 81, 4))
i = 0
print("ready", flush=True)
while True:
    i += 1
    r.on_received(M.Envelope(M.Heartbeat(2, 3, 81, 4), 1, 1, time.time_ns(), raw))
    time.sleep(0.001)
"""


def test_sigkill_loses_at_most_the_last_second(tmp_path):
    path = tmp_path / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(path)], stdout=subprocess.PIPE, env=env)
    try:
        assert child.stdout.readline().strip() == b"ready"
        time.sleep(1.5)
        killed_ns = time.time_ns()
        child.send_signal(signal.SIGKILL)
        child.wait(5)
    finally:
        if child.poll() is None:
            child.kill()
    rec = read_recording(path)
    assert rec.truncated  # no footer: the writer never finished
    assert len(rec.inbound) > 100
    assert killed_ns - rec.inbound[-1][0] < 1_000_000_000, "more than the last second was lost"
    # the mcap library itself reads the same messages (its reader stops at the truncation)
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader
    got = []
    with open(path, "rb") as f:
        try:
            for _, ch, m in NonSeekingReader(f).iter_messages(topics=["/mavlink/in"], log_time_order=False):
                got.append(m.log_time)
        except (McapError, ValueError):  # struct.error is a ValueError
            pass
    assert got[:len(rec.inbound)] == [t for t, _ in rec.inbound]


def test_unwritable_path_warns_and_the_flight_goes_on(tmp_path, caplog, graph, airspace):
    from scenarios import fly_lockstep

    rec = McapRecorder(tmp_path / "no" / "such" / "dir" / "x.mcap", airspace=airspace)
    assert not rec.status and "cannot record" in rec.status.error
    assert any("recording stopped" in r.message for r in caplog.records)
    companion, stats = fly_lockstep(graph, airspace, observer=rec, duration_s=3.0)
    assert stats.ticks > 20 and companion.replans >= 1
    assert not rec.close()


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_full_disk_warns_once_and_never_raises(caplog):
    from companion import link as L
    from companion import messages as M

    rec = McapRecorder("/dev/full", flush_period_s=0.0)
    raw = L.encode(M.Heartbeat(2, 3, 81, 4))
    for i in range(50):
        rec.on_received(M.Envelope(M.Heartbeat(2, 3, 81, 4), 1, 1, i, raw))
        rec.on_tick(i)
    st = rec.close()
    assert not st and "No space left" in st.error
    assert sum("recording stopped" in r.message for r in caplog.records) == 1


def test_foreign_mcap_is_refused_with_a_clear_message(shared_data):
    with pytest.raises(RecordingError, match="not a companion recording") as e:
        read_recording(shared_data / "mcap" / "foreign_ros2_bag.mcap")
    assert "ros2" in str(e.value)


def test_corrupt_mcap_is_refused_with_a_clear_message(shared_data):
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_recording(shared_data / "mcap" / "corrupt_bad_magic.mcap")


def test_readme_topic_table_is_the_one_topics_py_defines(recorded_flight):
    """The README's table cannot drift from companion/topics.py, and a recording writes no topic
    that the table does not list."""
    from pathlib import Path

    from mcap.reader import make_reader

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert T.markdown_table() in readme
    path, _, _ = recorded_flight
    with open(path, "rb") as f:
        written = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert written and written <= {t.name for t in T.ALL_TOPICS}
