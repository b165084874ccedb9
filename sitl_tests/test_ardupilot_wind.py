"""The wind grid (issue 29) beside real autopilots: ArduCopter SITL and PX4 SIH fly the routes of
``benchmarks/wind_grid.py`` in its grid of winds, the companion run as a user runs it.

Skipped unless ``ARDUPILOT_SITL_BIN`` / ``PX4_SITL_BUILD`` name the builds (``autopilots.py``). One
autopilot process serves every flight of its grid: before each, the test sets the wind over its own
control link, flies the copter to the route's start (ArduCopter: a GUIDED position target; PX4:
MAV_CMD_DO_REPOSITION) and lets it settle there, then runs ``companion run`` to the route's goal. Each
flight is judged from the autopilot's own GLOBAL_POSITION_INT on the test's link, converted with
pymap3d against the zones parsed from the TOML by ``oracle.py``: no sample inside a zone, no margin
entry deeper than half the margin. Hold <-> fly changes come from the companion's log, STATUSTEXTs
from what the autopilot forwards to the test's link.

Wind: ArduCopter ``SIM_WIND_SPD`` = the grid's speed, ``SIM_WIND_DIR`` = where it comes from,
``SIM_WIND_TURB`` = 1, the rest as SITL's defaults (as issue 29 flew): SITL's wind grows with height
as the square root up to SIM_WIND_T_ALT = 60 m, so at the 30 m the copter flies it is 0.71 of
SIM_WIND_SPD. PX4 SIH: ``SIH_WIND_N`` / ``SIH_WIND_E`` = the speed times the cosine / sine of where it
comes from (PX4's simulator_sih, where they exist: "wind velocity from north / east direction", the
air-relative velocity the ground velocity plus this vector), at any height; SIH has no turbulence.
PX4 builds older than those parameters (the main of 2026-03-02 built here has none) fly calm air only:
the windy cases are skipped, saying so.

The grid is the CI grid's (``test_wind_grid.py``, issue 29's 6 and 8 m/s from 100° in it).
A subset: ``pytest -s sitl_tests/test_ardupilot_wind.py -k '6mps_from100'``. ``SITL_SPEEDUP`` (default 4)
and ``PX4_SPEEDUP`` (PX4_SIM_SPEED_FACTOR, default 1) set the simulators' speed; the companion keeps pace
on ``--clock autopilot``. Figures: out/sitl/wind_grid_<autopilot>.json, and a table at the end.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
import time

import numpy as np
import pytest

import autopilots as A
from flights import OUT, ROOT, graph_for, run_companion, wait_exit
from oracle import read_zones

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import wind_grid as W  # noqa: E402
from companion.settings import CompanionSettings  # noqa: E402

MAV = A.MAV
SPEEDUP = float(os.environ.get("SITL_SPEEDUP", "4"))
PX4_SPEEDUP = float(os.environ.get("PX4_SPEEDUP", "1"))
ALT_M = 30.0  # flight height above home, m
SETTLE_S = 5.0  # simulated seconds of hover at the start before the companion starts
SIH_HOME = (47.397743, 8.545592, 488.0)  # SIH_LOC_LAT0, SIH_LOC_LON0, SIH_LOC_H0
PX4_OFFBOARD = 6
ROWS: dict[str, list[dict]] = {"arducopter": [], "px4": []}
GRID = W.GRID + list(W.KNOWN_FAILING)  # the CI grid (test_wind_grid.py), and any wind it leaves out as failing
IDS = [W.wind_id(*w) for w in GRID]
# ArduCopter only: the stronger winds of the grid from every direction, which the wind limit must refuse
STRONG = [(v, d) for v in (8.0, 10.0) for d in W.DIRECTIONS_DEG if (v, d) not in GRID]
LIMIT_MPS = CompanionSettings().max_wind_mps
UNSURE_MPS = 0.5  # a wind this near the limit (at the flight height) may go either way: the EKF's estimate
REFUSAL_S = 30.0  # simulated seconds the companion runs in a wind it must refuse
REFUSED: list[dict] = []


def _city(name: str, origin=None):
    """(config path, graph path, oracle zones): the city written to out/sitl (the graph cached there)."""
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{name}.toml"
    text = W.city_toml(origin)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    return path, graph_for(path, name), read_zones(path)


def _flight(link, zones, config, graph, route: str, speed: float, from_deg: float, workdir, extra: list[str],
            speedup: float, name: str) -> dict:
    """Run ``companion run`` from where the copter hovers (the route's start) to the route's goal; the
    figures of the autopilot's own track meanwhile."""
    goal = W.ROUTES[route][1]
    n0, t0 = len(link.rec.track), time.monotonic()
    log_name = f"companion_{name}_{W.wind_id(speed, from_deg)}_{route}.log"
    comp = run_companion(["--config", str(config), "--graph", str(graph), "--target", ",".join(map(str, goal)),
                          "--clock", "autopilot", "--exit-on-arrival", "--duration", f"{W.FLIGHT_LIMIT_S:g}",
                          "--no-record", *extra], workdir, log_name)
    try:
        wait_exit(comp, W.FLIGHT_LIMIT_S / speedup + 60)
    finally:
        comp.stop()
    track = link.rec.track[n0:]
    log = comp.output()
    xy = zones.enu([s.lat_deg for s in track], [s.lon_deg for s in track])
    texts = [t for tm, t in link.rec.statustexts if tm >= t0 and t.startswith("CPG")]
    row = {"wind": W.wind_id(speed, from_deg), "speed_mps": speed, "from_deg": from_deg, "route": route,
           "arrived": "state arrived" in log, "flight_s": round(track[-1].t_s - track[0].t_s, 1),
           **W.track_figures(zones, xy, route),
           "hold_fly_changes": len(re.findall(r"state (?:flying -> hold|hold -> flying)", log)),
           "statustexts": len(texts), "blown_texts": sum("blown" in t for t in texts), "samples": len(track)}
    ROWS[name].append(row)
    (OUT / f"wind_grid_{name}.json").write_text(json.dumps(ROWS[name], indent=1))
    print("\n" + W.table([row]))
    return row


def _at_height(speed: float, from_deg: float) -> float:
    """SITL's wind speed (m/s) at ALT_M for SIM_WIND_SPD ``speed`` (its square-root height profile)."""
    return math.hypot(*W.wind_config(speed, from_deg).constant_at(ALT_M))


def _refusal(link, zones, config, graph, route: str, speed: float, from_deg: float, workdir, extra: list[str],
             speedup: float) -> dict:
    """Run ``companion run`` for REFUSAL_S in a wind above the limit: it must say so before flying and
    not fly: the autopilot's own track stays where the copter hovered."""
    start, goal = W.ROUTES[route]
    n0, t0 = len(link.rec.track), time.monotonic()
    comp = run_companion(["--config", str(config), "--graph", str(graph), "--target", ",".join(map(str, goal)),
                          "--clock", "autopilot", "--duration", f"{REFUSAL_S:g}", "--no-record", *extra], workdir,
                         f"companion_refusal_{W.wind_id(speed, from_deg)}.log")
    try:
        wait_exit(comp, REFUSAL_S / speedup + 60)
    finally:
        comp.stop()
    track = link.rec.track[n0:]
    xy = zones.enu([s.lat_deg for s in track], [s.lon_deg for s in track])
    texts = [t for tm, t in link.rec.statustexts if tm >= t0 and t.startswith("CPG")]
    log = comp.output()
    said = re.search(r"wind ([\d.]+) m/s from (\d+)° \(autopilot\) above the", log)
    row = {"wind": W.wind_id(speed, from_deg), "at_30m_mps": round(_at_height(speed, from_deg), 2),
           "estimate_mps": float(said.group(1)) if said else None, "estimate_from_deg": int(said.group(2)) if said else None,
           "refused": any(t.startswith("CPG: wind") and t.endswith("not flying") for t in texts),
           "flew": "state waiting -> flying" in log or "hold -> flying" in log,
           "moved_m": round(float(np.max(np.hypot(*(xy - np.array(start[:2])).T))), 2) if len(xy) else None}
    REFUSED.append(row)
    (OUT / "wind_refusals_arducopter.json").write_text(json.dumps(REFUSED, indent=1))
    print(f"\nrefusal: {row}")
    return row


def _check(rows: list[dict], margin_m: float, label: str) -> None:
    bad = [f"{r['route']}: {why}" for r in rows for why in W.failures(r, margin_m)]
    assert not bad, f"{label}: " + "; ".join(bad)


@pytest.fixture(scope="module", autouse=True)
def grid_tables():
    yield
    for name, rows in ROWS.items():
        if rows:
            print(f"\n\nwind grid, {name}:\n" + W.table(rows))
    if REFUSED:
        print("\n\nwinds refused (ArduCopter SITL):\n| wind | at 30 m | WIND estimate | said before | flew | moved |\n"
              "|---|---|---|---|---|---|\n" + "\n".join(
                  f"| {r['wind']} | {r['at_30m_mps']} m/s | {r['estimate_mps']} m/s from {r['estimate_from_deg']}° | "
                  f"{r['refused']} | {r['flew']} | {r['moved_m']} m |" for r in REFUSED))


# -- ArduCopter SITL -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def arducopter(tmp_path_factory):
    """ArduCopter SITL at the city's origin, in GUIDED at ALT_M; (control link, companion port, config,
    graph, zones, workdir)."""
    A.ardupilot_bin()
    workdir = tmp_path_factory.mktemp("arducopter_wind")
    config, graph, zones = _city("wind_city")
    lat, lon, alt = zones.geodetic(0.0, 0.0)
    port = A.free_udp_port()
    with A.ardupilot("copter", (lat, lon, alt, 0.0), speedup=SPEEDUP, companion_port=port, workdir=workdir) as (link, _):
        link.wait_prearm(240)
        assert link.command(MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4) == MAV.MAV_RESULT_ACCEPTED
        link.arm()
        assert link.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, ALT_M) == MAV.MAV_RESULT_ACCEPTED
        link.wait("GLOBAL_POSITION_INT", 120, lambda m: m.relative_alt > (ALT_M - 2.0) * 1000)
        for name, value in W.DRAG_FUSION.items():  # so that WIND carries the wind the limit judges
            link.set_param(name, value)
        yield link, port, config, graph, zones, workdir


