"""Every latency figure of the planner and the loop in one run, against its target (issue 27).

Run:  python -m benchmarks.bench_latency [--runs 3] [--random 3] [--city 5] [--loop-seconds 75]

Graphs (built once into ``out/bench_latency/`` and reused, as a user's stored graph would be):

* ``urban``, ``paper_2d`` and ``paper_3d``: the shipped configs;
* ``paper_2d R300``: paper_2d's airspace and rules with order-6 QP arcs, R = 300 m;
* ``random-K``: airspaces not in the repo, drawn from seed K (1–4 zones of random shape — circles
  and star polygons — and size in paper_2d's 9 × 8 km square) with the ``R300`` rules;
* ``city-N`` (with ``--city N``): an N × N block city of :mod:`benchmarks.cityblocks`.

For each 2-D graph, in this process after the planner's first query: the first query of a new
``Planner`` (graph file opened, planner made, one query), full queries (new start and goal) p50 /
p99, and replans to a cached goal from poses near the route every 50 m with a 3 m error, as the
companion makes them, p50 / p99. For 3-D: a leg with a new goal and the cached-goal replan. In
child processes: ``cpgplan plan`` one-shot (wall and its ``query_ms``), and the same with an empty
numba cache (``NUMBA_CACHE_DIR``), and with a cache the warm-up of ``cpgplan build`` filled (the first
query after an install and a build). The loop: the urban and
3-D flights of :mod:`benchmarks.bench_companion` on the wall clock (in-flight replans, setpoint
jitter). The urban build (2 workers) is timed each run.

With ``--runs N`` every figure is measured N times and the table gives the median of the runs
(each run's value is in the JSON, with the machine's load average before it). Writes
``benchmarks/results/latency.json`` and ``latency.png`` (the distributions per graph).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "out" / "bench_latency"
RESULTS = ROOT / "benchmarks" / "results"
REPLAN_SPACING_M = 50.0  # the companion's replan distance
REPLAN_ERROR_M = 3.0  # the vehicle's distance from the route at a replan (1 σ, each axis)

# (figure, key, graphs it is read from, target, unit): the table, one place
TARGETS = [
    ("replan to a cached goal, p99", "replan_ms_p99", ("urban", "paper_2d"), 1.0, "ms"),
    ("full query (new goal), paper_2d p99", "query_ms_p99", ("paper_2d",), 15.0, "ms"),
    ("replan to a cached goal, R = 300 m QP graph, p99", "replan_ms_p99", ("paper_2d R300",), 5.0, "ms"),
    ("full query, R = 300 m graphs of random airspaces, p50", "query_ms_p50", ("random-*",), 50.0, "ms"),
    ("full query, R = 300 m graphs of random airspaces, p99", "query_ms_p99", ("random-*",), 50.0, "ms"),
    ("full query, city graph, p50", "query_ms_p50", ("city-*",), 20.0, "ms"),
    ("first query of a new Planner", "first_query_s", ("paper_2d R300", "random-*", "city-*"), 0.3, "s"),
    ("`cpgplan plan` one-shot, wall", "oneshot_wall_s", ("paper_2d R300", "city-*"), 1.0, "s"),
    ("first query after an install and a build (`cpgplan plan`, the cache the build's warm-up filled), wall",
     "fresh_wall_s", ("urban",), 1.0, "s"),
    ("  the same without the warm-up (empty numba cache: it compiles), wall", "cold_wall_s", ("urban",), None, "s"),
    ("3-D leg query with a new goal, p50", "leg_ms_p50", ("paper_3d",), 10.0, "ms"),
    ("3-D replan to a cached goal, p99", "replan_ms_p99", ("paper_3d",), 5.0, "ms"),
    ("in-flight replan inside the loop, urban, p99", "loop_replan_ms_p99", ("loop urban",), 5.0, "ms"),
    ("in-flight replan inside the loop, 3-D, p99", "loop_replan_ms_p99", ("loop paper_3d",), 5.0, "ms"),
    ("setpoint jitter, p99", "setpoint_jitter_ms_p99", ("loop urban", "loop paper_3d"), 2.0, "ms"),
    ("urban build, 2 workers", "build_s", ("urban build",), 3.0, "s"),
]


# -- graphs ---------------------------------------------------------------------------------
def random_airspace(seed: int, base_cfg):
    """An airspace not in the repo: 1–4 zones of random shape and size, apart by twice the margin,
    in ``base_cfg``'s domain (ENU m), none within 400 m of the domain's edge."""
    from shapely.geometry import Point, Polygon

    from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone

    rng = np.random.default_rng(seed)
    air = base_cfg.airspace
    x0, y0, x1, y1 = air.domain.bounds
    shapes, zones = [], []
    n = int(rng.integers(1, 5))
    while len(zones) < n:
        r = float(rng.uniform(250.0, 1300.0))
        c = rng.uniform([x0 + r + 400, y0 + r + 400], [x1 - r - 400, y1 - r - 400])
        if rng.random() < 0.4:
            shape = Point(c).buffer(r, 64)
            zone = CircleZone(float(c[0]), float(c[1]), r, f"c{len(zones)}")
        else:  # a star polygon: k vertices at random radii
            k = int(rng.integers(4, 10))
            a = np.sort(rng.uniform(0, 2 * np.pi, k))
            rr = r * rng.uniform(0.45, 1.0, k)
            shape = Polygon(np.column_stack([c[0] + rr * np.cos(a), c[1] + rr * np.sin(a)]))
            if not shape.is_valid or shape.area < 1e4:
                continue
            zone = PolygonZone(shape, f"p{len(zones)}")
        if any(shape.distance(s) < 2 * air.margin_m + 100 for s in shapes):
            continue
        shapes.append(shape)
        zones.append(zone)
    polys = tuple(z for z in zones if isinstance(z, PolygonZone))
    circles = tuple(z for z in zones if isinstance(z, CircleZone))
    return Airspace(air.origin, air.domain, polys, circles, air.margin_m)


def configs(n_random: int, city: int) -> dict:
    """name → config (a :class:`cpgplan.config.PlannerConfig`) of every graph of the benchmark."""
    from benchmarks.cityblocks import city as city_blocks
    from cpgplan.arcs.cubic import ArcSettings
    from cpgplan.config import load_config

    paper = load_config(ROOT / "configs" / "paper_2d.toml")
    r300 = dataclasses.replace(paper, arcs=ArcSettings(order=6, min_radius_m=300.0), queries=())
    out = {"urban": load_config(ROOT / "configs" / "urban.toml"), "paper_2d": paper, "paper_2d R300": r300}
    for k in range(n_random):
        out[f"random-{k}"] = dataclasses.replace(r300, airspace=random_airspace(k, paper))
    if city:
        out[f"city-{city}"] = city_blocks(city)[1]
    out["paper_3d"] = load_config(ROOT / "configs" / "paper_3d.toml")
    return out


def graph_file(name: str, cfg) -> Path:
    """The stored graph of ``cfg``: built into the cache the first time (or when its config changed)."""
    from cpgplan.graph.build import cached_graph

    path = CACHE / (name.replace(" ", "_") + ".cpg.npz")
    cached_graph(cfg, path, progress=True, log=lambda m: print(f"  {m}", flush=True))
    return path


# -- measurements -------------------------------------------------------------------------
def free_poses(graph, n: int, rng) -> list:
    """``n`` random poses (2-D or 3-D) at least 100 m from every zone margin, random headings."""
    from cpgplan.poses import Pose2D, Pose3D

    three_d = getattr(graph, "dims", 2) == 3
    air = graph.airspace.base if three_d else graph.airspace
    x0, y0, x1, y1 = air.domain.bounds
    out = []
    while len(out) < n:
        if three_d:
            a3 = graph.airspace
            p = rng.uniform([x0, y0, a3.floor_m], [x1, y1, a3.ceiling_m], (4 * n, 3))
            p = p[a3.clearance_3d(p) > 100.0]
            out += [Pose3D(*q, a) for q, a in zip(p.tolist(), rng.uniform(-np.pi, np.pi, len(p)))]
        else:
            p = rng.uniform([x0, y0], [x1, y1], (4 * n, 2))
            p = p[air.clearance(p) > min(100.0, 0.02 * np.hypot(x1 - x0, y1 - y0))]
            out += [Pose2D(*q, a) for q, a in zip(p.tolist(), rng.uniform(-np.pi, np.pi, len(p)))]
    return out[:n]


def near_route(traj, n: int, rng) -> list:
    """``n`` poses near ``traj`` every ``REPLAN_SPACING_M``, off it by ``REPLAN_ERROR_M``, heading along it."""
    from cpgplan.poses import Pose2D, Pose3D

    s = traj.sample_s(REPLAN_SPACING_M)[:-1]
    pts, psi = traj.position(s), traj.psi(s)
    out = []
    for _ in range(n):
        k = int(rng.integers(len(s)))
        e = rng.normal(0.0, REPLAN_ERROR_M, pts.shape[1])
        p = pts[k] + (e if pts.shape[1] == 2 else e * [1, 1, 0.3])
        out.append((Pose2D if pts.shape[1] == 2 else Pose3D)(*p.tolist(), float(psi[k] + rng.normal(0, 0.1))))
    return out


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a, float), q)) if len(a) else float("nan")


def planner_figures(path: Path, n_queries: int, n_replans: int, seed: int) -> dict:
    """In-process figures of one stored graph: first query, full queries, cached-goal replans."""
    from cpgplan.graph.storage3d import load_graph
    from cpgplan.query.planner3d import planner_for

    rng = np.random.default_rng(seed)
    t = time.perf_counter()
    graph = load_graph(path)
    pl = planner_for(graph)
    poses = free_poses(graph, 2 * n_queries + 2, rng)
    first = pl.plan(poses[0], poses[1])
    row = {"first_query_s": time.perf_counter() - t, "first_ok": bool(first)}
    three_d = getattr(graph, "dims", 2) == 3
    full, ok, routes = [], 0, []
    for a, b in zip(poses[2::2], poses[3::2]):
        if three_d:
            pl._goal = None  # a leg with a new goal each time
        r = pl.plan(a, b)
        full.append(r.query_ms)
        ok += bool(r)
        if r and len(routes) < 3:
            routes.append((a, b, r.trajectory))
    key = "leg_ms" if three_d else "query_ms"
    row.update({f"{key}_p50": pct(full, 50), f"{key}_p99": pct(full, 99), f"{key}_all": full, "queries_ok": ok,
                "queries": len(full)})
    rep = []
    for _, b, traj in routes:  # the companion's case: one goal, replans from near the route
        pl.set_goal(b)
        pl.replan(near_route(traj, 1, rng)[0])  # (the goal's distance table, made once per goal)
        for p in near_route(traj, n_replans // max(len(routes), 1), rng):
            rep.append(pl.replan(p).query_ms)
    row.update({"replan_ms_p50": pct(rep, 50), "replan_ms_p99": pct(rep, 99), "replan_ms_all": rep})
    row["_poses"] = [poses[2], poses[3]]
    return row


def pose_arg(p) -> str:
    """A pose as ``cpgplan plan`` takes it: E,N[,U],HDG (compass degrees)."""
    parts = [p.east_m, p.north_m] + ([p.up_m] if hasattr(p, "up_m") else []) + [p.heading_deg]
    return ",".join(f"{v:.3f}" for v in parts)


def oneshot(path: Path, a, b, numba_cache: str | None = None) -> dict:
    """``cpgplan plan`` in a child process: wall time and the query time it prints."""
    exe = Path(sys.executable).with_name("cpgplan")
    cmd = ([str(exe)] if exe.exists() else [sys.executable, "-m", "cpgplan.cli"]) + [
        "plan", str(path), "--from", pose_arg(a), "--to", pose_arg(b), "--json"]
    env = dict(os.environ)
    if numba_cache is not None:
        env["NUMBA_CACHE_DIR"] = numba_cache
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t
    try:
        q = json.loads(p.stdout)["query_ms"]
    except (ValueError, KeyError, TypeError):
        q = float("nan")
    return {"wall_s": wall, "query_ms": q, "rc": p.returncode}


def loop_figures(config: Path, seconds: float) -> dict:
    """bench_companion's flight on the wall clock → in-flight replans and setpoint jitter."""
    from benchmarks import bench_companion

    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "loop.json"
        bench_companion.main(["--config", str(config), "--seconds", str(seconds), "--out", str(out)])
        r = json.loads(out.read_text())
    return {"loop_replan_ms_p50": r["replan_ms_p50"], "loop_replan_ms_p99": r["replan_ms_p99"],
            "setpoint_jitter_ms_p99": r["setpoint_jitter_ms_p99"], "replans_in_flight": r["replans_in_flight"]}


