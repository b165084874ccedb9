"""Online CPG queries (paper Sec. III.B): enlargement with E0 and Ef, then Dijkstra.

The stored graph is never modified. A :class:`Planner` owns the per-goal
enlargement: arcs from every Σ-controllable node into the goal Ef, and one
Dijkstra on the transposed graph that gives every node's distance to Ef
(step 1). A replan from a measured pose E0 then costs only E0's own arcs and
a minimum over its neighbours (steps 2–3):

    cost(E0 → Ef) = min( W(E0 → Ef),  min_j W(E0 → E_j) + dist(E_j → Ef) ).

Results are values (:class:`QueryResult`, falsy on failure); exceptions are
kept for programmer errors.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from cpgplan.arcs import ArcSettings
from cpgplan.connect import connect, connect_best
from cpgplan.cost import CostSettings, arc_costs
from cpgplan.errors import CpgError
from cpgplan.graph import CoreGraph
from cpgplan.nodes import segment_clear
from cpgplan.poses import Pose2D
from cpgplan.sides import SideZones
from cpgplan.sigma import Sigma, compatible
from cpgplan.trajectory import Trajectory


class QueryStatus(enum.Enum):
    OK = "ok"
    START_BLOCKED = "start blocked"  # start not in Δ, or no admissible arc leaves it
    GOAL_BLOCKED = "goal blocked"  # goal not in Δ, or no admissible arc reaches it
    UNREACHABLE = "unreachable"  # arcs exist at both ends but the graph does not join them


@dataclass(frozen=True)
class QueryResult:
    """Outcome of a query: truthy only when a trajectory was found."""

    status: QueryStatus
    trajectory: Trajectory | None = None
    nodes: tuple[int, ...] = ()  # CPG nodes visited, in order
    reason: str = ""
    query_ms: float = 0.0
    cost: float = float("nan")  # the route's weight (eq. 5; its length on a pure-length graph)

    def __bool__(self) -> bool:
        return self.status is QueryStatus.OK

    @property
    def length_m(self) -> float:
        return self.trajectory.length_m if self.trajectory is not None else float("inf")


@dataclass(frozen=True)
class _Arcs:
    """Enlargement arcs (k,) between a pose and graph nodes."""

    node: np.ndarray  # graph node at the other end
    x0: np.ndarray
    y0: np.ndarray
    theta: np.ndarray
    chord: np.ndarray
    coef: np.ndarray
    length: np.ndarray
    weight: np.ndarray  # eq. (5) cost; the length on a pure-length graph

    def select(self, mask: np.ndarray) -> "_Arcs":
        return _Arcs(self.node[mask], self.x0[mask], self.y0[mask], self.theta[mask], self.chord[mask],
                     self.coef[mask], self.length[mask], self.weight[mask])

    def columns(self, k: int) -> tuple:
        sl = slice(k, k + 1)
        return self.x0[sl], self.y0[sl], self.theta[sl], self.chord[sl], self.coef[sl]


@dataclass(frozen=True)
class _Goal:
    pose: Pose2D
    arcs: _Arcs  # node → goal
    arc_of_node: np.ndarray  # (N,) index into arcs, -1 if none
    dist: np.ndarray  # (N,) distance to the goal, m (inf: cannot reach)
    succ: np.ndarray  # (N,) next node towards the goal (N = the goal itself)
    status: QueryStatus
    reason: str


def _check_2d(pose, what: str) -> None:
    if not isinstance(pose, Pose2D):
        raise CpgError(f"{what} {pose} is not a 2-D pose: this is a 2-D graph (built without [vertical]); "
                       "plan on it with E,N,HDG poses, or build a 3-D graph for E,N,U,HDG poses")


class GoalSearch:
    """Distances to a goal: Dijkstra on the transposed graph plus one row for the goal (Sec. III.B
    step 1). The row is allocated once, so a new goal costs its arcs and one search, not a copy of
    the arc table."""

    def __init__(self, weights):
        wt = weights.T.tocsr()
        wt.sort_indices()
        n, nnz = wt.shape[0], wt.nnz
        self.n, self._nnz = n, nnz
        self._indptr = np.concatenate([wt.indptr, [nnz]]).astype(wt.indptr.dtype)
        self._indices = np.concatenate([wt.indices, np.zeros(n, wt.indices.dtype)])
        self._data = np.concatenate([wt.data, np.zeros(n)])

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


def nodes_within(tree: cKDTree, pos_start: np.ndarray, xy: np.ndarray, radius_m: float) -> np.ndarray:
    """Ids of the nodes whose position is within ``radius_m`` of ``xy`` (nodes sorted by position;
    ``pos_start[p]`` is the first node of position p)."""
    p = np.asarray(tree.query_ball_point(xy, radius_m), dtype=np.intp)
    if len(p) == 0:
        return p
    a, b = pos_start[p], pos_start[p + 1]
    n = b - a
    return np.repeat(a, n) + (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n))


def choose_route(arcs, direct, goal, n_nodes: int, start) -> tuple:
    """Step 3 on the enlarged graph: the best of the direct arc and start arc + distance to the goal.

    Returns (status, reason, best, path): ``best`` is the index of the chosen start arc, or -1 for
    the direct arc; ``path`` the graph nodes from the start arc's end to the goal arc's start.
    """
    if len(arcs.node) == 0 and len(direct.node) == 0:
        return QueryStatus.START_BLOCKED, f"no admissible arc leaves the start {start}", None, ()
    total = arcs.weight + goal.dist[arcs.node]
    best = int(np.argmin(total)) if len(total) else -1
    best_cost = total[best] if best >= 0 else np.inf
    if len(direct.node) and direct.weight[0] <= best_cost:
        return QueryStatus.OK, "", -1, ()
    if not np.isfinite(best_cost):
        return QueryStatus.UNREACHABLE, f"the graph joins no arc from {start} to the goal {goal.pose}", None, ()
    path = [int(arcs.node[best])]
    while goal.succ[path[-1]] != n_nodes:
        path.append(int(goal.succ[path[-1]]))
    return QueryStatus.OK, "", best, tuple(path)


class Planner:
    """Queries on one stored graph; cache the goal once, replan from many starts."""

    def __init__(self, graph: CoreGraph):
        self.graph = graph
        s = graph.settings
        self.sigma = Sigma(**s["sigma"])
        self.arc_settings = ArcSettings(**s["arcs"])
        self._zones = SideZones.from_airspace(graph.airspace, self.arc_settings.side_pad_m)
        self.compat_distance_m = float(s["nodes"].get("compat_distance_m", 0.0))
        self._tree = cKDTree(graph.nodes.positions)
        self._pos_start = np.searchsorted(graph.nodes.pos, np.arange(len(graph.nodes.positions) + 1))
        self._xy = graph.nodes.xy
        self._psi = graph.nodes.psi
        self._search = GoalSearch(graph.weights())
        self._goal: _Goal | None = None
        self._cost = graph.cost_settings if graph.cost is not None else CostSettings()

    # -- enlargement -----------------------------------------------------------
    def _pose_ok(self, pose: Pose2D) -> tuple[bool, str]:
        xy = pose.xy[None, :]
        c = float(self.graph.airspace.clearance(xy)[0])
        if c <= 0:
            air = self.graph.airspace
            inside = bool(shapely.contains_xy(air.domain, pose.east_m, pose.north_m))
            near_edge = inside and shapely.distance(air.domain.boundary, shapely.points(pose.xy)) <= air.margin_m
            where = ("outside the operational domain" if not inside else
                     "within the margin of the domain's edge" if near_edge else "inside a no-fly zone or its margin")
            return False, f"{pose} is {where} (clearance {c:.1f} m)"
        if not segment_clear(self.graph.airspace, xy, np.array([pose.psi]), self.compat_distance_m)[0]:
            return False, f"{pose} points into a zone or out of the domain within {self.compat_distance_m:.0f} m"
        return True, ""

    def _near_nodes(self, pose: Pose2D) -> np.ndarray:
        return nodes_within(self._tree, self._pos_start, pose.xy, self.sigma.max_chord_m)

    def _arcs(self, nodes: np.ndarray, pose: Pose2D, outgoing: bool, goal: Pose2D | None = None) -> _Arcs:
        """Admissible arcs pose → nodes (``outgoing``) or nodes → pose. With ``goal``, the
        direct arc pose → goal is solved in the same batch, as node ``-1``."""
        px, py, pp = pose.east_m, pose.north_m, pose.psi
        nx, ny, npsi = self._xy[nodes, 0], self._xy[nodes, 1], self._psi[nodes]
        if goal is not None:
            nodes = np.append(nodes, -1)
            nx, ny, npsi = (np.append(nx, goal.east_m), np.append(ny, goal.north_m), np.append(npsi, goal.psi))
        if outgoing:
            mask, theta, chord, m0, m1 = compatible(self.sigma, px, py, pp, nx, ny, npsi)
        else:
            mask, theta, chord, m0, m1 = compatible(self.sigma, nx, ny, npsi, px, py, pp)
        nodes, theta, chord, m0, m1 = nodes[mask], theta[mask], chord[mask], m0[mask], m1[mask]
        x0 = np.full(len(nodes), px) if outgoing else self._xy[nodes, 0]
        y0 = np.full(len(nodes), py) if outgoing else self._xy[nodes, 1]
        c = self._connect(x0, y0, theta, chord, m0, m1)
        k = c.ok
        return _Arcs(nodes[k], x0[k], y0[k], theta[k], chord[k], c.coef, c.length,
                     self._weigh(x0[k], y0[k], theta[k], chord[k], c.coef, c.length))

    def _weigh(self, x0, y0, theta, chord, coef, length) -> np.ndarray:
        """Enlargement arcs' weights, as the build weighed the stored ones (cpgplan.cost)."""
        if not self._cost.active:
            return length
        return arc_costs(self._cost, self.graph.grid, x0, y0, theta, chord, coef, length)

    def _best_start_arc(self, start: Pose2D, g: "_Goal") -> _Arcs | None:
        """The one start arc (to a node, or straight to the goal as node -1) that minimizes
        arc length + distance on to the goal; admissibility is checked lazily, cheapest first.
        (On a graph with costs the start arcs' costs are only known once solved: None, so that the
        full enlargement weighs them all.)"""
        if self._cost.active:
            return None
        nodes = np.append(self._near_nodes(start), -1)
        nx = np.append(self._xy[nodes[:-1], 0], g.pose.east_m)
        ny = np.append(self._xy[nodes[:-1], 1], g.pose.north_m)
        npsi = np.append(self._psi[nodes[:-1]], g.pose.psi)
        mask, theta, chord, m0, m1 = compatible(self.sigma, start.east_m, start.north_m, start.psi, nx, ny, npsi)
        nodes, theta, chord, m0, m1 = nodes[mask], theta[mask], chord[mask], m0[mask], m1[mask]
        extra = np.where(nodes >= 0, g.dist[np.maximum(nodes, 0)], 0.0)
        x0, y0 = np.full(len(nodes), start.east_m), np.full(len(nodes), start.north_m)
        gr = self.graph
        best = connect_best(gr.airspace, gr.grid, self._zones, self.arc_settings, x0, y0, theta, chord, m0, m1,
                            extra)
        if best is None:
            return None
        k, coef, length = best
        sl = slice(k, k + 1)
        return _Arcs(nodes[sl], x0[sl], y0[sl], theta[sl], chord[sl], coef[None, :], np.array([length]),
                     np.array([length]))

    def _connect(self, x0, y0, theta, chord, m0, m1):
        """The offline build's arc pipeline (solve, Σ1, admissibility, sides, weights)."""
        g = self.graph
        return connect(g.airspace, g.grid, self._zones, self.arc_settings, x0, y0, theta, chord, m0, m1)

    def _direct(self, start: Pose2D, goal: Pose2D) -> _Arcs:
        """The direct arc start → goal alone (empty if Σ or Δ forbid it)."""
        return self._arcs(np.zeros(0, np.intp), start, outgoing=True, goal=goal)

    # -- the goal (step 1) -----------------------------------------------------
    def set_goal(self, goal: Pose2D) -> QueryStatus:
        """Enlarge with Ef and cache every node's distance to it; returns the goal's status."""
        _check_2d(goal, "goal")
        if self._goal is not None and self._goal.pose == goal:
            return self._goal.status
        N = self.graph.n_nodes
        ok, why = self._pose_ok(goal)
        arcs = self._arcs(self._near_nodes(goal), goal, outgoing=False) if ok else None
        dist = np.full(N, np.inf)
        succ = np.full(N, -1, np.int64)
        arc_of_node = np.full(N, -1, np.int64)
        status = QueryStatus.OK
        if not ok:
            status, arcs = QueryStatus.GOAL_BLOCKED, _Arcs(*(np.zeros(0),) * 6, np.zeros(0), np.zeros(0))
        elif len(arcs.node) == 0:
            status, why = QueryStatus.GOAL_BLOCKED, f"no admissible arc reaches the goal {goal}"
        else:
            arc_of_node[arcs.node] = np.arange(len(arcs.node))
            dist, succ = self._search.distances(arcs.node, arcs.weight)
        self._goal = _Goal(goal, arcs, arc_of_node, dist, succ, status, why)
        return status

    @property
    def goal_reason(self) -> str:
        """Why the cached goal cannot be planned to ('' when it can or none is set)."""
        return self._goal.reason if self._goal is not None else ""

    # -- a start (steps 2–3) ---------------------------------------------------
    def replan(self, start: Pose2D) -> QueryResult:
        """Best trajectory from ``start`` to the cached goal (call :meth:`set_goal` first)."""
        t0 = time.perf_counter()
        _check_2d(start, "start")
        g = self._goal
        if g is None:
            raise RuntimeError("Planner.replan needs a goal: call set_goal(goal) first")
        done = lambda status, **kw: QueryResult(status, query_ms=(time.perf_counter() - t0) * 1e3, **kw)  # noqa: E731
        if g.status is not QueryStatus.OK:
            return done(g.status, reason=g.reason)
        ok, why = self._pose_ok(start)
        if not ok:
            return done(QueryStatus.START_BLOCKED, reason=why)
        both = self._best_start_arc(start, g)
        if both is None:  # none admissible with a finite cost: the full enlargement says why
            both = self._arcs(self._near_nodes(start), start, outgoing=True, goal=g.pose)
        is_direct = both.node < 0
        arcs, direct = both.select(~is_direct), both.select(is_direct)
        status, reason, best, path = choose_route(arcs, direct, g, self.graph.n_nodes, start)
        if status is not QueryStatus.OK:
            return done(status, reason=reason)
        if best < 0:
            return done(QueryStatus.OK, trajectory=Trajectory(*direct.columns(0)), cost=float(direct.weight[0]))
        path_arr = np.asarray(path)
        ids = self.graph.arc_ids(path_arr[:-1], path_arr[1:])
        G, xy = self.graph, self._xy
        mid = (xy[G.src[ids], 0], xy[G.src[ids], 1], G.theta[ids], G.chord[ids], G.coef[ids])
        parts = [arcs.columns(best), mid, g.arcs.columns(int(g.arc_of_node[path[-1]]))]
        traj = Trajectory(*(np.concatenate(col) for col in zip(*parts)))
        cost = float(arcs.weight[best] + g.dist[arcs.node[best]])
        return done(QueryStatus.OK, trajectory=traj, nodes=tuple(path), cost=cost)

    def plan(self, start: Pose2D, goal: Pose2D, improve: bool = True) -> QueryResult:
        """Full query: enlarge with both poses, then the minimum-cost path (``improve``: then
        shortened by :func:`cpgplan.improve.improve`)."""
        t0 = time.perf_counter()
        self.set_goal(goal)
        r = self.replan(start)
        if improve:  # issue 14: online route improvement (cpgplan/improve.py)
            from cpgplan.improve import improve as improve_route
            r = improve_route(self, r, start, goal)
        return QueryResult(r.status, r.trajectory, r.nodes, r.reason, (time.perf_counter() - t0) * 1e3, r.cost)
