"""The companion beside PX4 SITL with its built-in SIH quadrotor, started as a user would start it.

Skipped unless ``PX4_SITL_BUILD`` names PX4's ``build/px4_sitl_default`` folder. PX4
runs in real time here. The urban scenario is re-anchored at SIH's home (the
scenario is in local metres: only the [origin] changes); the companion uses the
onboard link (UDP 14540), streams setpoints and then asks for OFFBOARD
(``--request-mode``), and the track PX4 itself reports on its GCS link is checked
against the zones parsed from the config by ``oracle.py``.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import time

import numpy as np

import autopilots as A
from flights import BLOCK_GOAL, OUT, ROOT, block_figures, figures, graph_for, run_companion, wait_exit
from oracle import read_zones

MAV = A.MAV
SIH_HOME = (47.397743, 8.545592, 488.0)  # SIH_LOC_LAT0, SIH_LOC_LON0, SIH_LOC_H0
PX4_OFFBOARD = 6  # PX4 main mode (custom_mode bits 16-23)


def urban_at_sih_home(tmp_path):
    text = (ROOT / "configs" / "urban.toml").read_text()
    lat, lon, alt = SIH_HOME
    text = re.sub(r"(?m)^lat_deg = .*$", f"lat_deg = {lat}", text, count=1)
    text = re.sub(r"(?m)^lon_deg = .*$", f"lon_deg = {lon}", text, count=1)
    text = re.sub(r"(?m)^alt_m = .*$", f"alt_m = {alt}", text, count=1)
    path = tmp_path / "urban_sih.toml"
    path.write_text(text)
    return path


def take_off(link: A.ControlLink, alt_m: float = 30.0) -> None:
    link.set_param("COM_RCL_EXCEPT", 4, integer=True)  # OFFBOARD without RC
    link.set_param("MIS_TAKEOFF_ALT", alt_m)
    link.set_param("COM_OF_LOSS_T", 1.0)  # offboard loss: failsafe after 1 s
    deadline = time.monotonic() + 120
    nan = math.nan
    while True:  # ready a few seconds after boot: retry until take-off and arming are accepted
        took = link.command(MAV.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, nan)
        if took == MAV.MAV_RESULT_ACCEPTED and link.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED:
            break
        if time.monotonic() > deadline:
            raise TimeoutError("PX4 did not accept take-off and arming")
        time.sleep(1.0)
    link.wait("GLOBAL_POSITION_INT", 90, lambda m: m.relative_alt > (alt_m - 3.0) * 1000)


def main_modes(link: A.ControlLink) -> list[int]:
    return [(cm >> 16) & 0xFF for _, cm in link.rec.modes]


def companion_args(config, graph, duration_s: float, record) -> list[str]:
    return ["--config", str(config), "--graph", str(graph), "--connect", "udpin:127.0.0.1:14540", "--target",
            "600,400,45", "--clock", "autopilot", "--request-mode", "--exit-on-arrival", "--duration",
            str(duration_s), "--record", str(record)]


def test_px4_flies_urban_in_offboard(tmp_path):
    A.px4_build()
    config = urban_at_sih_home(tmp_path)
    zones = read_zones(config)
    graph = graph_for(config, "urban_sih")
    goal = np.array([600.0, 400.0])
    with A.px4_sih(tmp_path) as (link, _):
        take_off(link)
        n0 = len(link.rec.track)
        comp = run_companion(companion_args(config, graph, 300, tmp_path / "flight.mcap"), tmp_path, "companion.log")
        try:
            wait_exit(comp, 360)
        finally:
            comp.stop()
        A.sleep_sim(link, 5.0)
        track = link.rec.track[n0:]
        modes = main_modes(link)
    log = comp.output()
    f = figures("px4_sih_urban", zones, track, goal, log, offboard=PX4_OFFBOARD in modes)
    assert PX4_OFFBOARD in modes, "PX4 never entered OFFBOARD"
    assert "state arrived" in log, log[-2000:]
    assert f["final_to_target_m"] <= 5.0 + 1.0
    assert f["samples_in_zone_or_outside_domain"] == 0


def test_px4_offboard_loss_failsafe_when_the_companion_stalls(tmp_path):
    """The companion stalls (SIGSTOP) for 3 s, so no setpoint goes out: PX4 leaves OFFBOARD after
    COM_OF_LOSS_T (1 s). Once running again the companion announces the stall, and follows what
    PX4 reports next: if PX4 restores OFFBOARD by itself when setpoints come back (PX4's failsafe
    clears with its cause), the flight goes on to the target; if it stays in its failsafe mode the
    companion holds and says so, and does not take the vehicle back."""
    A.px4_build()
    config = urban_at_sih_home(tmp_path)
    zones = read_zones(config)
    graph = graph_for(config, "urban_sih")
    offboard = lambda m: (m.custom_mode >> 16) & 0xFF == PX4_OFFBOARD  # noqa: E731
    with A.px4_sih(tmp_path) as (link, _):
        take_off(link)
        n0 = len(link.rec.track)
        comp = run_companion(companion_args(config, graph, 200, tmp_path / "flight.mcap"), tmp_path, "companion.log")
        try:
            link.wait("HEARTBEAT", 60, offboard)
            A.sleep_sim(link, 10.0)
            os.kill(comp.p.pid, signal.SIGSTOP)
            t_stop = time.monotonic()
            failsafe = link.wait("HEARTBEAT", 10, lambda m: not offboard(m))
            left_after = time.monotonic() - t_stop
            time.sleep(max(0.0, 3.0 - left_after))
            os.kill(comp.p.pid, signal.SIGCONT)
            t_cont = time.monotonic()
            try:
                link.wait("HEARTBEAT", 8, offboard)
                back_after = time.monotonic() - t_cont
            except TimeoutError:
                back_after = None
            wait_exit(comp, 240 if back_after is not None else 10)
        finally:
            comp.stop()
        track = link.rec.track[n0:]
    log = comp.output()
    f = figures("px4_offboard_loss", zones, track, np.array([600.0, 400.0]), log,
                offboard_left_after_s=round(left_after, 2),
                failsafe_mode=[(failsafe.custom_mode >> 16) & 0xFF, (failsafe.custom_mode >> 24) & 0xFF],
                offboard_back_after_resume_s=None if back_after is None else round(back_after, 2))
    assert left_after < 1.0 + 1.5  # COM_OF_LOSS_T and a heartbeat period
    assert re.search(r"loop stalled \d+\.\d s", log), log[-2000:]
    assert f["samples_in_zone_or_outside_domain"] == 0
    if back_after is not None:
        assert "state arrived" in log, log[-2000:]
    else:
        assert re.search(r"autopilot left OFFBOARD \(now [^)]+\): holding", log), log[-2000:]


def test_px4_local_frame_is_the_companions_px4_model_at_km_range(tmp_path):
    """PX4 flies 3.2 km from its EKF origin (DO_REPOSITION, x4 speed) and hovers: its LOCAL_POSITION_NED against
    the companion's conversion of its GLOBAL_POSITION_INT (frames.geodetic_to_ekf_ned, 'px4', the
    model the companion uses for PX4), and the WGS84 tangent plane and ArduPilot's model for contrast."""
    import pymap3d

    from companion import frames as F
    from cpgplan.geodesy import GeoOrigin

    A.px4_build()
    with A.px4_sih(tmp_path, speed_factor=4.0) as (link, _):
        link.interval("LOCAL_POSITION_NED", 10)
        take_off(link)
        link.set_param("MPC_XY_CRUISE", 12.0)
        assert link.command(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) == MAV.MAV_RESULT_ACCEPTED
        o = link.wait("GPS_GLOBAL_ORIGIN", 10)
        origin = GeoOrigin(o.latitude * 1e-7, o.longitude * 1e-7, o.altitude / 1000.0)
        lat, lon, _ = pymap3d.ned2geodetic(2500.0, 2000.0, 0.0, origin.lat_deg, origin.lon_deg, origin.alt_m)
        here = link.last("GLOBAL_POSITION_INT")
        assert link.command_int(MAV.MAV_CMD_DO_REPOSITION, MAV.MAV_FRAME_GLOBAL_INT, -1, 1, 0, math.nan,
                                x=int(round(lat * 1e7)), y=int(round(lon * 1e7)),
                                z=here.alt / 1000.0) == MAV.MAV_RESULT_ACCEPTED
        link.wait("LOCAL_POSITION_NED", 400, lambda m: math.hypot(m.x - 2500.0, m.y - 2000.0) < 10.0
                  and math.hypot(m.vx, m.vy) < 0.5)
        A.sleep_sim(link, 10.0)  # hovering 3.2 km out: no timing error between the two messages
        local = np.array(link.rec.local)
        gpi = np.array([(s.t_s, s.lat_deg, s.lon_deg, s.alt_m) for s in link.rec.track])
    far = local[(np.hypot(local[:, 1], local[:, 2]) > 3000.0) & (np.hypot(local[:, 4], local[:, 5]) < 0.5)]
    lat_i = np.interp(far[:, 0], gpi[:, 0], gpi[:, 1])
    lon_i = np.interp(far[:, 0], gpi[:, 0], gpi[:, 2])
    alt_i = np.interp(far[:, 0], gpi[:, 0], gpi[:, 3])
    errors = {}
    for model in ("px4", "wgs84", "ardupilot"):
        n, e, _ = F.geodetic_to_ekf_ned(lat_i, lon_i, alt_i, origin, model)
        errors[model] = float(np.percentile(np.hypot(n - far[:, 1], e - far[:, 2]), 95))
    out = {"hover_samples_beyond_3km": len(far), "max_range_m": round(float(np.hypot(far[:, 1], far[:, 2]).max()), 1),
           **{f"p95_error_{model}_model_m": round(err, 3) for model, err in errors.items()}}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "px4_local_frame.json").write_text(json.dumps(out, indent=2))
    print(out)
    assert len(far) > 50
    assert errors["px4"] < 0.3  # what the companion uses for PX4 (ned_model auto)
    assert errors["wgs84"] > 2.0  # the tangent plane would put setpoints metres off here


