"""Figures of a flight: the flown track against the plan (matplotlib imported lazily).

Plan view for a 2-D graph (the paper's Fig. 9 style); for a 3-D graph a 3-D view of the
zones over their bands with the plan and the track, the altitude against horizontal distance,
and the flight-path angle against the graph's climb limit. ENU metres about the graph origin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_flight(graph, track: np.ndarray, first_plan: np.ndarray | None, comp, out: Path, title: str) -> Path:
    """Plan view: ``track`` (n, 2+) ENU m flown, ``first_plan`` (m, 2+) the first plan's polyline."""
    from cpgplan.plotting import _plt, draw_airspace

    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 7.5))
    draw_airspace(ax, graph.airspace)
    if first_plan is not None:
        ax.plot(first_plan[:, 0], first_plan[:, 1], "k--", lw=1.2, label="nominal trajectory (first plan)")
    how = f"replanned every {comp.s.replan_distance_m:g} m" if comp.replanning else "no replanning"
    ax.plot(track[:, 0], track[:, 1], "tab:red", lw=1.6, label=f"flown ({how})")
    _draw_replans(ax, comp)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


def _draw_replans(ax, comp) -> None:
    rp = np.array([e.data["start"][:2] for e in comp.events if e.kind == "replan" and "start" in e.data])
    if len(rp):
        ax.plot(rp[:, 0], rp[:, 1], ".", color="tab:blue", ms=4, label="replans")


def plot_flight_3d(graph, track: np.ndarray, plan, comp, out: Path, title: str, waypoints=()) -> Path:
    """3-D graph: ``track`` (n, 6) flown t s, E, N, U m, horizontal and vertical speed m/s;
    ``plan`` the Trajectory3D planned through the legs before take-off (None: not drawn)."""
    from cpgplan.plotting import _plt
    from cpgplan.plotting import draw_zones_3d, frame_3d

    plt = _plt()
    a3 = graph.airspace
    fig = plt.figure(figsize=(15, 7.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    draw_zones_3d(ax, graph, alpha=0.2)
    if plan is not None:
        p = plan.dense(48)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "k--", lw=1.2, label=f"plan before take-off ({plan.length_m:.0f} m)")
    ax.plot(track[:, 1], track[:, 2], track[:, 3], color="tab:red", lw=1.6, label="flown")
    ax.plot(track[:, 1], track[:, 2], np.full(len(track), a3.floor_m), color="0.4", lw=0.6, ls=":")
    for w in waypoints:
        ax.scatter([w.east_m], [w.north_m], [w.up_m], color="k", s=25)
    frame_3d(ax, graph)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title, fontsize=10)

    ax1 = fig.add_subplot(2, 2, 2)
    ax2 = fig.add_subplot(2, 2, 4, sharex=ax1)
    flown_s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(track[:, 1:3], axis=0).T))])
    if plan is not None:
        s = np.linspace(0.0, plan.horizontal_length_m, 2000)
        ax1.plot(s, plan.up(s), "k--", lw=1.2, label="plan before take-off")
        ax2.plot(s, np.degrees(np.arctan(plan.tan_gamma(s))), "k--", lw=1.0)
    ax1.plot(flown_s, track[:, 3], color="tab:red", lw=1.4, label="flown")
    moving = track[:, 4] > 1.0
    gamma = np.degrees(np.arctan2(track[:, 5], np.maximum(track[:, 4], 1e-3)))
    ax2.plot(flown_s[moving], gamma[moving], ".", color="tab:red", ms=1.5, label="flown (horizontal speed > 1 m/s)")
    tmax = np.degrees(np.arctan(graph.vertical.tan_max))
    for v in (-tmax, tmax):
        ax2.axhline(v, color="r", ls="--", lw=0.8)
    ax1.set_ylabel("up [m]")
    ax1.legend(loc="upper left", fontsize=8)
    ax1.set_title("altitude against horizontal distance (plan: along the plan; flown: along the track)", fontsize=9)
    ax2.set_ylabel("flight-path angle [deg]")
    ax2.set_xlabel("horizontal distance [m]")
    ax2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)