def _arducopter_to(link, zones, pose, timeout_s: float) -> None:
    """Fly GUIDED to ``pose`` (E, N m, compass heading deg) at ALT_M and hover there (within 1.5 m, < 0.5 m/s)."""
    lat, lon, _ = zones.geodetic(pose[0], pose[1])
    mask = 0b0000_1001_1111_1000  # position and yaw: ignore velocity, acceleration, yaw rate
    deadline = time.monotonic() + timeout_s
    while True:
        link.m.mav.set_position_target_global_int_send(0, *link.target, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask,
                                                        int(round(lat * 1e7)), int(round(lon * 1e7)), ALT_M,
                                                        0, 0, 0, 0, 0, 0, math.radians(pose[2]), 0)
        m = link.wait("GLOBAL_POSITION_INT", 10)
        here = zones.enu(m.lat * 1e-7, m.lon * 1e-7)[0]
        if math.hypot(*(here - pose[:2])) < 1.5 and math.hypot(m.vx, m.vy) < 50:
            return
        if time.monotonic() > deadline:
            raise TimeoutError(f"the copter did not reach {pose} (at {here.round(1)})")
        time.sleep(1.0 / SPEEDUP)


@pytest.mark.parametrize("speed, from_deg", GRID + STRONG, ids=IDS + [W.wind_id(*w) for w in STRONG])
def test_arducopter_wind_grid(arducopter, speed, from_deg):
    """Winds within the companion's limit (at the flight height) are flown and judged; winds above it
    must be refused before the flight, said over STATUSTEXT, the copter left where it hovers."""
    link, port, config, graph, zones, workdir = arducopter
    for name, value in (("SIM_WIND_SPD", speed), ("SIM_WIND_DIR", from_deg), ("SIM_WIND_TURB", 1.0)):
        link.set_param(name, value)
    wind = _at_height(speed, from_deg)
    if abs(wind - LIMIT_MPS) < UNSURE_MPS:
        pytest.skip(f"{wind:.2f} m/s at {ALT_M:g} m is too near the {LIMIT_MPS:g} m/s limit to say which it must do")
    if wind > LIMIT_MPS:
        start = W.ROUTES["north"][0]
        _arducopter_to(link, zones, start, 600.0 / SPEEDUP + 120)
        A.sleep_sim(link, SETTLE_S + 10.0)  # (the EKF learns the new wind)
        row = _refusal(link, zones, config, graph, "north", speed, from_deg, workdir,
                       ["--connect", f"udpin:127.0.0.1:{port}"], SPEEDUP)
        assert row["refused"] and not row["flew"], f"wind {W.wind_id(speed, from_deg)}: not refused before the flight: {row}"
        assert row["moved_m"] is not None and row["moved_m"] < 5.0, f"the copter was sent away: {row}"
        return
    rows = []
    for route, (start, _) in W.ROUTES.items():
        _arducopter_to(link, zones, start, 600.0 / SPEEDUP + 120)
        A.sleep_sim(link, SETTLE_S)
        rows.append(_flight(link, zones, config, graph, route, speed, from_deg, workdir,
                            ["--connect", f"udpin:127.0.0.1:{port}"], SPEEDUP, "arducopter"))
    _check(rows, zones.margin_m, f"ArduCopter SITL, wind {W.wind_id(speed, from_deg)}")


