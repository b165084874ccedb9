"""The CPG side by side with OMPL's sampling planners on the same airspaces and queries (issue 14).

Run:  python -m benchmarks.bench_peers [--budgets 1 5] [--repeats 3] [--prm-build 5] [--seed 1]

Needs the optional ``ompl`` package (``pip install -e .[bench]``). Airspaces:

* ``paper_2d`` cubic (case 1 of Sec. V.A, free headings): OMPL plans in R² (a polyline; headings
  and smoothness are not asked of it);
* ``paper_2d`` with l = 6 arcs and R = 300 m (case 2): OMPL plans in its Dubins state space with
  R = 300 m (the start and goal headings are honoured, curvature ≤ 1/R);
* ``urban`` (Sec. V.B), R²;
* the real openAIP restricted area ED-R10B (``../shared/data/geojson``), R², as in tests/test_cli.py.

Planners: PRM* (its roadmap grown once per airspace and seed for ``--prm-build`` s, timed apart,
then reused by every query: the analogue of a stored CPG), RRT-Connect (stops at its first
solution), BIT*, each with the CPU budgets ``--budgets`` and ``--repeats`` seeded runs (medians).
OMPL's states are valid when outside the zones inflated by the margin and inside the domain shrunk
by it (shapely, prepared), motions checked every ``--resolution`` m; every returned path is checked
again densely: ``intrusion_m`` in the JSON is how far it reaches into the margin between the
motion checks (the tables flag it; those paths still count).

Lower bound per query, independent of the CPG: the visibility-graph length L_vis on the inflated
zones (:mod:`benchmarks.visibility`) and, with a curvature limit, the Dubins distance at R (OMPL's
DubinsStateSpace): bound = max(L_vis, Dubins). Tables give length / bound and the time (ms; the
CPG's is its whole query, the planners' the solve call). Writes benchmarks/results/peers.json and
peers.png. Frames: local ENU metres; ψ (OMPL's yaw) in radians from east, counter-clockwise.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Point

from benchmarks.visibility import lower_bound as visibility_bound
from cpgplan.airspace.planar import Airspace
from cpgplan.poses import Pose2D

ROOT = Path(__file__).resolve().parents[1]
PLANNERS = ("PRMstar", "RRTConnect", "BITstar")
OPENAIP = "openaip_restricted_polygon.geojson"
# the real restricted area: a 40 km square around ED-R10B (as tests/test_cli.py), nodes every 4 km
OPENAIP_CONFIG = """
[origin]
lat_deg = 54.34
lon_deg = 10.775

[airspace]
margin_m = 100.0
domain = [[-20000, -20000], [20000, -20000], [20000, 20000], [-20000, 20000]]

[nodes]
directions = 12
grid_spacing_m = 4000
contour_offset_m = 500
contour_spacing_m = 3000
min_separation_m = 1000
compat_distance_m = 100

[sigma]
max_chord_m = 9000

