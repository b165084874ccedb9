"""City-scale benchmark (issue 13): graphs of growing size, built, stored, opened and queried.

Graphs: block cities from :mod:`benchmarks.cityblocks` (``configs/urban.toml``'s node, Σ and arc
rules), plus the real city of 718 OpenStreetMap buildings in Bucaramanga from the shared data.
For each: build time (local pool; with ``--dask`` also a dask.distributed LocalCluster),
bytes per arc on disk, open time, open + first query, full query (A*) p50, the whole-graph
Dijkstra a query used to cost (scipy, for reference), cached-goal replan p50/p99, and pop-up
zone latency (zone given → new path). Prints a table, writes ``benchmarks/results/scale.json``
and a log-log plot ``benchmarks/results/scale.png`` of each cost against the number of arcs.

    python -m benchmarks.bench_scale                 # 2, 4, 7 blocks a side, the real city, the R = 300 m graph
    python -m benchmarks.bench_scale --sizes 2 5 7 10 --dask
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from shapely.geometry import box

RESULTS = Path(__file__).resolve().parent / "results"
REAL_CITY = "osm_buildings_bucaramanga_heights.geojson"
QUERIES = 30  # random full queries per graph
REPLANS = 200  # cached-goal replans per graph
POPUPS = 8  # pop-up zones per graph
DASK_MAX_CANDIDATES = 60_000_000  # --dask builds a second time only graphs up to this (time)


def real_city(shared: Path):
    """(airspace, config) of the whole Bucaramanga file: every building a zone, urban.toml's rules."""
    import dataclasses

    from cpgplan.airspace.planar import Airspace
    from cpgplan.config import load_config
    from cpgplan.geodesy import GeoOrigin
    import shapely.geometry

    from cpgplan.airspace.geojson import parse_geojson

    cfg = load_config(Path(__file__).resolve().parent.parent / "configs" / "urban.toml")
    origin = GeoOrigin(7.1192932, -73.1226577, 960.0)
    obj = json.loads((shared / "geojson" / REAL_CITY).read_text())
    # one footprint of the file has a self-intersecting ring, which the reader refuses (rightly, with the
    # whole file): the benchmark leaves that one out
    obj["features"] = [f for f in obj["features"] if shapely.geometry.shape(f["geometry"]).is_valid]
    zones = parse_geojson(obj, origin, REAL_CITY)
    x0, y0, x1, y1 = np.array([z.polygon.bounds for z in zones.polygons]).T
    domain = box(x0.min() - 30, y0.min() - 30, x1.max() + 30, y1.max() + 30)
    air = Airspace(origin, domain, zones.polygons, (), cfg.airspace.margin_m)
    return air, dataclasses.replace(cfg, airspace=air, nodes=dataclasses.replace(cfg.nodes, explicit=()))


def free_poses(graph, n: int, rng, min_clearance_m: float = 6.0):
    from cpgplan.poses import Pose2D

    air = graph.airspace
    x0, y0, x1, y1 = air.domain.bounds
    out = []
    while len(out) < n:
        p = rng.uniform([x0, y0], [x1, y1], (4 * n, 2))
        c = air.clearance(p)
        for q in p[c > min_clearance_m]:
            out.append(Pose2D(float(q[0]), float(q[1]), float(rng.uniform(-np.pi, np.pi))))
    return out[:n]