# -- PX4 SIH ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    """PX4 SIH (quadrotor) with the city anchored at SIH's home, hovering at ALT_M there."""
    A.px4_build()
    from test_px4_sih import take_off

    workdir = tmp_path_factory.mktemp("px4_wind")
    config, graph, zones = _city("wind_city_sih", SIH_HOME)
    with A.px4_sih(workdir, speed_factor=PX4_SPEEDUP) as (link, _):
        take_off(link, ALT_M)
        try:
            link.set_param("SIH_WIND_N", 0.0)
            has_wind = True
        except TimeoutError:  # SIH's wind parameters came with PX4 after this build (main of 2026-03-02 has none)
            has_wind = False
        yield link, config, graph, zones, workdir, has_wind


def _px4_to(link, zones, pose, timeout_s: float) -> None:
    """MAV_CMD_DO_REPOSITION to ``pose`` at ALT_M (PX4 switches to its hold mode, Loiter); wait until it hovers there."""
    lat, lon, _ = zones.geodetic(pose[0], pose[1])
    alt = link.wait("GLOBAL_POSITION_INT", 10).alt / 1000.0  # m MSL: where it hovers, at ALT_M
    assert link.command_int(MAV.MAV_CMD_DO_REPOSITION, MAV.MAV_FRAME_GLOBAL_INT, -1, 1, 0, math.nan,
                            x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=alt) == MAV.MAV_RESULT_ACCEPTED

    def there(m):
        return math.hypot(*(zones.enu(m.lat * 1e-7, m.lon * 1e-7)[0] - pose[:2])) < 1.5 and math.hypot(m.vx, m.vy) < 50

    link.wait("GLOBAL_POSITION_INT", timeout_s, there)