def build_figure(cfg) -> dict:
    from cpgplan.graph.build import build_graph

    t = time.perf_counter()
    build_graph(cfg.airspace, cfg.nodes, cfg.sigma, cfg.arcs, workers=2, cost=cfg.cost)
    return {"build_s": time.perf_counter() - t}


def one_run(files: dict, cfgs: dict, a, seed: int) -> dict:
    """Every figure once → {row name: {key: value}}."""
    rows = {"load_avg_1m_before": os.getloadavg()[0]}
    for name, path in files.items():
        print(f"  {name}: queries", flush=True)
        r = planner_figures(path, a.queries, a.replans, seed)
        s, g = r.pop("_poses")
        if name in ("urban", "paper_2d R300") or name.startswith("city-"):
            o = oneshot(path, s, g)
            r.update(oneshot_wall_s=o["wall_s"], oneshot_query_ms=o["query_ms"])
        if name == "urban":
            with tempfile.TemporaryDirectory() as empty:
                c = oneshot(path, s, g, numba_cache=empty)
            with tempfile.TemporaryDirectory() as fresh:  # what `cpgplan build` leaves: its warm-up child's cache
                subprocess.run([sys.executable, "-m", "cpgplan.query.warm", "--quiet"], check=True,
                               env={**os.environ, "NUMBA_CACHE_DIR": fresh})
                f = oneshot(path, s, g, numba_cache=fresh)
            r.update(cold_wall_s=c["wall_s"], cold_query_ms=c["query_ms"], fresh_wall_s=f["wall_s"],
                     fresh_query_ms=f["query_ms"])
        rows[name] = r
    if a.loop_seconds > 0:
        for name in ("urban", "paper_3d"):
            print(f"  loop {name}: {a.loop_seconds:g} s of flight", flush=True)
            rows[f"loop {name}"] = loop_figures(ROOT / "configs" / f"{name}.toml", a.loop_seconds)
    if not a.no_build:
        print("  urban build", flush=True)
        rows["urban build"] = build_figure(cfgs["urban"])
    return rows


