"""Monte Carlo flights (issue 10, item 6): seeded lock-step flights with random missions and wind.

Run:  python -m benchmarks.montecarlo [--copter 50] [--plane 20] [--seed 1] [--verbose]
      python -m benchmarks.montecarlo --only copter:7 --verbose   # re-fly one flight

Each flight flies the companion in lock step with the internal simulator over loopback UDP
(``sitl_tests/harness.py::fly``): copters on ``configs/urban``, planes on ``configs/paper_2d``
with the paper's case 2 arcs (order 6, R >= 300 m, the graph the plane tests fly). Per flight,
a numpy Generator seeded with (seed, vehicle, index) draws a free start and goal (at least
``min_separation_m`` apart; pairs the planner cannot join are drawn again and counted), their
compass headings, a constant wind of 0-6 m/s from a random direction and seeded gusts; every
other flight also gets the paper's disturbance (-0.1 m per metre flown on east and north, with
the paper's tracker for copters: ``moving_pos_gain = 0``).

The flown track and every position the companion sent (SET_POSITION_TARGET_*, DO_REPOSITION,
decoded from the message fields: see :func:`sent_positions`) are checked against the zones read
straight from the TOML by ``sitl_tests/oracle.py`` (tomllib + shapely + pymap3d, nothing of
cpgplan or the companion). Incursions are track samples inside a zone or outside the domain
(counted apart); margin entries are samples closer than ``margin_m`` to a zone.

Prints a summary table (``--verbose``: one row per flight too) and writes out/montecarlo.json.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pymap3d
import shapely

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "sitl_tests") not in sys.path:
    sys.path.insert(0, str(ROOT / "sitl_tests"))

from companion import messages as M  # noqa: E402
from companion.core.base import HOVER_DEPARTURES, State  # noqa: E402
from companion.settings import CompanionSettings  # noqa: E402
from companion.sim.vehicles import CopterParams  # noqa: E402
from companion.sim.wind import WindConfig  # noqa: E402
from cpgplan.config import load_config  # noqa: E402
from cpgplan.graph.storage import CoreGraph  # noqa: E402
from cpgplan.poses import Pose2D  # noqa: E402
from cpgplan.query.planner import Planner  # noqa: E402
from cpgplan.query.results import QueryStatus  # noqa: E402

KINDS = ("copter", "plane")
MAX_WIND_MPS = 6.0
GUST_SIGMA_MPS = 1.0  # per axis RMS, as `companion sim --gust-seed` by default
MAX_DRAWS = 400  # start/goal draws per flight before giving up


@dataclass(frozen=True)
class Scenario:
    """One vehicle's Monte Carlo set-up."""

    kind: str
    config: Path
    graph_name: str  # cache name in out/sitl (shared with the SITL tests)
    build_flags: tuple[str, ...]
    settings: CompanionSettings
    dt_s: float
    free_extra_m: float  # start and goal at least margin + this from every zone
    edge_m: float  # ... and this far inside the domain
    min_separation_m: float
    paper_share: int  # every n-th flight (index % n == 0) also gets the paper's disturbance; 0: none

    def duration_s(self, length_m: float) -> float:
        return 120.0 + 3.0 * length_m / self.settings.cruise_speed_mps


SCENARIOS = {
    "copter": Scenario("copter", ROOT / "configs" / "urban.toml", "urban", (), CompanionSettings(), 0.02,
                       free_extra_m=5.0, edge_m=5.0, min_separation_m=300.0, paper_share=2),
    # as test_plane_profile_flies_the_paper_2d_mission_with_a_carrot; goals 150 m beyond the margin
    # so that the loiter circle (80 m) about the target stays clear of it
    "plane": Scenario("plane", ROOT / "configs" / "paper_2d.toml", "paper_2d_r300", ("--order", "6", "--min-radius", "300"),
                      CompanionSettings(profile="plane", cruise_speed_mps=20.0, target_tolerance_m=150.0,
                                        lat_accel_max_mps2=4.0), 0.05,
                      free_extra_m=150.0, edge_m=200.0, min_separation_m=1500.0, paper_share=2),
}