@pytest.mark.parametrize("speed, from_deg", GRID, ids=IDS)
def test_px4_wind_grid(px4, speed, from_deg):
    link, config, graph, zones, workdir, has_wind = px4
    if speed > 0 and not has_wind:
        pytest.skip("this PX4 build's SIH has no SIH_WIND_N / SIH_WIND_E parameters: no wind to fly in")
    w = math.radians(from_deg)
    if has_wind:
        link.set_param("SIH_WIND_N", speed * math.cos(w))
        link.set_param("SIH_WIND_E", speed * math.sin(w))
    rows = []
    for route, (start, _) in W.ROUTES.items():
        _px4_to(link, zones, start, 600.0 / PX4_SPEEDUP + 60)
        A.sleep_sim(link, SETTLE_S)
        rows.append(_flight(link, zones, config, graph, route, speed, from_deg, workdir,
                            ["--connect", "udpin:127.0.0.1:14540", "--request-mode"], PX4_SPEEDUP, "px4"))
    _check(rows, zones.margin_m, f"PX4 SIH, wind {W.wind_id(speed, from_deg)}")


# -- how ArduCopter follows GUIDED targets in wind, against the simulator ----------------------------

RESPONSE_WINDS = ((0.0, 100.0), (6.0, 100.0))  # SIM_WIND_SPD m/s, SIM_WIND_DIR deg: calm, and issue 29's wind


