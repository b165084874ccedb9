"""Figures of airspaces, graphs and paths, 2-D (a plan view) and 3-D (Fig. 10: a 3-D view and an
altitude profile); matplotlib is imported lazily."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

from cpgplan.airspace.planar import Airspace
from cpgplan.graph.storage import CoreGraph
from cpgplan.graph.storage3d import CoreGraph3D
from cpgplan.arcs.polynomials import to_world
from cpgplan.query.trajectory import Trajectory, Trajectory3D


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


FRAME_PAD = 0.03  # plan views show the domain's bounds and this share of its larger side around them


def frame_domain(ax, airspace: Airspace, km: bool = False) -> None:
    """The axes' limits: the domain's bounds (m or km) padded by FRAME_PAD of its larger side, so that
    zones far outside it (a national file's) do not shrink it to a speck."""
    s = 1e-3 if km else 1.0
    xmin, ymin, xmax, ymax = airspace.bounds
    pad = FRAME_PAD * max(xmax - xmin, ymax - ymin)
    ax.set_xlim((xmin - pad) * s, (xmax + pad) * s)
    ax.set_ylim((ymin - pad) * s, (ymax + pad) * s)


def draw_airspace(ax, airspace: Airspace, km: bool = False) -> None:
    """Domain outline, zones (filled) and the margins (dashed: around zones and inside the domain's edge), in m or km;
    the axes framed on the domain (:func:`frame_domain`)."""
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
    frame_domain(ax, airspace, km)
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


# -- 3-D graphs and paths -------------------------------------------------------------
def zone_solids(a3):
    """(ring (k, 2) m, z0, z1, name) per zone of an Airspace3D: its footprint (uninflated) and its
    band clipped to the altitude limits."""
    base = a3.base
    out = []
    shapes = base.zone_shapes(inflated=False, quad_segs=24)
    names = [z.name for z in base.polygons] + [c.name for c in base.circles]
    for shp, band, name in zip(shapes, a3.bands, names):
        lo = a3.floor_m if band is None or band[0] is None else max(band[0], a3.floor_m)
        hi = a3.ceiling_m if band is None or band[1] is None else min(band[1], a3.ceiling_m)
        for poly in getattr(shp, "geoms", [shp]):
            out.append((np.asarray(poly.exterior.coords)[:, :2], lo, hi, name))
    return out


def draw_zones_3d(ax, graph: CoreGraph3D, scale: float = 1.0, alpha: float = 0.25) -> None:
    """Zones as translucent cylinders / prisms over their bands (grey: every altitude; brown: a band),
    coordinates times ``scale`` (1e-3: km)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    for ring, lo, hi, name in zone_solids(graph.airspace):
        r = ring * scale
        walls = [[(r[i, 0], r[i, 1], lo * scale), (r[i + 1, 0], r[i + 1, 1], lo * scale),
                  (r[i + 1, 0], r[i + 1, 1], hi * scale), (r[i, 0], r[i, 1], hi * scale)] for i in range(len(r) - 1)]
        caps = [[(x, y, z * scale) for x, y in r] for z in (lo, hi)]
        color = "0.6" if (lo, hi) == (graph.airspace.floor_m, graph.airspace.ceiling_m) else "tab:brown"
        ax.add_collection3d(Poly3DCollection(walls + caps, facecolor=color, edgecolor="none", alpha=alpha))


def frame_3d(ax, graph: CoreGraph3D, scale: float = 1.0, unit: str = "m") -> None:
    """The domain's extent and altitude limits as the axes' limits (times ``scale``), labels, view."""
    a3 = graph.airspace
    xmin, ymin, xmax, ymax = a3.base.bounds
    ax.set_xlim(xmin * scale, xmax * scale)
    ax.set_ylim(ymin * scale, ymax * scale)
    ax.set_zlim(a3.floor_m * scale, a3.ceiling_m * scale)
    ax.set_box_aspect((xmax - xmin, ymax - ymin, 0.35 * max(xmax - xmin, ymax - ymin)))
    ax.set_xlabel(f"east [{unit}]")
    ax.set_ylabel(f"north [{unit}]")
    ax.set_zlabel(f"up [{unit}]")
    ax.view_init(elev=28, azim=-115)


def plot_3d(graph: CoreGraph3D, out, paths: list[tuple[str, Trajectory3D]] = (), waypoints=(),
            title: str = "") -> Path:
    """3-D view: zones as cylinders / prisms over their bands, node positions on the bottom layer, paths."""
    plt = _plt()
    km = 1e-3
    fig = plt.figure(figsize=(9, 7))
    ax = fig.add_subplot(projection="3d")
    draw_zones_3d(ax, graph, km)
    pos = graph.nodes.positions * km
    ax.scatter(pos[:, 0], pos[:, 1], np.full(len(pos), graph.layers[0] * km), s=3, c="tab:red", alpha=0.4,
               label=f"{len(pos)} positions × {graph.n_layers} layers")
    for name, tr in paths:
        p = tr.dense(48) * km
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=2, label=f"{name}: {tr.length_m * km:.2f} km")
        ax.plot(p[:, 0], p[:, 1], np.full(len(p), graph.airspace.floor_m * km), lw=0.8, color="0.3", ls=":")
    for w in waypoints:
        ax.scatter([w.east_m * km], [w.north_m * km], [w.up_m * km], color="k", s=25)
    frame_3d(ax, graph, km, "km")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or f"3-D CPG: {int(graph.node_ok.sum())} nodes, {graph.n_arcs} arcs")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_profile(graph: CoreGraph3D, out, paths: list[tuple[str, Trajectory3D]], title: str = "") -> Path:
    """Altitude and flight-path angle against horizontal distance; banded zones crossed are shaded."""
    plt = _plt()
    a3 = graph.airspace
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, height_ratios=(3, 1.3))
    shapes = a3.base.zone_shapes(inflated=True, quad_segs=32)
    lo, hi = a3.band_arrays()
    for name, tr in paths:
        s = np.linspace(0.0, tr.horizontal_length_m, 3000)
        p = tr.position(s)
        line = ax.plot(s * 1e-3, p[:, 2], lw=2, label=f"{name}: {tr.length_m * 1e-3:.2f} km (3-D)")[0]
        ax2.plot(s * 1e-3, np.degrees(np.arctan(tr.tan_gamma(s))), lw=1.2, color=line.get_color())
        for j in tr.joints_s[1:-1]:
            ax.axvline(j * 1e-3, color="0.85", lw=0.5, zorder=0)
        for shp, zl, zh in zip(shapes, lo, hi):
            if not (np.isfinite(zl) or np.isfinite(zh)):
                continue  # zones over all altitudes are never under the path
            inside = shapely.contains_xy(shp, p[:, 0], p[:, 1])
            if inside.any():
                ax.fill_between(s * 1e-3, max(zl, a3.floor_m), min(zh, a3.ceiling_m), where=inside,
                                color=line.get_color(), alpha=0.2, lw=0, hatch="//",
                                label=f"band of a zone under {name}")
    tmax = np.degrees(np.arctan(graph.vertical.tan_max))
    for v in (-tmax, tmax):
        ax2.axhline(v, color="r", ls="--", lw=0.8)
    ax.set_ylabel("up [m]")
    ax.set_ylim(a3.floor_m - 10, a3.ceiling_m + 10)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or "altitude profile (hatched: altitude band ± margin of a zone under that path)")
    ax2.set_ylabel("γ [deg]")
    ax2.set_xlabel("horizontal distance [km]")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
