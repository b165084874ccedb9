"""The wind grid (issue 29): a copter flown along short city routes in wind from 8 directions.

Run:  python -m benchmarks.wind_grid [--speeds 0,4,6,8,10] [--dirs 0,45,...] [--routes north,south]
      (default: the tests' grid, :data:`GRID`, issue 29's 6 and 8 m/s from 100° in it)

A small city of blocks (:func:`city_toml`: 3 × 2 blocks of ``benchmarks/cityblocks.py``'s building
shapes, 36 m between buildings, ``configs/urban.toml``'s origin, node, Σ and arc rules and 8 m
margin), two routes of about 300 m whose corners turn along building edges (:data:`ROUTES`), flown by
the companion (``CompanionSettings()``: urban.toml has no ``[companion]`` table, so 10 m/s cruise) in
lock step with the internal simulator's ArduCopter (``sitl_tests/harness.py::fly``, dt 0.02 s) in
wind from 0, 45, ..., 315° (compass, where the wind comes FROM, as SIM_WIND_DIR) at 4, 6, 8 and
10 m/s, and once in calm air; the speeds are SIM_WIND_SPD's, with SITL's height profile (at the 30 m
flown, 0.71 of it: ``WindConfig.sitl``); always with the simulator's gusts (:data:`GUST_SIGMA_MPS`
per axis, stronger than SITL's SIM_WIND_TURB).

Per flight (:func:`figures`, judged by ``sitl_tests/oracle.py``: the zones read from the TOML with
tomllib and shapely, positions with pymap3d; nothing of cpgplan's clearance or the companion): the
least distance of the truth track to a building, samples inside one, entries into the margin and the
deepest, the hold <-> fly changes and the STATUSTEXTs sent (chattering), and the setpoints whose
straight way from the vehicle's measured position (the last GLOBAL_POSITION_INT the companion had)
crosses a zone or its margin (:func:`way_crossings`). Prints the table and writes
benchmarks/results/wind_grid.json. ``sitl_tests/test_wind_grid.py`` flies the same grid in CI and
``sitl_tests/test_ardupilot_wind.py`` on ArduCopter SITL and PX4 SIH.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import shapely

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "sitl_tests") not in sys.path:
    sys.path.insert(0, str(ROOT / "sitl_tests"))

from benchmarks.cityblocks import building  # noqa: E402
from benchmarks.montecarlo import sent_geodetic  # noqa: E402
from companion import messages as M  # noqa: E402
from companion.core.base import State  # noqa: E402
from companion.sim.wind import WindConfig  # noqa: E402

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

# the city: NX × NY lots (E × N, m) between streets; the buildings keep cityblocks' 6 m setback, so
# 36 m separate them (20 m free between the 8 m margins), 42 m at the edge of the domain
NX, NY = 3, 2
LOT_M = (100.0, 80.0)
STREET_M = 24.0
EDGE_M = 30.0
SHAPES = (1, 0, 2, 3, 0, 1)  # cityblocks.building kinds, lot by lot (west to east, south to north): L, box, U, courtyard
MARGIN_M = 8.0
# name: (start E, N m, compass heading deg), (goal ...); both ~300 m, each turning right then left
# round the corners of two buildings
ROUTES = {
    "north": ((142.0, 15.0, 0.0), (266.0, 229.0, 0.0)),
    "south": ((393.0, 229.0, 180.0), (266.0, 15.0, 180.0)),
}
DIRECTIONS_DEG = tuple(range(0, 360, 45))  # compass, where the wind comes from
SPEEDS_MPS = (0.0, 4.0, 6.0, 8.0, 10.0)
ISSUE_WINDS = ((6.0, 100.0), (8.0, 100.0))  # (SIM_WIND_SPD m/s, from deg) in which issue 29's copter entered a building
GUST_SIGMA_MPS = 1.0  # per horizontal axis, RMS (the simulator's gusts)
WAY_TOL_M = 0.1  # a way counts as crossing when it comes this much nearer a zone than it must
FLIGHT_LIMIT_S = 150.0  # simulated seconds per flight (a flight that arrives stops there)


def streets() -> tuple[list[float], list[float]]:
    """Centre lines (E m, N m) of the streets, the domain's edge streets included."""
    xs = [EDGE_M + i * (LOT_M[0] + STREET_M) - STREET_M / 2 for i in range(NX + 1)]
    ys = [EDGE_M + j * (LOT_M[1] + STREET_M) - STREET_M / 2 for j in range(NY + 1)]
    w, h = domain_size()
    xs[0], xs[-1], ys[0], ys[-1] = EDGE_M / 2, w - EDGE_M / 2, EDGE_M / 2, h - EDGE_M / 2
    return xs, ys