def _arducopter_samples(link, m, hover_s: float = 10.0) -> np.ndarray:
    """Fly manoeuvre ``m`` (wind_response) from where the copter hovers, streaming its target at every
    LOCAL_POSITION_NED (20 Hz of SITL time); the samples (t s, north m, east m) about that point."""
    mask = 0b0000_1101_1100_0000  # position + velocity: ignore acceleration, yaw, yaw rate
    p = link.wait("LOCAL_POSITION_NED", 10)
    hold = (p.x, p.y, p.z)
    t_start = p.time_boot_ms / 1000.0 + hover_s
    out, last_ms = [], p.time_boot_ms
    while True:
        p = link.wait("LOCAL_POSITION_NED", 10, lambda q, after=last_ms: q.time_boot_ms > after)
        last_ms = p.time_boot_ms
        t = p.time_boot_ms / 1000.0 - t_start
        if t > m.seconds:
            break
        n, e, vn, ve = m.target(t)
        link.m.mav.set_position_target_local_ned_send(p.time_boot_ms, *link.target, MAV.MAV_FRAME_LOCAL_NED, mask,
                                                      hold[0] + n, hold[1] + e, hold[2], vn, ve, 0, 0, 0, 0, 0, 0)
        if t >= 0.0:
            out.append((t, p.x - hold[0], p.y - hold[1]))
    here = link.last("LOCAL_POSITION_NED")
    link.m.mav.set_position_target_local_ned_send(here.time_boot_ms, *link.target, MAV.MAV_FRAME_LOCAL_NED,
                                                  0b0000_1101_1111_1000, here.x, here.y, hold[2], 0, 0, 0, 0, 0, 0, 0, 0)
    return np.array(out)


def test_arducopter_follows_targets_in_wind_as_the_simulator_models(arducopter):
    """Calm air and issue 29's wind (SIM_WIND 6 m/s from 100°), turbulence 1: ArduCopter SITL and
    companion.sim, given the same GUIDED targets (wind_response.manoeuvres), trail a 10 m/s target into,
    with and across the wind and answer 20 m jumps alike. SITL is the reference; the simulator blows the
    same wind (``WindConfig.sitl``: SITL's height profile, 0.71 of SIM_WIND_SPD at 30 m), its gusts off
    (SITL's turbulence is white noise of random direction at its 1.2 kHz physics step: nothing a copter
    feels)."""
    import wind_response as R

    from companion.sim.wind import WindConfig

    from cpgplan.geodesy import GeoOrigin

    link, zones = arducopter[0], arducopter[4]
    origin = GeoOrigin(zones.lat0, zones.lon0, zones.alt0)  # SITL's home: its height sets the air's density
    link.interval("LOCAL_POSITION_NED", 20)
    rows = []
    for speed, frm in RESPONSE_WINDS:
        for name, value in (("SIM_WIND_SPD", speed), ("SIM_WIND_DIR", frm), ("SIM_WIND_TURB", 1.0)):
            link.set_param(name, value)
        wind = WindConfig.sitl(speed, frm)  # as SITL blows it: weaker at 30 m than SIM_WIND_SPD
        at_30m = float(np.hypot(*wind.constant_at(ALT_M)))
        for m in R.manoeuvres(frm):
            samples = _arducopter_samples(link, m)
            np.savetxt(OUT / f"arducopter_response_{speed:g}mps_{m.name}.csv", samples, delimiter=",",
                       header="t_s,north_m,east_m", fmt="%.3f")
            sitl = R.figures(m, samples)
            sim = R.figures(m, R.sim_samples(m, wind, origin=origin))
            rows.append({"SIM_WIND_SPD": speed, "SIM_WIND_DIR": frm, "at_30m_mps": round(at_30m, 2),
                         "manoeuvre": m.name, "sitl": sitl, "sim": sim})
            print(f"{speed:g} m/s from {frm:g}: {m.name} SITL {sitl} sim {sim}")
    (OUT / "arducopter_wind_response.json").write_text(json.dumps({"SIM_WIND_TURB": 1.0, "rows": rows}, indent=1))
    bad = []
    for r in rows:
        for k in R.COMPARED[r["manoeuvre"].split("_")[0]]:
            v, s = r["sitl"][k], r["sim"][k]
            if v is None or s is None:
                if v != s:
                    bad.append(f"{r['SIM_WIND_SPD']:g} m/s {r['manoeuvre']} {k}: SITL {v}, sim {s}")
            elif abs(s - v) > max(2.0, 0.3 * abs(v)):
                bad.append(f"{r['SIM_WIND_SPD']:g} m/s {r['manoeuvre']} {k}: SITL {v}, sim {s}")
    assert not bad, "; ".join(bad)
