"""The companion and the simulator as separate processes over real UDP on 127.0.0.1."""

import subprocess
import sys
import threading
import time

import numpy as np

from companion.core.base import State
from companion.core.loop import Companion
from companion.link.connection import open_link
from companion.runner import run_live
from companion.settings import CompanionSettings
from cpgplan.query.planner import Planner

from harness import ROOT


def test_companion_flies_a_simulator_process_faster_than_real_time(urban):
    cfg, graph = urban
    q = cfg.queries[0]
    link = open_link("udpin:127.0.0.1:0")
    port = link.local_address[1]
    o = graph.airspace.origin
    sim = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "sim", "--connect", f"udpout:127.0.0.1:{port}",
         "--origin", f"{o.lat_deg},{o.lon_deg},{o.alt_m}", "--start", f"{q.start.east_m},{q.start.north_m},"
         f"{q.start.heading_deg}", "--wind", "none", "--time-scale", "20", "--duration", "1200"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        # The worker's staleness rules are in loop time, which runs 20x wall time here: a 60 ms replan
        # (a busy machine) comes back 1.2 s old and would be dropped by the 1 s default, again and again.
        # Scaled by the clock's rate, as a user flying SITL at --speedup 20 would set them.
        settings = CompanionSettings().for_clock_rate(20.0)
        comp = Companion(Planner(graph), q.goal, settings)
        t0 = time.monotonic()
        # the simulator lives for 60 s of wall time (1200 s simulated at 20x), longer than the loop
        # may take: on a loaded machine the flight's ~150 simulated s can take more than 10 s of wall
        while comp.state is not State.ARRIVED and time.monotonic() - t0 < 50:
            run_live(comp, link, clock="autopilot", duration_s=2.0, until_arrived=True)
            assert sim.poll() is None, sim.stderr.read().decode()
    finally:
        sim.kill()
        sim.wait()
        link.close()
    assert comp.state is State.ARRIVED, [e.text for e in comp.events][-5:]
    assert np.hypot(comp.pose.east_m - q.goal.east_m, comp.pose.north_m - q.goal.north_m) <= 5.0
    assert comp.replans >= 10
    assert comp.autopilot.autopilot == "ardupilot" and comp.autopilot.vehicle == "copter"


def test_autopilot_clock_detects_stale_telemetry_from_a_simulator_process(urban):
    """With --clock autopilot the loop runs on time_boot_ms; a telemetry gap still means hold."""
    cfg, graph = urban
    q = cfg.queries[0]
    link = open_link("udpin:127.0.0.1:0")
    o = graph.airspace.origin
    sim = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "sim", "--connect", f"udpout:127.0.0.1:{link.local_address[1]}",
         "--origin", f"{o.lat_deg},{o.lon_deg},{o.alt_m}", "--start", "0,0,45", "--time-scale", "5",
         "--duration", "6"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    comp = Companion(Planner(graph), q.goal)
    try:
        # no fixed time window: the simulator process may start late and run slow on a loaded
        # machine; the loop runs until the hold came, for at most 60 s of wall time
        stop = threading.Event()

        def watch():
            t0 = time.monotonic()
            while not any("telemetry stale" in e.text for e in list(comp.events)) and time.monotonic() - t0 < 60:
                time.sleep(0.05)
            stop.set()

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        run_live(comp, link, clock="autopilot", stop=stop)
        watcher.join()
        exited = sim.poll() is not None
    finally:
        sim.kill()
        sim.wait()
        link.close()
    flying = [e.t_ns for e in comp.events if e.kind == "state" and e.data.get("to") == "flying"]
    stale = [e.t_ns for e in comp.events if "telemetry stale" in e.text]
    assert flying and stale, [e.text for e in comp.events][-5:]
    assert exited  # the hold came after the simulator had stopped (at 6 s of its time), not before
    assert stale[0] > flying[0]
    assert comp.state is State.HOLD
