"""Replanning: the planner's query from the measured pose, keeping a trajectory when a replan fails,
and pop-up zones (closing the graph's arcs they touch and replanning around them)."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np

from companion import messages as M
from companion.core.base import (
    COPTER_TURN_DEPARTURES_DEG,
    HOVER_DEPARTURES,
    KEEP_TRAJECTORY_MIN_M,
    MARGIN_LOOKAHEAD_S,
    State,
)
from companion.core.gate import GATE_STEP_M
from cpgplan.errors import CpgError
from cpgplan.query.results import QueryStatus


class Replanning:
    """The replans of :class:`~companion.core.loop.Companion` (a mixin)."""

    # -- steps -------------------------------------------------------------------
    def _replan(self, t_ns: int, from_escape: bool = False, trigger: str = "distance") -> list:
        p = self.pose
        problem = self._altitude_problem()
        if problem:  # no start pose there: hold inside the limits (an escape point) until it is back
            self._next_retry_ns = t_ns + int(self.s.retry_s * 1e9)
            self._event(t_ns, "status", f"no replan: {problem}")
            return self._enter_hold(t_ns, f"{problem}: holding")
        lat = self.s.planning_latency_s
        xyz = self._vehicle_xyz() + lat * np.array([p.v_east_mps, p.v_north_mps, p.v_up_mps if self.space.dims == 3 else 0.0])
        xyz = self.space.within_limits(xyz, self.s.altitude_limit_slack_m)[0]
        if not from_escape and self._clearance(xyz) <= 0:
            from_escape = True  # a start in a margin has no admissible arc: start from outside it
        if from_escape:
            xyz = self.space.escape_point(xyz, self.s.escape_clearance_m)
            self._event(t_ns, "status", "inside a zone margin: replanning from the nearest free point")
        gamma = self._measured_gamma()
        on_path = self._path_vertical(xyz) if not from_escape else None
        if on_path is not None:
            xyz[2], gamma = on_path
        start = self.space.pose(*xyz, p.psi, gamma)
        t0 = time.perf_counter()
        res = self._plan_from(start)
        if not res and gamma != 0.0:
            # near an altitude limit or a band the measured climb may have no arc (a cubic profile
            # from it overshoots): the vehicle can level off, so try a level start
            start = self.space.pose(*xyz, p.psi, 0.0)
            res = self._plan_from(start)
        hovering = p.ground_speed_mps < self.s.min_course_speed_mps
        if self._profile() == "copter" and (hovering or (not res and not self._can_keep(from_escape))):
            # a hovering copter may leave in any direction: take the best of a few departure headings;
            # a moving one without a start arc along its course (drifted to a margin, heading into
            # it) that cannot keep its trajectory turns a little rather than stop
            headings = np.linspace(-np.pi, np.pi, HOVER_DEPARTURES, endpoint=False) if hovering else \
                p.psi + np.radians(COPTER_TURN_DEPARTURES_DEG)
            g0 = getattr(start, "gamma", 0.0)
            for psi in headings:
                pose = self.space.pose(*xyz, float(psi), g0)
                alt = self._plan_from(pose)
                if alt and (not res or alt.length_m < res.length_m):
                    res, start = alt, pose
        ms = (time.perf_counter() - t0) * 1e3
        flown, self._flown_since_replan = self._flown_since_replan, 0.0
        self.replans += 1
        data = {"trigger": trigger, "flown_m": flown,
                "start": [start.east_m, start.north_m, start.heading_deg], "status": res.status.value,
                "start_up_m": getattr(start, "up_m", None),
                "length_m": res.length_m if res else None, "latency_ms": ms, "reason": res.reason,
                "path": res.trajectory.sample(10.0).round(2).tolist() if res else []}
        self._event(t_ns, "replan", f"replan #{self.replans} from {start}: {res.status.value}"
                    + (f", {res.length_m:.0f} m" if res else f" ({res.reason})") + f", {ms:.1f} ms", data)
        if res:
            v0 = p.ground_speed_mps if self.state is not State.FLYING else None
            self.streamer.limits = self.speed_limits()
            cap = self._near_margin_cap(res.trajectory, self.streamer.limits.cruise_mps)
            self._tracking_restart()
            self.streamer.set_trajectory(res.trajectory, t_ns, np.array([p.east_m, p.north_m]), v0, extra_cap=cap)
            if self.state is not State.FLYING:
                self._set_state(t_ns, State.FLYING, "path found: flying")
            return self._publish_trajectory(t_ns)
        if self._can_keep(from_escape):
            # the trajectory being flown is still admissible, the vehicle is on it and outside every
            # margin: keep flying it, and try again at the next replan (a plane a few metres from
            # a margin, heading slightly into it, has no admissible start arc but is on its path)
            self._event(t_ns, "status", f"replan failed ({res.status.value}): keeping the current trajectory")
            return []
        self._next_retry_ns = t_ns + int(self.s.retry_s * 1e9)
        return self._enter_hold(t_ns, f"no admissible path ({res.status.value}): holding")

    def _can_keep(self, from_escape: bool) -> bool:
        """After a failed replan, whether the trajectory being flown may be kept (see :meth:`_replan`):
        the vehicle is on it and what is left of it is still clear, pop-up zones that came since included
        (a kept trajectory through a new zone was left only when its setpoints reached the zone's margin,
        too late to stop)."""
        if not (self.state is State.FLYING and not from_escape and self.streamer.active
                and self.streamer.remaining_m() > KEEP_TRAJECTORY_MIN_M and self._on_trajectory()):
            return False
        st = self.streamer
        s_v = st.nearest_s(self._vehicle_xyz()[:2])
        s = np.linspace(s_v, st.traj.length_m, max(2, int(np.ceil((st.traj.length_m - s_v) / GATE_STEP_M)) + 1))
        return bool(self.space.way_clearance(self._path_xyz(s)[None], -GATE_STEP_M / 2)[0] > -GATE_STEP_M / 2)

    def _on_trajectory(self) -> bool:
        """The vehicle tracks the trajectory being flown: within half a margin of it (a vehicle
        blown off it gets no protection from the trajectory being admissible)."""
        xyz = self._vehicle_xyz()
        s = self.streamer.nearest_s(xyz[:2])
        near = self.streamer.traj.position([s])[0]
        dz = xyz[2] - self.streamer.up_at(s, xyz[2])
        return float(np.linalg.norm([*(xyz[:2] - near), dz])) <= max(self.space.margin_m / 2, 1.0)

    def _stopping_point(self) -> np.ndarray:
        """Where the vehicle would be (ENU m, (3,)) if it braked now at ``accel_max_mps2`` after
        ``MARGIN_LOOKAHEAD_S``: its velocity times (speed / 2a + lookahead)."""
        p = self.pose
        reach_s = p.ground_speed_mps / (2.0 * self.s.accel_max_mps2) + MARGIN_LOOKAHEAD_S
        v_up = p.v_up_mps if self.space.dims == 3 else 0.0
        xyz = self._vehicle_xyz() + reach_s * np.array([p.v_east_mps, p.v_north_mps, v_up])
        return self.space.within_limits(xyz, self.s.altitude_limit_slack_m)[0]

    def on_popups(self, t_ns: int, change) -> list:
        """Take pop-up zones (a :class:`companion.popups.FolderChange`): close the graph's arcs they
        touch, replan at once around them (A* from here: the cached distances are stale), then prove
        the closed arcs that stay clear and remake the distances in a thread."""
        out = []
        for text in change.problems:
            self._event(t_ns, "status", text)
            out.append(self._statustext(M.MAV_SEVERITY_WARNING, f"CPG: {text}"[:50]))
        if not hasattr(self.planner, "restrict"):
            if change.added:
                text = "pop-up zones need a 2-D graph: ignored"
                self._event(t_ns, "status", text)
                out.append(self._statustext(M.MAV_SEVERITY_WARNING, f"CPG: {text}"))
            return out
        t0 = time.perf_counter()
        if self._popup_worker is not None:
            self._popup_worker.join()  # (its proofs are for the zones it was given: let it finish first)
        for name in change.removed:
            if self.planner.lift(name):
                self._event(t_ns, "popup", f"pop-up zone {name} lifted", {"name": name, "action": "lift"})
                out.append(self._statustext(M.MAV_SEVERITY_NOTICE, f"CPG: zone {name} lifted"[:50]))
        for name, poly in change.added.items():
            try:
                r = self.planner.restrict(name, poly, reopen=False)
            except CpgError as e:
                self._event(t_ns, "status", f"pop-up zone {name} refused: {e}")
                out.append(self._statustext(M.MAV_SEVERITY_WARNING, f"CPG: zone {name} refused"[:50]))
                continue
            self._event(t_ns, "popup", f"pop-up zone {name}: {len(r.closed)} arcs closed",
                        {"name": name, "action": "restrict", "closed_arcs": int(len(r.closed)),
                         "exterior": [list(map(float, p)) for p in poly.exterior.coords]})
            out.append(self._statustext(M.MAV_SEVERITY_WARNING, f"CPG: pop-up zone {name}: replanning"[:50]))
        self.space = dataclasses.replace(self.space, restrictions=self.planner.restrictions)
        if self.target is not None and self._goal_blocked_by_popup():
            out += self._enter_hold(t_ns, f"target inside pop-up zone: {self.planner.goal_reason}")
        elif self.state in (State.FLYING, State.HOLD) and (change.added or change.removed):
            self._popup_replan = True  # by A* now: the distances follow in the thread below
            try:
                out += self._replan(t_ns, trigger="pop-up zone")
            finally:
                self._popup_replan = False
        ms = (time.perf_counter() - t0) * 1e3
        self._event(t_ns, "status", f"pop-up zones taken and replanned in {ms:.1f} ms", {"latency_ms": ms})
        names = list(change.added)
        planner = self.planner

        def prove():
            for n in names:
                planner.reopen(n)
            planner.distances()

        self._popup_worker = threading.Thread(target=prove, name="pop-up proofs", daemon=True)
        self._popup_worker.start()
        return out

    def _goal_blocked_by_popup(self) -> bool:
        return self.planner.set_goal(self.target) is not QueryStatus.OK

    def _plan_from(self, start):
        """The planner's replan from ``start``: by A* while a thread makes the distances to the goal
        again (after a pop-up zone), so that replan does not wait for a whole-graph search; else on
        the cached distances (made by the first replan to a goal: deterministic, as replays need)."""
        worker = self._popup_worker
        if self._popup_replan or (worker is not None and worker.is_alive()):
            return self.planner.replan(start, search_if_stale=True)
        return self.planner.replan(start)