def measure(name: str, air, cfg, dask: bool, workdir: Path) -> dict:
    from cpgplan.graph.build import build_graph
    from cpgplan.graph.storage import CoreGraph
    from cpgplan.query.planner import Planner

    row = {"graph": name}
    t = time.perf_counter()
    g, rep = build_graph(air, cfg.nodes, cfg.sigma, cfg.arcs, progress=True)
    row["build_s"] = time.perf_counter() - t
    row.update(nodes=g.n_nodes, arcs=g.n_arcs, build_split_s=rep.seconds)
    if dask and rep.n_candidates < DASK_MAX_CANDIDATES:
        t = time.perf_counter()
        g2, _ = build_graph(air, cfg.nodes, cfg.sigma, cfg.arcs, dask="local")
        row["build_dask_s"] = time.perf_counter() - t
        row["dask_equal"] = bool(all(np.array_equal(getattr(g, k), getattr(g2, k)) for k in ("src", "dst", "length")))
        del g2
    path = workdir / f"{name}.cpg"
    t = time.perf_counter()
    g.save(path)
    row["save_s"] = time.perf_counter() - t
    row["bytes_per_arc"] = path.stat().st_size / g.n_arcs
    del g
    rng = np.random.default_rng(1)
    t = time.perf_counter()
    graph = CoreGraph.load(path)
    pl = Planner(graph)
    row["open_s"] = time.perf_counter() - t
    poses = free_poses(graph, 2 * QUERIES, rng)
    r = pl.plan(poses[0], poses[1])
    row["open_first_query_s"] = time.perf_counter() - t
    graph.verify()
    row["verified_s"] = time.perf_counter() - t
    ms, ms_i, ok = [], [], 0
    for a, b in zip(poses[2::2], poses[3::2]):
        r = pl.plan(a, b, improve=False)
        ms.append(r.query_ms)
        ok += bool(r)
        ms_i.append(pl.plan(a, b).query_ms)
    row["query_ms_p50"], row["query_ms_p90"], row["queries_ok"] = float(np.median(ms)), float(np.percentile(ms, 90)), ok
    row["query_improve_ms_p50"] = float(np.median(ms_i))
    # cached-goal replans from poses near a route, as the companion makes them
    goal = next(b for a, b in zip(poses[2::2], poses[3::2]) if pl.plan(a, b, improve=False))
    route_start = next(a for a, b in zip(poses[2::2], poses[3::2]) if b == goal)
    pl.set_goal(goal)
    # the whole-graph search a query used to make (scipy's Dijkstra on the transposed graph, from a
    # node with an arc into the goal), for reference
    from scipy.sparse.csgraph import dijkstra

    wt = graph.weights().T.tocsr()
    t = time.perf_counter()
    dijkstra(wt, indices=int(pl._goal.arcs.node[0]))
    row["scipy_dijkstra_ms"] = (time.perf_counter() - t) * 1e3
    del wt
    t = time.perf_counter()
    pl.distances()
    row["distances_ms"] = (time.perf_counter() - t) * 1e3
    base = pl.replan(route_start)
    s_at = base.trajectory.sample_s(10.0)
    pts, psi = base.trajectory.position(s_at), base.trajectory.psi(s_at)
    rms = []
    from cpgplan.poses import Pose2D

    for i in range(REPLANS):  # from poses near the route, heading along it: the companion's replans
        k = rng.integers(len(pts))
        p = pts[k] + rng.normal(0, 3.0, 2)
        rms.append(pl.replan(Pose2D(float(p[0]), float(p[1]), float(psi[k] + rng.normal(0, 0.2)))).query_ms)
    row["replan_ms_p50"], row["replan_ms_p99"] = float(np.median(rms)), float(np.percentile(rms, 99))
    # pop-up zones across the route: zone given → closed arcs → new path (A*: the distances are stale)
    lat, closed = [], []
    for k in range(POPUPS):
        s = base.trajectory.length_m * (0.3 + 0.4 * k / POPUPS)
        c = base.trajectory.position([s])[0]
        zone = box(c[0] - 25, c[1] - 25, c[0] + 25, c[1] + 25)
        t = time.perf_counter()
        rs = pl.restrict(f"z{k}", zone, reopen=False)
        r = pl.replan(route_start, search_if_stale=True)
        lat.append((time.perf_counter() - t) * 1e3)
        closed.append(len(rs.closed))
        t = time.perf_counter()
        pl.reopen(f"z{k}")
        row.setdefault("reopen_ms", []).append((time.perf_counter() - t) * 1e3)
        pl.lift(f"z{k}")
    row["popup_ms_p50"], row["popup_ms_max"] = float(np.median(lat)), float(np.max(lat))
    row["popup_closed_arcs_p50"] = float(np.median(closed))
    row["reopen_ms"] = float(np.median(row["reopen_ms"]))
    return row


