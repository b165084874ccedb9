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
"""

from __future__ import annotations

import enum
import threading
import time
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from cpgplan.query import search
from cpgplan.arcs.admissibility import admissible
from cpgplan.arcs.cubic import ArcSettings, solve_arcs
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.arcs.connect import connect, connect_best
from cpgplan.graph.cost import CostSettings, arc_costs
from cpgplan.arcs.bounds import arc_length_lower_bound, zone_disks
from cpgplan.errors import CpgError
from cpgplan.query.fans import FAN_CANDIDATES, FAN_REACH, chain_lengths, chain_of, fan_poses, fan_radius, fan_steps
from cpgplan.graph.storage import CoreGraph
from cpgplan.graph.nodes import segment_clear
from cpgplan.arcs.polynomials import arc_length
from cpgplan.poses import Pose2D
from cpgplan.query.restrictions import (PROOF_GRID_NODES, Restriction, arcs_near, check_polygon, proof_airspace, proven_clear,
                                  proven_clear_columns)
from cpgplan.arcs.sides import SideZones
from cpgplan.graph.sigma import Sigma, compatible
from cpgplan.query.trajectory import Trajectory


LAZY_FIRST_BATCH = 16  # enlargement QPs solved in a lazy full query's first round per side (then doubled)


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
    weight: np.ndarray  # eq. (5) cost, plus the fan chain's before it; the length on a pure-length graph
    origin: np.ndarray  # (k,) int: 0 the pose itself, k > 0 its fan pose k - 1 (see _Fan)

    def select(self, mask: np.ndarray) -> "_Arcs":
        return _Arcs(self.node[mask], self.x0[mask], self.y0[mask], self.theta[mask], self.chord[mask],
                     self.coef[mask], self.length[mask], self.weight[mask], self.origin[mask])

    def cheapest_direct(self) -> "_Arcs":
        """The direct arcs (node -1) reduced to the cheapest one (empty if none)."""
        d = np.nonzero(self.node < 0)[0]
        return self.select(d[np.argmin(self.weight[d])][None] if len(d) else d)

    def columns(self, k: int) -> tuple:
        sl = slice(k, k + 1)
        return self.x0[sl], self.y0[sl], self.theta[sl], self.chord[sl], self.coef[sl]


@dataclass(frozen=True)
class _Cands:
    """Σ-compatible candidate arcs (k,) between a pose and graph nodes, not yet solved."""

    node: np.ndarray  # graph node at the other end (-1: the direct arc to the goal)
    x0: np.ndarray
    y0: np.ndarray
    theta: np.ndarray
    chord: np.ndarray
    m0: np.ndarray
    m1: np.ndarray
    pre: np.ndarray  # (k,) weight before the arc: its fan chain's (0 from the pose itself)
    origin: np.ndarray  # (k,) int: 0 the pose itself, k > 0 fan pose k - 1

    def __add__(self, other: "_Cands") -> "_Cands":
        return _Cands(*(np.concatenate([a, b]) for a, b in zip(self.columns(), other.columns())))

    def columns(self) -> tuple:
        return self.node, self.x0, self.y0, self.theta, self.chord, self.m0, self.m1, self.pre, self.origin

    def take(self, idx: np.ndarray) -> "_Cands":
        return _Cands(*(a[idx] for a in self.columns()))


@dataclass(frozen=True, eq=False)
class _Fan:
    """A start's turning fan (:mod:`cpgplan.query.fans`): its poses and their certified chains."""

    x: np.ndarray  # (n,) fan pose east, m
    y: np.ndarray  # (n,) north, m
    psi: np.ndarray  # (n,) rad
    prev: np.ndarray  # (n,) the pose each chain arc leaves from (-1: the start)
    x0: np.ndarray  # (n,) chain arc into pose k: chord origin, angle, length, coefficients
    y0: np.ndarray
    theta: np.ndarray
    chord: np.ndarray
    coef: np.ndarray  # (n, l+1)
    pre: np.ndarray  # (n,) weight of the chain start → pose k (inf: a chain arc was refused)

    def columns(self, origin: int) -> tuple:
        """Trajectory columns of the chain to ``origin`` (0: the start itself, none)."""
        k = chain_of(self.prev, origin - 1) if origin > 0 else []
        return self.x0[k], self.y0[k], self.theta[k], self.chord[k], self.coef[k]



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


def _ends(c: "_Cands") -> tuple:
    """Chord ends (ax, ay, bx, by) ENU m of candidates."""
    return c.x0, c.y0, c.x0 + c.chord * np.cos(c.theta), c.y0 + c.chord * np.sin(c.theta)


def _joined(parts: list) -> Trajectory:
    """One trajectory from column tuples (x0, y0, theta, chord, coef) of consecutive arcs."""
    return Trajectory(*(np.concatenate(col) for col in zip(*parts)))