[[query]]
name = "west-east"
from = [-15000.0, 0.0, 90.0]
to = [15000.0, 2000.0, 90.0]
"""


def need_ompl():
    """The ompl modules (base, geometric, util), or an error that says how to get them."""
    try:
        import ompl.base as ob
        import ompl.geometric as og
        import ompl.util as ou
    except ImportError as e:
        raise SystemExit(f"bench_peers needs OMPL's Python bindings ({e}): pip install -e '.[bench]' "
                         "(the `ompl` wheel from PyPI)") from e
    return ob, og, ou


# -- the airspace as OMPL sees it ------------------------------------------------------------
def free_space(airspace: Airspace, circle_segments: int = 1024):
    """Δ as a prepared shapely geometry: the domain shrunk by the margin minus the zones inflated by it
    (circles as circumscribed polygons, so the free set is never larger than the true one)."""
    m = airspace.margin_m
    zones = [z.polygon.buffer(m) if m > 0 else z.polygon for z in airspace.polygons]
    grow = 1.0 / math.cos(math.pi / circle_segments)
    zones += [Point(c.east_m, c.north_m).buffer((c.radius_m + m) * grow, quad_segs=circle_segments // 4)
              for c in airspace.circles]
    free = airspace.domain.buffer(-m) if m > 0 else airspace.domain
    if zones:
        free = free.difference(shapely.union_all(zones))
    shapely.prepare(free)
    return free


def intrusion_m(free, xy: np.ndarray) -> float:
    """How far (m) the points ``xy`` (n, 2) reach out of ``free`` (into a zone's margin or the
    domain's): 0 when every point is in it."""
    out = ~shapely.contains_xy(free, xy[:, 0], xy[:, 1])
    if not out.any():
        return 0.0
    return float(shapely.distance(free, shapely.points(xy[out])).max())


def dubins_distance(radius_m: float, start: Pose2D, goal: Pose2D) -> float:
    """Length (m) of the shortest path start → goal with curvature ≤ 1/R (OMPL's Dubins space)."""
    ob, _, _ = need_ompl()
    space = ob.DubinsStateSpace(radius_m)
    a, b = space.allocState(), space.allocState()
    for s, p in ((a, start), (b, goal)):
        s.setX(p.east_m)
        s.setY(p.north_m)
        s.setYaw(p.psi)
    return float(space.distance(a, b))


def lower_bound(airspace: Airspace, start: Pose2D, goal: Pose2D, radius_m: float = 0.0) -> dict:
    """{L_vis, dubins, bound} m: the bound on any admissible path's length is their maximum."""
    lvis = visibility_bound(airspace, start.xy, goal.xy)
    dub = dubins_distance(radius_m, start, goal) if radius_m > 0 else 0.0
    return {"L_vis_m": lvis, "dubins_m": dub, "bound_m": max(lvis, dub)}


@dataclass
class OmplProblem:
    """One airspace's OMPL space and validity checker (R² when ``radius_m`` = 0, else Dubins)."""

    airspace: Airspace
    radius_m: float = 0.0
    resolution_m: float = 0.0  # motion-check spacing, m; 0: half the margin (paths are re-checked densely)

    def __post_init__(self):
        ob, og, ou = need_ompl()
        self.free = free_space(self.airspace)
        xmin, ymin, xmax, ymax = self.airspace.domain.bounds
        if self.radius_m > 0:
            self.space = ob.DubinsStateSpace(self.radius_m)
        else:
            self.space = ob.RealVectorStateSpace(2)
        b = ob.RealVectorBounds(2)
        b.setLow(0, xmin)
        b.setHigh(0, xmax)
        b.setLow(1, ymin)
        b.setHigh(1, ymax)
        self.space.setBounds(b)
        self.si = ob.SpaceInformation(self.space)
        free, contains = self.free, shapely.contains_xy
        if self.radius_m > 0:
            self.si.setStateValidityChecker(lambda s: bool(contains(free, s.getX(), s.getY())))
        else:
            self.si.setStateValidityChecker(lambda s: bool(contains(free, s[0], s[1])))
        res = self.resolution_m or max(self.airspace.margin_m / 2.0, 0.5)
        self.si.setStateValidityCheckingResolution(res / self.space.getMaximumExtent())
        self.si.setup()

    def state(self, p: Pose2D):
        s = self.space.allocState()
        if self.radius_m > 0:
            s.setX(p.east_m)
            s.setY(p.north_m)
            s.setYaw(p.psi)
        else:
            s[0], s[1] = p.east_m, p.north_m
        return s

    def problem(self, start: Pose2D, goal: Pose2D):
        ob, _, _ = need_ompl()
        pdef = ob.ProblemDefinition(self.si)
        pdef.setStartAndGoalStates(self.state(start), self.state(goal))
        pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(self.si))
        return pdef

    def xy(self, path, spacing_m: float) -> np.ndarray:
        """Points (n, 2) m along an OMPL path, at most about ``spacing_m`` apart."""
        path.interpolate(max(2, int(path.length() / spacing_m) + 1))
        get = (lambda s: (s.getX(), s.getY())) if self.radius_m > 0 else (lambda s: (s[0], s[1]))
        return np.array([get(path.getState(i)) for i in range(path.getStateCount())])


def solve_once(prob: OmplProblem, planner, start: Pose2D, goal: Pose2D, budget_s: float) -> dict:
    """One solve call → {length_m, ms, exact, intrusion_m, xy}; length inf without an exact solution."""
    pdef = prob.problem(start, goal)
    planner.setProblemDefinition(pdef)
    t = time.perf_counter()
    planner.solve(budget_s)
    ms = (time.perf_counter() - t) * 1e3
    if not pdef.hasExactSolution():
        return {"length_m": math.inf, "ms": ms, "exact": False, "intrusion_m": 0.0, "xy": None}
    path = pdef.getSolutionPath()
    length = float(path.length())
    xy = prob.xy(path, spacing_m=max(prob.airspace.margin_m / 10.0, 0.25))
    return {"length_m": length, "ms": ms, "exact": True, "intrusion_m": intrusion_m(prob.free, xy), "xy": xy}