def _matching(rows: dict, patterns) -> list[str]:
    return [n for n in rows if isinstance(rows[n], dict)
            and any(n == p or (p.endswith("*") and n.startswith(p[:-1])) for p in patterns)]


def summary(runs: list[dict]) -> list[dict]:
    """The issue's figures: the median over runs of the worst matching graph's value."""
    out = []
    for label, key, graphs, target, unit in TARGETS:
        per_run = []
        for rows in runs:
            vals = [rows[n][key] for n in _matching(rows, graphs) if key in rows[n]]
            vals = [v for v in vals if np.isfinite(v)]
            if vals:
                per_run.append(max(vals))
        if not per_run:
            continue
        med = float(np.median(per_run))
        out.append({"figure": label, "key": key, "graphs": list(graphs), "target": target, "unit": unit,
                    "median_of_runs": med, "runs": per_run, "met": None if target is None else med <= target})
    return out


def plot(runs: list[dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = runs[-1]
    names = [n for n in rows if isinstance(rows[n], dict) and ("query_ms_all" in rows[n] or "leg_ms_all" in rows[n])]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharey=False)
    for ax, key, title in ((axes[0], "query", "full query (new start and goal)"),
                           (axes[1], "replan", "replan to a cached goal (near the route)")):
        data = [rows[n].get(f"{key}_ms_all") or rows[n].get("leg_ms_all") if key == "query"
                else rows[n]["replan_ms_all"] for n in names]
        data = [np.maximum(np.asarray(d, float), 1e-3) for d in data]
        ax.boxplot(data, whis=(1, 99), showfliers=True, flierprops={"markersize": 3})
        ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right")
        ax.set_yscale("log")
        ax.set_ylabel("ms (box: quartiles; whiskers: p1–p99)")
        ax.set_title(title)
        ax.grid(True, which="both", axis="y", alpha=0.3)
    for label, key, graphs, target, _ in TARGETS:
        if target is None:
            continue
        ax = axes[0] if key.startswith(("query", "leg")) else axes[1] if key == "replan_ms_p99" else None
        if ax is None:
            continue
        for n in _matching(rows, graphs):
            if n in names:
                i = names.index(n) + 1
                ax.hlines(target, i - 0.4, i + 0.4, colors="tab:red", linestyles="--", linewidth=1)
    fig.suptitle("bench_latency: per-graph latency distributions (red: the issue's target)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=1, help="measure every figure this many times (median reported)")
    ap.add_argument("--random", type=int, default=3, help="random airspaces (R = 300 m graphs)")
    ap.add_argument("--city", type=int, default=0, metavar="N", help="also an N x N block city (5: 10 M arcs)")
    ap.add_argument("--queries", type=int, default=60, help="full queries per graph")
    ap.add_argument("--replans", type=int, default=300, help="cached-goal replans per graph")
    ap.add_argument("--loop-seconds", type=float, default=75.0, help="wall seconds of each loop flight (0: none)")
    ap.add_argument("--no-build", action="store_true", help="leave out the urban build time")
    ap.add_argument("--out", default=str(RESULTS / "latency.json"))
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.error("--runs must be at least 1")
    cfgs = configs(a.random, a.city)
    print(f"graphs (cached in {CACHE.relative_to(ROOT)}):", flush=True)
    files = {n: graph_file(n, c) for n, c in cfgs.items()}
    runs = []
    for k in range(a.runs):
        print(f"run {k + 1} of {a.runs} (load average {os.getloadavg()[0]:.2f})", flush=True)
        runs.append(one_run(files, cfgs, a, seed=k))
    table = summary(runs)
    w = max(len(t["figure"]) for t in table)
    print(f"\n{'figure':<{w}}  {'median':>9}  {'target':>7}  met  runs")
    for t in table:
        target = f"{t['target']:>5g} {t['unit']:<2}" if t["target"] is not None else " " * 8
        met = {True: "yes", False: "NO ", None: "   "}[t["met"]]
        print(f"{t['figure']:<{w}}  {t['median_of_runs']:>7.3g} {t['unit']:<2} {target}  {met}  "
              + ", ".join(f"{v:.3g}" for v in t["runs"]))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    strip = [{n: ({k: v for k, v in r.items() if not k.endswith("_all")} if isinstance(r, dict) else r)
              for n, r in rows.items()} for rows in runs]
    out.write_text(json.dumps({"cores": os.cpu_count(), "summary": table, "runs": strip,
                               "distributions_last_run": {n: {k: v for k, v in r.items() if k.endswith("_all")}
                                                          for n, r in runs[-1].items() if isinstance(r, dict)}},
                              indent=1))
    print(f"wrote {out} and {plot(runs, out.with_suffix('.png'))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
