"""Benchmark and figure of the general cost (issue 15, eq. 5) on configs/urban.toml.

Run:  python -m benchmarks.cost [--builds 3] [--figure docs/figures/cost_soft_zone.png]

Builds the urban graph without and with cost terms (a soft zone on the first query's shortest
path, and a proximity penalty), medians of ``--builds`` runs, and prints the build-time overhead of
computing the costs (target: at most 20 %; the workers weigh their arcs in the arc stage); then
plans the first query on each graph and draws the paths with their lengths and costs. Writes benchmarks/results/cost.json.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from cpgplan.graph.build import build_graph
from cpgplan.config import load_config
from cpgplan.graph.cost import CostSettings, circle_zone
from cpgplan.query.planner import Planner

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "urban.toml"))
    ap.add_argument("--builds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--figure", default=None, help="PNG of the query with and without the soft zone")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "cost.json"))
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    q = cfg.queries[0]

    def build(cost):
        times, graph, rep = [], None, None
        for _ in range(a.builds):
            t = time.perf_counter()
            graph, rep = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, cfg.arcs, workers=a.workers, cost=cost)
            times.append(time.perf_counter() - t)
        return graph, rep, float(np.median(times))

    g0, rep0, t0 = build(None)
    r0 = Planner(g0).plan(q.start, q.goal)
    mid = r0.trajectory.position([r0.length_m / 2])[0]  # a school yard on the shortest path's midpoint
    zone = circle_zone(float(mid[0]), float(mid[1]), 30.0, 3.0, "school")
    cost = CostSettings(soft_zones=(zone,), proximity_m=12.0, proximity_per_m=1.0)
    g1, rep1, t1 = build(cost)
    r1 = Planner(g1).plan(q.start, q.goal)
    cheap = replace(cost, soft_zones=(replace(zone, cost_per_m=0.1),))
    g2, _, _ = build(cheap) if a.figure else (None, None, None)
    r2 = Planner(g2).plan(q.start, q.goal) if g2 is not None else None
    res = {"config": Path(a.config).name, "arcs": int(g0.n_arcs), "builds": a.builds, "workers": a.workers,
           "build_s_length_only": t0, "build_s_with_costs": t1, "arc_stage_s_length_only": rep0.seconds.get("arcs"),
           "arc_stage_s_with_costs": rep1.seconds.get("arcs"),
           "overhead_percent": 100.0 * (t1 - t0) / t0,
           "length_only": {"length_m": r0.length_m, "cost": r0.cost},
           "with_costs": {"length_m": r1.length_m, "cost": r1.cost}}
    print(f"{'':34s} value")
    for k in ("arcs", "build_s_length_only", "build_s_with_costs", "arc_stage_s_length_only", "arc_stage_s_with_costs",
              "overhead_percent"):
        v = res[k]
        print(f"{k:34s} {v:.3g}" if isinstance(v, float) else f"{k:34s} {v}")
    print(f"{'shortest path':34s} {r0.length_m:.1f} m")
    print(f"{'with the school (3/m) + proximity':34s} {r1.length_m:.1f} m, cost {r1.cost:.1f}")
    if r2 is not None:
        print(f"{'with the school at 0.1/m':34s} {r2.length_m:.1f} m, cost {r2.cost:.1f}")
        res["cheap_school"] = {"length_m": r2.length_m, "cost": r2.cost}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f"wrote {out}")
    if a.figure:
        from cpgplan.plotting import _plt, draw_airspace, draw_soft_zones, draw_trajectory

        plt = _plt()
        fig, ax = plt.subplots(figsize=(10, 7.5))
        draw_airspace(ax, cfg.airspace)
        draw_soft_zones(ax, cost)
        draw_trajectory(ax, r0.trajectory, color="k", ls="--", lw=1.4,
                        label=f"length only: {r0.length_m:.0f} m")
        if r2 is not None:
            draw_trajectory(ax, r2.trajectory, color="tab:green", lw=1.6,
                            label=f"school 0.1/m + proximity: {r2.length_m:.0f} m, cost {r2.cost:.0f}")
        draw_trajectory(ax, r1.trajectory, color="tab:red", lw=1.8,
                        label=f"school 3/m + proximity: {r1.length_m:.0f} m, cost {r1.cost:.0f}")
        ax.legend(loc="lower right", fontsize=8)
        ax.set_title(f"{q.name}: the general cost (eq. 5) — a soft zone (school yard, 30 m) and a proximity "
                     "penalty (12 m, 1/m)", fontsize=9)
        fig.tight_layout()
        Path(a.figure).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(a.figure, dpi=120)
        plt.close(fig)
        print(f"wrote {a.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