def _check_2d(pose, what: str) -> None:
    if not isinstance(pose, Pose2D):
        raise CpgError(f"{what} {pose} is not a 2-D pose: this is a 2-D graph (built without [vertical]); "
                       "plan on it with E,N,HDG poses, or build a 3-D graph for E,N,U,HDG poses")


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


def nodes_within(tree: cKDTree, pos_start: np.ndarray, xy: np.ndarray, radius_m: float) -> np.ndarray:
    """Ids of the nodes whose position is within ``radius_m`` of ``xy`` (nodes sorted by position;
    ``pos_start[p]`` is the first node of position p)."""
    return nodes_at(pos_start, np.asarray(tree.query_ball_point(xy, radius_m), dtype=np.intp))


def _best_per_group(group: np.ndarray, score: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` lowest ``score`` of each ``group`` (ties by index)."""
    order = np.lexsort((score, group))
    g = group[order]
    return order[np.arange(len(order)) - np.searchsorted(g, g, side="left") < k]


def nodes_at(pos_start: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Ids of the nodes at positions ``p`` (see :func:`nodes_within`)."""
    if len(p) == 0:
        return p
    a, b = pos_start[p], pos_start[p + 1]
    n = b - a
    return np.repeat(a, n) + (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n))


def choose_route(arcs, direct, goal, dist, succ, n_nodes: int, start) -> tuple:
    """Step 3 on the enlarged graph: the best of the direct arc and start arc + distance to the goal.

    Returns (status, reason, best, path): ``best`` is the index of the chosen start arc, or -1 for
    the direct arc; ``path`` the graph nodes from the start arc's end to the goal arc's start.
    """
    if len(arcs.node) == 0 and len(direct.node) == 0:
        return QueryStatus.START_BLOCKED, f"no admissible arc leaves the start {start}", None, ()
    total = arcs.weight + dist[arcs.node]
    best = int(np.argmin(total)) if len(total) else -1
    best_cost = total[best] if best >= 0 else np.inf
    if len(direct.node) and direct.weight[0] <= best_cost:
        return QueryStatus.OK, "", -1, ()
    if not np.isfinite(best_cost):
        return QueryStatus.UNREACHABLE, f"the graph joins no arc from {start} to the goal {goal.pose}", None, ()
    path = [int(arcs.node[best])]
    while succ[path[-1]] != n_nodes:
        path.append(int(succ[path[-1]]))
    return QueryStatus.OK, "", best, tuple(path)


class Planner:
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
        self._components: np.ndarray | None = None  # weakly connected component of each node (first query)
        self._goal: _Goal | None = None
        self._dist: _Distances | None = None
        self._cost = graph.cost_settings if graph.cost is not None else CostSettings()
        # every weight ≥ this × the arc's length ≥ × its chord (shaved like the enlargement's lower bounds)
        self._h_per_m = self._cost.length_per_m * (1 - 1e-9)
        self._disks = zone_disks(graph.airspace) if self.arc_settings.order > 3 else None  # lazy QP bounds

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
        for r in self._restrictions.values():
            c = float(r.clearance(xy)[0])
            if c <= 0:
                return False, f"{pose} is inside pop-up zone {r.name!r} or its margin (clearance {c:.1f} m)"
        return True, ""

    def _near_nodes(self, pose: Pose2D) -> np.ndarray:
        return nodes_within(self._tree, self._pos_start, pose.xy, self.sigma.max_chord_m)

    def _candidates(self, nodes: np.ndarray, pose: Pose2D, outgoing: bool, goal: Pose2D | None = None) -> _Cands:
        """Σ-compatible candidate arcs pose → nodes (``outgoing``) or nodes → pose, unsolved. With
        ``goal``, the direct arc pose → goal is a candidate too, as node ``-1``."""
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
        return _Cands(nodes, x0, y0, theta, chord, m0, m1, np.zeros(len(nodes)), np.zeros(len(nodes), np.int64))

    def _certified(self, x0, y0, theta, chord, coef) -> np.ndarray:
        """The admissibility proof and the pop-up zones' of solved arcs → (k,) bool."""
        g = self.graph
        ok = admissible(g.airspace, g.grid, x0, y0, theta, chord, coef)
        for r in self._restrictions.values():
            ok &= proven_clear_columns(r, x0, y0, theta, chord, coef)
        return ok

    def _fan(self, start: Pose2D) -> _Fan | None:
        """The turning fan of ``start`` with its chains certified; None with fans off or none usable."""
        if not self.fans:
            return None
        step, n = fan_steps(self.sigma.max_turn_deg)
        px, py, ppsi, prev, theta, chord, m0, m1 = fan_poses(start.east_m, start.north_m, start.psi,
                                                             self.fan_radius_m, step, n)
        if self._fan_shape is None:  # each chain arc turns one step left or right: two shapes, solved once
            b = solve_arcs(self.arc_settings, chord[[0, n]], m0[[0, n]], m1[[0, n]])
            self._fan_shape = (bool(b.ok.all()), b.coef)
        solved, shape = self._fan_shape
        if not solved or n == 0:
            return None
        coef = np.repeat(shape, n, axis=0)
        back = np.maximum(prev, 0)
        x0, y0 = np.where(prev >= 0, px[back], start.east_m), np.where(prev >= 0, py[back], start.north_m)
        sigma_ok = compatible(self.sigma, x0, y0, np.where(prev >= 0, ppsi[back], start.psi), px, py, ppsi)[0]
        ok = sigma_ok & self._certified(x0, y0, theta, chord, coef)
        length = arc_length(chord, coef)
        pre = chain_lengths(prev, np.where(ok, self._weigh(x0, y0, theta, chord, coef, length), np.inf))
        if not np.isfinite(pre).any():
            return None
        return _Fan(px, py, ppsi, prev, x0, y0, theta, chord, coef, pre)

    def _start_cands(self, start: Pose2D, goal: Pose2D) -> tuple[_Cands, _Fan | None]:
        """The candidate arcs leaving ``start`` (the direct one to ``goal`` included) and, with a
        fan, those of its fan poses (:meth:`_fan_cands`)."""
        c = self._candidates(self._near_nodes(start), start, True, goal=goal)
        fan = self._fan(start)
        return (c, None) if fan is None else (c + self._fan_cands(fan, goal), fan)

    def _fan_cands(self, fan: _Fan, goal: Pose2D) -> _Cands:
        """Candidate arcs from each usable fan pose, its direct one to the goal included: of the
        Σ-compatible ones within ``FAN_REACH`` of Σ's longest chord, at most one per node position,
        the ``4·FAN_CANDIDATES`` with the shortest estimate of arc + straight line on to the goal (the
        cubic's length to second order in its end slopes: it sees the heading each node asks for),
        and of these the ``FAN_CANDIDATES`` with the lowest bound of arc + line on
        (:meth:`_weight_bounds`). A ranking only: every arc offered is solved and proven as any other."""
        ks = np.nonzero(np.isfinite(fan.pre))[0]
        gx, gy = goal.east_m, goal.north_m
        reach = FAN_REACH * self.sigma.max_chord_m
        near = self._tree.query_ball_point(np.column_stack([fan.x[ks], fan.y[ks]]), reach)
        nodes = [np.append(nodes_at(self._pos_start, np.asarray(p, np.intp)), -1) for p in near]
        nd = np.concatenate(nodes)
        o = np.repeat(ks, [len(n) for n in nodes])
        to = np.maximum(nd, 0)
        nx, ny = np.where(nd >= 0, self._xy[to, 0], gx), np.where(nd >= 0, self._xy[to, 1], gy)
        npsi = np.where(nd >= 0, self._psi[to], goal.psi)
        mask, theta, chord, m0, m1 = compatible(self.sigma, fan.x[o], fan.y[o], fan.psi[o], nx, ny, npsi)
        c = _Cands(nd, fan.x[o], fan.y[o], theta, chord, m0, m1, fan.pre[o], o + 1).take(mask)
        on = np.hypot(gx - nx[mask], gy - ny[mask])  # 0 for the direct arcs
        estimate = c.chord * (1 + (2 * c.m0**2 - c.m0 * c.m1 + 2 * c.m1**2) / 30) + on
        # (one direction per position first, so that the few kept spread over the positions)
        where = np.where(c.node >= 0, self.graph.nodes.pos[np.maximum(c.node, 0)], -1)
        keep = _best_per_group(c.origin * (len(self.graph.nodes.positions) + 1) + where + 1, estimate, 1)
        c, on, estimate = c.take(keep), on[keep], estimate[keep]
        keep = _best_per_group(c.origin, estimate, 4 * FAN_CANDIDATES)
        c, on = c.take(keep), on[keep]
        return c.take(_best_per_group(c.origin, self._weight_bounds(c) + on, FAN_CANDIDATES))

    @staticmethod
    def _lead(fan: _Fan | None, origin: int) -> list:
        """The trajectory columns before an enlargement arc of ``origin``: its fan chain, if any."""
        return [fan.columns(int(origin))] if fan is not None and origin > 0 else []

    def _solve(self, c: _Cands, sel: np.ndarray | None = None) -> tuple[np.ndarray, _Arcs]:
        """Candidates ``sel`` of ``c`` (all: None) through the build's pipeline and the pop-up zones'
        proof → (ok (k,) bool over ``sel``, the admissible arcs with their weights)."""
        sel = np.arange(len(c.node)) if sel is None else np.asarray(sel, np.int64)
        x0, y0, theta, chord = c.x0[sel], c.y0[sel], c.theta[sel], c.chord[sel]
        con = self._connect(x0, y0, theta, chord, c.m0[sel], c.m1[sel])
        k = np.nonzero(con.ok)[0]
        coef, length = con.coef, con.length
        if self._restrictions:  # the pop-up zones' proof on the new arcs
            keep = np.ones(len(k), bool)
            for r in self._restrictions.values():
                keep &= proven_clear_columns(r, x0[k], y0[k], theta[k], chord[k], coef)
            k, coef, length = k[keep], coef[keep], length[keep]
        ok = np.zeros(len(sel), bool)
        ok[k] = True
        return ok, _Arcs(c.node[sel][k], x0[k], y0[k], theta[k], chord[k], coef, length,
                         self._weigh(x0[k], y0[k], theta[k], chord[k], coef, length) + c.pre[sel][k], c.origin[sel][k])

    def _arcs(self, nodes: np.ndarray, pose: Pose2D, outgoing: bool, goal: Pose2D | None = None) -> _Arcs:
        """Admissible arcs pose → nodes (``outgoing``) or nodes → pose (see :meth:`_candidates`)."""
        return self._solve(self._candidates(nodes, pose, outgoing, goal))[1]

    def _weigh(self, x0, y0, theta, chord, coef, length) -> np.ndarray:
        """Enlargement arcs' weights, as the build weighed the stored ones (cpgplan.graph.cost)."""
        if not self._cost.active:
            return length
        return arc_costs(self._cost, self.graph.grid, x0, y0, theta, chord, coef, length)

    def _best_start_arc(self, start: Pose2D, dist: np.ndarray) -> tuple[_Arcs, _Fan | None] | None:
        """The one start arc (to a node, or straight to the goal as node -1; from the start or one of
        its fan poses) that minimizes fan chain + arc length + distance on to the goal, with the fan;
        admissibility is checked lazily, cheapest first. (On a graph with costs the start arcs' costs
        are only known once solved: None, so that the full enlargement weighs them all.)"""
        if self._cost.active or self._restrictions:  # (start arcs must pass the pop-up zones' proof too)
            return None
        c, fan = self._start_cands(start, self._goal.pose)
        extra = c.pre + np.where(c.node >= 0, dist[np.maximum(c.node, 0)], 0.0)
        gr = self.graph
        best = connect_best(gr.airspace, gr.grid, self._zones, self.arc_settings, c.x0, c.y0, c.theta, c.chord, c.m0,
                            c.m1, extra, self._disks)
        if best is None:
            return None
        k, coef, length = best
        sl = slice(k, k + 1)
        return _Arcs(c.node[sl], c.x0[sl], c.y0[sl], c.theta[sl], c.chord[sl], coef[None, :], np.array([length]),
                     np.array([length + c.pre[k]]), c.origin[sl]), fan

    def _connect(self, x0, y0, theta, chord, m0, m1):
        """The offline build's arc pipeline (solve, Σ1, admissibility, sides, weights)."""
        g = self.graph
        return connect(g.airspace, g.grid, self._zones, self.arc_settings, x0, y0, theta, chord, m0, m1)

    def _direct(self, start: Pose2D, goal: Pose2D) -> _Arcs:
        """The direct arc start → goal alone (empty if Σ or Δ forbid it)."""
        return self._arcs(np.zeros(0, np.intp), start, outgoing=True, goal=goal)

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

    # -- full queries on QP graphs: lazy enlargement ------------------------------
    def _lazy(self) -> bool:
        """Whether full queries solve their start and goal arcs lazily: QP graphs (orders > 3) with
        pure-length weights. (Cubic arcs cost a closed form and a proof each: on a city, checking them
        all and searching once took 18.5 ms; lazily, in rounds of A* between the buildings, 142 ms.)"""
        return self.arc_settings.order > 3 and not self._cost.active

    def _weight_bounds(self, c: _Cands) -> np.ndarray:
        """Lower bounds (k,) m of candidates' lengths (:func:`cpgplan.arcs.bounds.arc_length_lower_bound`)."""
        return arc_length_lower_bound(c.chord, c.m0, c.m1, self.arc_settings.min_radius_m, _ends(c), self._disks)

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
                                            goal.east_m, goal.north_m)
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

    @staticmethod
    def _columns(c: _Cands, k: int, coef: np.ndarray) -> tuple:
        sl = slice(k, k + 1)
        return c.x0[sl], c.y0[sl], c.theta[sl], c.chord[sl], coef[None, :]

    # -- the goal (step 1) -----------------------------------------------------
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
        node it can reach to find that out. The components are labelled at the first query."""
        if self._components is None:
            from scipy.sparse.csgraph import connected_components

            self._components = connected_components(self.graph.weights(), directed=True, connection="weak")[1]
        c = self._components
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
                                           g.pose.east_m, g.pose.north_m)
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
