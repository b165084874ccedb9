"""Online 3-D queries (paper Sec. III.B, Sec. V.C): enlargement with 3-D poses, Dijkstra, waypoints.

As :class:`cpgplan.query.planner.Planner`, with 3-D nodes: a pose (E, N, U, ψ, γ) is
joined to the 2-D nodes within Σ reach by horizontal arcs (the build's 2-D
pipeline), and each horizontal arc to every layer at which its node exists
and that the climb limit allows (certified slope; banded admissibility).
The goal's distances are cached; :meth:`Planner3D.plan_via` plans through a
sequence of poses, one leg per consecutive pair: the legs share the pose's
direction and flight-path angle at each joint, so the path is C1.

Why a module of its own beside :mod:`cpgplan.query.planner`: the enlargement differs in its
mathematics (vertical profiles to every reachable layer, the certified climb limit, banded
admissibility, the flight-path angle at the joints). The search itself is shared: the goal's
Dijkstra (:class:`~cpgplan.query.goal.GoalSearch`), the choice of route and the result types.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from cpgplan.arcs.admissibility import admissible, admissible_3d
from cpgplan.arcs.cubic import ArcSettings
from cpgplan.arcs.connect import connect
from cpgplan.graph.cost import CostSettings, arc_costs, cost_3d
from cpgplan.errors import CpgError
from cpgplan.graph.storage3d import CoreGraph3D
from cpgplan.query.trajectory import Trajectory3D
from cpgplan.graph.nodes import segment_clear
from cpgplan.arcs.polynomials import arc_boxes
from cpgplan.poses import Pose2D, Pose3D
from cpgplan.query.enlargement import nodes_within
from cpgplan.query import search
from cpgplan.query.goal import GoalSearch
from cpgplan.query.results import QueryResult, QueryStatus, choose_route
from cpgplan.arcs.sides import SideZones
from cpgplan.graph.sigma import Sigma, compatible
from cpgplan.arcs.vertical import arc_length_3d, poly_range, profile_coef, slope_lower_bound_ok, slope_within


@dataclass(frozen=True)
class _Arcs3:
    node: np.ndarray  # 3-D node at the other end (-1: the other pose)
    x0: np.ndarray
    y0: np.ndarray
    theta: np.ndarray
    chord: np.ndarray
    coef: np.ndarray
    zcoef: np.ndarray
    length: np.ndarray  # 3-D length, m
    weight: np.ndarray  # the search's weight: the eq. (5) cost (cpgplan.graph.cost), the 3-D length without one

    def columns(self, k: int) -> tuple:
        sl = slice(k, k + 1)
        return self.x0[sl], self.y0[sl], self.theta[sl], self.chord[sl], self.coef[sl], self.zcoef[sl]

    @classmethod
    def empty(cls, order: int) -> "_Arcs3":
        z = np.zeros(0)
        return cls(np.zeros(0, np.int64), z, z, z, z, np.zeros((0, order + 1)), np.zeros((0, 4)), z, z)


@dataclass(frozen=True)
class _Goal:
    pose: Pose3D
    arcs: _Arcs3
    arc_of_node: np.ndarray
    dist: np.ndarray
    succ: np.ndarray
    status: QueryStatus
    reason: str


def _plan_view_lengths(graph: CoreGraph3D):
    """The plan-view graph (n_2d, n_2d) CSR: each horizontal arc's length, m (the shortest of any
    parallel ones); every 3-D arc lies over one of them and is at least as long."""
    from scipy.sparse import csr_matrix

    src, dst, length = graph.h_src.astype(np.int64), graph.h_dst.astype(np.int64), np.asarray(graph.h_length, float)
    order = np.lexsort((length, dst, src))
    src, dst, length = src[order], dst[order], length[order]
    first = np.ones(len(src), bool)
    first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
    n = graph.n_nodes_2d
    return csr_matrix((length[first], (src[first], dst[first])), shape=(n, n))


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _as_3d(pose, what: str) -> Pose3D:
    if isinstance(pose, Pose3D):
        return pose
    if isinstance(pose, Pose2D):
        raise CpgError(f"{what} {pose} has no altitude; a 3-D graph needs E,N,U,HDG poses")
    raise TypeError(f"{what} must be a Pose3D, got {type(pose).__name__}")


class Planner3D:
    """Queries on one stored 3-D graph; cache the goal once, replan from many starts."""

    def __init__(self, graph: CoreGraph3D):
        if not isinstance(graph, CoreGraph3D):
            raise CpgError("Planner3D needs a 3-D graph (built from a config with a [vertical] section); "
                           "for a 2-D graph use cpgplan.query.planner.Planner with E,N,HDG poses")
        self.graph = graph
        s = graph.settings
        self.sigma = Sigma(**s["sigma"])
        self.arc_settings = ArcSettings(**s["arcs"])
        self.vertical = graph.vertical
        a3 = graph.airspace
        a3.warm_all(seed=graph.grid)  # every zone subset a query can meet: none is built mid-flight
        self._always = a3.layer(a3.always)
        self._banded = bool((~a3.always).any())
        m = a3.base.margin_m + 1e-3  # footprint boxes of the banded zones, grown by the margin (+1 mm of rounding)
        self._band_boxes = a3.zone_boxes[~a3.always] + np.array([-m, -m, m, m])
        self._zones = SideZones.from_airspace(self._always[0], self.arc_settings.side_pad_m)
        self.compat_distance_m = float(s["nodes"].get("compat_distance_m", 0.0))
        self._tree = cKDTree(graph.nodes.positions)
        self._pos_start = np.searchsorted(graph.nodes.pos, np.arange(len(graph.nodes.positions) + 1))
        self._xy = graph.nodes.xy
        self._psi = graph.nodes.psi
        w = graph.weights()
        self._search = GoalSearch(w)
        # A*'s arrays (cpgplan.query.search.astar), typed as a 2-D graph file's (read-only tables), so that
        # both searches share one compiled signature; each 3-D node at its 2-D node's position
        self._forward = (_read_only(w.indptr.astype(np.int64)), _read_only(w.indices.astype(np.int32)),
                         _read_only(w.data.astype(np.float64)), np.ones(len(w.data), bool),
                         np.ascontiguousarray(np.tile(self._xy, (graph.n_layers, 1)), np.float64))
        graph._arc_keys  # noqa: B018 (built once here, not in the first query)
        self._goal: _Goal | None = None
        self._cost = graph.cost_settings if graph.cost is not None else CostSettings()
        self._extra = replace(self._cost, length_per_m=0.0)  # the terms besides length, per horizontal arc
        # every 3-D arc weighs at least this × its 3-D length ≥ × its horizontal length (shaved for rounding)
        self._h_per_m = self._cost.length_per_m * (1 - 1e-9)
        self._plan_view = GoalSearch(_plan_view_lengths(graph))

    # -- enlargement -------------------------------------------------------------------
    def _pose_ok(self, pose: Pose3D) -> tuple[bool, str]:
        a3 = self.graph.airspace
        if not a3.within_limits(pose.up_m, pose.up_m):
            return False, f"{pose} is outside the altitude limits [{a3.floor_m:g}, {a3.ceiling_m:g}] m"
        if abs(np.tan(pose.gamma)) > self.vertical.tan_max:
            return False, f"{pose}: flight-path angle beyond ±{self.vertical.max_climb_deg:g}°"
        air, _ = a3.at_altitude(pose.up_m)
        xy = pose.xy[None, :]
        c = float(air.clearance(xy)[0])
        if c <= 0:
            return False, f"{pose} is inside a zone (at its altitude), its margin, or outside the domain"
        if not segment_clear(air, xy, np.array([pose.psi]), self.compat_distance_m)[0]:
            return False, f"{pose} points into a zone or out of the domain within {self.compat_distance_m:.0f} m"
        return True, ""

    def _near_nodes(self, pose: Pose3D) -> np.ndarray:
        return nodes_within(self._tree, self._pos_start, pose.xy, self.sigma.max_chord_m)

    def _horizontal(self, x0, y0, theta, chord, m0, m1):
        air, grid = self._always
        c = connect(air, grid, self._zones, self.arc_settings, x0, y0, theta, chord, m0, m1)
        return c.ok, c.coef, c.length

    def _vertical(self, x0, y0, theta, chord, coef, length, z0, z1, tan0, tan1):
        """(n,) ok and zcoef for horizontal arcs with end altitudes z0 → z1 and end tan γ."""
        v = self.vertical
        pre = slope_lower_bound_ok(z1 - z0, length, v.tan_max)
        zc = profile_coef(v.profile, z0, z1, chord, coef, tan0, tan1)
        ok = pre.copy()
        k = np.nonzero(pre)[0]
        ok[k] = slope_within(chord[k], coef[k], zc[k], v.tan_max)
        k = np.nonzero(ok)[0]
        a3 = self.graph.airspace
        if len(k):
            zmin, zmax = poly_range(zc[k], np.zeros(len(k)), np.ones(len(k)))
            ok[k] = a3.within_limits(zmin, zmax)
            k = np.nonzero(ok)[0]
        if len(k) and self._banded:
            k = k[self._near_banded(x0[k], y0[k], theta[k], chord[k], coef[k])]  # the others are clear of every band
        if len(k) and self._banded:
            free = admissible(a3.base, a3.layer(np.ones(a3.n_zones, bool))[1],
                              x0[k], y0[k], theta[k], chord[k], coef[k])
            kk = k[~free]
            if len(kk):
                ok[kk] = admissible_3d(a3, x0[kk], y0[kk], theta[kk], chord[kk], coef[kk], zc[kk])
        return ok, zc

    def _near_banded(self, x0, y0, theta, chord, coef) -> np.ndarray:
        """(n,) bool: the arc's bounding box meets a banded zone's footprint box grown by the margin
        (the others cannot meet a band)."""
        if len(self._band_boxes) == 0:
            return np.zeros(len(chord), bool)
        lo, hi = arc_boxes(x0, y0, theta, chord, coef)
        b = self._band_boxes
        return ((lo[:, None, 0] <= b[None, :, 2]) & (hi[:, None, 0] >= b[None, :, 0])
                & (lo[:, None, 1] <= b[None, :, 3]) & (hi[:, None, 1] >= b[None, :, 1])).any(axis=1)

    def _arcs(self, nodes2: np.ndarray, pose: Pose3D, outgoing: bool) -> _Arcs3:
        g = self.graph
        px, py, pp = pose.east_m, pose.north_m, pose.psi
        nx, ny, npsi = self._xy[nodes2, 0], self._xy[nodes2, 1], self._psi[nodes2]
        if outgoing:
            mask, theta, chord, m0, m1 = compatible(self.sigma, px, py, pp, nx, ny, npsi)
        else:
            mask, theta, chord, m0, m1 = compatible(self.sigma, nx, ny, npsi, px, py, pp)
        nodes2, theta, chord, m0, m1 = nodes2[mask], theta[mask], chord[mask], m0[mask], m1[mask]
        x0 = np.full(len(nodes2), px) if outgoing else self._xy[nodes2, 0]
        y0 = np.full(len(nodes2), py) if outgoing else self._xy[nodes2, 1]
        ok, coef, hlen = self._horizontal(x0, y0, theta, chord, m0, m1)
        nodes2, x0, y0, theta, chord = nodes2[ok], x0[ok], y0[ok], theta[ok], chord[ok]
        if len(nodes2) == 0:
            return _Arcs3.empty(self.arc_settings.order)
        # replicate over the layers at which the node exists and the climb limit allows
        layers = g.layers
        li, hi = np.nonzero(g.node_ok[:, nodes2] & slope_lower_bound_ok(
            layers[:, None] - pose.up_m, hlen[None, :], self.vertical.tan_max))
        zl = layers[li]
        zp = np.full(len(li), pose.up_m)
        tp = np.full(len(li), np.tan(pose.gamma))
        z0, z1 = (zp, zl) if outgoing else (zl, zp)
        t0, t1 = (tp, 0.0 * tp) if outgoing else (0.0 * tp, tp)
        okv, zc = self._vertical(x0[hi], y0[hi], theta[hi], chord[hi], coef[hi], hlen[hi], z0, z1, t0, t1)
        li, hi, zc = li[okv], hi[okv], zc[okv]
        length = arc_length_3d(chord[hi], coef[hi], zc)
        node3 = li.astype(np.int64) * g.n_nodes_2d + nodes2[hi]
        weight = self._weigh(x0, y0, theta, chord, coef, hlen, hi, length, z0[okv], z1[okv], zc)
        return _Arcs3(node3, x0[hi], y0[hi], theta[hi], chord[hi], coef[hi], zc, length, weight)

    def _weigh(self, x0, y0, theta, chord, coef, hlen, hi, length, z0, z1, zc) -> np.ndarray:
        """Weights of 3-D enlargement arcs (horizontal arcs ``hi`` of the given ones, at altitudes
        z0 → z1, profiles ``zc``), as the build weighed the stored arcs (cpgplan.graph.cost.cost_3d)."""
        if not self._cost.active:
            return length
        extra = arc_costs(self._extra, self.graph.grid, x0, y0, theta, chord, coef, hlen)
        return cost_3d(self._cost, length, extra[hi], hlen[hi], z0, z1, zc)

    def _direct(self, start: Pose3D, goal: Pose3D) -> _Arcs3:
        one = lambda v: np.array([v], float)  # noqa: E731
        mask, theta, chord, m0, m1 = compatible(self.sigma, one(start.east_m), one(start.north_m), one(start.psi),
                                                one(goal.east_m), one(goal.north_m), one(goal.psi))
        if not mask[0]:
            return _Arcs3.empty(self.arc_settings.order)
        x0, y0 = one(start.east_m), one(start.north_m)
        ok, coef, hlen = self._horizontal(x0, y0, theta, chord, m0, m1)
        if not ok[0]:
            return _Arcs3.empty(self.arc_settings.order)
        okv, zc = self._vertical(x0, y0, theta, chord, coef, hlen, one(start.up_m), one(goal.up_m),
                                 one(np.tan(start.gamma)), one(np.tan(goal.gamma)))
        if not okv[0]:
            return _Arcs3.empty(self.arc_settings.order)
        length = arc_length_3d(chord, coef, zc)
        weight = self._weigh(x0, y0, theta, chord, coef, hlen, np.array([0]), length, one(start.up_m), one(goal.up_m),
                             zc)
        return _Arcs3(np.array([-1]), x0, y0, theta, chord, coef, zc, length, weight)

    # -- goal, start, waypoints -----------------------------------------------------
    def set_goal(self, goal, distances: bool = True) -> QueryStatus:
        """Enlarge with the goal (its arcs from the graph) and, with ``distances``, make every node's
        distance to it (one Dijkstra on the transposed graph: what replans read); without, the
        first :meth:`replan` makes them."""
        goal = _as_3d(goal, "goal")
        if self._goal is not None and self._goal.pose == goal:
            if distances:
                self._goal_distances()
            return self._goal.status
        N = self.graph.n_nodes
        ok, why = self._pose_ok(goal)
        arcs = self._arcs(self._near_nodes(goal), goal, outgoing=False) if ok else _Arcs3.empty(
            self.arc_settings.order)
        dist = np.full(N, np.inf)
        succ = np.full(N, -1, np.int64)
        arc_of_node = np.full(N, -1, np.int64)
        status = QueryStatus.OK
        if not ok:
            status = QueryStatus.GOAL_BLOCKED
        elif len(arcs.node) == 0:
            status, why = QueryStatus.GOAL_BLOCKED, f"no admissible arc reaches the goal {goal}"
        else:
            arc_of_node[arcs.node] = np.arange(len(arcs.node))
            dist = succ = None  # (made by _goal_distances)
        self._goal = _Goal(goal, arcs, arc_of_node, dist, succ, status, why)
        if distances:
            self._goal_distances()
        return status

    def _goal_distances(self) -> _Goal:
        """The cached goal with its distance table, made the first time it is needed."""
        g = self._goal
        if g.dist is None:
            dist, succ = self._search.distances(g.arcs.node, g.arcs.weight)
            self._goal = g = replace(g, dist=dist, succ=succ)
        return g

    @property
    def goal_reason(self) -> str:
        """Why the cached goal cannot be planned to ('' when it can or none is set)."""
        return self._goal.reason if self._goal is not None else ""

    def replan(self, start) -> QueryResult:
        t0 = time.perf_counter()
        start = _as_3d(start, "start")
        g = self._goal
        if g is None:
            raise RuntimeError("Planner3D.replan needs a goal: call set_goal(goal) first")
        done = lambda status, **kw: QueryResult(status, query_ms=(time.perf_counter() - t0) * 1e3, **kw)  # noqa: E731
        if g.status is not QueryStatus.OK:
            return done(g.status, reason=g.reason)
        ok, why = self._pose_ok(start)
        if not ok:
            return done(QueryStatus.START_BLOCKED, reason=why)
        g = self._goal_distances()
        arcs = self._arcs(self._near_nodes(start), start, outgoing=True)
        direct = self._direct(start, g.pose)
        status, reason, best, path = choose_route(arcs, direct, g, g.dist, g.succ, self.graph.n_nodes, start)
        if status is not QueryStatus.OK:
            return done(status, reason=reason)
        if best < 0:
            return done(QueryStatus.OK, trajectory=Trajectory3D(*direct.columns(0)), cost=float(direct.weight[0]))
        return done(QueryStatus.OK, trajectory=self._route(arcs, best, path), nodes=tuple(path),
                    cost=float(arcs.weight[best] + g.dist[arcs.node[best]]))

    def _heuristic(self, g: _Goal) -> np.ndarray:
        """A* 's lower bound (n_nodes,) of every 3-D node's cost to the goal: the cost's length weight ×
        its 2-D node's shortest plan-view distance to the goal (:func:`_plan_view_lengths`), from the
        goal arcs' weights. A 3-D path projects onto a plan-view path no longer than itself, every arc
        weighs at least the length weight × its 3-D length, so the bound is admissible and consistent;
        it sees the buildings, which the straight line does not (one Dijkstra on the plan-view graph,
        which has as many arcs as the 3-D graph has over one layer pair)."""
        a, n2 = self._h_per_m, self.graph.n_nodes_2d
        if a <= 0:
            return np.zeros(self.graph.n_nodes)
        seed = np.full(n2, np.inf)
        np.minimum.at(seed, g.arcs.node % n2, g.arcs.weight / a)
        nodes = np.flatnonzero(np.isfinite(seed))
        dist, _ = self._plan_view.distances(nodes, seed[nodes])
        return np.tile(dist * a, self.graph.n_layers)

    def _route(self, arcs: _Arcs3, best: int, path) -> Trajectory3D:
        """The trajectory: start arc ``best`` → graph nodes ``path`` → the goal's arc."""
        p = np.asarray(path)
        mid = self.graph.arc_columns(self.graph.arc_ids(p[:-1], p[1:]))
        parts = [arcs.columns(best), mid, self._goal.arcs.columns(int(self._goal.arc_of_node[p[-1]]))]
        return Trajectory3D(*(np.concatenate(col) for col in zip(*parts)))

    def plan(self, start, goal) -> QueryResult:
        """A leg to a new goal: the goal's and the start's arcs, then A* towards the goal (its
        heuristic: the horizontal straight line times the cost's length weight, below every 3-D
        arc's weight), so the search grows with the part of the graph between the poses. With the
        goal's distance table already made (the goal cached), a replan instead."""
        t0 = time.perf_counter()
        start = _as_3d(start, "start")
        done = lambda status, **kw: QueryResult(status, query_ms=(time.perf_counter() - t0) * 1e3, **kw)  # noqa: E731
        self.set_goal(goal, distances=False)
        g = self._goal
        if g.status is not QueryStatus.OK:
            return done(g.status, reason=g.reason)
        if g.dist is not None:
            r = self.replan(start)
            return QueryResult(r.status, r.trajectory, r.nodes, r.reason, (time.perf_counter() - t0) * 1e3, r.cost)
        ok, why = self._pose_ok(start)
        if not ok:
            return done(QueryStatus.START_BLOCKED, reason=why)
        arcs = self._arcs(self._near_nodes(start), start, outgoing=True)
        direct = self._direct(start, g.pose)
        if len(arcs.node) == 0 and len(direct.node) == 0:
            return done(QueryStatus.START_BLOCKED, reason=f"no admissible arc leaves the start {start}")
        indptr, dst, weight, enabled, xy = self._forward
        goal_w = np.full(self.graph.n_nodes, np.inf)
        goal_w[g.arcs.node] = g.arcs.weight
        cost, best, path, _ = search.astar(indptr, dst, weight, enabled, xy, self._h_per_m,
                                           arcs.node.astype(np.int64), arcs.weight, goal_w, g.pose.east_m,
                                           g.pose.north_m, self._heuristic(g))
        if len(direct.node) and direct.weight[0] <= cost:
            return done(QueryStatus.OK, trajectory=Trajectory3D(*direct.columns(0)), cost=float(direct.weight[0]))
        if not np.isfinite(cost):
            return done(QueryStatus.UNREACHABLE, reason=f"the graph joins no arc from {start} to the goal {g.pose}")
        nodes = tuple(path.tolist())
        return done(QueryStatus.OK, trajectory=self._route(arcs, int(best), nodes), nodes=nodes, cost=float(cost))

    def plan_via(self, poses) -> QueryResult:
        """A path through ``poses`` (≥ 2 Pose3D) in order: one leg per pair, joined C1 at each waypoint."""
        t0 = time.perf_counter()
        poses = [_as_3d(p, f"waypoint {i}") for i, p in enumerate(poses)]
        if len(poses) < 2:
            raise CpgError("plan_via needs at least two poses")
        legs, nodes, cost = [], [], 0.0
        for i, (a, b) in enumerate(zip(poses[:-1], poses[1:])):
            r = self.plan(a, b)
            if not r:
                why = f"leg {i + 1} ({a} -> {b}): {r.reason}"
                return QueryResult(r.status, reason=why, query_ms=(time.perf_counter() - t0) * 1e3)
            legs.append(r.trajectory)
            nodes += list(r.nodes)
            cost += r.cost
        traj = Trajectory3D.concat(legs)
        return QueryResult(QueryStatus.OK, traj, tuple(nodes), "", (time.perf_counter() - t0) * 1e3, cost)


def planner_for(graph):
    """The planner of a stored graph: :class:`Planner3D` for a 3-D graph, else :class:`cpgplan.query.planner.Planner`."""
    if isinstance(graph, CoreGraph3D):
        return Planner3D(graph)
    from cpgplan.query.planner import Planner

    return Planner(graph)
