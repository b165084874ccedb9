"""Benchmark of the 3-D CPG (issue 6, paper Sec. V.C) on configs/paper_3d.toml.

Run:  python -m benchmarks.bench_3d [--builds 3] [--queries 60] [--figures docs/figures]

Prints a table and writes benchmarks/results/3d.json: build wall time (median of
``--builds``), memory peak (max RSS of the process and of its workers), file
size, and query times (medians and p90): a leg with a new goal (enlargement of
both poses + one Dijkstra), a replan towards a cached goal, and the Fig. 10
waypoint query (two legs). With ``--figures`` it also draws Fig. 10 (3-D view
and altitude profile) and the fly-over case.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from cpgplan.graph.build3d import build_graph3d
from cpgplan.config import load_config
from cpgplan.graph.storage3d import CoreGraph3D
from cpgplan.poses import Pose3D
from cpgplan.query.planner3d import Planner3D

ROOT = Path(__file__).resolve().parents[1]


def random_poses(graph: CoreGraph3D, n: int, rng) -> list[Pose3D]:
    a3 = graph.airspace
    xmin, ymin, xmax, ymax = a3.base.bounds
    out = []
    while len(out) < n:
        p = rng.uniform([xmin, ymin, a3.floor_m], [xmax, ymax, a3.ceiling_m], (4 * n, 3))
        p = p[a3.clearance_3d(p) > 100.0]
        out += [Pose3D(x, y, z, a) for (x, y, z), a in zip(p, rng.uniform(-np.pi, np.pi, len(p)))]
    return out[:n]


def stats(ms) -> dict:
    ms = np.asarray(ms, float)
    return {"p50_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)), "n": int(len(ms))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "paper_3d.toml"))
    ap.add_argument("--builds", type=int, default=3)
    ap.add_argument("--queries", type=int, default=60)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--figures", help="folder for the Fig. 10 and fly-over PNGs")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "3d.json"))
    args = ap.parse_args(argv)
    cfg = load_config(args.config)

    builds, rep, graph = [], None, None
    for _ in range(args.builds):
        t = time.perf_counter()
        graph, rep = build_graph3d(cfg.airspace3d, cfg.nodes, cfg.sigma, cfg.arcs, cfg.vertical,
                                   workers=args.workers)
        builds.append(time.perf_counter() - t)
    rss_self = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # MiB (Linux: KiB)
    rss_children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    with tempfile.TemporaryDirectory() as d:
        path = graph.save(Path(d) / "paper_3d.npz")
        size_mb = path.stat().st_size / 1e6
        t = time.perf_counter()
        graph = CoreGraph3D.load(path)
        load_s = time.perf_counter() - t
    t = time.perf_counter()
    planner = Planner3D(graph)
    planner_s = time.perf_counter() - t

    rng = np.random.default_rng(0)
    poses = random_poses(graph, 2 * args.queries, rng)
    leg, replan, statuses = [], [], {}
    for a, b in zip(poses[::2], poses[1::2]):
        r = planner.plan(a, b)
        leg.append(r.query_ms)
        statuses[r.status.value] = statuses.get(r.status.value, 0) + 1
    queries = {q.name: q for q in cfg.queries}
    fig10 = queries["fig10"]
    planner.set_goal(fig10.goal)  # the companion's case: one goal, replans from many poses
    for a in poses[::2]:
        r = planner.replan(a)
        if r:
            replan.append(r.query_ms)
    wp, res = [], None
    for _ in range(10):
        planner._goal = None  # a cold goal cache each time: two full legs
        res = planner.plan_via(fig10.poses)
        wp.append(res.query_ms)
    results = {
        "fig10": res,
        "flyover": planner.plan_via(queries["flyover"].poses),
        "around": planner.plan_via(queries["around"].poses),
    }

    out = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "load_avg_1m": os.getloadavg()[0]},
        "config": str(Path(args.config).relative_to(ROOT)) if Path(args.config).is_relative_to(ROOT) else args.config,
        "build": {"wall_s_median": float(np.median(builds)), "wall_s": builds, "workers": args.workers,
                  "split_s_last": rep.seconds, "positions": rep.n_positions, "nodes_3d": rep.n_nodes,
                  "horizontal_arcs": rep.n_h_arcs, "arcs_3d": rep.n_arcs,
                  "layer_pair_candidates": rep.n_layer_candidates, "over_climb_limit": rep.n_slope_rejected,
                  "band_checked": rep.n_band_checked, "band_blocked": rep.n_band_rejected},
        "memory": {"max_rss_process_mib": rss_self, "max_rss_worker_mib": rss_children},
        "file": {"size_mb": size_mb, "load_s": load_s, "planner_setup_s": planner_s},
        "query": {"leg_new_goal": stats(leg), "replan_cached_goal": stats(replan),
                  "fig10_two_legs": stats(wp), "statuses": statuses},
        "paths": {k: {"status": r.status.value, "length_m": r.length_m if r else None,
                      "horizontal_m": r.trajectory.horizontal_length_m if r else None} for k, r in results.items()},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))

    b, q = out["build"], out["query"]
    rows = [
        ("build paper_3d (median, 2 workers)", f"{b['wall_s_median']:.1f} s  (paper: ~5 h; target <= 30 s)"),
        ("  nodes / horizontal arcs / 3-D arcs", f"{b['nodes_3d']} / {b['horizontal_arcs']} / {b['arcs_3d']}"),
        ("memory peak (process / a worker)", f"{rss_self:.0f} MiB / {rss_children:.0f} MiB"),
        ("graph file", f"{size_mb:.1f} MB, load {load_s:.2f} s, planner setup {planner_s:.2f} s"),
        ("leg query, new goal (p50 / p90)", f"{q['leg_new_goal']['p50_ms']:.1f} / {q['leg_new_goal']['p90_ms']:.1f} ms"
                                            "  (paper: ~300 ms; target <= 20 ms)"),
        ("replan, cached goal (p50 / p90)", f"{q['replan_cached_goal']['p50_ms']:.1f} / "
                                            f"{q['replan_cached_goal']['p90_ms']:.1f} ms"),
        ("Fig. 10 waypoint query, 2 legs (p50)", f"{q['fig10_two_legs']['p50_ms']:.1f} ms"),
        ("random legs", ", ".join(f"{k} {v}" for k, v in statuses.items())),
    ]
    for k, r in results.items():
        rows.append((f"path {k}", f"{r.length_m / 1e3:.3f} km (horizontal {r.trajectory.horizontal_length_m / 1e3:.3f})"
                     if r else r.status.value))
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
    print(f"wrote {args.out}")

    if args.figures:
        from cpgplan.plotting import plot_3d, plot_profile

        d = Path(args.figures)
        d.mkdir(parents=True, exist_ok=True)
        tr = results["fig10"].trajectory
        plot_3d(graph, d / "fig10_3d.png", [("Fig. 10 path", tr)], fig10.poses,
                title="Fig. 10: through (-1, -2, 0), (3, 3, 0.3), (-2, 3, 0.5) km")
        plot_profile(graph, d / "fig10_profile.png", [("Fig. 10 path", tr)])
        fly = [(f"{k} ({queries[k].start.up_m:g} m)", results[k].trajectory) for k in ("flyover", "around")
               if results[k]]
        plot_3d(graph, d / "flyover_3d.png", fly, [*queries["flyover"].poses, *queries["around"].poses],
                title="ridge R (ceiling 100 m): flown over at 250 m, at 50 m not")
        plot_profile(graph, d / "flyover_profile.png", fly)
        print(f"wrote figures to {d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
