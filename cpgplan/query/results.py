"""Query outcomes (paper Sec. III.B): the status and result values, and the choice of route.

Results are values (:class:`QueryResult`, falsy on failure; lengths in m, times in ms); exceptions
are kept for programmer errors. :func:`choose_route` is step 3 on an enlarged graph, shared by the
2-D (:mod:`cpgplan.query.planner`) and 3-D (:mod:`cpgplan.query.planner3d`) planners.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from cpgplan.query.trajectory import Trajectory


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