def qp_case(repeats: int = 5) -> dict:
    """The R = 300 m, order-6 ``paper_2d`` graph: full queries (lazy end QPs) and cached-goal replans."""
    from cpgplan.arcs.cubic import ArcSettings
    from cpgplan.graph.build import build_graph
    from cpgplan.config import load_config
    from cpgplan.poses import Pose2D
    from cpgplan.query.planner import Planner

    cfg = load_config(Path(__file__).resolve().parent.parent / "configs" / "paper_2d.toml")
    t = time.perf_counter()
    g, _ = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, ArcSettings(order=6, min_radius_m=300.0), progress=True)
    row = {"graph": "paper_2d l=6 R=300", "arcs": g.n_arcs, "nodes": g.n_nodes, "build_s": time.perf_counter() - t}
    pl = Planner(g)
    pl.plan(cfg.queries[0].start, cfg.queries[0].goal)  # warm: compiled search, OSQP templates
    full, full_i = [], []
    for _ in range(repeats):
        for q in cfg.queries:
            full.append(pl.plan(q.start, q.goal, improve=False).query_ms)
            full_i.append(pl.plan(q.start, q.goal).query_ms)
    row["query_ms_p50"], row["query_ms_p90"] = float(np.median(full)), float(np.percentile(full, 90))
    row["query_improve_ms_p50"] = float(np.median(full_i))
    rng, rms = np.random.default_rng(2), []
    for q in cfg.queries:
        pl.set_goal(q.goal)
        base = pl.replan(q.start)
        s_at = base.trajectory.sample_s(100.0)
        pts, psi = base.trajectory.position(s_at), base.trajectory.psi(s_at)
        for _ in range(REPLANS // len(cfg.queries)):
            k = rng.integers(len(pts))
            p = pts[k] + rng.normal(0, 20.0, 2)
            rms.append(pl.replan(Pose2D(float(p[0]), float(p[1]), float(psi[k] + rng.normal(0, 0.1)))).query_ms)
    row["replan_ms_p50"], row["replan_ms_p99"] = float(np.median(rms)), float(np.percentile(rms, 99))
    return row


COLUMNS = [("graph", "graph", "{}"), ("arcs", "arcs", "{:,}"), ("nodes", "nodes", "{:,}"), ("build_s", "build s", "{:.1f}"),
           ("build_dask_s", "dask s", "{:.1f}"), ("bytes_per_arc", "B/arc", "{:.1f}"), ("open_s", "open s", "{:.3f}"),
           ("open_first_query_s", "open+q s", "{:.3f}"), ("query_ms_p50", "query p50 ms", "{:.1f}"),
           ("query_improve_ms_p50", "+improve p50", "{:.1f}"),
           ("scipy_dijkstra_ms", "scipy Dijkstra ms", "{:.0f}"), ("distances_ms", "goal table ms", "{:.0f}"),
           ("replan_ms_p50", "replan p50", "{:.2f}"),
           ("replan_ms_p99", "replan p99", "{:.2f}"), ("popup_ms_p50", "pop-up p50 ms", "{:.1f}"),
           ("popup_ms_max", "pop-up max", "{:.1f}")]


def table(rows) -> str:
    head = " | ".join(h for _, h, _ in COLUMNS)
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(" | ".join(f.format(r[k]) if k in r else "-" for k, _, f in COLUMNS))
    return "\n".join(lines)


def plot(rows, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted(rows, key=lambda r: r["arcs"])
    arcs = np.array([r["arcs"] for r in rows], float)
    fig, ax = plt.subplots(figsize=(7.5, 5))
    for key, label in (("build_s", "build (s)"), ("open_first_query_s", "open + first query (s)"),
                       ("query_ms_p50", "full query p50 (ms)"), ("scipy_dijkstra_ms", "whole-graph Dijkstra, scipy (ms)"),
                       ("distances_ms", "a goal's distance table (ms)"),
                       ("replan_ms_p99", "replan p99 (ms)"), ("popup_ms_p50", "pop-up zone → path p50 (ms)"),
                       ("bytes_per_arc", "bytes per arc")):
        y = np.array([r.get(key, np.nan) for r in rows], float)
        ax.loglog(arcs, y, "o-", label=label)
    for r in rows:
        ax.annotate(r["graph"], (r["arcs"], r["build_s"]), fontsize=7, textcoords="offset points", xytext=(3, 3))
    ax.set_xlabel("admissible arcs")
    ax.set_title("cpgplan at city scale (2 cores)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    from benchmarks.cityblocks import city

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2, 4, 7], help="blocks per side of the generated cities")
    ap.add_argument("--lots", type=int, default=1, help="buildings per block side (1: one building a block)")
    ap.add_argument("--dask", action="store_true", help="also build each graph on a dask.distributed LocalCluster")
    ap.add_argument("--no-real", action="store_true", help="leave out the real city")
    ap.add_argument("--no-qp", action="store_true", help="leave out the order-6, R = 300 m paper_2d graph")
    ap.add_argument("--out", default=str(RESULTS), help="folder for scale.json and scale.png")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shared = Path(os.environ.get("CPG_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
    cases = [(f"city{n}x{n}", *city(n, args.lots)) for n in args.sizes]
    if not args.no_real and (shared / "geojson" / REAL_CITY).is_file():
        cases.append(("bucaramanga", *real_city(shared)))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, air, cfg in cases:
            rows.append(measure(name, air, cfg, args.dask, Path(tmp)))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    print(table(rows))
    qp = None if args.no_qp else qp_case()
    if qp is not None:
        print("\n" + table([qp]))
    (out / "scale.json").write_text(json.dumps({"cities": rows, "qp": qp}, indent=1))
    print(f"wrote {out / 'scale.json'} and {plot(rows, out / 'scale.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
