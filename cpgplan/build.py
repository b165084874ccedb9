"""Offline CPG construction (paper Sec. III.A): nodes → Σ pairs → arcs → admissibility → graph."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from cpgplan.admissibility import admissible
from cpgplan.airspace import Airspace
from cpgplan.arcs import ArcSettings, solve_arcs
from cpgplan.clearance import ClearanceGrid
from cpgplan.graph import CoreGraph
from cpgplan.nodes import NodeRules, Nodes, direction_set, make_nodes
from cpgplan.polynomials import arc_length
from cpgplan.poses import wrap_angle
from cpgplan.sigma import Sigma, position_pairs

CHUNK_ARCS = 100_000


@dataclass
class BuildReport:
    """Counts and the split of build time (s)."""

    n_positions: int = 0
    n_nodes: int = 0
    n_candidates: int = 0
    n_solved: int = 0
    n_admissible: int = 0
    seconds: dict = field(default_factory=dict)

    @property
    def total_s(self) -> float:
        return sum(self.seconds.values())

    def summary(self) -> str:
        s = self.seconds
        split = ", ".join(f"{k} {v:.2f} s" for k, v in s.items())
        return (f"{self.n_positions} positions, {self.n_nodes} nodes, {self.n_candidates} candidate arcs, "
                f"{self.n_admissible} admissible arcs ({self.n_solved - self.n_admissible} inadmissible, "
                f"{self.n_candidates - self.n_solved} unsolved); {self.total_s:.2f} s ({split})")


def candidate_arcs(nodes: Nodes, sigma: Sigma, directions: int):
    """All Σ-compatible node pairs, built per position pair → (src, dst, theta, chord, m0, m1).

    Nodes share one set of K directions, so the Σ tests factor into a (K,)
    test per end and a fixed (K, K) heading-change table per position pair.
    """
    K = directions
    dirs = direction_set(K)
    table = np.full((len(nodes.positions), K), -1, np.int64)
    k_of = np.rint(np.mod(nodes.psi, 2 * np.pi) / (2 * np.pi / K)).astype(np.int64) % K
    table[nodes.pos, k_of] = np.arange(len(nodes))
    turn = np.abs(wrap_angle(dirs[:, None] - dirs[None, :])) <= np.radians(sigma.max_turn_deg) + 1e-12
    lim = np.radians(90.0 - sigma.tangent_margin_deg)
    pp = position_pairs(nodes.positions, sigma.max_chord_m)
    d = nodes.positions[pp[:, 1]] - nodes.positions[pp[:, 0]]
    chord_p = np.hypot(d[:, 0], d[:, 1])
    pp, d, chord_p = pp[chord_p > sigma.min_chord_m], d[chord_p > sigma.min_chord_m], chord_p[chord_p > sigma.min_chord_m]
    theta_p = np.arctan2(d[:, 1], d[:, 0])
    out = []
    chunk = max(1, 4_000_000 // (K * K))
    for c in range(0, len(pp), chunk):
        sl = slice(c, c + chunk)
        a, b, th = pp[sl, 0], pp[sl, 1], theta_p[sl]
        ta, tb = table[a], table[b]
        rel = wrap_angle(dirs[None, :] - th[:, None])  # (m, K) tangent angle vs chord
        ok_end = np.abs(rel) < lim
        mask = (ok_end & (ta >= 0))[:, :, None] & (ok_end & (tb >= 0))[:, None, :] & turn[None]
        q, ki, kj = np.nonzero(mask)
        out.append((ta[q, ki], tb[q, kj], th[q], chord_p[sl][q], np.tan(rel[q, ki]), np.tan(rel[q, kj])))
    if not out:
        z = np.zeros(0)
        return z.astype(np.int64), z.astype(np.int64), z, z, z, z
    return tuple(np.concatenate(col) for col in zip(*out))


def build_graph(airspace: Airspace, rules: NodeRules, sigma: Sigma, arc_settings: ArcSettings = ArcSettings(),
                progress: bool = False, extra_settings: dict | None = None) -> tuple[CoreGraph, BuildReport]:
    """Build the CPG for ``airspace``; returns the graph and a timing report."""
    rep = BuildReport()
    t = time.perf_counter()

    def lap(name):
        nonlocal t
        now = time.perf_counter()
        rep.seconds[name] = rep.seconds.get(name, 0.0) + now - t
        t = now

    grid = ClearanceGrid.build(airspace)
    lap("clearance grid")
    nodes = make_nodes(airspace, rules)
    rep.n_positions, rep.n_nodes = len(nodes.positions), len(nodes)
    lap("nodes")
    src, dst, theta, chord, m0, m1 = candidate_arcs(nodes, sigma, rules.directions)
    rep.n_candidates = len(src)
    lap("pairs")

    keep_parts, coef_parts, len_parts = [], [], []
    bar = _progress(rep.n_candidates, progress)
    xy = nodes.xy
    for c in range(0, len(src), CHUNK_ARCS):
        sl = slice(c, c + CHUNK_ARCS)
        t_solve = time.perf_counter()
        coef, ok = solve_arcs(arc_settings, chord[sl], m0[sl], m1[sl])
        rep.n_solved += int(ok.sum())
        t_adm = time.perf_counter()
        rep.seconds["arcs"] = rep.seconds.get("arcs", 0.0) + t_adm - t_solve
        good = ok.copy()
        s = src[sl][ok]
        good[ok] = admissible(airspace, grid, xy[s, 0], xy[s, 1], theta[sl][ok], chord[sl][ok], coef[ok])
        rep.seconds["admissibility"] = rep.seconds.get("admissibility", 0.0) + time.perf_counter() - t_adm
        t_len = time.perf_counter()
        keep_parts.append(good)
        coef_parts.append(coef[good])
        len_parts.append(arc_length(chord[sl][good], coef[good]))
        rep.seconds["arcs"] += time.perf_counter() - t_len
        if bar is not None:
            bar.update(len(chord[sl]))
    if bar is not None:
        bar.close()
    t = time.perf_counter()
    keep = np.concatenate(keep_parts) if keep_parts else np.zeros(0, bool)
    coef = np.concatenate(coef_parts) if coef_parts else np.zeros((0, arc_settings.order + 1))
    length = np.concatenate(len_parts) if len_parts else np.zeros(0)
    src, dst, theta, chord = src[keep], dst[keep], theta[keep], chord[keep]
    rep.n_admissible = len(src)
    o = np.lexsort((dst, src))
    settings = {"nodes": rules.as_dict(), "sigma": sigma.as_dict(), "arcs": arc_settings.as_dict(),
                **(extra_settings or {})}
    graph = CoreGraph(
        airspace=airspace, nodes=nodes,
        src=src[o].astype(np.int32), dst=dst[o].astype(np.int32),
        theta=theta[o], chord=chord[o], length=length[o], coef=np.ascontiguousarray(coef[o]),
        grid=grid, settings=settings,
    )
    lap("graph")
    return graph, rep


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="arc", unit_scale=True, desc="arcs", leave=False)
