"""Table 1 and Figs. 6-7 of the paper on ``configs/paper_2d.toml`` (issue 5).

Run:  python -m benchmarks.table1 [--graphs out] [--figures docs/figures]

Builds (or reuses, when the stored settings match) the graphs of the three
cases of Sec. V.A: 1) cubic, 2) l = 6 with R >= 300 m, 3) l = 6 without a
curvature limit; plans the three Table 1 queries on each; prints our lengths
next to the paper's; draws fig6.png (arcs from the start pose, as Fig. 6) and
fig7.png (the three paths, as Fig. 7), one panel per case.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from benchmarks.visibility import lower_bound
from cpgplan.arcs.cubic import ArcSettings, solve_arcs
from cpgplan.graph.build import build_graph
from cpgplan.config import load_config
from cpgplan.errors import CpgError
from cpgplan.graph.storage import CoreGraph
from cpgplan.query.planner import Planner
from cpgplan.graph.sigma import compatible

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "paper_2d.toml"
CASES = {1: {"order": 3}, 2: {"order": 6, "min_radius_m": 300.0}, 3: {"order": 6}}
TITLES = {1: "case 1: cubic", 2: "case 2: l = 6, R ≥ 300 m", 3: "case 3: l = 6, no curvature limit"}
PAPER_KM = {1: (7.46, 7.31, 8.28), 2: (7.00, 7.30, 8.19), 3: (7.00, 7.14, 8.16)}  # Table 1, ψ = 10°, 110°, 160°


def case_config(case: int, cfg=None):
    cfg = cfg or load_config(CONFIG)
    arcs = ArcSettings(**{**dataclasses.asdict(ArcSettings()), **CASES[case]})
    return dataclasses.replace(cfg, arcs=arcs)


def case_graph(case: int, graphs: Path, cfg=None, workers: int | None = None):
    """The case's graph: loaded from ``graphs`` if built for the same airspace and settings, else built."""
    cfg = case_config(case, cfg)
    path = graphs / f"table1_case{case}.cpg.npz"
    if path.exists():
        try:
            g = CoreGraph.load(path)
            g.check_airspace(cfg.airspace)
            if g.settings["arcs"] == cfg.arcs.as_dict():
                return g, None
        except CpgError:
            pass
    g, rep = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, cfg.arcs, workers=workers)
    graphs.mkdir(parents=True, exist_ok=True)
    g.save(path)
    return g, rep


def table(graphs: dict, cfg) -> list[dict]:
    """One row per (case, query): length, L_vis, ratio, the path's smallest turn radius."""
    rows = []
    for case, g in graphs.items():
        planner = Planner(g)
        for i, q in enumerate(cfg.queries):
            r = planner.plan(q.start, q.goal)
            lvis = lower_bound(cfg.airspace, q.start.xy, q.goal.xy)
            rmin = None
            if r:
                k = np.abs(r.trajectory.curvature(r.trajectory.sample_s(2.0)))
                rmin = float(1 / k.max())
            rows.append({"case": case, "query": q.name, "status": r.status.value,
                         "length_km": r.length_m / 1e3 if r else None, "paper_km": PAPER_KM[case][i],
                         "L_vis_km": lvis / 1e3, "ratio": r.length_m / lvis if r else None,
                         "min_radius_m": rmin, "arcs": r.trajectory.n_arcs if r else 0,
                         "trajectory": r.trajectory if r else None})
    return rows


def fan(graph: CoreGraph, pose):
    """Every Σ-compatible arc from ``pose`` to the nodes sharing its direction: (first pass, final ok)."""
    planner = Planner(graph)
    nodes = planner._near_nodes(pose)
    k = np.abs(np.angle(np.exp(1j * (graph.nodes.psi[nodes] - pose.psi)))) < 1e-6 + np.pi / 36
    nodes = nodes[k]
    xy = graph.nodes.xy[nodes]
    mask, theta, chord, m0, m1 = compatible(planner.sigma, pose.east_m, pose.north_m, pose.psi, xy[:, 0], xy[:, 1],
                                            graph.nodes.psi[nodes])
    theta, chord, m0, m1 = theta[mask], chord[mask], m0[mask], m1[mask]
    x0, y0 = np.full(len(chord), pose.east_m), np.full(len(chord), pose.north_m)
    first = solve_arcs(planner.arc_settings, chord, m0, m1)
    final = planner._connect(x0, y0, theta, chord, m0, m1)
    return x0, y0, theta, chord, first, final


