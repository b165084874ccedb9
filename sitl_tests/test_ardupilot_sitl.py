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
import gcs
from flights import BLOCK_GOAL, OUT, ROOT, block_figures, figures, graph_for, run_companion, wait_exit
from oracle import read_zones

SPEEDUP = float(os.environ.get("SITL_SPEEDUP", "4"))
MAV = A.MAV


def _copter_guided_takeoff(link, alt_m: float) -> None:
    """Pre-arm checks, GUIDED, arm, take off to ``alt_m`` above home, over the test's control link."""
    link.wait_prearm(240)
    assert link.command(MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4) == MAV.MAV_RESULT_ACCEPTED
    link.arm()
    assert link.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == MAV.MAV_RESULT_ACCEPTED
    link.wait("GLOBAL_POSITION_INT", 120, lambda m: m.relative_alt > (alt_m - 2.0) * 1000)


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
        _copter_guided_takeoff(link, 30.0)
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
    from companion.sim.simulator import SimConfig, Simulator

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


# a QGroundControl .plan (fence + mission) of gcs.py's test site, written as QGroundControl saves one
def _qgc_plan(origin, home_alt: float) -> dict:
    import pymap3d

    def ll(xy):
        return [list(map(float, pymap3d.enu2geodetic(e, n, 0.0, *origin)[:2])) for e, n in xy]

    items = [{"type": "SimpleItem", "command": 16, "doJumpId": k + 1, "frame": 3, "autoContinue": True,
              "params": [0, 0, 0, None, la, lo, 30.0]} for k, (la, lo) in enumerate(ll(gcs.SITE_WAYPOINTS))]
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "firmwareType": 3, "vehicleType": 2, "cruiseSpeed": 15, "hoverSpeed": 5,
                        "plannedHomePosition": [origin[0], origin[1], home_alt], "items": items},
            "geoFence": {"version": 2, "circles": [],
                         "polygons": [{"version": 1, "inclusion": True, "polygon": ll(gcs.SITE_DOMAIN)}]
                         + [{"version": 1, "inclusion": False, "polygon": ll(z)} for z in gcs.SITE_EXCLUSIONS]},
            "rallyPoints": {"version": 2, "points": []}}


def _plan_items(plan: dict):
    """The .plan's fence and mission as mission-protocol items, read here (not by cpgplan)."""
    from gcs import Item
    fence = []
    for p in plan["geoFence"]["polygons"]:
        cmd = 5001 if p["inclusion"] else 5002
        fence += [Item(cmd, la, lo, 0.0, param1=len(p["polygon"]), frame=0) for la, lo in p["polygon"]]
    home = plan["mission"]["plannedHomePosition"]
    mission = [Item(16, home[0], home[1], 0.0, frame=0)]  # item 0: home, as ArduPilot stores it
    mission += [Item(it["command"], it["params"][4], it["params"][5], it["params"][6], frame=it["frame"])
                for it in plan["mission"]["items"]]
    return fence, mission


