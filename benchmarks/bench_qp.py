"""Benchmark of the QP arcs (issue 5) on ``configs/paper_2d.toml``.

Run:  python -m benchmarks.bench_qp [--workers 2] [--sample 100000] [--skip-builds]

* QP arcs per second (first pass: closed form + Σ1 QPs) on a sample of the
  real candidates, and the case-3 closed form alone;
* OSQP iterations and time per solve (median, p99) and status counts, from the
  l = 6, R = 300 m build (first pass and obstacle sides);
* build wall time of the three Table 1 cases (and case 3 without obstacle
  sides), with the case-3 / cubic ratio;
* the Table 1 lengths and their ratio to the visibility lower bound L_vis.

Prints a table and writes benchmarks/results/qp.json. The machine is shared:
wall times include whatever else runs; CPU times are reported next to them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import resource
import time
from pathlib import Path

import numpy as np

from benchmarks import table1
from cpgplan.arcs.cubic import ArcSettings, solve_arcs
from cpgplan.graph.build import build_graph, candidate_arcs
from cpgplan.config import load_config
from cpgplan.graph.nodes import make_nodes

ROOT = Path(__file__).resolve().parents[1]


def _cpu() -> float:
    """User + system CPU seconds of this process and its finished children."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def pct(a, p):
    return float(np.percentile(a, p)) if len(a) else None


def solver_rates(cfg, n_sample: int, seed: int = 0) -> dict:
    """First-pass arcs/s on a sample of the real paper_2d candidates (one process)."""
    nodes = make_nodes(cfg.airspace, cfg.nodes)
    src, dst, theta, chord, m0, m1 = candidate_arcs(nodes, cfg.sigma, cfg.nodes.directions)
    rng = np.random.default_rng(seed)
    k = np.sort(rng.choice(len(src), min(n_sample, len(src)), replace=False))
    L, a, b = chord[k], m0[k], m1[k]
    out = {"sample": len(k)}
    for name, s in (("cubic", ArcSettings(order=3)), ("case3_closed_form", ArcSettings(order=6)),
                    ("case2_l6_R300", ArcSettings(order=6, min_radius_m=300.0))):
        solve_arcs(s, L[:200], a[:200], b[:200])  # set-up (screen LPs, OSQP template) outside the clock
        t = time.perf_counter()
        r = solve_arcs(s, L, a, b)
        dt = time.perf_counter() - t
        ran = r.iters > 0
        out[name] = {"arcs_per_s": len(k) / dt, "us_per_arc": dt / len(k) * 1e6, "status": r.counts(),
                     "osqp_solves": int(ran.sum()),
                     "osqp_iters_p50": pct(r.iters[ran], 50), "osqp_iters_p99": pct(r.iters[ran], 99),
                     "osqp_us_p50": pct(r.solve_s[ran] * 1e6, 50), "osqp_us_p99": pct(r.solve_s[ran] * 1e6, 99)}
    return out


def timed_build(cfg, arcs: ArcSettings, workers):
    t, c = time.perf_counter(), _cpu()
    g, rep = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, arcs, workers=workers)
    return g, rep, time.perf_counter() - t, _cpu() - c