def load_graph(sc: Scenario) -> CoreGraph:
    """The scenario's graph, built with ``cpgplan build`` once and cached in out/sitl."""
    from flights import graph_for

    return CoreGraph.load(graph_for(sc.config, sc.graph_name, *sc.build_flags))


def flight_rng(seed: int, kind: str, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(KINDS.index(kind), index)))


def _connects(planner: Planner, start: Pose2D, copter: bool):
    """The planner's result from ``start`` as the companion's first replan gets it: a hovering
    copter also tries HOVER_DEPARTURES headings (companion.core)."""
    res = planner.replan(start)
    if copter and not res:
        for psi in np.linspace(-np.pi, np.pi, HOVER_DEPARTURES, endpoint=False):
            alt = planner.replan(Pose2D(start.east_m, start.north_m, float(psi)))
            if alt and (not res or alt.length_m < res.length_m):
                res = alt
    return res


def draw_mission(sc: Scenario, zones, planner: Planner, rng: np.random.Generator, index: int) -> dict:
    """Start, goal (free, far enough apart, joined by the planner) and wind for one flight."""
    x0, y0, x1, y1 = zones.domain.bounds
    need = zones.margin_m + sc.free_extra_m
    rejected = {"not_free": 0, "too_close": 0, "no_path": 0}
    for _ in range(MAX_DRAWS):
        pts = rng.uniform([x0, y0], [x1, y1], size=(2, 2))
        hdg = rng.uniform(0.0, 360.0, size=2)
        p = shapely.points(pts)
        edge = shapely.distance(zones.domain.exterior, p) * shapely.contains(zones.domain, p)
        if (zones.distance(pts) < need).any() or (edge < sc.edge_m).any():
            rejected["not_free"] += 1
            continue
        if np.hypot(*(pts[1] - pts[0])) < sc.min_separation_m:
            rejected["too_close"] += 1
            continue
        start, goal = Pose2D.from_compass(*pts[0], hdg[0]), Pose2D.from_compass(*pts[1], hdg[1])
        res = _connects(planner, start, sc.kind == "copter") if planner.set_goal(goal) is QueryStatus.OK else None
        if not res:
            rejected["no_path"] += 1
            continue
        break
    else:
        raise RuntimeError(f"no flyable start/goal pair in {MAX_DRAWS} draws ({rejected})")
    speed = float(rng.uniform(0.0, MAX_WIND_MPS))
    wind_from = float(rng.uniform(0.0, 360.0))  # compass, where the wind blows from
    gust_seed = int(rng.integers(2**31))
    paper = sc.paper_share > 0 and index % sc.paper_share == 0
    w = math.radians(wind_from)
    wind_enu = (-speed * math.sin(w), -speed * math.cos(w))
    return {"start": [round(float(v), 2) for v in (*pts[0], hdg[0])], "goal": [round(float(v), 2) for v in (*pts[1], hdg[1])],
            "start_pose": start, "goal_pose": goal, "planned_m": round(float(res.length_m), 1),
            "wind_mps": round(speed, 2), "wind_from_deg": round(wind_from, 1), "wind_enu_mps": wind_enu,
            "gust_sigma_mps": GUST_SIGMA_MPS, "gust_seed": gust_seed, "paper_disturbance": paper,
            "rejected_draws": rejected}


def sent_geodetic(m, ekf) -> tuple[float, float, float | None] | None:
    """(lat deg, lon deg, alt m MSL or None) of the horizontal position a message the companion sent
    asks for, read from its fields (None: not a position message). SET_POSITION_TARGET_LOCAL_NED x, y
    are metres about the EKF origin ``ekf`` (a GeoOrigin) in ArduPilot's spherical ``Location``
    arithmetic (``companion/ap_location.py``, the simulator's model, not the companion's ``frames.py``)."""
    from companion import ap_location as AL

    if isinstance(m, M.SetPositionTargetGlobalInt):
        return m.lat_int * 1e-7, m.lon_int * 1e-7, None
    if isinstance(m, M.SetPositionTargetLocalNed):
        lat_e7, lon_e7 = AL.offset((round(ekf.lat_deg * 1e7), round(ekf.lon_deg * 1e7)), float(m.x), float(m.y))
        return lat_e7 * 1e-7, lon_e7 * 1e-7, ekf.alt_m - float(m.z)
    if isinstance(m, M.CommandInt) and m.command == M.MAV_CMD_DO_REPOSITION:
        return m.x * 1e-7, m.y * 1e-7, None
    return None