def figures(graphs: dict, rows: list[dict], cfg, out: Path) -> list[Path]:
    from cpgplan.plotting import _plt, draw_airspace, draw_chord_arcs, draw_trajectory

    plt = _plt()
    out.mkdir(parents=True, exist_ok=True)
    written = []
    # Fig. 6: arcs from the ψ = 10° start pose; solid admissible, dashed not
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.2))
    pose = cfg.queries[0].start
    for ax, (case, g) in zip(axes, graphs.items()):
        draw_airspace(ax, cfg.airspace, km=True)
        x0, y0, th, L, first, final = fan(g, pose)
        ok = final.ok
        draw_chord_arcs(ax, x0[ok], y0[ok], th[ok], L[ok], final.coef, km=True, color="tab:blue", lw=0.8,
                        label=f"{ok.sum()} admissible")
        bad = ~ok & first.ok
        draw_chord_arcs(ax, x0[bad], y0[bad], th[bad], L[bad], first.coef[bad], km=True, color="tab:red", lw=0.7,
                        ls="--", label=f"{bad.sum()} inadmissible")
        nsol = int((~first.ok).sum())
        if nsol:
            ax.plot([], [], " ", label=f"{nsol} without a solution (curvature)")
        ax.plot(pose.east_m / 1e3, pose.north_m / 1e3, "k^", ms=7)
        ax.set_title(TITLES[case], fontsize=10)
        ax.legend(loc="lower right", fontsize=7)
    fig.suptitle("Fig. 6: arcs from (−2, −1) km, ψ = 10°, to the nodes with ψ = 10°", fontsize=11)
    fig.tight_layout()
    written.append(out / "fig6.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    # Fig. 7: the three paths of each case
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.2))
    colors = ("tab:blue", "tab:orange", "tab:green")
    for ax, case in zip(axes, graphs):
        draw_airspace(ax, cfg.airspace, km=True)
        for r, col in zip([r for r in rows if r["case"] == case], colors):
            if r["trajectory"] is not None:
                draw_trajectory(ax, r["trajectory"], km=True, color=col, lw=1.8,
                                label=f"{r['query']}: {r['length_km']:.2f} km")
                p0 = r["trajectory"].position([0.0])[0] / 1e3
                t0 = r["trajectory"].tangent([0.0])[0]
                ax.annotate("", xy=p0 + 0.5 * t0, xytext=p0, arrowprops=dict(arrowstyle="->", color=col))
        ax.set_title(TITLES[case], fontsize=10)
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle("Fig. 7: (−2, −1) km at ψ = 10°, 110°, 160° to (3, 3) km at ψ = 10°", fontsize=11)
    fig.tight_layout()
    written.append(out / "fig7.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written


def markdown(rows: list[dict]) -> str:
    names = sorted({r["query"] for r in rows}, key=[r["query"] for r in rows].index)
    head = "| case | " + " | ".join(f"{n} ours (paper)" for n in names) + " |"
    lines = [head, "|" + "---|" * (len(names) + 1)]
    for case in sorted({r["case"] for r in rows}):
        cells = []
        for n in names:
            r = next(r for r in rows if r["case"] == case and r["query"] == n)
            ours = f"{r['length_km']:.2f}" if r["length_km"] is not None else r["status"]
            cells.append(f"{ours} ({r['paper_km']:.2f})")
        lines.append(f"| {case} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def check_order(rows: list[dict]) -> list[str]:
    """Violations of the expected case 3 <= case 1 and case 3 <= case 2, per query."""
    out = []
    for n in sorted({r["query"] for r in rows}):
        by = {r["case"]: r["length_km"] for r in rows if r["query"] == n}
        for other in (1, 2):
            if by.get(3) is not None and by.get(other) is not None and by[3] > by[other] + 1e-9:
                out.append(f"{n}: case 3 {by[3]:.3f} km > case {other} {by[other]:.3f} km")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--graphs", default=str(ROOT / "out"), help="where the three graphs are cached")
    ap.add_argument("--figures", default=str(ROOT / "docs" / "figures"))
    ap.add_argument("--workers", type=int)
    a = ap.parse_args(argv)
    cfg = load_config(CONFIG)
    graphs = {c: case_graph(c, Path(a.graphs), cfg, a.workers)[0] for c in CASES}
    rows = table(graphs, cfg)
    print(markdown(rows))
    for r in rows:
        print(f"case {r['case']} {r['query']}: {r['length_km']:.3f} km, L_vis {r['L_vis_km']:.3f} km, "
              f"ratio {r['ratio']:.3f}, min turn radius {r['min_radius_m']:.0f} m, {r['arcs']} arcs")
    bad = check_order(rows)
    print("order case 3 <= cases 1, 2: " + ("holds" if not bad else "; ".join(bad)))
    for p in figures(graphs, rows, cfg, Path(a.figures)):
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