def run_ompl(prob: OmplProblem, queries, budgets, repeats: int, prm_build_s: float) -> dict:
    """{planner@budget: [per query: [per repeat: solve_once dict]]} and PRM* build times (s)."""
    _, og, _ = need_ompl()
    out: dict = {}
    builds = []
    for _ in range(repeats):  # one process-wide seed (set in main): each repeat draws afresh
        prm = og.PRMstar(prob.si)
        prm.setProblemDefinition(prob.problem(queries[0].start, queries[0].goal))
        prm.setup()
        t = time.perf_counter()
        prm.growRoadmap(prm_build_s)
        builds.append({"s": time.perf_counter() - t, "milestones": int(prm.milestoneCount())})
        for b in budgets:
            runs = out.setdefault(f"PRMstar@{b:g}s", [[] for _ in queries])
            for k, q in enumerate(queries):
                prm.clearQuery()
                runs[k].append(solve_once(prob, prm, q.start, q.goal, b))
        for name in PLANNERS[1:]:
            for b in budgets:
                runs = out.setdefault(f"{name}@{b:g}s", [[] for _ in queries])
                for k, q in enumerate(queries):
                    p = getattr(og, name)(prob.si)
                    runs[k].append(solve_once(prob, p, q.start, q.goal, b))
    return out, builds


# -- the CPG side ------------------------------------------------------------------------------
def cpg_runs(graph, queries, repeats: int, improve_ms: float | None = None, free=None) -> dict:
    """{"CPG": [...], "CPG+improve": [...]} per query and repeat, like :func:`run_ompl`'s
    (``improve_ms``: the improvement's time budget, default :data:`cpgplan.query.improve.BUDGET_MS`; the
    paths are re-checked against ``free`` like OMPL's, when given)."""
    from cpgplan.query.improve import BUDGET_MS, improve
    from cpgplan.query.planner import Planner

    budget = improve_ms or BUDGET_MS
    out = {"CPG": [[] for _ in queries], "CPG+improve": [[] for _ in queries]}
    planner = Planner(graph)  # one per graph, as PRM* keeps its roadmap: its first-query set-up is not timed
    for k, q in enumerate(queries):
        for _ in range(repeats + 1):  # the first call warms caches up; dropped
            r = planner.plan(q.start, q.goal, improve=False)
            t = time.perf_counter()
            ri = improve(planner, r, q.start, q.goal, budget_ms=budget)
            imp_ms = (time.perf_counter() - t) * 1e3
            for name, res in (("CPG", r), ("CPG+improve", ri)):
                xy = res.trajectory.sample(max(graph.airspace.margin_m / 10.0, 0.25)) if res else None
                out[name][k].append({"length_m": res.length_m, "ms": r.query_ms + (imp_ms if res is ri else 0.0),
                                     "improve_ms": imp_ms, "exact": bool(res), "xy": xy,
                                     "intrusion_m": intrusion_m(free, xy) if free is not None and res else 0.0})
        for name in out:
            out[name][k] = out[name][k][1:]
    return out


def improve_timing(graph, queries, n: int = 50, improve_ms: float | None = None) -> dict:
    """Median and p99 (ms) of :func:`cpgplan.query.improve.improve` alone on the graph's queries."""
    from cpgplan.query.improve import BUDGET_MS, improve
    from cpgplan.query.planner import Planner

    budget = improve_ms or BUDGET_MS
    planner = Planner(graph)
    ts = []
    for q in queries:
        r = planner.plan(q.start, q.goal, improve=False)
        for _ in range(n):
            t = time.perf_counter()
            improve(planner, r, q.start, q.goal, budget_ms=budget)
            ts.append((time.perf_counter() - t) * 1e3)
    return {"median_ms": float(np.median(ts)), "p99_ms": float(np.percentile(ts, 99)), "calls": len(ts),
            "budget_ms": budget}


