"""The live view: a real WebSocket client speaking the Foxglove WebSocket protocol (its own
implementation here, with the `websockets` package) watches a lock-step flight.

Protocol (subprotocol foxglove.sdk.v1, which foxglove-sdk 0.30 speaks; foxglove.websocket.v1 before
it, the same messages): the server sends JSON text frames (serverInfo, advertise);
the client subscribes ({"op": "subscribe", "subscriptions": [{"id", "channelId"}]}); message
data arrive as binary frames: opcode 0x01, subscription id (uint32 LE), log time (uint64 LE, ns),
payload.
"""

from __future__ import annotations

import contextlib
import json
import struct
import threading
import time

import jsonschema
import pytest

pytest.importorskip("foxglove", reason="the live view needs foxglove-sdk (pip install -e '.[live]')")
websockets_sync = pytest.importorskip("websockets.sync.client")

from companion.live import LiveView, parse_address, replay_live  # noqa: E402
from companion.runner import Observers  # noqa: E402
from companion.recorder import open_recorder  # noqa: E402
from companion.replay import read_recording  # noqa: E402
from companion.settings import CompanionSettings  # noqa: E402
from cpgplan.poses import Pose2D  # noqa: E402

from scenarios import fly_lockstep  # noqa: E402

WATCH = ("/vehicle/fix", "/planner/path_geojson", "/planner/replan", "/airspace/geojson")


class Client:
    """A Foxglove WebSocket client in a thread: advertise, subscribe, collect message data."""

    def __init__(self, url: str, topics=WATCH):
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(websockets_sync.connect(
            url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=10))
        assert self.ws.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        self.channels: dict[int, dict] = {}
        self.subs: dict[int, dict] = {}
        self.got: list[tuple[str, int, bytes]] = []
        self.info = None
        deadline = time.monotonic() + 10
        while len({c["topic"] for c in self.channels.values()} & set(topics)) < len(topics):
            msg = self.ws.recv(timeout=max(0.1, deadline - time.monotonic()))
            if isinstance(msg, str):
                m = json.loads(msg)
                if m["op"] == "serverInfo":
                    self.info = m
                elif m["op"] == "advertise":
                    self.channels.update({c["id"]: c for c in m["channels"]})
        subs = [{"id": k + 1, "channelId": cid} for k, (cid, c) in enumerate(self.channels.items())
                if c["topic"] in topics]
        self.subs = {s["id"]: self.channels[s["channelId"]] for s in subs}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        while not self._stop.is_set():
            try:
                msg = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # closed
                return
            if isinstance(msg, bytes) and msg[0] == 0x01:
                sub, t_ns = struct.unpack_from("<IQ", msg, 1)
                self.got.append((self.subs[sub]["topic"], t_ns, msg[13:]))

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self._stack.close()


def test_addresses_default_to_loopback():
    assert parse_address(None) == ("127.0.0.1", 8765)
    assert parse_address("9000") == ("127.0.0.1", 9000)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    with pytest.raises(Exception, match="expected \\[HOST:\\]PORT"):
        parse_address("here")


def test_a_client_receives_the_recorders_channels_during_a_flight(tmp_path, graph, airspace):
    settings = CompanionSettings(cruise_speed_mps=15.0)
    target = Pose2D.from_compass(900.0, 700.0, 45.0)
    view = LiveView(("127.0.0.1", 0), airspace=airspace, settings=settings)
    assert view.url.startswith("ws://127.0.0.1:")
    client = Client(view.url)
    try:
        view.record_airspace(0)
        rec = open_recorder(tmp_path / "f.mcap", airspace=airspace, target=target, settings=settings,
                            source="lockstep")
        companion, _ = fly_lockstep(graph, airspace, observer=Observers(rec, view), settings=settings, target=target)
        assert rec.close()
        view.drain()
        time.sleep(0.5)
    finally:
        client.close()
        view.close()
    assert view.dropped == 0 and view.errors == 0
    by_topic: dict[str, list] = {}
    for topic, t_ns, data in client.got:
        by_topic.setdefault(topic, []).append((t_ns, data))
    assert set(by_topic) == set(WATCH)
    # every message decodes with the schema the server advertised for its channel
    schemas = {c["topic"]: json.loads(c["schema"]) for c in client.channels.values()}
    for topic, msgs in by_topic.items():
        assert {c["schemaName"] for c in client.channels.values() if c["topic"] == topic} <= {
            "foxglove.LocationFix", "foxglove.GeoJSON", "companion.Replan"}
        for _, data in msgs[:50]:
            jsonschema.validate(json.loads(data), schemas[topic])
    # and they are what the recorder wrote, at the same times
    from mcap.reader import make_reader

    with open(tmp_path / "f.mcap", "rb") as f:
        recorded = {}
        for _, ch, m in make_reader(f).iter_messages(topics=list(WATCH)):
            recorded.setdefault(ch.topic, []).append((m.log_time, bytes(m.data)))
    for topic in WATCH:
        assert by_topic[topic] == recorded[topic], topic
    assert len(by_topic["/planner/replan"]) == companion.replans