def domain_size() -> tuple[float, float]:
    return (2 * EDGE_M + NX * LOT_M[0] + (NX - 1) * STREET_M, 2 * EDGE_M + NY * LOT_M[1] + (NY - 1) * STREET_M)


def _toml_value(v) -> str:
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def _table(name: str, d: dict) -> list[str]:
    return [f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in d.items()] + [""]


def city_toml(origin: tuple[float, float, float] | None = None) -> str:
    """The city as a config file: urban.toml's [origin] (or ``origin``: lat, lon deg, alt m), [nodes]
    (its street-intersection nodes replaced by this city's), [sigma] and [arcs]; the buildings; the
    routes as [[query]]."""
    urban = tomllib.loads((ROOT / "configs" / "urban.toml").read_text())
    w, h = domain_size()
    xs, ys = streets()
    o = urban["origin"] if origin is None else dict(zip(("lat_deg", "lon_deg", "alt_m"), map(float, origin)))
    out = _table("origin", o)
    out += _table("airspace", {"margin_m": MARGIN_M, "domain": [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]})
    k = 0
    for i in range(NX):
        for j in range(NY):
            x0, y0 = EDGE_M + i * (LOT_M[0] + STREET_M), EDGE_M + j * (LOT_M[1] + STREET_M)
            p = building(x0, y0, LOT_M[0], LOT_M[1], SHAPES[k % len(SHAPES)])
            k += 1
            out += ["[[airspace.polygon]]", f'name = "b{i}{j}"',
                    f"exterior = {_toml_value([list(c) for c in p.exterior.coords[:-1]])}"]
            if p.interiors:
                out.append(f"holes = {_toml_value([[list(c) for c in r.coords[:-1]] for r in p.interiors])}")
            out.append("")
    out += _table("nodes", {**urban["nodes"], "explicit": [[x, y] for x in xs for y in ys]})
    out += _table("sigma", urban["sigma"]) + _table("arcs", urban["arcs"])
    for name, (a, b) in ROUTES.items():
        out += ["[[query]]", f'name = "{name}"', f"from = {_toml_value(list(a))}", f"to = {_toml_value(list(b))}", ""]
    return "\n".join(out)


def write_city(folder: Path) -> Path:
    path = Path(folder) / "wind_city.toml"
    path.write_text(city_toml())
    return path


def winds(speeds=SPEEDS_MPS, directions=DIRECTIONS_DEG) -> list[tuple[float, float]]:
    """(speed m/s, from deg) of the grid: calm air once (a direction means nothing there), then each
    speed from each direction."""
    return [(0.0, 0.0)] * (0.0 in speeds) + [(float(s), float(d)) for s in speeds if s > 0 for d in directions]


