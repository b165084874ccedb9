"""Turning fans: extra start poses on the vehicle's tightest turns (issue 14, part 2).

The stored nodes sit every few hundred metres with D directions each, so a route can only turn
where nodes are. A start whose heading points away from the goal then turns the long way round or
through a loose curve: on the R = 300 m ``paper_2d`` graph, from ψ = 160° the search looped left,
13 % over the lower bound, where the sampling planner BIT* turned right (6.8 %).

A fan adds, at query time, the poses reached from the start by turning left or right on a circle
of radius ``r`` in steps of ``step`` up to ``max_turn``: per side a chain of short arcs
start → P1 → P2 → … (each arc turns by one step: its chord is 2·r·sin(step/2) and it leaves and
arrives at step/2 from its chord). From every fan pose P_k the search may leave by the same kind of
enlargement arcs as from the start, weighted by their own weight plus the chain's. The chain's arcs
go through the same certification as every enlargement arc (Σ, Σ1, the admissibility proof, the
pop-up zones'), so a route through a fan is as C1, admissible and Σ-compatible as any other; a
chain stops at its first arc that fails.

This module holds the geometry; :class:`cpgplan.query.planner.Planner` uses it for full queries, and
for replans to a cached goal when the goal bears more than ``FAN_REPLAN_DEG`` off the heading (the
start of a flight, a new target behind: in steady flight along a route it would cost ~2 ms a replan
for nothing); ``Planner(graph, fans=False)`` turns it off. Frames and units: local ENU metres; ψ in
radians from east, counter-clockwise (the paper's ψ).
"""

from __future__ import annotations

import numpy as np

FAN_STEP_DEG = 45.0  # heading change per chain arc, deg (at most Σ's max_turn_deg)
FAN_MAX_DEG = 135.0  # the widest turn a fan offers on each side, deg
FAN_RADIUS_FACTOR = 1.15  # r = 1.15 R on graphs with a turn radius R (the chain's arcs then keep Σ1 with margin)
FAN_CHORD_FRACTION = 0.01  # r = 1 % of Σ's longest chord on graphs without one (cubic arcs)
FAN_REACH = 0.5  # fan poses' arcs reach nodes within this fraction of Σ's longest chord
FAN_REPLAN_DEG = 90.0  # a replan to a cached goal uses the fan only when the goal bears more than this off the heading
FAN_CANDIDATES = 16  # enlargement arcs per fan pose (see cpgplan.query.enlargement.Enlargement._fan_cands)


def fan_radius(min_radius_m: float, max_chord_m: float) -> float:
    """The fans' turn radius, m: 1.15 R on graphs with a turn radius R > 0, else 1 % of Σ's
    longest chord (cubic graphs have no curvature limit; the fan then stands for a tight turn)."""
    return FAN_RADIUS_FACTOR * min_radius_m if min_radius_m > 0 else FAN_CHORD_FRACTION * max_chord_m


def fan_steps(max_turn_deg: float, step_deg: float = FAN_STEP_DEG, max_deg: float = FAN_MAX_DEG) -> tuple[float, int]:
    """(step rad, steps per side): steps of at most ``step_deg`` and Σ's ``max_turn_deg``, up to ``max_deg``."""
    step = min(step_deg, max_turn_deg)
    return float(np.radians(step)), int(np.floor(max_deg / step + 1e-9))


def fan_poses(x: float, y: float, psi: float, radius_m: float, step_rad: float, steps: int):
    """The fan of pose (x, y ENU m, ψ rad) → (px, py, ppsi, prev, theta, chord, m0, m1), each (2·steps,).

    Poses k = 0 … steps-1 turn left (counter-clockwise) by (k+1)·step, poses steps … 2·steps-1
    right; ``prev[k]`` is the pose the chain arc into k leaves from (-1: the start). That arc has
    chord angle ``theta`` (rad), chord ``chord`` (m) and chord-frame end slopes ``m0``, ``m1``. Each
    pose is its previous one moved along that chord, so the arc ends exactly where the next begins.
    """
    half = step_rad / 2
    chord_m = 2 * radius_m * np.sin(half)
    n = 2 * steps
    px, py, ppsi = np.empty(n), np.empty(n), np.empty(n)
    theta = np.empty(n)
    for side, base in ((1.0, 0), (-1.0, steps)):
        cx, cy, cpsi = x, y, psi
        for k in range(steps):
            th = cpsi + side * half
            cx, cy = cx + chord_m * np.cos(th), cy + chord_m * np.sin(th)
            cpsi = cpsi + side * step_rad
            px[base + k], py[base + k], ppsi[base + k], theta[base + k] = cx, cy, cpsi, th
    prev = np.concatenate([[-1], np.arange(steps - 1), [-1], np.arange(steps, 2 * steps - 1)])
    slope = np.tan(half)
    m0 = np.concatenate([np.full(steps, -slope), np.full(steps, slope)])
    return px, py, ppsi, prev, theta, np.full(n, chord_m), m0, -m0


def chain_lengths(prev: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """The weight (n,) of the chain start → … → pose k: the sum of its arcs' ``weight`` (inf once
    one is inf, i.e. refused). ``prev`` lists each pose's predecessor before it (see :func:`fan_poses`)."""
    out = np.empty(len(prev))
    for k in range(len(prev)):  # (2 chains of a few poses, in order)
        out[k] = weight[k] + (out[prev[k]] if prev[k] >= 0 else 0.0)
    return out


def chain_of(prev: np.ndarray, k: int) -> list[int]:
    """The chain arcs (their end poses, in flight order) from the start to fan pose ``k``."""
    out = [k]
    while prev[out[-1]] >= 0:
        out.append(int(prev[out[-1]]))
    return out[::-1]
