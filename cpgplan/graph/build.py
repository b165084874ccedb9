"""Offline CPG construction (paper Sec. III.A): nodes → Σ pairs → arcs → admissibility → graph.

Arcs are made by :func:`cpgplan.arcs.connect.connect` (QP or closed form, Σ1
check, certified admissibility, obstacle sides, true-length weights) in
chunks of consecutive *source nodes*. The chunks depend on the candidates only,
never on the number of workers, and every arc is a pure function of its own
data (OSQP is reset and warm-started per arc), so a parallel build over a
process pool (``workers``, spawn-safe: each worker rebuilds the airspace and
sets OSQP up once per template) returns the same graph as a serial one, bit
for bit. As the paper's conclusion notes, arc construction parallelizes
readily: the same chunks also run as Dask tasks on a cluster (``dask``, the
optional ``dask`` extra), with the same graph.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass, field

import numpy as np

from cpgplan.airspace.planar import Airspace, canonical_json
from cpgplan.arcs.cubic import ArcSettings
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.arcs.connect import ArcStats
from cpgplan.graph.cost import CostSettings
from cpgplan.errors import CpgError
from cpgplan.graph.storage import CoreGraph
from cpgplan.graph.nodes import NodeRules, Nodes, direction_set, make_nodes
from cpgplan.poses import wrap_angle
from cpgplan.graph.sigma import Sigma, position_pairs
from cpgplan.graph.jobs import JobRunner, _context_key

CHUNK_ARCS = 25_000  # target candidates per work unit (cut at source-node boundaries)
BLOCK_CANDIDATES = 8_000_000  # candidates made and solved at a time (cut at source-position boundaries)
CANDIDATES_PER_PAIR = 0.3  # of the K² direction pairs of a position pair, about this share are Σ-compatible


@dataclass
class BuildReport:
    """Counts, the split of build wall time (s) and the QP effort of a build."""

    n_positions: int = 0
    n_nodes: int = 0
    n_candidates: int = 0
    n_solved: int = 0
    n_admissible: int = 0
    workers: int = 1
    seconds: dict = field(default_factory=dict)
    arcs: ArcStats = field(default_factory=ArcStats)

    @property
    def total_s(self) -> float:
        return sum(self.seconds.values())

    @property
    def n_infeasible(self) -> int:
        """Candidates whose QP is infeasible (cheap certificate or OSQP)."""
        return self.arcs.infeasible

    @property
    def n_not_converged(self) -> int:
        return self.arcs.status["not_converged"]

    @property
    def n_curvature_rejected(self) -> int:
        """Solved arcs whose dense check found a true curvature above 1/R."""
        return self.arcs.status["curvature"]

    def summary(self) -> str:
        s = self.seconds
        a = self.arcs
        split = ", ".join(f"{k} {v:.2f} s" for k, v in s.items())
        text = (f"{self.n_positions} positions, {self.n_nodes} nodes, {self.n_candidates} candidate arcs, "
                f"{self.n_admissible} admissible arcs ({a.inadmissible} inadmissible, "
                f"{self.n_candidates - self.n_solved} unsolved: {self.n_infeasible} infeasible, "
                f"{self.n_not_converged} not converged, {self.n_curvature_rejected} over the curvature limit); "
                f"{self.total_s:.2f} s on {self.workers} worker(s) ({split})")
        it = a.iters()
        if len(it):
            us = a.secs() * 1e6
            text += (f"\n  QP: {a.status['closed_form']} closed form, {len(it)} OSQP solves "
                     f"(median {np.median(it):.0f} iterations, {np.median(us):.0f} us)")
        if a.side_arcs:
            text += (f"\n  sides: {a.side_arcs} inadmissible arcs given sides ({a.side_problems} QPs), "
                     f"{a.side_rescued} made admissible; {a.side_too_many} crossed more than the side_zones limit")
        return text


def candidate_arcs(nodes: Nodes, sigma: Sigma, directions: int, pairs: np.ndarray | None = None):
    """All Σ-compatible node pairs, built per position pair → (src, dst, theta, chord, m0, m1).

    Nodes share one set of K directions, so the Σ tests factor into a (K,)
    test per end and a fixed (K, K) heading-change table per position pair.
    ``pairs``: the ordered position pairs (m, 2) to take (default: all within Σ's longest chord).
    """
    K = directions
    dirs, table, turn, lim = _sigma_tables(nodes, sigma, K)
    pp, chord_p, theta_p = _pair_chords(nodes, sigma, pairs)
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
        slope = np.tan(rel)  # (m, K): once per position pair and direction, not per candidate
        out.append((ta[q, ki], tb[q, kj], th[q], chord_p[sl][q], slope[q, ki], slope[q, kj]))
    if not out:
        z = np.zeros(0)
        return z.astype(np.int64), z.astype(np.int64), z, z, z, z
    return tuple(np.concatenate(col) for col in zip(*out))


def count_candidates(nodes: Nodes, sigma: Sigma, directions: int, pairs: np.ndarray | None = None) -> int:
    """How many candidates :func:`candidate_arcs` makes from these position pairs, without making
    them (the build's progress total): per pair, ok_srcᵀ · turn · ok_dst over the K directions."""
    K = directions
    dirs, table, turn, lim = _sigma_tables(nodes, sigma, K)
    pp, _, theta_p = _pair_chords(nodes, sigma, pairs)
    turn = turn.astype(np.float64)  # 0/1 products summed in float64: exact below 2**53
    n, chunk = 0, max(1, 4_000_000 // K)
    for c in range(0, len(pp), chunk):
        sl = slice(c, c + chunk)
        ok_end = np.abs(wrap_angle(dirs[None, :] - theta_p[sl, None])) < lim  # as in candidate_arcs
        ok_a = ok_end & (table[pp[sl, 0]] >= 0)
        ok_b = ok_end & (table[pp[sl, 1]] >= 0)
        n += int(round(float(((ok_a @ turn) * ok_b).sum())))
    return n


def _sigma_tables(nodes: Nodes, sigma: Sigma, K: int):
    """(the K directions (K,) rad, node id per (position, direction) (n_positions, K) or -1, the Σ3
    table (K, K) bool, the tangent limit rad) shared by :func:`candidate_arcs` and :func:`count_candidates`."""
    dirs = direction_set(K)
    table = np.full((len(nodes.positions), K), -1, np.int64)
    k_of = np.rint(np.mod(nodes.psi, 2 * np.pi) / (2 * np.pi / K)).astype(np.int64) % K
    table[nodes.pos, k_of] = np.arange(len(nodes))
    turn = np.abs(wrap_angle(dirs[:, None] - dirs[None, :])) <= np.radians(sigma.max_turn_deg) + 1e-12
    return dirs, table, turn, np.radians(90.0 - sigma.tangent_margin_deg)


def _pair_chords(nodes: Nodes, sigma: Sigma, pairs: np.ndarray | None):
    """The position pairs (m, 2) longer than Σ's shortest chord, their chord lengths (m,) m and
    directions (m,) rad from east (``pairs`` None: all within Σ's longest chord)."""
    pp = position_pairs(nodes.positions, sigma.max_chord_m) if pairs is None else pairs
    d = nodes.positions[pp[:, 1]] - nodes.positions[pp[:, 0]]
    chord_p = np.hypot(d[:, 0], d[:, 1])
    keep = chord_p > sigma.min_chord_m
    d = d[keep]
    return pp[keep], chord_p[keep], np.arctan2(d[:, 1], d[:, 0])


def build_graph(airspace: Airspace, rules: NodeRules, sigma: Sigma, arc_settings: ArcSettings = ArcSettings(),
                progress: bool = False, extra_settings: dict | None = None,
                workers: int | None = None, chunk_arcs: int = CHUNK_ARCS,
                cost: CostSettings | None = None, dask: str | None = None,
                block_candidates: int = BLOCK_CANDIDATES) -> tuple[CoreGraph, BuildReport]:
    """Build the CPG for ``airspace``; returns the graph and a report.

    ``cost``: the eq. (5) terms besides length (:mod:`cpgplan.graph.cost`); when they change the weights,
    the graph stores each arc's cost beside its length and records the settings.

    ``workers``: processes for the arc stage (default ``os.cpu_count()``; 1 =
    in this process). The result does not depend on it. With workers > 1 the
    caller's main module must be import-safe (``if __name__ == "__main__":``).
    ``chunk_arcs``: target candidates per work unit (whole source nodes).
    ``block_candidates``: about how many candidates are held at once: the candidates are made,
    solved and dropped in blocks of whole source positions (in order, so the arcs come out sorted
    by (src, dst) as one block would give them); the build's memory does not grow with the city.
    ``dask``: run the arc stage on a Dask cluster instead (:func:`cpgplan.graph.jobs.run_jobs`): a scheduler
    address, or ``"local"`` for a ``LocalCluster`` of ``workers`` processes here. Same graph.
    """
    workers = max(1, int(workers or os.cpu_count() or 1))
    rep = BuildReport(workers=workers)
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
    pairs = position_pairs(nodes.positions, sigma.max_chord_m)
    pairs = pairs[np.argsort(pairs[:, 0], kind="stable")]  # by source position: blocks of whole sources
    lap("pairs")
    costing = cost is not None and cost.active  # the workers weigh their own arcs (eq. 5) as they make them
    ctx = (_context_key(airspace, grid, arc_settings) + ((canonical_json(cost.as_dict()),) if costing else ()),
           (airspace.to_dict(), (grid.x0, grid.y0, grid.cell_m, grid.values), arc_settings,
            cost.as_dict() if costing else None))
    xy = nodes.xy
    kept: list = []  # per block: (src, dst, theta, chord, coef, length, weights) of the admissible arcs
    # the bar's total is every block's candidates, counted before the first block is made: it never changes
    bar = _progress(count_candidates(nodes, sigma, rules.directions, pairs), progress) if progress else None
    lap("pairs")
    try:
        with JobRunner(workers, dask) as runner:
            for a, b in pair_blocks(pairs[:, 0], rules.directions, block_candidates):
                src, dst, theta, chord, m0, m1 = candidate_arcs(nodes, sigma, rules.directions, pairs[a:b])
                o = np.argsort(src.astype(np.int64) * len(nodes) + dst, kind="stable")  # (src, dst) order
                src, dst, theta, chord, m0, m1 = src[o], dst[o], theta[o], chord[o], m0[o], m1[o]
                rep.n_candidates += len(src)
                lap("pairs")
                jobs = [(xy[src[c:d], 0], xy[src[c:d], 1], theta[c:d], chord[c:d], m0[c:d], m1[c:d])
                        for c, d in source_chunks(src, chunk_arcs)]
                results = runner.run(ctx, jobs, bar)
                del jobs, m0, m1
                for r in results:
                    rep.arcs.merge(r[3])
                keep = np.concatenate([r[0] for r in results]) if results else np.zeros(0, bool)
                kept.append((src[keep], dst[keep], theta[keep], chord[keep],
                             *(np.concatenate([r[i] for r in results]) if results else None for i in (1, 2)),
                             np.concatenate([r[4] for r in results]) if costing and results else None))
                lap("arcs")
        rep.workers = runner.workers
    finally:
        if bar is not None:
            bar.close()

    def column(i, empty):
        parts = [blk[i] for blk in kept if blk[i] is not None]
        return np.concatenate(parts) if parts else empty

    src, dst, theta, chord = (column(i, np.zeros(0)) for i in range(4))
    coef, length = column(4, np.zeros((0, arc_settings.order + 1))), column(5, np.zeros(0))
    weights = column(6, np.zeros(0)) if costing else None
    rep.n_solved = rep.n_candidates - rep.arcs.unsolved
    rep.n_admissible = len(src)
    settings = {**build_settings(rules, sigma, arc_settings, cost), **(extra_settings or {})}
    graph = CoreGraph(airspace, nodes, dst.astype(np.int32), length, grid, settings, weights,
                      src=src.astype(np.int32), theta=theta, chord=chord, coef=np.ascontiguousarray(coef))
    lap("graph")
    return graph, rep


def source_chunks(src: np.ndarray, target: int) -> list[tuple[int, int]]:
    """Slices [a, b) of the src-sorted candidates: whole source nodes, about ``target`` arcs each."""
    if len(src) == 0:
        return []
    starts = np.concatenate([[0], np.nonzero(np.diff(src))[0] + 1])
    out, a = [], 0
    for s in starts[1:]:
        if s - a >= target:
            out.append((a, int(s)))
            a = int(s)
    out.append((a, len(src)))
    return out


def pair_blocks(sources: np.ndarray, directions: int, target: int) -> list[tuple[int, int]]:
    """Slices [a, b) of the source-sorted position pairs: whole source positions, about ``target``
    candidates each (estimated at CANDIDATES_PER_PAIR · K² per pair)."""
    per_block = max(1, int(target / (CANDIDATES_PER_PAIR * directions * directions)))
    if len(sources) == 0:
        return [(0, 0)]
    starts = np.concatenate([[0], np.nonzero(np.diff(sources))[0] + 1, [len(sources)]])
    out, a = [], 0
    for s in starts[1:]:
        if s - a >= per_block or s == len(sources):
            out.append((a, int(s)))
            a = int(s)
    return out


def _progress(total: int, enabled: bool):
    """A tqdm bar over ``total`` candidate arcs (fixed: known before the arcs are made), or None."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="arc", unit_scale=True, desc="arcs", leave=False)


def build_settings(rules: NodeRules, sigma: Sigma, arc_settings: ArcSettings, cost: CostSettings | None = None) -> dict:
    """The settings a graph records (and hashes) for these rules (and its cost terms, when they
    change the weights)."""
    out = {"nodes": rules.as_dict(), "sigma": sigma.as_dict(), "arcs": arc_settings.as_dict()}
    if cost is not None and cost.active:
        out["cost"] = cost.as_dict()
    return out


def cached_graph(cfg, path, progress: bool = True, log=print, beside_build=None) -> CoreGraph:
    """The graph of config ``cfg`` stored at ``path``: loaded when it matches the config's
    airspace and build settings, else built and saved there. ``beside_build``: a context manager
    factory the build runs inside (the front ends pass :func:`cpgplan.query.warm.warming`)."""
    from pathlib import Path


    from cpgplan.graph.storage3d import load_graph

    path = Path(path)
    three_d = cfg.dims == 3
    airspace = cfg.airspace3d if three_d else cfg.airspace
    if path.exists():
        try:
            graph = load_graph(path)
            graph.verify()
            if getattr(graph, "dims", 2) != cfg.dims:
                raise CpgError(f"it is a {getattr(graph, 'dims', 2)}-D graph and the config is {cfg.dims}-D")
            graph.check_airspace(airspace, source=str(cfg.path))
            want = build_settings(cfg.nodes, cfg.sigma, cfg.arcs, cfg.cost)
            have = {k: graph.settings.get(k) for k in ("nodes", "sigma", "arcs", "cost") if k in graph.settings}
            if three_d:
                want["vertical"], have["vertical"] = cfg.vertical.as_dict(), graph.vertical.as_dict()
            if canonical_json(want) == canonical_json(have):
                return graph
            log(f"rebuilding {path}: the config's node, Σ, arc, cost or vertical settings changed")
        except CpgError as e:
            log(f"rebuilding {path}: {e}")
    t = time.perf_counter()
    with (beside_build or contextlib.nullcontext)():
        if three_d:
            from cpgplan.graph.build3d import build_graph3d

            graph, rep = build_graph3d(airspace, cfg.nodes, cfg.sigma, cfg.arcs, cfg.vertical, cost=cfg.cost)
            counts = f"{rep.n_nodes} 3-D nodes, {rep.n_arcs} 3-D arcs"
        else:
            graph, rep = build_graph(airspace, cfg.nodes, cfg.sigma, cfg.arcs, progress=progress, cost=cfg.cost)
            counts = f"{rep.n_nodes} nodes, {rep.n_admissible} arcs"
    path.parent.mkdir(parents=True, exist_ok=True)
    graph.save(path)
    log(f"built {path}: {counts} in {time.perf_counter() - t:.1f} s")
    return graph