def sent_positions(flight, zones) -> tuple[np.ndarray, float]:
    """(n, 2) ENU m about the config origin of every horizontal position the companion sent,
    decoded from the message fields, and the largest difference (m) between reading a
    LOCAL_NED setpoint as ArduCopter does and as the exact WGS84 tangent plane would.

    Latitude/longitude go to ENU with pymap3d (``oracle.Zones.enu``). SET_POSITION_TARGET_LOCAL_NED
    x, y are metres about the simulator's EKF origin in ArduPilot's spherical ``Location``
    arithmetic (``companion/ap_location.py``, the simulator's model, which the companion's
    ``frames.py`` does not use): that is where the autopilot flies to. Read with pymap3d's tangent
    plane instead, they are ~0.2 % off (about 1 m at 500 m from the origin)."""
    ekf = flight.sim.ekf_origin
    lat, lon, alt, tangent = [], [], [], []
    for m in flight.sent:
        got = sent_geodetic(m, ekf)
        if got is None:
            continue
        la, lo, al = got
        if isinstance(m, M.SetPositionTargetLocalNed):
            tangent.append((len(lat), pymap3d.ned2geodetic(m.x, m.y, m.z, ekf.lat_deg, ekf.lon_deg, ekf.alt_m)))
        lat.append(la)
        lon.append(lo)
        alt.append(zones.alt0 if al is None else al)
    if not lat:
        return np.zeros((0, 2)), 0.0
    xy = zones.enu(np.array(lat), np.array(lon), np.array(alt))
    diff = 0.0
    if tangent:
        k = np.array([i for i, _ in tangent])
        g = np.array([t for _, t in tangent], float)
        diff = float(np.hypot(*(zones.enu(g[:, 0], g[:, 1], g[:, 2]) - xy[k]).T).max())
    return xy, diff


def _pct(a, q):
    return round(float(np.percentile(a, q)), 1) if len(a) else None


def fly_one(sc: Scenario, cfg, graph, zones, planner: Planner, seed: int, index: int) -> dict:
    """One seeded flight; the record of what happened (see the module docstring)."""
    from harness import fly

    rng = flight_rng(seed, sc.kind, index)
    rec = {"vehicle": sc.kind, "index": index, "seed": [seed, sc.kind, index]}
    t0 = time.perf_counter()
    try:
        ms = draw_mission(sc, zones, planner, rng, index)
        rec.update({k: v for k, v in ms.items() if not k.endswith("_pose")})
        wind = WindConfig(paper_drift_per_m=-0.1 if ms["paper_disturbance"] else 0.0,
                          constant_enu_mps=ms["wind_enu_mps"], gust_sigma_mps=GUST_SIGMA_MPS, gust_seed=ms["gust_seed"])
        copter = CopterParams(moving_pos_gain=0.0) if ms["paper_disturbance"] else CopterParams()
        duration = sc.duration_s(ms["planned_m"])
        f = fly(cfg, graph, vehicle=sc.kind, wind=wind, copter=copter, settings=sc.settings, start=ms["start_pose"],
                goal=ms["goal_pose"], duration_s=duration, dt_s=sc.dt_s)
        rec.update(figures(sc, f, zones, ms["goal_pose"], duration))
    except Exception as e:  # a flight that raises is a result, not the end of the run
        rec["error"] = f"{type(e).__name__}: {e}"
        rec["traceback"] = traceback.format_exc()
    rec["wall_s"] = round(time.perf_counter() - t0, 1)
    return rec


