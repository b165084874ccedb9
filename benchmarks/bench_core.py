"""Benchmark of the cpgplan core (issue 2): build, storage, queries, path quality.

Run:  python -m benchmarks.bench_core [--configs configs/paper_2d.toml configs/urban.toml] [--starts 300]

Prints a table and writes benchmarks/results/core.json. Times are medians
(and p99) of repeated runs on this machine; see README for the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.visibility import lower_bound
from cpgplan.graph.build import build_graph
from cpgplan.config import load_config
from cpgplan.graph.storage import CoreGraph
from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner

ROOT = Path(__file__).resolve().parents[1]


def random_free_poses(airspace, n, rng):
    xmin, ymin, xmax, ymax = airspace.bounds
    out = []
    while len(out) < n:
        p = rng.uniform([xmin, ymin], [xmax, ymax], (4 * n, 2))
        p = p[airspace.clearance(p) > 5.0]
        out += [Pose2D(x, y, a) for (x, y), a in zip(p, rng.uniform(-np.pi, np.pi, len(p)))]
    return out[:n]


def bench_config(path: Path, n_starts: int, n_goals: int, repeats: int) -> dict:
    cfg = load_config(path)
    builds = []
    for _ in range(repeats):
        t = time.perf_counter()
        graph, rep = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, cfg.arcs)
        builds.append((time.perf_counter() - t, rep))
    total = [b[0] for b in builds]
    rep = builds[int(np.argsort(total)[len(total) // 2])][1]
    with tempfile.TemporaryDirectory() as d:
        f = graph.save(Path(d) / "g.npz")
        size = f.stat().st_size
        loads = []
        for _ in range(5):
            t = time.perf_counter()
            g2 = CoreGraph.load(f)
            Planner(g2)
            loads.append(time.perf_counter() - t)
    rng = np.random.default_rng(7)
    planner = Planner(graph)
    full = []
    for q in range(n_goals):
        s, g = random_free_poses(cfg.airspace, 2, rng)
        t = time.perf_counter()
        planner.plan(s, g)
        full.append(time.perf_counter() - t)
    # replans to a cached goal from random starts
    goal = cfg.queries[0].goal if cfg.queries else random_free_poses(cfg.airspace, 1, rng)[0]
    planner.set_goal(goal)
    rep_t, ok = [], 0
    for s in random_free_poses(cfg.airspace, n_starts, rng):
        t = time.perf_counter()
        r = planner.replan(s)
        rep_t.append(time.perf_counter() - t)
        ok += bool(r)
    queries = []
    for q in cfg.queries:
        r = Planner(graph).plan(q.start, q.goal)
        lvis = lower_bound(cfg.airspace, q.start.xy, q.goal.xy)
        queries.append({"name": q.name, "status": r.status.value, "length_m": r.length_m if r else None,
                        "L_vis_m": lvis, "ratio": (r.length_m / lvis) if r else None, "query_ms": r.query_ms})
    ms = lambda a, p: float(np.percentile(a, p) * 1e3)  # noqa: E731
    return {
        "config": str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path),
        "positions": rep.n_positions, "nodes": rep.n_nodes, "candidate_arcs": rep.n_candidates,
        "admissible_arcs": rep.n_admissible,
        "build_s_median": float(np.median(total)), "build_split_s": rep.seconds,
        "arcs_per_s": rep.n_candidates / float(np.median(total)),
        "file_mb": size / 1e6, "load_s_median": float(np.median(loads)),
        "full_query_ms_p50": ms(full, 50), "full_query_ms_p99": ms(full, 99),
        "replan_ms_p50": ms(rep_t, 50), "replan_ms_p99": ms(rep_t, 99), "replan_ok": ok, "replans": len(rep_t),
        "queries": queries,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--configs", nargs="+", default=[str(ROOT / "configs" / "paper_2d.toml"),
                                                       str(ROOT / "configs" / "urban.toml")])
    ap.add_argument("--starts", type=int, default=300, help="random starts for the replan latency")
    ap.add_argument("--goals", type=int, default=60, help="random start/goal pairs for the full query")
    ap.add_argument("--repeats", type=int, default=3, help="builds per config (median reported)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "core.json"))
    a = ap.parse_args(argv)
    results = [bench_config(Path(c).resolve(), a.starts, a.goals, a.repeats) for c in a.configs]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    cols = ["config", "nodes", "admissible_arcs", "build_s_median", "arcs_per_s", "file_mb", "load_s_median",
            "full_query_ms_p50", "full_query_ms_p99", "replan_ms_p50", "replan_ms_p99"]
    print(" | ".join(cols))
    for r in results:
        print(" | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols))
    for r in results:
        print(f"{r['config']}: build split " + ", ".join(f"{k} {v:.2f} s" for k, v in r["build_split_s"].items()))
        for q in r["queries"]:
            print(f"  {q['name']}: {q['status']}, length {q['length_m']:.1f} m, L_vis {q['L_vis_m']:.1f} m, "
                  f"ratio {q['ratio']:.3f}, {q['query_ms']:.1f} ms")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"cores": os.cpu_count(), "results": results}, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
