"""Offline 3-D CPG construction (paper Sec. III.A with n = 3, Sec. V.C).

1. positions: contour points of every zone (banded or not), the grid and
   explicit points over the area free of the zones that block at *every*
   altitude (so there are nodes above low zones); × K directions = 2-D nodes;
   a 2-D node exists on a layer when it is Δ-compatible at that altitude;
2. horizontal arcs: the 2-D pipeline (:func:`cpgplan.arcs.connect.connect`: cubic or
   QP, Σ1, obstacle sides, certified admissibility) against the zones that
   block at every altitude, once per 2-D node pair, in parallel chunks;
3. layer pairs: for every horizontal arc and every pair of layers at which
   its ends exist, the mean-slope prefilter |Δz| ≤ S_h·tan γmax, then the
   certified climb/descent check (:func:`cpgplan.arcs.vertical.slope_within`, once
   per (arc, Δz)), then, for arcs that cross a banded zone's footprint, the
   banded admissibility (:func:`cpgplan.arcs.admissibility.admissible_3d`);
4. weights: 3-D lengths.

Why a module of its own beside :mod:`cpgplan.graph.build`: steps 1 and 3 have no 2-D
counterpart (layers, the certified climb limit, banded admissibility). Step 2 is the 2-D
build's own machinery: its candidates and chunks (:mod:`cpgplan.graph.build`) and its work
units (:mod:`cpgplan.graph.jobs`).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from cpgplan.arcs.admissibility import admissible, admissible_3d
from cpgplan.airspace.volumes import Airspace3D
from cpgplan.arcs.cubic import ArcSettings
from cpgplan.graph.build import CHUNK_ARCS, build_settings, candidate_arcs, source_chunks
from cpgplan.graph.jobs import _context_key, _run_chunk
from cpgplan.arcs.connect import ArcStats
from cpgplan.graph.cost import CostSettings, arc_costs, cost_3d
from cpgplan.graph.storage3d import CoreGraph3D
from cpgplan.graph.nodes import NodeRules, Nodes, contour_positions, direction_set, grid_positions, merge_close, segment_clear
from cpgplan.arcs.polynomials import arc_length
from cpgplan.graph.sigma import Sigma
from cpgplan.arcs.vertical import VerticalSettings, arc_length_3d, profile_coef, slope_lower_bound_ok, slope_within


@dataclass
class BuildReport3D:
    n_positions: int = 0
    n_nodes: int = 0  # existing 3-D nodes
    n_h_candidates: int = 0
    n_h_arcs: int = 0  # admissible horizontal arcs (against the all-altitude zones)
    n_layer_candidates: int = 0  # (arc, layer pair) passing the mean-slope prefilter
    n_slope_rejected: int = 0
    n_band_checked: int = 0
    n_band_rejected: int = 0
    n_arcs: int = 0
    workers: int = 1
    seconds: dict = field(default_factory=dict)
    arcs: ArcStats = field(default_factory=ArcStats)

    @property
    def total_s(self) -> float:
        return sum(self.seconds.values())

    def summary(self) -> str:
        split = ", ".join(f"{k} {v:.2f} s" for k, v in self.seconds.items())
        return (f"{self.n_positions} positions, {self.n_nodes} 3-D nodes; {self.n_h_candidates} horizontal "
                f"candidates, {self.n_h_arcs} horizontal arcs; {self.n_layer_candidates} layer-pair candidates, "
                f"{self.n_slope_rejected} over the climb limit, {self.n_band_checked} checked against banded zones "
                f"({self.n_band_rejected} blocked); {self.n_arcs} 3-D arcs; {self.total_s:.2f} s on "
                f"{self.workers} worker(s) ({split})")


def node_positions_3d(a3: Airspace3D, rules: NodeRules) -> np.ndarray:
    """Positions (P, 2) m: explicit, contour (every zone), grid (free of the all-altitude zones)."""
    always, _ = a3.layer(a3.always)
    parts = []
    if rules.explicit:
        e = np.asarray(rules.explicit, float).reshape(-1, 2)
        parts.append(e[always.is_free(e)])
    if rules.contour_offset_m is not None and rules.contour_spacing_m:
        c = contour_positions(a3.base, rules.contour_offset_m, rules.contour_spacing_m)
        parts.append(c)
        low = a3.layer(~a3.always)[0]  # contours of banded zones also above/below them
        if low.n_zones:
            c2 = contour_positions(low, rules.contour_offset_m, rules.contour_spacing_m)
            parts.append(c2[always.is_free(c2)])
    if rules.grid_spacing_m:
        parts.append(grid_positions(always, rules.grid_spacing_m))
    pts = np.concatenate(parts) if parts else np.zeros((0, 2))
    return merge_close(pts, rules.min_separation_m)


def build_graph3d(a3: Airspace3D, rules: NodeRules, sigma: Sigma, arc_settings: ArcSettings,
                  vertical: VerticalSettings, workers: int | None = None, extra_settings: dict | None = None,
                  chunk_arcs: int = CHUNK_ARCS, cost: CostSettings | None = None) -> tuple[CoreGraph3D, BuildReport3D]:
    """Build the 3-D CPG; returns the graph and a report (see the module docstring). ``cost``: the
    eq. (5) terms besides length (cpgplan.graph.cost), stored as each arc's cost when they change the weights."""
    workers = max(1, int(workers or os.cpu_count() or 1))
    rep = BuildReport3D(workers=workers)
    t = time.perf_counter()

    def lap(name):
        nonlocal t
        now = time.perf_counter()
        rep.seconds[name] = rep.seconds.get(name, 0.0) + now - t
        t = now

    layers = np.asarray(vertical.layers_m, float)
    if layers[0] < a3.floor_m or layers[-1] > a3.ceiling_m:
        raise ValueError("layers outside the airspace's altitude limits")
    always_air, always_grid = a3.layer(a3.always)
    banded = bool((~a3.always).any())
    base_grid = a3.layer(np.ones(a3.n_zones, bool))[1] if banded else always_grid
    lap("clearance grids")

    positions = node_positions_3d(a3, rules)
    K = rules.directions
    dirs = direction_set(K)
    pos = np.repeat(np.arange(len(positions)), K).astype(np.int32)
    psi = np.tile(dirs, len(positions))
    nodes = Nodes(positions, pos, psi)
    N2 = len(nodes)
    node_ok = np.zeros((len(layers), N2), bool)
    for li, z in enumerate(layers):
        air, _ = a3.at_altitude(z)
        node_ok[li] = segment_clear(air, nodes.xy, psi, rules.compat_distance_m)
    rep.n_positions, rep.n_nodes = len(positions), int(node_ok.sum())
    lap("nodes")

    src, dst, theta, chord, m0, m1 = candidate_arcs(nodes, sigma, K)
    any_ok = node_ok.any(axis=0)
    keep = any_ok[src] & any_ok[dst]
    src, dst, theta, chord, m0, m1 = src[keep], dst[keep], theta[keep], chord[keep], m0[keep], m1[keep]
    o = np.lexsort((dst, src))
    src, dst, theta, chord, m0, m1 = src[o], dst[o], theta[o], chord[o], m0[o], m1[o]
    rep.n_h_candidates = len(src)
    lap("pairs")

    # Horizontal arcs: the 2-D pipeline against the zones that block at every altitude.
    xy = nodes.xy
    bounds = source_chunks(src, chunk_arcs)
    jobs = [(xy[src[a:b], 0], xy[src[a:b], 1], theta[a:b], chord[a:b], m0[a:b], m1[a:b]) for a, b in bounds]
    ctx = (_context_key(always_air, always_grid, arc_settings),
           (always_air.to_dict(), (always_grid.x0, always_grid.y0, always_grid.cell_m, always_grid.values),
            arc_settings))
    pool = (ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=mp.get_context("spawn"))
            if workers > 1 and len(jobs) > 1 else None)
    try:
        results = list(pool.map(_run_chunk, [ctx] * len(jobs), jobs)) if pool else [_run_chunk(ctx, j) for j in jobs]
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    ok = np.concatenate([r[0] for r in results]) if results else np.zeros(0, bool)
    h_coef = (np.concatenate([r[1] for r in results]) if results else np.zeros((0, arc_settings.order + 1)))
    for r in results:
        rep.arcs.merge(r[3])
    h_src, h_dst, h_theta, h_chord = src[ok].astype(np.int32), dst[ok].astype(np.int32), theta[ok], chord[ok]
    h_coef = np.ascontiguousarray(h_coef)
    h_len = arc_length(h_chord, h_coef)
    n_h = len(h_src)
    rep.n_h_arcs = n_h
    lap("horizontal arcs")

    # Arcs free of *every* zone at every altitude need no banded check.
    hx, hy = xy[h_src, 0], xy[h_src, 1]
    free_all = (admissible(a3.base, base_grid, hx, hy, h_theta, h_chord, h_coef) if banded and n_h
                else np.ones(n_h, bool))
    lap("banded prefilter")

    # Layer pairs: mean-slope prefilter, certified slope per (arc, Δz), banded admissibility.
    tan = vertical.tan_max
    dzs = np.unique(np.abs(layers[None, :] - layers[:, None]))
    slope_ok = {}
    length3 = {}
    for dz in dzs:
        cand = np.nonzero(slope_lower_bound_ok(dz, h_len, tan))[0]
        zc = profile_coef(vertical.profile, np.zeros(len(cand)), np.full(len(cand), dz))
        good = slope_within(h_chord[cand], h_coef[cand], zc, tan)
        rep.n_slope_rejected += 0  # counted per layer pair below
        okv = np.zeros(n_h, bool)
        okv[cand[good]] = True
        slope_ok[dz] = okv
        L3 = np.full(n_h, np.nan)
        g = cand[good]
        L3[g] = arc_length_3d(h_chord[g], h_coef[g], zc[good])
        length3[dz] = L3
    lap("slopes")

    out_src, out_dst, out_h, out_len = [], [], [], []
    for la, za in enumerate(layers):
        for lb, zb in enumerate(layers):
            dz = abs(zb - za)
            ends = node_ok[la, h_src] & node_ok[lb, h_dst]
            pre = ends & slope_lower_bound_ok(dz, h_len, tan)
            rep.n_layer_candidates += int(pre.sum())
            good = pre & slope_ok[dz]
            rep.n_slope_rejected += int((pre & ~good).sum())
            k = np.nonzero(good & ~free_all)[0]
            if len(k):
                rep.n_band_checked += len(k)
                z0, z1 = np.full(len(k), za), np.full(len(k), zb)
                adm = admissible_3d(a3, hx[k], hy[k], h_theta[k], h_chord[k], h_coef[k],
                                    profile_coef(vertical.profile, z0, z1))
                rep.n_band_rejected += int((~adm).sum())
                good[k[~adm]] = False
            k = np.nonzero(good)[0]
            out_src.append(la * N2 + h_src[k].astype(np.int64))
            out_dst.append(lb * N2 + h_dst[k].astype(np.int64))
            out_h.append(k)
            out_len.append(length3[dz][k])
    s3 = np.concatenate(out_src) if out_src else np.zeros(0, np.int64)
    d3 = np.concatenate(out_dst) if out_dst else np.zeros(0, np.int64)
    h3 = np.concatenate(out_h) if out_h else np.zeros(0, np.int64)
    l3 = np.concatenate(out_len) if out_len else np.zeros(0)
    o = np.lexsort((d3, s3))
    rep.n_arcs = len(o)
    lap("layer arcs")

    settings = {**build_settings(rules, sigma, arc_settings, cost), **(extra_settings or {})}
    weights = None
    if cost is not None and cost.active:
        s3, d3, h3, l3 = s3[o], d3[o], h3[o], l3[o]
        o = np.arange(len(s3))
        h_extra = arc_costs(replace(cost, length_per_m=0.0), always_grid, hx, hy, h_theta, h_chord, h_coef, h_len)
        za, zb = layers[s3 // N2], layers[d3 // N2]
        weights = cost_3d(cost, l3, h_extra[h3], h_len[h3], za, zb, profile_coef(vertical.profile, za, zb))
        lap("costs")
    graph = CoreGraph3D(
        airspace=a3, vertical=vertical, nodes=nodes, node_ok=node_ok,
        h_src=h_src, h_dst=h_dst, h_theta=h_theta, h_chord=h_chord, h_length=h_len, h_coef=h_coef,
        src=s3[o].astype(np.int32), dst=d3[o].astype(np.int32), harc=h3[o].astype(np.int32), length=l3[o],
        grid=always_grid, settings=settings, cost=weights)
    lap("graph")
    return graph, rep
