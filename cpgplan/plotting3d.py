"""Figures of 3-D graphs and paths (Fig. 10): a 3-D view and an altitude profile (matplotlib imported lazily)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

from cpgplan.graph.storage3d import CoreGraph3D, Trajectory3D
from cpgplan.plotting import _plt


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