# the tests' grid (CI and SITL): calm air, 8 directions x 4 and 6 m/s, issue 29's winds (6 and 8 m/s from
# 100°), flown without a wind estimate (the simulator's ArduCopter, as SITL's, reports none without EKF3 drag
# fusion): the companion flies them. At 8 and 10 m/s (5.7 and 7.1 m/s at the 30 m flown), flown so, 11 of
# 32 flights go more than half a margin deep and at 10 m/s two enter a building (python -m
# benchmarks.wind_grid --speeds 8,10); with the autopilot's wind estimate the companion's wind limit
# (max_wind_mps, 5 m/s) refuses those routes before take-off (test_wind_grid.py, test_ardupilot_wind.py).
# Issue 29's 6 m/s from 100° failed in the simulator until the gate sent a vehicle blown deep into a margin
# the least deep way out instead of nothing (north route 7.7 m into the margin, now 2.5 m).
# EKF3 drag fusion, with which ArduCopter estimates the wind (WIND) and the companion's wind limit can judge
# it: the values of ArduPilot's own autotest for its SITL quad (arducopter.py, DeadReckoningInWind). In
# SITL at 30 m in SIM_WIND_SPD 8 from 100° (5.66 m/s at that height) WIND said 5.8-6.0 m/s from 107°
DRAG_FUSION = {"EK3_DRAG_BCOEF_X": 9.5, "EK3_DRAG_BCOEF_Y": 9.5, "EK3_DRAG_MCOEF": 0.082}
TESTED_SPEEDS_MPS = (0.0, 4.0, 6.0)
KNOWN_FAILING: tuple[tuple[float, float], ...] = ()
GRID = winds(TESTED_SPEEDS_MPS) + [w for w in ISSUE_WINDS if w not in KNOWN_FAILING]


def wind_id(speed: float, from_deg: float) -> str:
    return "calm" if speed == 0 else f"{speed:g}mps_from{from_deg:03.0f}"


def wind_config(speed_mps: float, from_deg: float) -> WindConfig:
    """The grid's wind: SITL's SIM_WIND_SPD / SIM_WIND_DIR (its height profile: at 30 m, 0.71 of the
    speed) and the simulator's gusts, seeded by the wind."""
    return WindConfig.sitl(speed_mps, from_deg, gust_sigma_mps=GUST_SIGMA_MPS, gust_seed=int(1000 * speed_mps + from_deg))


def fly_route(cfg, graph, route: str, speed_mps: float, from_deg: float, **kw):
    """One flight of ``route`` in the grid's wind (``harness.fly``; ``kw`` goes to it)."""
    from harness import fly

    from cpgplan.poses import Pose2D

    a, b = ROUTES[route]
    return fly(cfg, graph, wind=wind_config(speed_mps, from_deg), start=Pose2D.from_compass(*a),
               goal=Pose2D.from_compass(*b), duration_s=kw.pop("duration_s", FLIGHT_LIMIT_S), **kw)


def way_crossings(zones, margin_m: float, vehicle_xy: np.ndarray, setpoint_xy: np.ndarray,
                  tol_m: float = WAY_TOL_M) -> tuple[np.ndarray, np.ndarray]:
    """Per pair (E, N m): does the straight way from the vehicle to the setpoint cross a zone or its
    margin, and the way's least distance (m) to a zone (``zones`` a shapely geometry).

    It crosses when it comes nearer a zone than the margin and than both its ends: a way out of a
    margin (a vehicle blown into it, sent to a point outside) starts in it without crossing it."""
    v, s = np.asarray(vehicle_xy, float).reshape(-1, 2), np.asarray(setpoint_xy, float).reshape(-1, 2)
    way = shapely.distance(zones, shapely.linestrings(np.stack([v, s], axis=1)))
    ends = np.minimum(shapely.distance(zones, shapely.points(v)), shapely.distance(zones, shapely.points(s)))
    return way < np.minimum(margin_m, ends) - tol_m, way


def ways(flight, zones) -> tuple[np.ndarray, np.ndarray]:
    """(vehicle, setpoint) ENU m about the config origin, (n, 2) each, for every position the companion
    sent after it had a position: the vehicle where its last GLOBAL_POSITION_INT put it, the setpoint
    decoded from the message fields (``benchmarks.montecarlo.sent_geodetic``), both with pymap3d."""
    veh, sp = [], []
    for m, seen in zip(flight.sent, flight.seen):
        got = sent_geodetic(m, flight.sim.ekf_origin) if seen is not None else None
        if got is not None:
            veh.append((seen.lat * 1e-7, seen.lon * 1e-7))
            sp.append(got[:2])
    if not sp:
        return np.zeros((0, 2)), np.zeros((0, 2))
    veh, sp = np.array(veh), np.array(sp)
    return zones.enu(veh[:, 0], veh[:, 1]), zones.enu(sp[:, 0], sp[:, 1])


