"""The companion beside real ArduPilot SITL (copter and plane), started as a user would start it.

Skipped unless ``ARDUPILOT_SITL_BIN`` names SITL's ``build/sitl/bin`` folder (see
``autopilots.py``). Each test starts SITL with the companion's port on serial1
(a secondary port, which streams nothing until asked), arms and takes off over
its own control link, runs ``companion run`` in a subprocess, and checks the
track SITL itself reports against the zones parsed from the config by
``oracle.py``. The figures (arrival, clearance, replan latency, time flown) are
printed and written to ``out/sitl/NAME.json``. ``SITL_SPEEDUP`` (default 4) sets
SITL's --speedup; the companion keeps pace on ``--clock autopilot``.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

import autopilots as A
from flights import OUT, ROOT, figures, graph_for, run_companion, wait_exit
from oracle import read_zones

SPEEDUP = float(os.environ.get("SITL_SPEEDUP", "4"))
MAV = A.MAV


def test_arducopter_flies_urban_in_sitl_wind(tmp_path):
    A.ardupilot_bin()
    config = ROOT / "configs" / "urban.toml"
    zones = read_zones(config)
    graph = graph_for(config, "urban")
    start, goal = (0.0, 0.0, 45.0), (600.0, 400.0, 45.0)
    lat, lon, alt = zones.geodetic(start[0], start[1])
    port = A.free_udp_port()
    with A.ardupilot("copter", (lat, lon, alt, start[2]), speedup=SPEEDUP, companion_port=port,
                     workdir=tmp_path) as (link, _):
        for name, value in (("SIM_WIND_SPD", 6.0), ("SIM_WIND_DIR", 250.0), ("SIM_WIND_TURB", 2.0)):
            link.set_param(name, value)
        link.wait_prearm(240)
        assert link.command(MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4) == MAV.MAV_RESULT_ACCEPTED
        link.arm()
        assert link.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30.0) == MAV.MAV_RESULT_ACCEPTED
        link.wait("GLOBAL_POSITION_INT", 120, lambda m: m.relative_alt > 28_000)
        n0 = len(link.rec.track)
        comp = run_companion(["--config", str(config), "--graph", str(graph), "--connect", f"udpin:127.0.0.1:{port}",
                              "--target", ",".join(map(str, goal)), "--clock", "autopilot", "--exit-on-arrival",
                              "--duration", "300", "--record", str(tmp_path / "flight.mcap")], tmp_path, "companion.log")
        try:
            wait_exit(comp, 300 / SPEEDUP + 60)
        finally:
            comp.stop()
        A.sleep_sim(link, 10.0)  # GUIDED keeps the companion's last (hold) setpoint: it settles there
        track = link.rec.track[n0:]
    log = comp.output()
    f = figures("arducopter_urban", zones, track, np.array(goal[:2]), log, speedup=SPEEDUP, wind="6 m/s from 250°, turbulence 2")
    assert "state arrived" in log, log[-2000:]
    assert f["final_to_target_m"] <= 5.0 + 1.0
    assert f["samples_in_zone_or_outside_domain"] == 0
    assert f["replans"] >= 10


def test_arduplane_flies_paper_2d_on_the_curvature_limited_graph(tmp_path):
    A.ardupilot_bin()
    config = ROOT / "configs" / "paper_2d.toml"
    zones = read_zones(config)
    graph = graph_for(config, "paper_2d_r300", "--order", "6", "--min-radius", "300")
    start, goal = (-2000.0, -1000.0, 80.0), (3000.0, 3000.0, 80.0)
    tolerance = 150.0
    lat, lon, alt = zones.geodetic(start[0], start[1])
    port = A.free_udp_port()
    with A.ardupilot("plane", (lat, lon, alt, start[2]), speedup=SPEEDUP, companion_port=port,
                     workdir=tmp_path) as (link, _):
        for name, value in (("TKOFF_ALT", 80.0), ("SIM_WIND_SPD", 5.0), ("SIM_WIND_DIR", 200.0),
                            ("SIM_WIND_TURB", 1.0)):
            link.set_param(name, value)
        link.wait_prearm(240)
        assert link.command(MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 13) == MAV.MAV_RESULT_ACCEPTED
        link.arm()
        link.wait("GLOBAL_POSITION_INT", 240, lambda m: m.relative_alt > 70_000)
        assert link.command(MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15) == MAV.MAV_RESULT_ACCEPTED
        n0 = len(link.rec.track)
        comp = run_companion(["--config", str(config), "--graph", str(graph), "--connect", f"udpin:127.0.0.1:{port}",
                              "--target", ",".join(map(str, goal)), "--clock", "autopilot", "--exit-on-arrival",
                              "--duration", "900", "--no-record", "--set", "cruise_speed_mps=22",
                              "--set", f"target_tolerance_m={tolerance}", "--set", "lat_accel_max_mps2=4"],
                             tmp_path, "companion.log")
        try:
            wait_exit(comp, 900 / SPEEDUP + 60)
        finally:
            comp.stop()
        track = link.rec.track[n0:]
    log = comp.output()
    f = figures("arduplane_paper_2d", zones, track, np.array(goal[:2]), log, speedup=SPEEDUP, wind="5 m/s from 200°, turbulence 1")
    assert "state arrived" in log, log[-2000:]
    assert f["closest_to_target_m"] <= tolerance
    assert f["samples_in_zone_or_outside_domain"] == 0
    # it followed the path rather than circling: the distance flown is close to the plan's
    assert f["distance_flown_m"] < 1.5 * math.hypot(goal[0] - start[0], goal[1] - start[1]) + 2000.0


def _sim_lag(step_mps: float, seconds: float) -> float:
    """The internal simulator's largest lag behind a position target that starts moving at ``step_mps``."""
    from companion import link as L
    from companion.sim import SimConfig, Simulator

    comp = L.open_link("udpin:127.0.0.1:0")
    sim = Simulator.open(f"udpout:127.0.0.1:{comp.local_address[1]}", SimConfig(start_alt_m=30.0, streams="always"))
    try:
        sim.step(0.0)
        comp.drain()
        lag, t = 0.0, 0.0
        while t < seconds:
            comp.send(_posvel(t * step_mps, step_mps))
            sim.step(0.1)
            comp.drain()
            t += 0.1
            lag = max(lag, t * step_mps - sim.state.north_m)
    finally:
        sim.close()
        comp.close()
    return lag


