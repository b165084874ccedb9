"""The cached goal of a 2-D query (paper Sec. III.B step 1): Ef's arcs and every node's distance to it.

:class:`GoalSearch` is the Dijkstra on the transposed graph with one row for the goal (shared with
:mod:`cpgplan.query.planner3d`); :class:`CachedGoal` holds the goal's enlargement, its distances
(costs, m on a pure-length graph) under the current pop-up restrictions, and their upkeep when the
restrictions change, as a mixin of :class:`cpgplan.query.planner.Planner`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from cpgplan.query import search
from cpgplan.poses import Pose2D
from cpgplan.query.restrictions import proven_clear_columns
from cpgplan.query.enlargement import _Arcs, _check_2d
from cpgplan.query.results import QueryStatus


@dataclass(frozen=True)
class _Goal:
    pose: Pose2D
    arcs: _Arcs  # node → goal
    arc_of_node: np.ndarray  # (N,) index into arcs, -1 if none
    weight_in: np.ndarray  # (N,) weight of the arc node → goal (inf: none)
    status: QueryStatus
    reason: str


@dataclass(frozen=True)
class _Distances:
    """Every node's cost to a goal under one set of restrictions (``version``)."""

    goal: Pose2D
    version: int
    dist: np.ndarray  # (N,) cost to the goal (inf: cannot reach)
    succ: np.ndarray  # (N,) next node towards the goal (N = the goal itself)