def track_figures(zones, xy: np.ndarray, route: str) -> dict:
    """What a track (n, 2) E, N m about the config origin did among ``zones`` (an ``oracle.Zones``)."""
    dist = zones.distance(xy)
    pts = shapely.points(xy)
    in_margin = dist < zones.margin_m
    entries = int(np.count_nonzero(np.diff(np.concatenate([[False], in_margin]).astype(np.int8)) == 1))
    return {
        "final_to_goal_m": round(float(np.hypot(*(xy[-1] - np.array(ROUTES[route][1][:2])))), 1),
        "min_distance_m": round(float(dist.min()), 2),
        "samples_inside": int(shapely.intersects(zones.zones, pts).sum()),
        "samples_outside_domain": int((~shapely.contains(zones.domain, pts)).sum()),
        "margin_entries": entries,
        "max_margin_depth_m": round(max(0.0, zones.margin_m - float(dist.min())), 2),
    }


def figures(flight, zones, route: str, speed_mps: float, from_deg: float) -> dict:
    """What one flight did (see the module docstring); distances m, times s (simulated)."""
    states = [(e.data.get("from"), e.data.get("to")) for e in flight.events("state")]
    texts = [m.text for m in flight.sent if isinstance(m, M.StatusText)]
    veh, sp = ways(flight, zones)
    crossing, way = way_crossings(zones.zones, zones.margin_m, veh, sp)
    return {
        "wind": wind_id(speed_mps, from_deg), "speed_mps": speed_mps, "from_deg": from_deg, "route": route,
        "arrived": flight.companion.state is State.ARRIVED,
        "flight_s": round(float(flight.track[-1, 0]), 1),
        **track_figures(zones, flight.track[:, 1:], route),
        "hold_fly_changes": sum(1 for a, b in states if {a, b} == {"flying", "hold"}),
        "statustexts": len(texts),
        "blown_texts": sum("blown" in t for t in texts),
        "setpoints": len(sp),
        "ways_crossing": int(crossing.sum()),
        "min_way_distance_m": round(float(way.min()), 2) if len(way) else None,
        "max_setpoint_gap_m": round(float(np.hypot(*(sp - veh).T).max()), 1) if len(sp) else None,
    }


COLUMNS = (("wind", "wind", "{}"), ("route", "route", "{}"), ("arrived", "arr", "{}"), ("flight_s", "t s", "{:.0f}"),
           ("min_distance_m", "min dist m", "{:.2f}"), ("samples_inside", "inside", "{}"),
           ("margin_entries", "margin entries", "{}"), ("max_margin_depth_m", "deepest m", "{:.2f}"),
           ("hold_fly_changes", "hold<->fly", "{}"), ("statustexts", "STATUSTEXTs", "{}"),
           ("ways_crossing", "ways crossing", "{}"), ("max_setpoint_gap_m", "max gap m", "{}"))


def table(rows: list[dict]) -> str:
    """A markdown table of :func:`figures` rows."""
    cells = [[fmt.format(r[k]) if r.get(k) is not None else "-" for k, _, fmt in COLUMNS] for r in rows]
    head = [h for _, h, _ in COLUMNS]
    width = [max(len(h), *(len(c[i]) for c in cells)) if cells else len(h) for i, h in enumerate(head)]
    line = lambda c: "| " + " | ".join(x.ljust(w) for x, w in zip(c, width)) + " |"  # noqa: E731
    return "\n".join([line(head), "|" + "|".join("-" * (w + 2) for w in width) + "|"] + [line(c) for c in cells])


_WORKER: dict = {}  # per process: (config, graph, zones) of the files it was handed, loaded once