def test_px4_flies_a_3d_graph_over_a_building_and_under_a_ceiling(tmp_path):
    """Issue 12 on PX4 (OFFBOARD, LOCAL_NED with z and vz in PX4's own projection): the Bucaramanga
    block moved to SIH's home (local metres unchanged, home at the block's (10, 65) m), from home at
    25 m to the east end: over the 11.1 m building, under the 40 m floor, no sample in a zone."""
    import sys

    import pymap3d

    A.px4_build()
    sys.path.insert(0, str(ROOT / "tests"))
    from scenarios import CEILING_FLOOR_M, block_config

    lat, lon, alt = pymap3d.enu2geodetic(-10.0, -65.0, 0.0, *SIH_HOME)  # the block's origin, home at (10, 65)
    origin = (float(lat), float(lon), SIH_HOME[2])
    config = block_config(tmp_path, origin=origin)
    graph = graph_for(config, "block_3d_sih")
    with A.px4_sih(tmp_path) as (link, _):
        take_off(link, 25.0)
        n0 = len(link.rec.track)
        args = companion_args(config, graph, 200, tmp_path / "flight.mcap")
        args[args.index("--target") + 1] = ",".join(map(str, BLOCK_GOAL))
        comp = run_companion(args, tmp_path, "companion.log")
        try:
            wait_exit(comp, 260)
        finally:
            comp.stop()
        track = link.rec.track[n0:]
    log = comp.output()
    f = block_figures("px4_block_3d", config, origin, track, log)
    assert "state arrived" in log, log[-2000:]
    assert f["samples_in_zone"] == 0
    assert f["samples_over_building"] >= 5 and f["samples_under_ceiling"] >= 5
    assert f["min_alt_over_building_m"] >= 11.1 + f["margin_m"] - 1.0
    assert f["max_alt_under_ceiling_m"] <= CEILING_FLOOR_M - f["margin_m"] + 1.0
