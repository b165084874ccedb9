"""The enlargement of a 2-D query (paper Sec. III.B step 2): arcs between a pose and graph nodes.

Candidates are the Σ-compatible pairs pose → node within Σ's longest chord (node ``-1``: the
direct arc to the goal), and those of the start's turning fan (:mod:`cpgplan.query.fans`); they go
through the offline build's arc pipeline (:mod:`cpgplan.arcs.connect`) and the pop-up zones'
proof, and are weighed as the build weighed the stored arcs (eq. 5). Positions are local ENU m,
headings ψ rad; every array is one entry per candidate or arc (k,).

:class:`Enlargement` holds these steps as a mixin of :class:`cpgplan.query.planner.Planner`
(which owns the graph, Σ, the arc settings, the node tree and the restrictions they read).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.spatial import cKDTree

from cpgplan.arcs.admissibility import admissible
from cpgplan.arcs.cubic import solve_arcs
from cpgplan.arcs.connect import connect, connect_best
from cpgplan.graph.cost import arc_costs
from cpgplan.arcs.bounds import arc_length_lower_bound
from cpgplan.errors import CpgError
from cpgplan.query.fans import FAN_CANDIDATES, FAN_REACH, FAN_REPLAN_DEG, chain_lengths, chain_of, fan_poses, fan_steps
from cpgplan.graph.nodes import segment_clear
from cpgplan.arcs.polynomials import arc_length
from cpgplan.poses import Pose2D, wrap_angle
from cpgplan.query.restrictions import proven_clear_columns
from cpgplan.graph.sigma import compatible
from cpgplan.query.trajectory import Trajectory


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


class Enlargement:
    """The enlargement of :class:`~cpgplan.query.planner.Planner` (a mixin)."""

    def _pose_ok(self, pose: Pose2D) -> tuple[bool, str]:
        xy = pose.xy[None, :]
        g = self.graph
        c = float(g.grid.bounds(xy)[0][0])  # a certified lower bound; the exact clearance when it is not > 0
        if c <= 0:
            c = float(g.airspace.clearance(xy)[0])
        if c <= 0:
            air = self.graph.airspace
            inside = bool(shapely.contains_xy(air.domain, pose.east_m, pose.north_m))
            near_edge = inside and shapely.distance(air.domain.boundary, shapely.points(pose.xy)) <= air.margin_m
            where = ("outside the operational domain" if not inside else
                     "within the margin of the domain's edge" if near_edge else "inside a no-fly zone or its margin")
            return False, f"{pose} is {where} (clearance {c:.1f} m)"
        if not segment_clear(g.airspace, xy, np.array([pose.psi]), self.compat_distance_m, grid=g.grid)[0]:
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
        return admissible(g.airspace, g.grid, x0, y0, theta, chord, coef) & self._popup_clear(x0, y0, theta, chord, coef)

    def _popup_clear(self, x0, y0, theta, chord, coef) -> np.ndarray:
        """The pop-up zones' proof of solved arcs → (k,) bool (all True without restrictions)."""
        ok = np.ones(len(chord), bool)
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

    def _start_cands(self, start: Pose2D, goal: Pose2D, fan: bool = True) -> tuple[_Cands, _Fan | None]:
        """The candidate arcs leaving ``start`` (the direct one to ``goal`` included) and, with a
        ``fan`` (and the planner's fans on), those of its fan poses (:meth:`_fan_cands`)."""
        c = self._candidates(self._near_nodes(start), start, True, goal=goal)
        fan = self._fan(start) if fan else None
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
            keep = self._popup_clear(x0[k], y0[k], theta[k], chord[k], coef)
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

    @staticmethod
    def _goal_behind(start: Pose2D, goal: Pose2D) -> bool:
        """Whether ``goal`` bears more than ``FAN_REPLAN_DEG`` off the start's heading: then a replan
        turns through the start's fan (the start of a flight, a new target behind); a vehicle already
        turned towards its goal leaves by the graph's own arcs, as in steady flight along a route."""
        bearing = np.arctan2(goal.north_m - start.north_m, goal.east_m - start.east_m)
        return bool(abs(wrap_angle(bearing - start.psi)) > np.radians(FAN_REPLAN_DEG))

    def _best_start_arc(self, start: Pose2D, dist: np.ndarray) -> tuple[_Arcs, _Fan | None] | None:
        """The one start arc (to a node, or straight to the goal as node -1; from the start or one of
        its fan poses) that minimizes fan chain + arc length + distance on to the goal, with the fan;
        admissibility is checked lazily, cheapest first. (On a graph with costs the start arcs' costs
        are only known once solved: None, so that the full enlargement weighs them all.)"""
        if self._cost.active or self._restrictions:  # (start arcs must pass the pop-up zones' proof too)
            return None
        goal = self._goal.pose
        c, fan = self._start_cands(start, goal, fan=self._goal_behind(start, goal))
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

    def _weight_bounds(self, c: _Cands) -> np.ndarray:
        """Lower bounds (k,) m of candidates' lengths (:func:`cpgplan.arcs.bounds.arc_length_lower_bound`)."""
        return arc_length_lower_bound(c.chord, c.m0, c.m1, self.arc_settings.min_radius_m, _ends(c), self._disks)

    @staticmethod
    def _columns(c: _Cands, k: int, coef: np.ndarray) -> tuple:
        sl = slice(k, k + 1)
        return c.x0[sl], c.y0[sl], c.theta[sl], c.chord[sl], coef[None, :]
