"""Online CPG queries (paper Sec. III.B): enlargement with E0 and Ef, then a search.

The stored graph is never modified. A :class:`Planner` owns the per-goal
enlargement: arcs from every Σ-controllable node into the goal Ef (step 1).

* A full query (:meth:`Planner.plan`) adds the start E0's arcs and runs A*
  towards Ef (:mod:`cpgplan.query.search`): goal-directed, so its cost grows with the
  part of the graph between the poses, not with the whole graph.
* A replan to a cached goal (:meth:`Planner.replan`, the companion's every
  50 m) uses every node's distance to Ef, one Dijkstra on the transposed graph
  made the first time it is needed; a replan then costs only E0's own arcs and
  a minimum over its neighbours (steps 2–3):

      cost(E0 → Ef) = min( W(E0 → Ef),  min_j W(E0 → E_j) + dist(E_j → Ef) ).

Starts may also leave through a *turning fan* (:mod:`cpgplan.query.fans`): poses on the vehicle's
tightest left and right turns, reached by a chain of certified arcs, from which the search may
leave as from the start; a route whose start heading points away from the goal then turns where
the vehicle can, not only where nodes are (``Planner(graph, fans=False)``: without).

Arcs closed by pop-up restrictions (:meth:`Planner.restrict`) are masked in
both searches; a change of the restrictions drops the cached distances, and
replans use A* until they are made again.

Results are values (:class:`QueryResult`, falsy on failure); exceptions are
kept for programmer errors.

Modules
-------
* :mod:`~cpgplan.query.planner`: :class:`Planner`: pop-up restrictions, the lazy full query on QP
  graphs, replans and searches from a start (steps 2–3);
* :mod:`~cpgplan.query.enlargement`: the enlargement arcs between a pose and the graph (E0, Ef, the
  turning fans), a mixin of :class:`Planner`;
* :mod:`~cpgplan.query.goal`: the cached goal Ef and every node's distance to it (step 1,
  :class:`~cpgplan.query.goal.GoalSearch`), a mixin of :class:`Planner`;
* :mod:`~cpgplan.query.results`: :class:`~cpgplan.query.results.QueryStatus`,
  :class:`~cpgplan.query.results.QueryResult` and the choice of route (step 3), shared with
  :mod:`cpgplan.query.planner3d`.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from scipy.spatial import cKDTree

from cpgplan.query import search
from cpgplan.arcs.cubic import ArcSettings
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.graph.cost import CostSettings
from cpgplan.arcs.bounds import zone_disks
from cpgplan.errors import CpgError
from cpgplan.query.fans import fan_radius
from cpgplan.graph.storage import CoreGraph
from cpgplan.poses import Pose2D
from cpgplan.query.restrictions import PROOF_GRID_NODES, Restriction, arcs_near, check_polygon, proof_airspace, proven_clear
from cpgplan.arcs.sides import SideZones
from cpgplan.graph.sigma import Sigma
from cpgplan.query.trajectory import Trajectory
from cpgplan.query.enlargement import Enlargement, _Arcs, _Fan, _check_2d, _joined
from cpgplan.query.goal import CachedGoal, _Distances, _Goal
from cpgplan.query.results import QueryResult, QueryStatus, choose_route


LAZY_FIRST_BATCH = 96  # enlargement QPs solved in a lazy full query's first round per side (then doubled)


class Planner(Enlargement, CachedGoal):
    """Queries on one stored graph; cache the goal once, replan from many starts. ``fans``: starts
    may also leave through their turning fans (:mod:`cpgplan.query.fans`), of turn radius ``fan_radius_m``
    (m; default :func:`cpgplan.query.fans.fan_radius`)."""

    def __init__(self, graph: CoreGraph, fans: bool = True, fan_radius_m: float | None = None):
        self.graph = graph
        self.fans = fans
        s = graph.settings
        self.sigma = Sigma(**s["sigma"])
        self.arc_settings = ArcSettings(**s["arcs"])
        self.fan_radius_m = (fan_radius(self.arc_settings.min_radius_m, self.sigma.max_chord_m)
                             if fan_radius_m is None else float(fan_radius_m))
        if not (np.isfinite(self.fan_radius_m) and self.fan_radius_m > 0):
            raise CpgError(f"fan_radius_m must be > 0 m, got {fan_radius_m}")
        self._fan_shape = None  # (solved?, coef (2, l+1)): the two shapes of every fan chain arc, made once
        self._zones = SideZones.from_airspace(graph.airspace, self.arc_settings.side_pad_m)
        self.compat_distance_m = float(s["nodes"].get("compat_distance_m", 0.0))
        self._tree = cKDTree(graph.nodes.positions)
        self._pos_start = np.searchsorted(graph.nodes.pos, np.arange(len(graph.nodes.positions) + 1))
        self._xy = graph.nodes.xy
        self._psi = graph.nodes.psi
        self._weight = graph.weight
        self._enabled = np.ones(graph.n_arcs, bool)  # False: closed by a restriction
        self._closed = np.zeros(graph.n_arcs, np.uint8)  # how many active restrictions close each arc
        self._restrictions: dict[str, Restriction] = {}
        self._version = 0  # bumped by every change of ``_enabled``
        self._transposed = None  # (GoalSearch on the transpose, arc_t, its weights, masked version): prepare()
        self._prepare_lock = threading.Lock()
        self._goal: _Goal | None = None
        self._dist: _Distances | None = None
        self._cost = graph.cost_settings if graph.cost is not None else CostSettings()
        # every weight ≥ this × the arc's length ≥ × its chord (shaved like the enlargement's lower bounds)
        self._h_per_m = self._cost.length_per_m * (1 - 1e-9)
        self._disks = zone_disks(graph.airspace) if self.arc_settings.order > 3 else None  # lazy QP bounds

    # -- pop-up restrictions (cpgplan.query.restrictions) ------------------------------
    def restrict(self, name: str, polygon, reopen: bool = True) -> Restriction:
        """Close every arc that pop-up zone ``polygon`` (ENU m, plus the airspace's margin) may touch;
        with ``reopen``, then reopen those the certified test proves clear (else call
        :meth:`reopen` later, e.g. in a thread). Replaces a zone of the same name."""
        polygon = check_polygon(polygon, name)
        if name in self._restrictions:
            self.lift(name)
        g = self.graph
        ids = arcs_near(g, self._tree, self._pos_start, polygon, g.airspace.margin_m, g.box_reach_m)
        proof = proof_airspace(g.airspace, polygon, name, 2 * g.box_reach_m)
        r = Restriction(name, polygon, ids, proof, ClearanceGrid.build(proof, max_nodes=PROOF_GRID_NODES))
        self._closed[ids] += 1
        self._enabled[ids] = False
        self._restrictions[name] = r
        self._version += 1
        self._restrict_goal()
        if reopen:
            self.reopen(name)
        return r

    def reopen(self, name: str) -> int:
        """Reopen the arcs pop-up zone ``name`` closed that are proven clear of it; returns how many."""
        r = self._restrictions.get(name)
        if r is None or len(r.closed) == 0:
            return 0
        ok = proven_clear(self.graph, r, r.closed)
        ids = r.closed[ok]
        r.closed = r.closed[~ok]
        self._closed[ids] -= 1
        self._enabled[ids] = self._closed[ids] == 0
        self._version += 1
        return len(ids)

    def lift(self, name: str) -> bool:
        """Remove pop-up zone ``name`` (expired): its arcs open again unless another zone closes them."""
        r = self._restrictions.pop(name, None)
        if r is None:
            return False
        self._closed[r.closed] -= 1
        self._enabled[r.closed] = self._closed[r.closed] == 0
        self._version += 1
        if self._goal is not None:
            pose, self._goal = self._goal.pose, None
            self.set_goal(pose)  # its arcs again, with this zone gone
        return True

    @property
    def restrictions(self) -> tuple[Restriction, ...]:
        return tuple(self._restrictions.values())

    # -- full queries on QP graphs: lazy enlargement ------------------------------
    def _lazy(self) -> bool:
        """Whether full queries solve their start and goal arcs lazily: QP graphs (orders > 3) with
        pure-length weights. (Cubic arcs cost a closed form and a proof each: on a city, checking them
        all and searching once took 18.5 ms; lazily, in rounds of A* between the buildings, 142 ms.)"""
        return self.arc_settings.order > 3 and not self._cost.active

    def _plan_lazy(self, start: Pose2D, goal: Pose2D, t0: float) -> QueryResult:
        """A full query solving (QP graphs) and checking only the start and goal arcs that can win.

        Unsolved enlargement arcs enter A* with a lower bound of their length
        (:meth:`_weight_bounds`); whenever the best path begins or ends on
        an unsolved arc, that arc (and the next few most promising of its side) is solved — its
        exact length, or removed if the pipeline finds no admissible arc — and A* runs again. A
        path whose end arcs are both solved is optimal: every other path is at least its bound."""
        done = lambda status, **kw: QueryResult(status, query_ms=(time.perf_counter() - t0) * 1e3, **kw)  # noqa: E731
        ok, why = self._pose_ok(goal)
        if not ok:
            return done(QueryStatus.GOAL_BLOCKED, reason=why)
        ok, why = self._pose_ok(start)
        if not ok:
            return done(QueryStatus.START_BLOCKED, reason=why)
        S, fan = self._start_cands(start, goal)
        sides = [S, self._candidates(self._near_nodes(goal), goal, False)]
        S, G = sides
        if not (S.node < 0).any() and not self._may_join(S.node, G.node):
            return done(QueryStatus.UNREACHABLE, reason=f"the graph joins no arc from {start} to the goal {goal} "
                                                        "(they are in parts of the graph that no arc links)")
        w = [self._weight_bounds(c) + c.pre for c in sides]
        solved = [np.zeros(len(c.node), bool) for c in sides]
        arcs: list[dict] = [{}, {}]  # candidate index → (coef, length)
        N = self.graph.n_nodes
        g_of_node = np.full(N, -1, np.int64)
        g_of_node[G.node] = np.arange(len(G.node))
        s_nodes = np.nonzero(S.node >= 0)[0]
        direct = np.nonzero(S.node < 0)[0]
        xs = self._xy[np.maximum(S.node, 0)]
        far = [np.where(S.node >= 0, np.hypot(goal.east_m - xs[:, 0], goal.north_m - xs[:, 1]), 0.0),  # m, to rank
               np.hypot(self._xy[G.node, 0] - start.east_m, self._xy[G.node, 1] - start.north_m)]
        batch = [LAZY_FIRST_BATCH, LAZY_FIRST_BATCH]

        def solve(side: int, first: int, everything: bool = False) -> None:
            open_ = np.nonzero(~solved[side] & np.isfinite(w[side]))[0]
            if not everything:
                rank = w[side][open_] + far[side][open_]
                open_ = open_[np.argsort(rank, kind="stable")[:batch[side]]]
                open_ = np.union1d(open_, [first]) if first >= 0 else open_
                batch[side] *= 2
            ok, got = self._solve(sides[side], open_)
            solved[side][open_] = True
            w[side][open_[~ok]] = np.inf
            w[side][open_[ok]] = got.weight
            for i, k in enumerate(open_[ok]):
                arcs[side][int(k)] = (got.coef[i], got.length[i])

        while True:
            goal_w = np.full(N, np.inf)
            goal_w[G.node] = w[1]
            cost, k, path, _ = search.astar(self.graph.indptr, self.graph.dst, self._weight, self._enabled, self._xy,
                                            self._h_per_m, S.node[s_nodes].astype(np.int64), w[0][s_nodes], goal_w,
                                            goal.east_m, goal.north_m, search.NO_TABLE)
            d = int(direct[np.argmin(w[0][direct])]) if len(direct) else -1
            if d >= 0 and w[0][d] <= cost and np.isfinite(w[0][d]):
                if not solved[0][d]:
                    solve(0, d)
                    continue
                parts = [*self._lead(fan, S.origin[d]), self._columns(S, d, arcs[0][d][0])]
                return done(QueryStatus.OK, trajectory=_joined(parts),
                            cost=float(w[0][d]))
            if not np.isfinite(cost):
                if not (solved[0].all() and solved[1].all()):  # every candidate solved: then say why
                    solve(0, -1, everything=True)
                    solve(1, -1, everything=True)
                    continue
                if not np.isfinite(w[0]).any():
                    return done(QueryStatus.START_BLOCKED, reason=f"no admissible arc leaves the start {start}")
                if not np.isfinite(w[1]).any():
                    return done(QueryStatus.GOAL_BLOCKED, reason=f"no admissible arc reaches the goal {goal}")
                return done(QueryStatus.UNREACHABLE, reason=f"the graph joins no arc from {start} to the goal {goal}")
            ks, kg = int(s_nodes[k]), int(g_of_node[path[-1]])
            if solved[0][ks] and solved[1][kg]:
                break
            if not solved[0][ks]:
                solve(0, ks)
            if not solved[1][kg]:
                solve(1, kg)
        nodes = path.tolist()
        mid = self.graph.arc_columns(self.graph.arc_ids(path[:-1], path[1:]))
        parts = [*self._lead(fan, S.origin[ks]), self._columns(S, ks, arcs[0][ks][0]), mid,
                 self._columns(G, kg, arcs[1][kg][0])]
        traj = _joined(parts)
        return done(QueryStatus.OK, trajectory=traj, nodes=tuple(nodes), cost=float(cost))

    # -- a start (steps 2–3) ---------------------------------------------------
    def replan(self, start: Pose2D, search_if_stale: bool = False) -> QueryResult:
        """Best trajectory from ``start`` to the cached goal (call :meth:`set_goal` first).

        With cached distances (:meth:`distances`) it costs the start's arcs only. Without them (a
        new goal, changed restrictions) it makes them first, or with ``search_if_stale`` runs A*
        from ``start`` instead (the first replan after a pop-up zone: the distances can follow in a
        thread)."""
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
        if search_if_stale and not self.distances_ready:
            return self._search_from(start, t0)
        d = self.distances()
        found = self._best_start_arc(start, d.dist)
        if found is None:  # none admissible with a finite cost: the full enlargement says why
            found = self._arcs(self._near_nodes(start), start, outgoing=True, goal=g.pose), None
        both, fan = found
        arcs, direct = both.select(both.node >= 0), both.cheapest_direct()
        status, reason, best, path = choose_route(arcs, direct, g, d.dist, d.succ, self.graph.n_nodes, start)
        if status is not QueryStatus.OK:
            return done(status, reason=reason)
        if best < 0:
            return done(QueryStatus.OK, trajectory=self._direct_route(direct, fan), cost=float(direct.weight[0]))
        cost = float(arcs.weight[best] + d.dist[arcs.node[best]])
        return done(QueryStatus.OK, trajectory=self._route(arcs, best, path, fan), nodes=tuple(path), cost=cost)

    def _may_join(self, start_nodes: np.ndarray, goal_nodes: np.ndarray) -> bool:
        """False when no start node shares a weakly connected component of the graph with a goal
        node: then no path joins them (restrictions only remove arcs), and A* need not explore every
        node it can reach to find that out. The components come with the graph file
        (:meth:`~cpgplan.graph.storage.CoreGraph.components`)."""
        c = self.graph.components()
        return bool(np.isin(c[np.asarray(start_nodes, np.int64)], c[np.asarray(goal_nodes, np.int64)]).any())

    def _route(self, arcs: _Arcs, best: int, path, fan: _Fan | None = None) -> Trajectory:
        """The trajectory: (fan chain →) start arc ``best`` → graph nodes ``path`` → the goal's arc."""
        path_arr = np.asarray(path)
        ids = self.graph.arc_ids(path_arr[:-1], path_arr[1:])
        mid = self.graph.arc_columns(ids)
        g = self._goal
        parts = [*self._lead(fan, arcs.origin[best]), arcs.columns(best), mid,
                 g.arcs.columns(int(g.arc_of_node[path[-1]]))]
        return _joined(parts)

    def _direct_route(self, direct: _Arcs, fan: _Fan | None) -> Trajectory:
        """The trajectory of direct arc 0 to the goal, after its fan chain if any."""
        parts = [*self._lead(fan, direct.origin[0]), direct.columns(0)]
        return _joined(parts)

    def _search_from(self, start: Pose2D, t0: float) -> QueryResult:
        """Steps 2–3 by A* from ``start`` (already checked) to the cached goal."""
        g = self._goal
        done = lambda status, **kw: QueryResult(status, query_ms=(time.perf_counter() - t0) * 1e3, **kw)  # noqa: E731
        cands, fan = self._start_cands(start, g.pose)
        both = self._solve(cands)[1]
        arcs, direct = both.select(both.node >= 0), both.cheapest_direct()
        if len(arcs.node) == 0 and len(direct.node) == 0:
            return done(QueryStatus.START_BLOCKED, reason=f"no admissible arc leaves the start {start}")
        if len(direct.node) == 0 and not self._may_join(arcs.node, g.arcs.node):
            return done(QueryStatus.UNREACHABLE, reason=f"the graph joins no arc from {start} to the goal {g.pose} "
                                                        "(they are in parts of the graph that no arc links)")
        cost, best, path, _ = search.astar(self.graph.indptr, self.graph.dst, self._weight, self._enabled, self._xy,
                                           self._h_per_m, arcs.node.astype(np.int64), arcs.weight, g.weight_in,
                                           g.pose.east_m, g.pose.north_m, search.NO_TABLE)
        if len(direct.node) and direct.weight[0] <= cost:
            return done(QueryStatus.OK, trajectory=self._direct_route(direct, fan), cost=float(direct.weight[0]))
        if not np.isfinite(cost):
            return done(QueryStatus.UNREACHABLE, reason=f"the graph joins no arc from {start} to the goal {g.pose}")
        nodes = tuple(path.tolist())
        return done(QueryStatus.OK, trajectory=self._route(arcs, int(best), nodes, fan), nodes=nodes, cost=float(cost))

    def plan(self, start: Pose2D, goal: Pose2D, improve: bool = True) -> QueryResult:
        """Full query: enlarge with both poses, then A* (goal-directed) for the cheapest path on the
        graph; with ``improve``, that route then shortened by :func:`cpgplan.query.improve.improve` (issue
        14; not while pop-up restrictions are active: the improvement's arcs would not see them)."""
        t0 = time.perf_counter()
        r = self._plan(start, goal, t0)
        if improve and r and not self._restrictions:
            from cpgplan.query.improve import improve as improve_route

            r = improve_route(self, r, start, goal)
        return QueryResult(r.status, r.trajectory, r.nodes, r.reason, (time.perf_counter() - t0) * 1e3, r.cost)

    def _plan(self, start: Pose2D, goal: Pose2D, t0: float) -> QueryResult:
        _check_2d(start, "start")
        _check_2d(goal, "goal")
        if self._lazy():
            return self._plan_lazy(start, goal, t0)
        if self.set_goal(goal) is not QueryStatus.OK:
            return QueryResult(self._goal.status, reason=self._goal.reason, query_ms=(time.perf_counter() - t0) * 1e3)
        ok, why = self._pose_ok(start)
        if not ok:
            return QueryResult(QueryStatus.START_BLOCKED, reason=why, query_ms=(time.perf_counter() - t0) * 1e3)
        return self._search_from(start, t0)
