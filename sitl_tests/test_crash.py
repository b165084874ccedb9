"""Crash safety at the defaults: `companion run` killed with SIGKILL in flight.

Two processes over real UDP on 127.0.0.1: `companion sim` (real time) and
`companion run --record` with the recorder's default settings (a flush every
1 s of wall time). SIGKILL leaves no chance to close the file: at most the last
second of the log may be lost, and the truncated MCAP must still read and replay.
"""

from __future__ import annotations

import inspect
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from companion.recorder import McapRecorder
from companion.replay import read_recording
from cpgplan.cli import main as cpgplan_main

from harness import ROOT

sys.path.insert(0, str(ROOT / "tests"))
from scenarios import CLI_CONFIG  # noqa: E402

LAT, LON = 47.3977, 8.5456


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _companion(*args) -> list[str]:
    return [sys.executable, "-m", "companion.cli", *args]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("crash")
    cfg = d / "zurich.toml"
    cfg.write_text(CLI_CONFIG.format(lat=LAT, lon=LON))
    graph = d / "zurich.npz"
    assert cpgplan_main(["build", str(cfg), "-o", str(graph), "--no-progress"]) == 0
    return d, cfg, graph


def test_sigkill_in_flight_loses_at_most_the_last_second_and_the_log_replays(files):
    d, cfg, graph = files
    flush_s = inspect.signature(McapRecorder).parameters["flush_period_s"].default
    assert flush_s == 1.0  # the default is what `companion run` uses, and what this test holds it to
    port = _free_udp_port()
    rec = d / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    companion = subprocess.Popen(
        _companion("run", "--config", str(cfg), "--graph", str(graph), "--connect", f"udpin:127.0.0.1:{port}",
                   "--target", "9000,9000,45", "--record", str(rec)),
        cwd=d, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    sim = subprocess.Popen(
        _companion("sim", "--connect", f"udpout:127.0.0.1:{port}", "--origin", f"{LAT},{LON},0",
                   "--start", "-9000,-9000,45", "--wind", "none", "--duration", "60"),
        cwd=d, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        # fly until the recording has flushed a few seconds, then kill at a random phase of the flush
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (not rec.exists() or rec.stat().st_size < 20_000):
            assert companion.poll() is None, companion.stderr.read().decode()
            time.sleep(0.2)
        time.sleep(2.6)
        killed_ns = time.monotonic_ns()  # the recorder stamps messages with the monotonic clock
        companion.send_signal(signal.SIGKILL)
        companion.wait(5)
    finally:
        for p in (companion, sim):
            if p.poll() is None:
                p.kill()
            p.wait(5)
    assert companion.returncode == -signal.SIGKILL
    got = read_recording(rec)
    assert got.truncated  # no footer: the writer never finished
    assert len(got.inbound) > 100 and len(got.outbound) > 20, "the flight had not started"
    lost_s = (killed_ns - got.inbound[-1][0]) * 1e-9
    print(f"SIGKILL lost the last {lost_s:.2f} s of log")
    assert 0 <= lost_s < flush_s + 0.2, f"the last {lost_s:.2f} s were lost"  # a flush period + a loop turn
    # the truncated log replays on the graph it was flown with
    out = subprocess.run(_companion("replay", str(rec), "--graph", str(graph), "--json"), cwd=d, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["truncated"] and summary["replans_replayed"] >= 1, summary
