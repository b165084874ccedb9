"""Goal-directed search on the stored CSR arc table, compiled with numba.

:func:`astar` finds the cheapest path from one start pose to one goal pose
(A*), honouring a per-arc ``enabled`` mask (the arcs a pop-up zone closes,
:mod:`cpgplan.query.restrictions`), so a closed arc costs one byte, not a rebuilt
matrix. The heuristic is ``h(n) = a · |p_n − p_goal|``: every arc's weight is
at least ``a`` (the cost's length weight) times its length, which is at least
its chord, so ``h`` is admissible and consistent and the path is exactly
optimal on the graph. Rounding can make ``h`` inconsistent by an ulp, so a node
whose cost improves after it was expanded is expanded again: optimality never
rests on consistency. :func:`transpose` (a counting sort) gives the table of
arcs *into* each node, on which scipy's Dijkstra makes a goal's distance table
(:meth:`cpgplan.query.planner.Planner.distances`; it is 3-4× faster than a numba heap
Dijkstra over the whole graph, measured).

Why numba: scipy.sparse.csgraph has no A*, no early exit at a target and no
arc mask; rustworkx and igraph take the heuristic as a Python callback per node
(a Python call per expansion), networkit needs its own copy of the graph built
at every open. A ~60-line binary-heap search compiled once (``cache=True``:
later processes load the machine code) runs on the memory-mapped arrays as
they are. ``nogil``: a search can run in a thread beside the flight loop.
"""

from __future__ import annotations

import numpy as np
from numba import njit

NO_NODE = -1
NO_TABLE = np.zeros(0)  # astar's h_table when the straight line is the heuristic


@njit(cache=True, nogil=True)
def _push(hk, hv, size, key, val):
    if size == len(hk):  # grow by doubling (amortized O(1))
        nk = np.empty(2 * size, np.float64)
        nv = np.empty(2 * size, np.int64)
        nk[:size] = hk
        nv[:size] = hv
        hk, hv = nk, nv
    i = size
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] <= key:
            break
        hk[i] = hk[p]
        hv[i] = hv[p]
        i = p
    hk[i] = key
    hv[i] = val
    return hk, hv, size + 1


@njit(cache=True, nogil=True)
def _pop(hk, hv, size):
    key, val = hk[0], hv[0]
    size -= 1
    k, v = hk[size], hv[size]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        if c + 1 < size and hk[c + 1] < hk[c]:
            c += 1
        if hk[c] >= k:
            break
        hk[i] = hk[c]
        hv[i] = hv[c]
        i = c
    if size > 0:
        hk[i] = k
        hv[i] = v
    return key, val, size


@njit(cache=True, nogil=True)
def _seeded(n, nodes, w, link):
    """(cost (n,), link (n,)): the cheapest of the arcs ``w`` onto ``nodes``, and its ``link``; inf / -1 elsewhere."""
    cost = np.full(n, np.inf)
    out = np.full(n, -1, np.int64)
    for k in range(len(nodes)):
        v = nodes[k]
        if w[k] < cost[v]:
            cost[v] = w[k]
            out[v] = link[k]
    return cost, out


@njit(cache=True, nogil=True)
def _h(v, xy, h_per_m, goal_x, goal_y, h_table):
    """The heuristic of node v: ``h_table[v]`` when a table is given, else h_per_m × the straight line to the goal."""
    if len(h_table):
        return h_table[v]
    dx, dy = xy[v, 0] - goal_x, xy[v, 1] - goal_y
    return h_per_m * np.sqrt(dx * dx + dy * dy)


@njit(cache=True, nogil=True)
def astar(indptr, dst, weight, enabled, xy, h_per_m, start_nodes, start_w, goal_w, goal_x, goal_y, h_table):
    """Cheapest path start pose → goal pose through the graph (A*).

    indptr (N+1,), dst (M,), weight (M,): the CSR arc table (arc k = row entry k); enabled (M,) bool.
    xy (N, 2) node positions, m; h_per_m: the heuristic's weight per metre of straight line.
    start_nodes/start_w (k,): the start pose's arcs (end node, weight); goal_w (N,): the weight of
    the arc node → goal (inf: none); goal_x/goal_y: the goal position, m. h_table (N,): a consistent
    lower bound of each node's cost to the goal to use instead of the straight line (empty: none;
    the 3-D planner's, from the plan-view graph).

    Returns (cost, first start arc index or -1, path nodes (start arc's end … goal arc's start),
    number of expansions). cost is inf when the goal cannot be reached.
    """
    n = len(indptr) - 1
    g, pred = _seeded(n, start_nodes, start_w, -2 - np.arange(len(start_nodes)))  # pred -2 - k: start arc k
    hk = np.empty(1 << 12, np.float64)
    hv = np.empty(1 << 12, np.int64)
    size = 0
    for v in range(n):
        if g[v] < np.inf:
            hk, hv, size = _push(hk, hv, size, g[v] + _h(v, xy, h_per_m, goal_x, goal_y, h_table), v)
    best, best_node, expanded = np.inf, -1, 0
    while size > 0:
        f, u, size = _pop(hk, hv, size)
        if f >= best:
            break  # every open path is already at least as costly as the best complete one
        if f > g[u] + _h(u, xy, h_per_m, goal_x, goal_y, h_table):
            continue  # a stale heap entry
        expanded += 1
        gu = g[u]
        if gu + goal_w[u] < best:
            best, best_node = gu + goal_w[u], u
        for e in range(indptr[u], indptr[u + 1]):
            if not enabled[e]:
                continue
            v = dst[e]
            nv = gu + weight[e]
            if nv < g[v]:
                g[v] = nv
                pred[v] = u
                hk, hv, size = _push(hk, hv, size, nv + _h(v, xy, h_per_m, goal_x, goal_y, h_table), v)
    if best_node < 0:
        return np.inf, -1, np.zeros(0, np.int64), expanded
    count, v = 1, best_node
    while pred[v] >= 0:
        v = pred[v]
        count += 1
    path = np.empty(count, np.int64)
    v = best_node
    for i in range(count - 1, -1, -1):
        path[i] = v
        if i > 0:
            v = pred[v]
    return best, -2 - pred[path[0]], path, expanded


@njit(cache=True, nogil=True)
def _transpose(indptr, dst):
    n = len(indptr) - 1
    m = len(dst)
    indptr_t = np.zeros(n + 1, np.int64)
    for e in range(m):
        indptr_t[dst[e] + 1] += 1
    for v in range(n):
        indptr_t[v + 1] += indptr_t[v]
    fill = indptr_t[:-1].copy()
    src_t = np.empty(m, np.int32)
    arc_t = np.empty(m, np.int64)
    for u in range(n):  # sources in order: within each row of the transpose, sources stay sorted
        for e in range(indptr[u], indptr[u + 1]):
            k = fill[dst[e]]
            src_t[k] = u
            arc_t[k] = e
            fill[dst[e]] += 1
    return indptr_t, src_t, arc_t


def transpose(indptr: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The transposed table of a CSR arc table: (indptr_t (N+1,), src_t (M,) int32, arc_t (M,) int64):
    row v lists the arcs into v, sorted by source; arc_t gives each entry's forward arc (a counting
    sort: one pass, no argsort of the M arcs)."""
    return _transpose(np.asarray(indptr, np.int64), np.asarray(dst))