def figures(sc: Scenario, f, zones, goal: Pose2D, duration_s: float) -> dict:
    comp = f.companion
    xy = f.track[:, 1:]
    dist = zones.distance(xy)
    pts = shapely.points(xy)
    in_zone = shapely.intersects(zones.zones, pts)
    outside = ~shapely.contains(zones.domain, pts)
    in_margin = dist < zones.margin_m
    entries = int(np.count_nonzero(np.diff(np.concatenate([[False], in_margin]).astype(np.int8)) == 1))
    final = float(np.hypot(*(xy[-1] - goal.xy)))
    tol = sc.settings.target_tolerance_m
    reps = f.events("replan")
    lat = np.array([e.data["latency_ms"] for e in reps if e.data["trigger"] != "start"])
    failed = [e for e in reps if e.data["status"] != "ok"]
    holds = [e for e in f.events("state") if e.data.get("to") == "hold"]
    triggers: dict[str, int] = {}
    for e in reps:
        triggers[e.data["trigger"]] = triggers.get(e.data["trigger"], 0) + 1
    sp, model_diff = sent_positions(f, zones)
    sp_dist = zones.distance(sp) if len(sp) else np.zeros(0)
    rec = {
        "arrived": bool(comp.state is State.ARRIVED and final <= tol + 1.0),
        "state": comp.state.value,
        "flight_time_s": round(float(f.track[-1, 0]), 1), "duration_s": round(duration_s, 1),
        "final_to_target_m": round(final, 2),
        "closest_to_target_m": round(float(np.hypot(*(xy - goal.xy).T).min()), 2),
        "flown_m": round(float(np.hypot(*np.diff(xy, axis=0).T).sum()), 1),
        "samples": len(xy),
        "incursions": int(zones.inside(xy).sum()),  # track samples in a zone or outside the domain
        "zone_samples": int(in_zone.sum()),
        "max_zone_depth_m": round(float(shapely.distance(zones.zones.boundary, pts[in_zone]).max()), 2) if in_zone.any() else 0.0,
        "first_in_zone_s": round(float(f.track[in_zone, 0][0]), 2) if in_zone.any() else None,
        "outside_domain_samples": int(outside.sum()),
        "max_outside_domain_m": round(float(shapely.distance(zones.domain.exterior, pts[outside]).max()), 2)
        if outside.any() else 0.0,
        "first_outside_domain_s": round(float(f.track[outside, 0][0]), 2) if outside.any() else None,
        "margin_samples": int(in_margin.sum()),
        "margin_entries": entries,
        "max_margin_depth_m": round(float(max(0.0, zones.margin_m - dist.min())), 2),
        "min_distance_to_zones_m": round(float(dist.min()), 2),
        "replans": len(reps), "replan_triggers": triggers,
        "failed_replans": len(failed),
        "failed_replan_reasons": sorted({f"{e.data['status']}: {e.data['reason']}"[:160] for e in failed}),
        "kept_trajectory": sum("keeping the current trajectory" in e.text for e in f.events("status")),
        "holds": len(holds), "hold_reasons": [e.data.get("reason", e.text) for e in holds],
        "setpoints_blocked": len(f.events("setpoint_blocked")),
        "setpoints_sent": len(sp),
        "setpoints_in_zone": int(zones.inside(sp).sum()) if len(sp) else 0,
        "setpoints_in_margin": int((sp_dist < zones.margin_m - 0.05).sum()),
        "min_setpoint_distance_to_zones_m": round(float(sp_dist.min()), 2) if len(sp) else None,
        "local_ned_tangent_plane_diff_m": round(model_diff, 3),
        "replan_ms_p50": _pct(lat, 50), "replan_ms_p99": _pct(lat, 99),
        "replan_ms": lat.round(2).tolist(),
    }
    if not rec["arrived"] or rec["margin_samples"] or rec["incursions"] or rec["setpoints_in_zone"]:
        # the story of the flight, for the report: everything but the routine replans
        rec["events"] = [f"{e.t_ns * 1e-9:7.2f} {e.kind}: {e.text}" for e in comp.events
                         if not (e.kind == "replan" and e.data["status"] == "ok" and e.data["trigger"] == "distance")]
        rec["events"] = rec["events"][:300]
    return rec