def build_record(rep, wall, cpu) -> dict:
    a = rep.arcs
    it, us = a.iters(), a.secs() * 1e6
    per = {w: {"solves": int(len(a.iters(w))), "iters_p50": pct(a.iters(w), 50), "iters_p99": pct(a.iters(w), 99),
               "us_p50": pct(a.secs(w) * 1e6, 50), "us_p99": pct(a.secs(w) * 1e6, 99)} for w in ("first", "side")}
    return {"wall_s": wall, "cpu_s": cpu, "workers": rep.workers, "candidates": rep.n_candidates,
            "admissible": rep.n_admissible, "infeasible": rep.n_infeasible, "not_converged": rep.n_not_converged,
            "curvature_rejected": rep.n_curvature_rejected, "inadmissible": a.inadmissible,
            "first_pass_status": a.status, "side_arcs": a.side_arcs, "side_problems": a.side_problems,
            "side_status": a.side_status, "side_rescued": a.side_rescued,
            "osqp_solves": int(len(it)), "osqp_iters_p50": pct(it, 50), "osqp_iters_p99": pct(it, 99),
            "osqp_us_p50": pct(us, 50), "osqp_us_p99": pct(us, 99), "osqp_total_s": float(a.secs().sum()),
            "split_s": rep.seconds, "osqp_by_pass": per}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--sample", type=int, default=100_000, help="candidates for the solver rates")
    ap.add_argument("--skip-builds", action="store_true", help="solver rates only")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "qp.json"))
    a = ap.parse_args(argv)
    cfg = load_config(table1.CONFIG)
    res = {"machine": platform.processor() or platform.machine(), "cores": os.cpu_count(),
           "load_avg_at_start": os.getloadavg(), "solver": solver_rates(cfg, a.sample)}
    print(f"machine: {res['machine']}, {res['cores']} cores, load {res['load_avg_at_start'][0]:.2f}")
    print("first pass on a sample of paper_2d candidates (1 process):")
    print("  settings            | arcs/s    | us/arc | OSQP solves | iters p50/p99 | us/solve p50/p99")
    for k in ("cubic", "case3_closed_form", "case2_l6_R300"):
        r = res["solver"][k]
        it = f"{r['osqp_iters_p50']:.0f}/{r['osqp_iters_p99']:.0f}" if r["osqp_solves"] else "-"
        us = f"{r['osqp_us_p50']:.0f}/{r['osqp_us_p99']:.0f}" if r["osqp_solves"] else "-"
        print(f"  {k:19s} | {r['arcs_per_s']:9.3g} | {r['us_per_arc']:6.3g} | {r['osqp_solves']:11d} | "
              f"{it:13s} | {us}")
    print(f"  case 2 statuses: {res['solver']['case2_l6_R300']['status']}")

    if not a.skip_builds:
        builds, graphs = {}, {}
        runs = [("case1_cubic", 1, {}), ("case2_l6_R300", 2, {}), ("case3_l6", 3, {}),
                ("case3_l6_no_sides", 3, {"side_zones": 0})]
        for name, case, extra in runs:
            c = table1.case_config(case, cfg)
            arcs = dataclasses.replace(c.arcs, **extra)
            g, rep, wall, cpu = timed_build(c, arcs, a.workers)
            builds[name] = build_record(rep, wall, cpu)
            if not extra:
                graphs[case] = g
            print(f"build {name}: {wall:.1f} s wall, {cpu:.1f} s CPU, {rep.n_admissible} arcs", flush=True)
        res["builds"] = builds
        res["case3_over_cubic_wall"] = builds["case3_l6"]["wall_s"] / builds["case1_cubic"]["wall_s"]
        res["case3_no_sides_over_cubic_wall"] = builds["case3_l6_no_sides"]["wall_s"] / builds["case1_cubic"]["wall_s"]
        b = builds["case2_l6_R300"]
        print(f"l = 6, R = 300 m build: {b['wall_s']:.1f} s wall on {b['workers']} workers; "
              f"OSQP {b['osqp_solves']} solves, iterations p50 {b['osqp_iters_p50']:.0f} "
              f"p99 {b['osqp_iters_p99']:.0f}, "
              f"time p50 {b['osqp_us_p50']:.0f} us p99 {b['osqp_us_p99']:.0f} us; infeasible {b['infeasible']} "
              f"({b['infeasible'] / b['candidates']:.1%}), not converged {b['not_converged']}, "
              f"curvature-rejected {b['curvature_rejected']}")
        print(f"case 3 / cubic build wall time: {res['case3_over_cubic_wall']:.2f} "
              f"(without obstacle sides: {res['case3_no_sides_over_cubic_wall']:.2f})")
        rows = table1.table(graphs, cfg)
        res["table1"] = [{k: v for k, v in r.items() if k != "trajectory"} for r in rows]
        print(table1.markdown(rows))
        for r in rows:
            print(f"  case {r['case']} {r['query']}: {r['length_km']:.3f} km / L_vis {r['L_vis_km']:.3f} km "
                  f"= {r['ratio']:.3f}")
        res["order_violations"] = table1.check_order(rows)
        bad = res["order_violations"]
        print("case 3 <= cases 1, 2: " + ("holds" if not bad else "; ".join(bad)))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2, default=float))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
