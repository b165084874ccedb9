"""Figures of airspaces, graphs and paths (matplotlib is imported lazily)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cpgplan.airspace.planar import Airspace
from cpgplan.graph.storage import CoreGraph
from cpgplan.arcs.polynomials import to_world
from cpgplan.query.trajectory import Trajectory


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_airspace(ax, airspace: Airspace, km: bool = False) -> None:
    """Domain outline, zones (filled) and the margins (dashed: around zones and inside the domain's edge), in m or km."""
    s = 1e-3 if km else 1.0

    def ring(r, **kw):
        c = np.asarray(r.coords) * s
        ax.plot(c[:, 0], c[:, 1], **kw)

    ring(airspace.domain.exterior, color="k", lw=1.2)
    for h in airspace.domain.interiors:
        ring(h, color="k", lw=1.2)
    for shp in airspace.zone_shapes(inflated=False):
        for poly in getattr(shp, "geoms", [shp]):
            c = np.asarray(poly.exterior.coords) * s
            ax.fill(c[:, 0], c[:, 1], color="0.55", alpha=0.8, lw=0)
            for h in poly.interiors:
                c = np.asarray(h.coords) * s
                ax.fill(c[:, 0], c[:, 1], color="white", lw=0)
    if airspace.margin_m > 0:
        inner = airspace.domain.buffer(-airspace.margin_m, quad_segs=16)
        for poly in getattr(inner, "geoms", [inner]):
            for r in ([] if poly.is_empty else [poly.exterior, *poly.interiors]):
                ring(r, color="0.35", lw=0.6, ls="--")
        for shp in airspace.zone_shapes(inflated=True):
            for poly in getattr(shp, "geoms", [shp]):
                for r in [poly.exterior, *poly.interiors]:
                    ring(r, color="0.35", lw=0.6, ls="--")
    ax.set_aspect("equal")
    unit = "km" if km else "m"
    ax.set_xlabel(f"east [{unit}]")
    ax.set_ylabel(f"north [{unit}]")


def draw_soft_zones(ax, cost, km: bool = False) -> None:
    """The [cost] soft zones (cpgplan.graph.cost), shaded by cost per metre (darker: dearer), labelled."""
    zones = [z for z in cost.soft_zones if z.cost_per_m > 0]
    if not zones:
        return
    s = 1e-3 if km else 1.0
    top = max(z.cost_per_m for z in zones)
    for z in zones:
        c = np.asarray(z.polygon.exterior.coords) * s
        ax.fill(c[:, 0], c[:, 1], color="tab:orange", alpha=0.15 + 0.45 * z.cost_per_m / top, lw=0.8, ec="tab:orange")
        p = z.polygon.representative_point()
        ax.annotate(f"{z.name + ': ' if z.name else ''}{z.cost_per_m:g}/m", (p.x * s, p.y * s), fontsize=7, ha="center")


def draw_trajectory(ax, traj: Trajectory, km: bool = False, **kw) -> None:
    p = traj.dense_points() * (1e-3 if km else 1.0)
    ax.plot(p[:, 0], p[:, 1], **kw)


def plot_graph(graph: CoreGraph, out: str | Path, paths: list[tuple[str, Trajectory]] = (),
               arcs_from: int | None = None, show_arcs: int = 0, title: str = "") -> Path:
    """Zones, node positions, optionally a sample of arcs and paths; writes a PNG."""
    plt = _plt()
    a = graph.airspace
    xmin, ymin, xmax, ymax = a.bounds
    km = max(xmax - xmin, ymax - ymin) > 3000
    s = 1e-3 if km else 1.0
    fig, ax = plt.subplots(figsize=(8, 8 * (ymax - ymin) / max(xmax - xmin, 1e-9) + 0.6))
    draw_airspace(ax, a, km)
    draw_soft_zones(ax, graph.cost_settings, km)
    if show_arcs:
        rng = np.random.default_rng(0)
        ids = rng.choice(graph.n_arcs, size=min(show_arcs, graph.n_arcs), replace=False)
        _draw_arcs(ax, graph, ids, s, color="tab:blue", lw=0.3, alpha=0.3)
    if arcs_from is not None:
        ids = np.flatnonzero(graph.src == arcs_from)
        _draw_arcs(ax, graph, ids, s, color="tab:blue", lw=0.8)
    pos = graph.nodes.positions * s
    ax.plot(pos[:, 0], pos[:, 1], "o", ms=3, mfc="none", mec="tab:red", label=f"{len(pos)} node positions")
    for i, (name, traj) in enumerate(paths):
        draw_trajectory(ax, traj, km, lw=2, label=f"{name}: {traj.length_m / (1000 if km else 1):.2f} {'km' if km else 'm'}")
        p0 = traj.position([0.0])[0] * s
        t0 = traj.tangent([0.0])[0]
        ax.annotate("", xy=p0 + t0 * 0.04 * (xmax - xmin) * s, xytext=p0,
                    arrowprops=dict(arrowstyle="->", color="k"))
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or f"CPG: {graph.n_nodes} nodes, {graph.n_arcs} arcs")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def _draw_arcs(ax, graph: CoreGraph, ids: np.ndarray, s: float, **kw) -> None:
    if len(ids) == 0:
        return
    u = np.linspace(0, 1, 25)
    p = to_world(*graph.arc_columns(ids), u) * s
    segs = np.concatenate([p, np.full((len(ids), 1, 2), np.nan)], axis=1).reshape(-1, 2)
    ax.plot(segs[:, 0], segs[:, 1], **kw)


def draw_chord_arcs(ax, x0, y0, theta, chord, coef, km: bool = False, **kw) -> None:
    """Arcs given as arrays (all (n,), ``coef`` (n, l+1); ENU m, chord frame) as one polyline set."""
    if len(chord) == 0:
        return
    u = np.linspace(0, 1, 41)
    p = to_world(np.asarray(x0, float), np.asarray(y0, float), theta, chord, coef, u) * (1e-3 if km else 1.0)
    segs = np.concatenate([p, np.full((len(chord), 1, 2), np.nan)], axis=1).reshape(-1, 2)
    ax.plot(segs[:, 0], segs[:, 1], **kw)