def summarize(kind: str, recs: list[dict], wall_s: float | None) -> dict:
    ok = [r for r in recs if "error" not in r]
    stretch = [r["flown_m"] / r["planned_m"] for r in ok if r.get("planned_m")]
    lat = np.concatenate([np.asarray(r["replan_ms"], float) for r in ok]) if ok else np.zeros(0)
    reps = [r["replans"] for r in ok]
    rejected = {k: sum(r.get("rejected_draws", {}).get(k, 0) for r in recs) for k in ("not_free", "too_close", "no_path")}
    return {
        "vehicle": kind, "flights": len(recs), "errors": len(recs) - len(ok),
        "arrived": sum(r["arrived"] for r in ok),
        "paper_disturbance": sum(r.get("paper_disturbance", False) for r in recs),
        "incursions": sum(r["incursions"] for r in ok),
        "flights_with_incursions": sum(r["incursions"] > 0 for r in ok),
        "zone_samples": sum(r["zone_samples"] for r in ok),
        "flights_in_zone": sum(r["zone_samples"] > 0 for r in ok),
        "max_zone_depth_m": max((r["max_zone_depth_m"] for r in ok), default=None),
        "outside_domain_samples": sum(r["outside_domain_samples"] for r in ok),
        "flights_outside_domain": sum(r["outside_domain_samples"] > 0 for r in ok),
        "max_outside_domain_m": max((r["max_outside_domain_m"] for r in ok), default=None),
        "setpoints_in_zone": sum(r["setpoints_in_zone"] for r in ok),
        "setpoints_in_margin": sum(r["setpoints_in_margin"] for r in ok),
        "flights_with_margin_entries": sum(r["margin_samples"] > 0 for r in ok),
        "margin_entries": sum(r["margin_entries"] for r in ok),
        "max_margin_depth_m": max((r["max_margin_depth_m"] for r in ok), default=None),
        "min_distance_to_zones_m": min((r["min_distance_to_zones_m"] for r in ok), default=None),
        "replans_median": float(np.median(reps)) if reps else None, "replans_max": max(reps, default=None),
        "failed_replans": sum(r["failed_replans"] for r in ok), "holds": sum(r["holds"] for r in ok),
        "setpoints_blocked": sum(r["setpoints_blocked"] for r in ok),
        "replan_ms_p50": _pct(lat, 50), "replan_ms_p99": _pct(lat, 99),
        "stretch_median": round(float(np.median(stretch)), 2) if stretch else None,
        "stretch_max": round(float(max(stretch)), 2) if stretch else None,
        "rejected_draws": rejected, "wall_s": round(wall_s, 1) if wall_s is not None else None,
    }


def summaries(kind: str, recs: list[dict], wall_s: float) -> list[dict]:
    """The vehicle's summary, then its flights with wind and gusts only and with the paper's disturbance too."""
    out = [summarize(kind, recs, wall_s)]
    for paper, label in ((False, "wind+gusts"), (True, "+paper")):
        part = [r for r in recs if r.get("paper_disturbance", False) is paper]
        if part and len(part) < len(recs):
            out.append(summarize(f"  {label}", part, None))
    return out