def _posvel(north_m: float, vn: float, alt_m: float = 30.0):
    from companion import messages as M

    mask = M.TYPEMASK_ACC_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    return M.SetPositionTargetLocalNed(0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, north_m, 0.0, -alt_m, vn, 0.0, 0.0)


def test_arducopter_position_controller_lag_is_what_the_simulator_models(tmp_path):
    """A position target that starts moving north at 10 m/s (pos + vel): the largest lag behind it,
    in SITL and in companion.sim given the same input. SITL is the reference."""
    A.ardupilot_bin()
    zones = read_zones(ROOT / "configs" / "urban.toml")
    lat, lon, alt = zones.geodetic(0.0, 0.0)
    with A.ardupilot("copter", (lat, lon, alt, 0.0), speedup=SPEEDUP, companion_port=A.free_udp_port(),
                     workdir=tmp_path) as (link, _):
        link.interval("LOCAL_POSITION_NED", 20)
        link.wait_prearm(240)
        link.command(MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        link.arm()
        link.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30.0)
        link.wait("GLOBAL_POSITION_INT", 120, lambda m: m.relative_alt > 29_000)
        A.sleep_sim(link, 5.0)
        p0 = link.last("LOCAL_POSITION_NED")
        last_ms, lag = p0.time_boot_ms, 0.0
        mask = 0b0000_1101_1100_0000  # ignore acceleration, yaw, yaw rate
        while True:
            p = link.wait("LOCAL_POSITION_NED", 10, lambda m, after=last_ms: m.time_boot_ms > after)
            last_ms = p.time_boot_ms
            t = (p.time_boot_ms - p0.time_boot_ms) / 1000.0
            if t > 12.0:
                break
            link.m.mav.set_position_target_local_ned_send(p.time_boot_ms, *link.target, MAV.MAV_FRAME_LOCAL_NED, mask,
                                                          p0.x + 10.0 * t, p0.y, p0.z, 10.0, 0, 0, 0, 0, 0, 0, 0)
            lag = max(lag, p0.x + 10.0 * t - p.x)
    sim_lag = _sim_lag(10.0, 12.0)
    print(f"largest lag behind a 10 m/s step: SITL {lag:.1f} m, companion.sim {sim_lag:.1f} m")
    (OUT / "arducopter_lag.json").write_text(json.dumps({"sitl_lag_m": round(lag, 2), "sim_lag_m": round(sim_lag, 2)}))
    assert sim_lag == pytest.approx(lag, rel=0.25)