class GoalSearch:
    """Distances to a goal: Dijkstra on the transposed graph plus one row for the goal (Sec. III.B
    step 1). The row is allocated once, so a new goal costs its arcs and one search, not a copy of
    the arc table."""

    def __init__(self, weights=None, transposed: tuple | None = None):
        """``weights``: the CSR weight matrix; or ``transposed`` = (indptr_t, indices_t, data_t), its
        transpose's arrays (rows sorted), as :func:`cpgplan.query.search.transpose` gives them."""
        if transposed is None:
            wt = weights.T.tocsr()
            wt.sort_indices()
            transposed = (wt.indptr, wt.indices, wt.data)
        indptr, indices, data = transposed
        n, nnz = len(indptr) - 1, len(indices)
        self.n, self._nnz = n, nnz
        self._indptr = np.concatenate([indptr, [nnz]]).astype(np.int64 if nnz >= 2**31 else np.int32)
        self._indices = np.concatenate([indices, np.zeros(n, indices.dtype)])
        self._data = np.concatenate([data, np.zeros(n)])

    def mask(self, closed: np.ndarray, data: np.ndarray) -> None:
        """Give the entries ``closed`` (bool over the table) an infinite weight, the others ``data``."""
        self._data[:self._nnz] = np.where(closed, np.inf, data)

    def distances(self, nodes: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dist (n,) m to the goal, succ (n,) next node towards it; n = the goal itself) for goal
        arcs node → goal of ``lengths`` m (at most one per node)."""
        nnz, k, n = self._nnz, len(nodes), self.n
        self._indices[nnz:nnz + k] = nodes
        self._data[nnz:nnz + k] = lengths
        self._indptr[-1] = nnz + k
        wt = csr_matrix((self._data[:nnz + k], self._indices[:nnz + k], self._indptr), shape=(n + 1, n + 1))
        d, pred = dijkstra(wt, directed=True, indices=n, return_predecessors=True)
        return d[:n], pred[:n].astype(np.int64)


class CachedGoal:
    """The cached goal of :class:`~cpgplan.query.planner.Planner` (a mixin)."""

    def set_goal(self, goal: Pose2D) -> QueryStatus:
        """Enlarge with Ef (its arcs from the graph); returns the goal's status. The distances that
        replans use are made by the first replan (:meth:`distances`)."""
        _check_2d(goal, "goal")
        if self._goal is not None and self._goal.pose == goal:
            return self._goal.status
        N = self.graph.n_nodes
        ok, why = self._pose_ok(goal)
        arcs = self._arcs(self._near_nodes(goal), goal, outgoing=False) if ok else None
        arc_of_node = np.full(N, -1, np.int64)
        weight_in = np.full(N, np.inf)
        status = QueryStatus.OK
        if not ok:
            status, arcs = QueryStatus.GOAL_BLOCKED, _Arcs(*(np.zeros(0),) * 6, np.zeros(0), np.zeros(0),
                                                           np.zeros(0, np.int64))
        elif len(arcs.node) == 0:
            status, why = QueryStatus.GOAL_BLOCKED, f"no admissible arc reaches the goal {goal}"
        else:
            arc_of_node[arcs.node] = np.arange(len(arcs.node))
            weight_in[arcs.node] = arcs.weight
        self._goal = _Goal(goal, arcs, arc_of_node, weight_in, status, why)
        return status

    @property
    def goal_reason(self) -> str:
        """Why the cached goal cannot be planned to ('' when it can or none is set)."""
        return self._goal.reason if self._goal is not None else ""

    def distances(self) -> _Distances:
        """Every node's cost to the cached goal under the current restrictions: one Dijkstra on the
        transposed graph, kept until the goal or the restrictions change."""
        g, d = self._goal, self._dist
        if g is None:
            raise RuntimeError("Planner.distances needs a goal: call set_goal(goal) first")
        version = self._version
        if d is not None and d.goal == g.pose and d.version == version:
            return d
        gs, at, wt, masked = self.prepare()
        if masked != self._version:  # closed arcs weigh inf in the search
            gs.mask(~self._enabled[at], wt)
            self._transposed = (gs, at, wt, self._version)
        dist, succ = gs.distances(g.arcs.node, g.arcs.weight)
        d = _Distances(g.pose, version, dist, succ)
        if self._goal is g and self._version == version:  # (a thread's result for a moved goal is dropped)
            self._dist = d
        return d

    def prepare(self) -> tuple:
        """Make the transposed table the distance tables are searched on (a counting sort and a copy
        of the weights: ~1 s at 15 M arcs), once; :meth:`distances` calls it, a caller may do so
        earlier in a thread (the companion does, at start)."""
        with self._prepare_lock:
            if self._transposed is None:  # scipy's Dijkstra on the transpose
                it, st, at = search.transpose(self.graph.indptr, self.graph.dst)
                wt = self._weight[at]
                self._transposed = (GoalSearch(transposed=(it, st, wt)), at, wt, -1)
            return self._transposed

    @property
    def distances_ready(self) -> bool:
        """Whether a replan to the cached goal can use cached distances (no search)."""
        d, g = self._dist, self._goal
        return d is not None and g is not None and d.goal == g.pose and d.version == self._version

    def _restrict_goal(self) -> None:
        """The cached goal's arcs through the pop-up zones, dropped (the goal itself may now be blocked)."""
        g = self._goal
        if g is None or g.status is not QueryStatus.OK:
            return
        ok, why = self._pose_ok(g.pose)
        keep = np.ones(len(g.arcs.node), bool)
        for r in self._restrictions.values():
            keep &= proven_clear_columns(r, g.arcs.x0, g.arcs.y0, g.arcs.theta, g.arcs.chord, g.arcs.coef)
        arcs = g.arcs.select(keep)
        N = self.graph.n_nodes
        arc_of_node, weight_in = np.full(N, -1, np.int64), np.full(N, np.inf)
        arc_of_node[arcs.node] = np.arange(len(arcs.node))
        weight_in[arcs.node] = arcs.weight
        status = QueryStatus.OK if ok and len(arcs.node) else QueryStatus.GOAL_BLOCKED
        why = why or ("" if len(arcs.node) else f"no admissible arc reaches the goal {g.pose} past the pop-up zones")
        self._goal = _Goal(g.pose, arcs, arc_of_node, weight_in, status, why)