# -- the airspaces -------------------------------------------------------------------------------
def airspaces(graphs_dir: Path, shared: Path) -> list[dict]:
    """[{name, cfg, graph, radius_m, improve_ms}] for the four airspaces (graphs built once and cached).
    Every CPG improvement gets the default budget (cpgplan.query.improve.BUDGET_MS): on the order-6 graph
    the whole query must stay within 1/100 of BIT*@5 s, 50 ms, and since the turning fans the search's
    route leaves the improvement little to gain there."""
    from benchmarks.table1 import case_graph
    from cpgplan.graph.build import cached_graph
    from cpgplan.config import load_config

    paper = load_config(ROOT / "configs" / "paper_2d.toml")
    urban = load_config(ROOT / "configs" / "urban.toml")
    out = [{"name": "paper_2d cubic", "cfg": paper, "graph": case_graph(1, graphs_dir, paper)[0], "radius_m": 0.0},
           {"name": "paper_2d l=6 R=300 m", "cfg": paper, "graph": case_graph(2, graphs_dir, paper)[0],
            "radius_m": 300.0},
           {"name": "urban", "cfg": urban, "graph": cached_graph(urban, graphs_dir / "urban.cpg.npz", progress=False),
            "radius_m": 0.0}]
    zones = shared / "geojson" / OPENAIP
    if zones.is_file():
        graphs_dir.mkdir(parents=True, exist_ok=True)
        path = graphs_dir / "peers_openaip.toml"
        path.write_text(OPENAIP_CONFIG)
        cfg = load_config(path, zones_files=(str(zones),))
        out.append({"name": "openAIP ED-R10B", "cfg": cfg, "radius_m": 0.0,
                    "graph": cached_graph(cfg, graphs_dir / "peers_openaip.cpg.npz", progress=False)})
    else:
        print(f"skipping the real airspace: {zones} is not present (set --shared)")
    return out


def summarize(runs: list[dict], bound_m: float) -> dict:
    """Medians over the repeats of one planner on one query (failed runs count as inf)."""
    lengths = np.array([r["length_m"] for r in runs])
    return {"ratio": float(np.median(lengths)) / bound_m, "length_m": float(np.median(lengths)),
            "ms": float(np.median([r["ms"] for r in runs])), "solved": int(sum(r["exact"] for r in runs)),
            "cut_margin": int(sum(r["intrusion_m"] > 0 for r in runs)),
            "max_intrusion_m": float(max(r["intrusion_m"] for r in runs)), "runs": len(runs),
            "lengths_m": [float(v) for v in lengths]}