def _fmt(v, nd=1):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def summary_table(sums: list[dict]) -> str:
    cols = [("vehicle", "vehicle"), ("flights", "flights"), ("errors", "err"), ("arrived", "arrived"),
            ("inc", "incursions: zone flights/samples/depth m"), ("out", "outside domain: flights/samples/m"),
            ("sp", "setpoints in zone/margin"),
            ("flights_with_margin_entries", "margin flights"), ("max_margin_depth_m", "max depth m"),
            ("min_distance_to_zones_m", "min dist m"), ("stretch", "flown/planned med/max"),
            ("replans", "replans med/max"), ("failed_replans", "failed"),
            ("holds", "holds"), ("setpoints_blocked", "blocked"), ("lat", "replan ms p50/p99"), ("wall_s", "wall s")]
    rows = []
    for s in sums:
        row = []
        for key, _ in cols:
            if key == "replans":
                row.append(f"{_fmt(s['replans_median'], 0)}/{_fmt(s['replans_max'])}")
            elif key == "inc":
                row.append(f"{s['flights_in_zone']}/{s['zone_samples']}/{_fmt(s['max_zone_depth_m'], 2)}")
            elif key == "out":
                row.append(f"{s['flights_outside_domain']}/{s['outside_domain_samples']}/{_fmt(s['max_outside_domain_m'], 2)}")
            elif key == "sp":
                row.append(f"{s['setpoints_in_zone']}/{s['setpoints_in_margin']}")
            elif key == "stretch":
                row.append(f"{_fmt(s['stretch_median'], 2)}/{_fmt(s['stretch_max'], 2)}")
            elif key == "lat":
                row.append(f"{_fmt(s['replan_ms_p50'])}/{_fmt(s['replan_ms_p99'])}")
            elif key in ("max_margin_depth_m", "min_distance_to_zones_m"):
                row.append(_fmt(s[key], 2))
            else:
                row.append(_fmt(s[key]))
        rows.append(row)
    return _table([h for _, h in cols], rows)


def flight_table(recs: list[dict]) -> str:
    head = ["flight", "start e,n,hdg", "goal e,n,hdg", "wind m/s@from", "paper", "arrived", "time s", "final m",
            "flown/planned m",
            "zone n/depth m", "out n/m", "margin n/depth m", "min dist m", "replans/failed", "holds", "blocked", "p50/p99 ms"]
    rows = []
    for r in recs:
        tag = f"{r['vehicle']}:{r['index']}"
        if "start" not in r:
            rows.append([tag, "-", "-", "-", "-", "ERROR", r.get("error", "")[:60]] + [""] * (len(head) - 7))
            continue
        mission = [tag, "{:.0f},{:.0f},{:.0f}".format(*r["start"]), "{:.0f},{:.0f},{:.0f}".format(*r["goal"]),
                   f"{r['wind_mps']:.1f}@{r['wind_from_deg']:.0f}", "yes" if r["paper_disturbance"] else "no"]
        if "error" in r:
            rows.append(mission + ["ERROR", r["error"][:60]] + [""] * (len(head) - 7))
            continue
        rows.append(mission + [
            "yes" if r["arrived"] else f"NO ({r['state']})", _fmt(r["flight_time_s"]), _fmt(r["final_to_target_m"]),
            f"{r['flown_m']:.0f}/{r['planned_m']:.0f}", f"{r['zone_samples']}/{r['max_zone_depth_m']:.2f}",
            f"{r['outside_domain_samples']}/{r['max_outside_domain_m']:.2f}",
            f"{r['margin_entries']}/{r['max_margin_depth_m']:.2f}", _fmt(r["min_distance_to_zones_m"], 2),
            f"{r['replans']}/{r['failed_replans']}", str(r["holds"]), str(r["setpoints_blocked"]),
            f"{_fmt(r['replan_ms_p50'])}/{_fmt(r['replan_ms_p99'])}"])
    return _table(head, rows)