def test_a_client_changes_nothing_the_companion_sends(tmp_path, recorded_flight, graph, airspace):
    """Replay of a recorded flight with a live view and a client attached is identical."""
    from companion.replay import replay

    path, _, _ = recorded_flight
    view = LiveView(("127.0.0.1", 0), airspace=airspace)
    client = Client(view.url)
    try:
        res = replay(path, graph, observer=view)
        view.drain()
    finally:
        client.close()
        view.close()
    assert res.identical
    assert any(t == "/vehicle/fix" for t, _, _ in client.got)


def test_a_recording_plays_into_the_live_view(recorded_flight):
    path, companion, _ = recorded_flight
    view = LiveView(("127.0.0.1", 0))
    client = Client(view.url)
    now = [0.0]
    try:
        n = replay_live(path, view, speed=1000.0, sleep=lambda s: now.__setitem__(0, now[0] + s), clock=lambda: now[0])
        time.sleep(0.5)
    finally:
        client.close()
        view.close()
    rec = read_recording(path)
    assert n == sum(c for t, c in rec.topics.items() if t in view._channels)
    fixes = [t for topic, t, _ in client.got if topic == "/vehicle/fix"]
    assert len(fixes) == rec.topics["/vehicle/fix"]
    first_any = min(t for _, t, _ in client.got)
    assert now[0] == pytest.approx((max(t for _, t, _ in client.got) - first_any) * 1e-9 / 1000.0, rel=0.01)


def test_companion_demo_live_serves_the_flight(tmp_path):
    """`companion demo --live` as a user runs it: a client sees the vehicle and the plan."""
    import os
    import socket
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    demo = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "demo", "--config", str(root / "tools" / "fuzz.toml"), "--out",
         str(tmp_path), "--time-scale", "10", "--no-record", "--live", f"127.0.0.1:{port}"],
        cwd=root, env={**os.environ, "PYTHONPATH": str(root)}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    client = None
    try:
        deadline = time.monotonic() + 60
        while client is None and time.monotonic() < deadline:
            try:
                client = Client(f"ws://127.0.0.1:{port}", topics=("/vehicle/fix", "/planner/path_geojson"))
            except Exception:  # not up yet: refused, or the handshake failed
                assert demo.poll() is None, demo.communicate()[1][-2000:]
                time.sleep(0.3)
        assert client is not None, "the live view did not come up"
        out, err = demo.communicate(timeout=120)
    finally:
        if demo.poll() is None:
            demo.kill()
        if client is not None:
            client.close()
    assert demo.returncode == 0, err[-2000:]
    assert "live view: ws://127.0.0.1:" in out and "outcome: arrived" in out, out
    fixes = [json.loads(d) for t, _, d in client.got if t == "/vehicle/fix"]
    plans = [json.loads(d) for t, _, d in client.got if t == "/planner/path_geojson"]
    assert len(fixes) > 50 and plans
    schema = json.loads(next(c["schema"] for c in client.channels.values() if c["topic"] == "/vehicle/fix"))
    jsonschema.validate(fixes[-1], schema)
    assert abs(fixes[-1]["latitude"] - 47.3977) < 0.02  # the fuzz site's origin
    assert json.loads(plans[0]["geojson"])["features"][0]["geometry"]["type"] == "LineString"


def test_a_stuck_publisher_drops_and_counts_instead_of_blocking_the_loop(monkeypatch):
    """The loop only appends to a bounded queue: with the server stuck, the oldest messages go."""
    view = LiveView(("127.0.0.1", 0), queue_size=10)
    gate = threading.Event()
    monkeypatch.setattr(view._channels["/vehicle/fix"].__class__, "log", lambda self, *a, **k: gate.wait(5))
    try:
        from companion import topics as T

        for k in range(100):
            view._put(T.FIX_T, k, b"{}")  # returns at once although nothing can be published
        assert view.dropped >= 89 and len(view._queue) <= 10
    finally:
        gate.set()
        monkeypatch.undo()
        view.close()


def test_the_panels_figure_is_drawn_from_a_recording_and_foreign_files_are_refused(recorded_flight, tmp_path,
                                                                                      shared_data, capsys):
    from tools.plot_recording import main

    path, _, _ = recorded_flight
    assert main([str(path), "-o", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main([str(shared_data / "mcap" / "foreign_ros2_bag.mcap"), "-o", str(tmp_path / "q.png")]) == 2
    assert "has no /vehicle/fix messages: not a companion flight" in capsys.readouterr().err
    assert not (tmp_path / "q.png").exists()