def fly_wind(config_path: str, graph_path: str, speed_mps: float, from_deg: float) -> list[dict]:
    """Both routes in one wind, in this process: their :func:`figures` rows (for :func:`fly_grid`)."""
    from oracle import read_zones

    from cpgplan.config import load_config
    from cpgplan.graph.storage import CoreGraph

    key = (config_path, graph_path)
    if _WORKER.get("key") != key:
        _WORKER.update(key=key, cfg=load_config(config_path), graph=CoreGraph.load(graph_path),
                       zones=read_zones(config_path))
    cfg, graph, zones = _WORKER["cfg"], _WORKER["graph"], _WORKER["zones"]
    rows = []
    for route in ROUTES:
        t = time.perf_counter()
        rows.append({**figures(fly_route(cfg, graph, route, speed_mps, from_deg), zones, route, speed_mps, from_deg),
                     "wall_s": round(time.perf_counter() - t, 2)})
    return rows


def fly_grid(config_path: Path, graph, grid, jobs: int = 2) -> dict[tuple[float, float], list[dict]]:
    """Every wind of ``grid`` flown (:func:`fly_wind`) in ``jobs`` processes: the lock-step flights are
    independent and deterministic, so the machine's cores share them. {(speed, from): rows}."""
    import multiprocessing
    import tempfile
    from concurrent.futures import ProcessPoolExecutor

    grid = list(grid)
    with tempfile.TemporaryDirectory() as tmp:
        graph_path = str(graph.save(Path(tmp) / "wind_city.cpg.npz"))
        args = [(str(config_path), graph_path, s, d) for s, d in grid]
        if jobs <= 1 or len(grid) <= 1:
            return {w: fly_wind(*a) for w, a in zip(grid, args)}
        with ProcessPoolExecutor(min(jobs, len(grid)), mp_context=multiprocessing.get_context("spawn")) as pool:
            return dict(zip(grid, pool.map(fly_wind, *zip(*args))))


def failures(row: dict, margin_m: float = MARGIN_M) -> list[str]:
    """What the CI grid asserts of one flight, as the reasons it fails (empty: it passes)."""
    out = []
    if row["samples_inside"]:
        out.append(f"{row['samples_inside']} track samples inside a building (least distance {row['min_distance_m']} m)")
    if row["max_margin_depth_m"] > margin_m / 2:
        out.append(f"{row['max_margin_depth_m']} m into the {margin_m:g} m margin (more than half of it)")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--speeds", help="SIM_WIND_SPD m/s, comma separated (default: the tests' grid, GRID)")
    ap.add_argument("--dirs", help="compass deg the wind comes from, comma separated (default: the tests' grid)")
    ap.add_argument("--routes", default=",".join(ROUTES), help="the routes to tabulate (both are flown)")
    ap.add_argument("--jobs", type=int, default=2, help="processes flying the winds (the flights are deterministic)")
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "wind_grid.json"))
    args = ap.parse_args(argv)
    import tempfile

    from cpgplan.config import load_config
    from cpgplan.graph.build import build_graph

    t0 = time.perf_counter()
    grid = GRID if args.speeds is None and args.dirs is None else winds(
        [float(v) for v in (args.speeds or ",".join(map(str, SPEEDS_MPS))).split(",")],
        [float(v) for v in (args.dirs or ",".join(map(str, DIRECTIONS_DEG))).split(",")])
    with tempfile.TemporaryDirectory() as tmp:
        path = write_city(Path(tmp))
        cfg = load_config(path)
        graph, _ = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, cfg.arcs)
        build_s = time.perf_counter() - t0
        flown = fly_grid(path, graph, grid, args.jobs)
    routes = args.routes.split(",")
    rows = [{**r, "fails": failures(r)} for w in grid for r in flown[w] if r["route"] in routes]
    print(table(rows))
    failed = sorted({r["wind"] for r in rows if r["fails"]})
    total = time.perf_counter() - t0
    print(f"\n{len(rows)} flights, {sum(bool(r['fails']) for r in rows)} failing ({', '.join(failed) or 'none'}); "
          f"graph {build_s:.1f} s, total {total:.1f} s wall")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"build_s": round(build_s, 1), "total_s": round(total, 1), "margin_m": MARGIN_M,
                               "gust_sigma_mps": GUST_SIGMA_MPS, "routes": ROUTES, "rows": rows}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