def _table(head: list[str], rows: list[list[str]]) -> str:
    w = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    lines = ["| " + " | ".join(h.ljust(w[i]) for i, h in enumerate(head)) + " |",
             "|" + "|".join("-" * (x + 2) for x in w) + "|"]
    lines += ["| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(r)) + " |" for r in rows]
    return "\n".join(lines)


class Setup:
    """A scenario's config, graph, oracle zones and pre-check planner, loaded once."""

    def __init__(self, kind: str, cfg=None, graph: CoreGraph | None = None):
        """``cfg``, ``graph``: the scenario's, already loaded (the test fixtures'); else from out/sitl."""
        from oracle import read_zones

        self.sc = SCENARIOS[kind]
        self.cfg = cfg if cfg is not None else load_config(self.sc.config)
        self.graph = graph if graph is not None else load_graph(self.sc)
        self.zones = read_zones(self.sc.config)
        self.planner = Planner(self.graph)

    def fly(self, seed: int, index: int) -> dict:
        return fly_one(self.sc, self.cfg, self.graph, self.zones, self.planner, seed, index)


def run(kind: str, indices, seed: int, progress: bool = True) -> tuple[list[dict], float]:
    """Fly ``kind`` flights ``indices`` with ``seed``: (records, wall s incl. loading the graph)."""
    t0 = time.perf_counter()
    setup = Setup(kind)
    recs = []
    bar = _progress(len(indices), kind) if progress else None
    for i in indices:
        r = setup.fly(seed, i)
        recs.append(r)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(arrived=sum(x.get("arrived", False) for x in recs),
                            incursions=sum(x.get("incursions", 0) for x in recs),
                            errors=sum("error" in x for x in recs))
    if bar is not None:
        bar.close()
    return recs, time.perf_counter() - t0


def _progress(total: int, desc: str):
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        class _Counter:
            n = 0

            def update(self, k):
                self.n += k
                print(f"{desc}: {self.n}/{total}", file=sys.stderr, flush=True)

            def set_postfix(self, **kw):
                pass

            def close(self):
                pass

        return _Counter()
    return tqdm(total=total, desc=desc, unit="flight", file=sys.stderr)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--copter", type=int, default=50, help="copter flights on configs/urban (default 50)")
    ap.add_argument("--plane", type=int, default=20, help="plane flights on paper_2d, R >= 300 m (default 20)")
    ap.add_argument("--seed", type=int, default=1, help="master seed (default 1)")
    ap.add_argument("--only", action="append", default=[], metavar="VEHICLE:INDEX",
                    help="fly only these flights of the seed (e.g. copter:7), repeatable")
    ap.add_argument("--out", default=str(ROOT / "out" / "montecarlo.json"), help="JSON to write")
    ap.add_argument("--verbose", action="store_true", help="also print one row per flight")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    plan = {"copter": list(range(a.copter)), "plane": list(range(a.plane))}
    if a.only:
        plan = {k: [] for k in KINDS}
        for item in a.only:
            kind, _, idx = item.partition(":")
            if kind not in KINDS or not idx.isdigit():
                ap.error(f"--only wants VEHICLE:INDEX with VEHICLE in {KINDS}, got {item!r}")
            plan[kind].append(int(idx))
    t_all = time.perf_counter()
    sums, flights = [], []
    for kind in KINDS:
        if not plan[kind]:
            continue
        recs, wall = run(kind, plan[kind], a.seed, progress=not a.no_progress)
        flights += recs
        sums += summaries(kind, recs, wall)
    wall_all = time.perf_counter() - t_all
    print(f"Monte Carlo flights, seed {a.seed} (lock step, internal simulator; wind 0-{MAX_WIND_MPS:g} m/s + gusts "
          f"{GUST_SIGMA_MPS:g} m/s RMS, every other flight with the paper's disturbance)")
    print(summary_table(sums))
    for s in sums:
        if s["wall_s"] is not None:
            print(f"{s['vehicle']}: start/goal draws rejected: {s['rejected_draws']}")
    print(f"wall time {wall_all:.0f} s")
    if a.verbose:
        print()
        print(flight_table(flights))
    notable = [r for r in flights if "error" in r or not r["arrived"] or r["margin_samples"] or r["incursions"]
               or r["setpoints_in_zone"]]
    for r in notable:
        print(f"\n{r['vehicle']}:{r['index']} seed {r['seed']}: " + (f"ERROR {r['error']}" if "error" in r else
              f"arrived={r['arrived']} state={r['state']} incursions={r['incursions']} margin samples={r['margin_samples']}"
              f" depth={r['max_margin_depth_m']} m") + f"  start {r.get('start')} goal {r.get('goal')} wind "
              f"{r.get('wind_mps')} m/s from {r.get('wind_from_deg')} paper={r.get('paper_disturbance')}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"seed": a.seed, "wall_s": round(wall_all, 1), "summary": sums,
                               "flights": [replace_none(r) for r in flights]}, indent=1))
    print(f"wrote {out}")
    return 0


def replace_none(r: dict) -> dict:
    """JSON-ready copy (tuples to lists)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in r.items()}


if __name__ == "__main__":
    raise SystemExit(main())