def markdown(name: str, queries, bounds, table: dict) -> str:
    head = "| planner | " + " | ".join(f"{q.name} length/bound | {q.name} ms" for q in queries) + " |"
    lines = [f"**{name}** (bound: " + ", ".join(f"{q.name} {b['bound_m']:.0f} m" for q, b in zip(queries, bounds))
             + ")", "", head, "|---" * (1 + 2 * len(queries)) + "|"]
    for planner, per_q in table.items():
        cells = []
        for s in per_q:
            ratio = f"{s['ratio']:.4f}" if np.isfinite(s["ratio"]) else "—"
            flag = "" if s["solved"] == s["runs"] else f" ({s['solved']}/{s['runs']} solved)"
            flag += f" ({s['cut_margin']} cut the margin ≤ {s['max_intrusion_m']:.3f} m)" if s["cut_margin"] else ""
            cells.append(f"{ratio}{flag} | {s['ms']:.1f}")
        lines.append(f"| {planner} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(results: list[dict], out: Path) -> Path:
    from cpgplan.plotting import _plt, draw_airspace

    plt = _plt()
    cols = min(2, len(results))
    rows = (len(results) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(7.0 * cols, 6.4 * rows), squeeze=False)
    axes = axes.ravel()
    for ax in axes[len(results):]:
        ax.set_axis_off()
    colors = {"CPG": "0.45", "CPG+improve": "k", "PRMstar": "tab:blue", "RRTConnect": "tab:orange",
              "BITstar": "tab:green"}
    for ax, res in zip(axes, results):
        km = res["airspace"].bounds[2] - res["airspace"].bounds[0] > 3000
        s = 1e-3 if km else 1.0
        draw_airspace(ax, res["airspace"], km=km)
        k = len(res["queries"]) - 1  # the last query: the hardest of paper_2d
        for planner, paths in res["paths"].items():
            xy = paths[k]
            if xy is None:
                continue
            base = planner.split("@")[0]
            lw = 2.2 if base.startswith("CPG") else 1.2
            ls = "--" if planner == "CPG" else "-"
            ratio = res["table"][planner][k]["ratio"]
            ax.plot(xy[:, 0] * s, xy[:, 1] * s, ls, color=colors[base], lw=lw, label=f"{planner}: {ratio:.3f}")
        q = res["queries"][k]
        ax.plot([q.start.east_m * s], [q.start.north_m * s], "k^", ms=7)
        ax.plot([q.goal.east_m * s], [q.goal.north_m * s], "ks", ms=6)
        ax.set_title(f"{res['name']}: {q.name} (length / bound)", fontsize=10)
        ax.legend(loc="best", fontsize=7, framealpha=0.85)
        ax.set_xlabel("east, km" if km else "east, m")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def bench(item: dict, budgets, repeats: int, prm_build_s: float, resolution_m: float = 0.0) -> dict:
    cfg, graph, R = item["cfg"], item["graph"], item["radius_m"]
    queries = list(cfg.queries)
    bounds = [lower_bound(cfg.airspace, q.start, q.goal, R) for q in queries]
    prob = OmplProblem(cfg.airspace, R, resolution_m)
    imp = item.get("improve_ms")
    runs = cpg_runs(graph, queries, repeats, imp, prob.free)
    ompl_runs, builds = run_ompl(prob, queries, budgets, repeats, prm_build_s)
    runs.update(ompl_runs)
    table = {p: [summarize(r, b["bound_m"]) for r, b in zip(per_q, bounds)] for p, per_q in runs.items()}
    # the path drawn per planner: its median-length run of each query (the largest budget for OMPL)
    top = f"@{max(budgets):g}s"
    paths = {}
    for p, per_q in runs.items():
        if p.startswith("CPG") or p.endswith(top):
            paths[p] = [sorted(r, key=lambda d: d["length_m"])[len(r) // 2]["xy"] for r in per_q]
    return {"name": item["name"], "airspace": cfg.airspace, "queries": queries, "bounds": bounds, "table": table,
            "paths": paths, "prm_build": builds, "improve": improve_timing(graph, queries, improve_ms=imp),
            "graph": {"nodes": graph.n_nodes, "arcs": graph.n_arcs, "order": graph.settings["arcs"]["order"],
                      "min_radius_m": graph.settings["arcs"]["min_radius_m"]}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--budgets", type=float, nargs="+", default=[1.0, 5.0], help="OMPL CPU budgets per solve, s")
    ap.add_argument("--repeats", type=int, default=3, help="seeded runs per planner and query (medians)")
    ap.add_argument("--prm-build", type=float, default=5.0, help="PRM* roadmap growth per airspace, s")
    ap.add_argument("--seed", type=int, default=1, help="OMPL's process-wide seed")
    ap.add_argument("--resolution", type=float, default=0.0,
                    help="OMPL motion-check spacing, m (default half the airspace's margin)")
    ap.add_argument("--only", nargs="*", help="airspace names to run (substrings)")
    ap.add_argument("--graphs", default=str(ROOT / "out"), help="where the CPG graphs are cached")
    ap.add_argument("--shared", default=str(ROOT.parent / "shared" / "data"), help="the real-world data folder")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "peers.json"))
    a = ap.parse_args(argv)
    _, _, ou = need_ompl()
    ou.RNG.setSeed(a.seed)
    ou.setLogLevel(ou.LOG_ERROR)
    results = []
    for item in airspaces(Path(a.graphs), Path(a.shared)):
        if a.only and not any(s in item["name"] for s in a.only):
            continue
        t = time.perf_counter()
        res = bench(item, a.budgets, a.repeats, a.prm_build, a.resolution)
        results.append(res)
        print(markdown(res["name"], res["queries"], res["bounds"], res["table"]))
        imp = res["improve"]
        builds = ", ".join(f"{b['s']:.1f} s ({b['milestones']} milestones)" for b in res["prm_build"])
        print(f"\nimprove alone (budget {imp['budget_ms']:g} ms): median {imp['median_ms']:.2f} ms, "
              f"p99 {imp['p99_ms']:.2f} ms over {imp['calls']} "
              f"calls; PRM* roadmap builds: {builds}; {time.perf_counter() - t:.0f} s\n", flush=True)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {"machine": platform.processor() or platform.machine(), "cores": os.cpu_count(), "budgets_s": a.budgets,
           "repeats": a.repeats, "prm_build_s": a.prm_build, "seed": a.seed,
           "airspaces": [{k: v for k, v in r.items() if k not in ("airspace", "queries", "paths")}
                         | {"queries": [q.name for q in r["queries"]]} for r in results]}
    out.write_text(json.dumps(doc, indent=2, default=float))
    print(f"wrote {out}")
    print(f"wrote {figure(results, out.with_suffix('.png'))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