def test_arducopter_flies_a_qgc_fence_and_mission_from_the_autopilot(tmp_path):
    """The issue's 'done when': a QGC .plan uploaded to ArduCopter SITL, flown by the companion with
    --fence-from-autopilot --build-if-needed --mission-from-autopilot and nothing else. The fence is
    enabled on the autopilot (polygon, breach → RTL): a breach would show as a mode change."""
    import pymap3d
    import shapely
    from shapely.geometry import Polygon

    A.ardupilot_bin()
    origin = (-35.363261, 149.165230, 584.0)  # ArduPilot's SITL home (CMAC)
    plan = _qgc_plan(origin, origin[2])
    (tmp_path / "site.plan").write_text(json.dumps(plan, indent=1))
    cfg = tmp_path / "site.toml"
    cfg.write_text(gcs.SITE_CONFIG.format(lat=origin[0], lon=origin[1], alt=origin[2]))
    fence, mission = _plan_items(json.loads((tmp_path / "site.plan").read_text()))
    start = (100.0, 100.0)
    lat, lon, alt = pymap3d.enu2geodetic(*start, 0.0, *origin)
    port = A.free_udp_port()
    with A.ardupilot("copter", (lat, lon, alt, 45.0), speedup=SPEEDUP, companion_port=port,
                     workdir=tmp_path) as (link, _):
        assert link.upload(fence, 1) == 0
        assert link.upload(mission, 0) == 0
        for name, value in (("FENCE_TYPE", 4), ("FENCE_ACTION", 1), ("FENCE_ENABLE", 1),
                            ("SIM_WIND_SPD", 4.0), ("SIM_WIND_DIR", 250.0), ("SIM_WIND_TURB", 1.0)):
            link.set_param(name, value)
        _copter_guided_takeoff(link, 30.0)
        n0, m0 = len(link.rec.track), len(link.rec.modes)
        comp = run_companion(["--config", str(cfg), "--connect", f"udpin:127.0.0.1:{port}", "--fence-from-autopilot",
                              "--build-if-needed", "--graph-cache", str(tmp_path / "graphs"),
                              "--mission-from-autopilot", "--clock", "autopilot", "--exit-on-arrival",
                              "--duration", "400", "--record", str(tmp_path / "flight.mcap")], tmp_path, "companion.log")
        try:
            wait_exit(comp, 400 / SPEEDUP + 120)
        finally:
            comp.stop()
        track = link.rec.track[n0:]
        modes = [link.rec.modes[m0 - 1][1]] + [m for _, m in link.rec.modes[m0:]]  # from the companion's start
        texts = [t for _, t in link.rec.statustexts]
    log = comp.output()
    xy = np.array([pymap3d.geodetic2enu(s.lat_deg, s.lon_deg, origin[2], *origin)[:2] for s in track])
    domain, zones = Polygon(gcs.SITE_DOMAIN), shapely.union_all([Polygon(z) for z in gcs.SITE_EXCLUSIONS])
    pts = shapely.points(xy)
    clearance = np.minimum(shapely.distance(zones, pts), shapely.distance(domain.exterior, pts))
    near = [int(np.argmin(np.hypot(*(xy - np.array(w)).T))) for w in gcs.SITE_WAYPOINTS]
    reached = [ln for ln in log.splitlines() if "waypoint" in ln and "reached" in ln]
    fig = {"waypoints_reached": len(reached) + ("state arrived" in log), "closest_to_waypoints_m":
           [round(float(np.hypot(*(xy[i] - np.array(w)))), 2) for i, w in zip(near, gcs.SITE_WAYPOINTS)],
           "min_clearance_m": round(float(clearance.min()), 2),
           "flight_s": round(track[-1].t_s - track[0].t_s, 1), "modes": sorted(set(modes)),
           "fence_texts": [t for t in texts if "fence" in t.lower()]}
    print(json.dumps(fig))
    (OUT / "arducopter_qgc_mission.json").write_text(json.dumps(fig, indent=1))
    assert "fence from the autopilot: 2 zones" in log and "state arrived" in log, log[-3000:]
    assert len(reached) == 2
    assert near == sorted(near) and max(fig["closest_to_waypoints_m"]) <= 6.0
    assert shapely.contains(domain, pts).all() and not shapely.intersects(zones, pts).any()
    assert set(modes) == {4}, f"the autopilot left GUIDED (modes {modes}): a fence breach?"


def test_arducopter_flies_a_3d_graph_over_a_building_and_under_a_ceiling(tmp_path):
    """Issue 12 on real ArduCopter: the Bucaramanga block's 3-D graph (real OSM footprints with heights
    and an approach volume whose floor is 40 m), from west to east at 25 m: over the 11.1 m building,
    under the volume, no sample of SITL's own track in a zone at its altitude."""
    import sys

    import pymap3d

    A.ardupilot_bin()
    sys.path.insert(0, str(ROOT / "tests"))
    from scenarios import BLOCK_ORIGIN, CEILING_FLOOR_M, block_config

    config = block_config(tmp_path)
    graph = graph_for(config, "block_3d")
    start = (10.0, 65.0, 90.0)
    lat, lon, alt = pymap3d.enu2geodetic(start[0], start[1], 0.0, *BLOCK_ORIGIN)
    port = A.free_udp_port()
    with A.ardupilot("copter", (float(lat), float(lon), float(alt), start[2]), speedup=SPEEDUP, companion_port=port,
                     workdir=tmp_path) as (link, _):
        _copter_guided_takeoff(link, 25.0)
        n0 = len(link.rec.track)
        comp = run_companion(["--config", str(config), "--graph", str(graph), "--connect", f"udpin:127.0.0.1:{port}",
                              "--target", ",".join(map(str, BLOCK_GOAL)), "--clock", "autopilot", "--exit-on-arrival",
                              "--duration", "200", "--record", str(tmp_path / "flight.mcap")], tmp_path, "companion.log")
        try:
            wait_exit(comp, 200 / SPEEDUP + 60)
        finally:
            comp.stop()
        track = link.rec.track[n0:]
    log = comp.output()
    f = block_figures("arducopter_block_3d", config, BLOCK_ORIGIN, track, log, speedup=SPEEDUP)
    assert "state arrived" in log, log[-2000:]
    assert f["final_to_target_m"] <= 3.0 + 2.0
    assert f["samples_in_zone"] == 0
    assert f["samples_over_building"] >= 5 and f["samples_under_ceiling"] >= 5
    assert f["min_alt_over_building_m"] >= 11.1 + f["margin_m"] - 1.0
    assert f["max_alt_under_ceiling_m"] <= CEILING_FLOOR_M - f["margin_m"] + 1.0
