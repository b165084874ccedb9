"""Replanning: the planner's query from the measured pose, keeping a trajectory when a replan fails,
and pop-up zones (closing the graph's arcs they touch and replanning around them).

In flight a replan is asked for (:meth:`Replanning._want_plan`), handed to the planner's worker
(:mod:`companion.core.worker`) after the tick's setpoint, and its result is taken at the start of a
later tick, where it is flown, re-anchored where the vehicle is by then, or dropped as stale."""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass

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

REANCHOR_STEP_M = 0.25  # a result taken late: the vehicle's projection on its trajectory, found this finely, m
REANCHOR_WINDOW_M = 20.0  # ... within this of its start, plus 3 x the distance flown while it was made, m


@dataclass(frozen=True, slots=True)
class PlanRequest:
    """A replan handed to the worker: the start (ENU m, psi rad from east CCW, gamma rad up > 0) and what
    the search needs from the loop, read at ``t_ns`` (loop ns) in loop state ``epoch``."""

    t_ns: int
    trigger: str
    epoch: int
    from_escape: bool
    xyz: tuple
    psi: float
    gamma: float
    hovering: bool  # slower than min_course_speed_mps: a copter may leave in any direction
    copter: bool
    can_keep: bool  # the trajectory being flown could be kept if the replan fails (moving copters only)
    flown_m: float  # flown since the last replan
    goal: object = None  # a mission's next leg end, set as the planner's goal first; None: the goal it has


class Replanning:
    """The replans of :class:`~companion.core.loop.Companion` (a mixin)."""

    # -- steps -------------------------------------------------------------------
    def _replan(self, t_ns: int, from_escape: bool = False, trigger: str = "distance", sync: bool = False) -> list:
        """Ask for a replan from the measured pose. The first plan of a flight (state WAITING) and
        ``sync`` ones (pop-up zones, a ground station's target: taken only while the worker is idle)
        run here and now; the others are left for the worker (:meth:`_want_plan`), and their result is
        taken at a later tick (:meth:`_take_plans`)."""
        if not (sync or self.state is State.WAITING):
            self._want_plan(trigger, from_escape)
            return []
        problem = self._altitude_problem()
        if problem:
            return self._no_start(t_ns, problem)
        req = self._plan_request(t_ns, trigger, from_escape)
        return self._take_plan(t_ns, req, self._search(req), None)

    def _no_start(self, t_ns: int, problem: str) -> list:
        # no start pose there: hold inside the limits (an escape point) until it is back
        self._next_retry_ns = t_ns + int(self.s.retry_s * 1e9)
        self._event(t_ns, "status", f"no replan: {problem}")
        return self._enter_hold(t_ns, f"{problem}: holding")

    def _want_plan(self, trigger: str, from_escape: bool = False) -> None:
        """Keep the newest replan wanted (it replaces one not yet handed to the worker; a start from
        the escape point, once wanted, stays wanted); :meth:`_submit_wanted` hands it over."""
        w = self._plan_wanted
        if w is not None and w[2] == self._plan_epoch:
            from_escape = from_escape or w[1]
        self._plan_wanted = (trigger, from_escape, self._plan_epoch)

    def _plan_busy(self) -> bool:
        return self.worker.in_flight is not None or self._plan_wanted is not None

    def _submit_wanted(self, t_ns: int) -> list:
        """Hand the wanted replan to the worker when it is idle, unless the loop's state changed since
        it was wanted (a hold entered, a new leg: see ``_plan_epoch``)."""
        w = self._plan_wanted
        if w is None or self.worker.in_flight is not None:
            return []
        self._plan_wanted = None
        trigger, from_escape, epoch = w
        if epoch != self._plan_epoch or self.state not in (State.FLYING, State.HOLD):
            return []
        problem = self._altitude_problem()
        if problem:
            return self._no_start(t_ns, problem)
        req = self._plan_request(t_ns, trigger, from_escape)
        if self._plan_asked_ns is None:
            self._plan_asked_ns = t_ns
        pid = self.worker.submit(self._search, req, t_ns)
        self._event(t_ns, "plan_asked", f"replan {pid} asked ({trigger})",
                    {"plan_id": pid, "asked_ns": int(t_ns), "trigger": trigger})
        return []

    def _plan_request(self, t_ns: int, trigger: str, from_escape: bool) -> PlanRequest:
        """What the worker needs to replan, read from the loop's state now (on the loop's thread)."""
        p = self.pose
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
        hovering = p.ground_speed_mps < self.s.min_course_speed_mps
        copter = self._profile() == "copter"
        can_keep = copter and not hovering and self._can_keep(from_escape)
        flown, self._flown_since_replan = self._flown_since_replan, 0.0
        return PlanRequest(t_ns, trigger, self._plan_epoch, from_escape, tuple(float(v) for v in xyz), float(p.psi),
                           float(gamma), hovering, copter, can_keep, flown,
                           self.target if self._goal_pending else None)

    def _search(self, req: PlanRequest):
        """The planner's part of a replan (the worker's job: it reads only ``req`` and the planner):
        (QueryResult, start pose, ms)."""
        if req.goal is not None:
            self.planner.set_goal(req.goal)  # a mission's next leg (checked plannable when the legs were given)
        xyz = np.array(req.xyz)
        t0 = time.perf_counter()
        start = self.space.pose(*xyz, req.psi, req.gamma)
        res = self._plan_from(start)
        if not res and req.gamma != 0.0:
            # near an altitude limit or a band the measured climb may have no arc (a cubic profile
            # from it overshoots): the vehicle can level off, so try a level start
            start = self.space.pose(*xyz, req.psi, 0.0)
            res = self._plan_from(start)
        if req.copter and (req.hovering or (not res and not req.can_keep)):
            # a hovering copter may leave in any direction: take the best of a few departure headings;
            # a moving one without a start arc along its course (drifted to a margin, heading into
            # it) that cannot keep its trajectory turns a little rather than stop
            headings = np.linspace(-np.pi, np.pi, HOVER_DEPARTURES, endpoint=False) if req.hovering else \
                req.psi + np.radians(COPTER_TURN_DEPARTURES_DEG)
            g0 = getattr(start, "gamma", 0.0)
            for psi in headings:
                pose = self.space.pose(*xyz, float(psi), g0)
                alt = self._plan_from(pose)
                if alt and (not res or alt.length_m < res.length_m):
                    res, start = alt, pose
        return res, start, (time.perf_counter() - t0) * 1e3

    def _take_plans(self, t_ns: int) -> list:
        """At the start of a tick: take the worker's finished replan, if any, then check that the
        planner is not stalled (see :meth:`_planner_stall`)."""
        out = []
        d = self.worker.poll(t_ns)
        if d is not None:
            if d.error is not None:
                raise d.error
            if self._stall_said:
                self._stall_said = False
                self._event(t_ns, "status", f"planner back after {(t_ns - d.submitted_ns) * 1e-9:.1f} s")
            out += self._take_plan(t_ns, d.request, d.result, d.plan_id)
        return out + self._planner_stall(t_ns)

    def _planner_stall(self, t_ns: int) -> list:
        """A replan asked for more than ``planner_stall_s`` ago and still not taken (the worker is
        stuck, or each result came too late to fly): said once, and a flying vehicle holds rather
        than fly on the older trajectory."""
        since = [t for t in (self._plan_asked_ns, (self.worker.in_flight or (None, None))[1]) if t is not None]
        if not since or self._stall_said or (t_ns - min(since)) * 1e-9 <= self.s.planner_stall_s:
            return []
        self._stall_said = True
        text = f"planner stalled {(t_ns - min(since)) * 1e-9:.1f} s"
        self._event(t_ns, "planner_stall", f"{text}: no replan taken since it was asked for",
                    {"since_ns": int(min(since))})
        if self.state is State.FLYING:
            self._next_retry_ns = t_ns + int(self.s.retry_s * 1e9)
            return self._enter_hold(t_ns, f"{text}: holding")
        return [self._statustext(M.MAV_SEVERITY_WARNING, f"CPG: {text}")]

    def _stale(self, t_ns: int, req: PlanRequest, res) -> tuple[str, float]:
        """Why the worker's result ``res`` to ``req`` may not be flown at ``t_ns`` ('' if it may), and the
        vehicle's arc length on its trajectory (m): the re-anchor point. Stale: the loop's state
        changed since the request; or it is older than ``planner_max_age_s``; or the vehicle is
        farther than ``planner_reanchor_m`` from its trajectory."""
        if req.epoch != self._plan_epoch:
            return "the loop's state changed since it was asked for", 0.0
        age_s = (t_ns - req.t_ns) * 1e-9
        if age_s > self.s.planner_max_age_s:
            return f"{age_s:.2f} s old (> {self.s.planner_max_age_s:g} s)", 0.0
        if not res:
            return "", 0.0
        tr = getattr(res.trajectory, "horizontal", res.trajectory)
        xy = self._vehicle_xyz()[:2]
        reach = min(tr.length_m, REANCHOR_WINDOW_M + 3.0 * self.pose.ground_speed_mps * age_s)
        s = np.linspace(0.0, reach, max(2, int(np.ceil(reach / REANCHOR_STEP_M)) + 1))
        d = np.linalg.norm(tr.position(s) - xy, axis=1)
        k = int(np.argmin(d))
        if d[k] > self.s.planner_reanchor_m:
            return f"the vehicle is {d[k]:.1f} m off it (> {self.s.planner_reanchor_m:g} m)", 0.0
        return "", float(s[k])

    def _take_plan(self, t_ns: int, req: PlanRequest, outcome, plan_id: int | None) -> list:
        """Fly the replan's result (``outcome`` of :meth:`_search`), keep the trajectory, or hold. A
        worker's result (``plan_id``) that is stale (:meth:`_stale`) is dropped and asked for again
        from where the vehicle is now, or, if the loop's state changed, dropped."""
        res, start, ms = outcome
        p = self.pose
        s_v = 0.0
        info = {}
        if plan_id is not None:
            info = {"plan_id": plan_id, "asked_ns": int(req.t_ns), "age_ms": (t_ns - req.t_ns) * 1e-6}
            why, s_v = self._stale(t_ns, req, res)
            if why:
                again = req.epoch == self._plan_epoch
                self._event(t_ns, "status", f"replan result dropped: {why}" + ("; asked again" if again else ""),
                            {**info, "trigger": req.trigger, "dropped": why})
                if again:
                    self._want_plan(req.trigger, req.from_escape)
                else:
                    self._plan_asked_ns = None
                    self._goal_pending = self._goal_pending and req.goal is None
                return []
        self._plan_asked_ns = None
        if req.goal is not None:
            self._goal_pending = False
        self.replans += 1
        data = {"trigger": req.trigger, "flown_m": req.flown_m,
                "start": [start.east_m, start.north_m, start.heading_deg], "status": res.status.value,
                "start_up_m": getattr(start, "up_m", None),
                "length_m": res.length_m if res else None, "latency_ms": ms, "reason": res.reason,
                "path": res.trajectory.sample(10.0).round(2).tolist() if res else [], **info}
        if s_v > 0.0:
            data["reanchored_m"] = s_v
        self._event(t_ns, "replan", f"replan #{self.replans} from {start}: {res.status.value}"
                    + (f", {res.length_m:.0f} m" if res else f" ({res.reason})") + f", {ms:.1f} ms"
                    + (f", taken {info['age_ms']:.0f} ms after it was asked" if info else ""), data)
        if res:
            v0 = p.ground_speed_mps if self.state is not State.FLYING else None
            self.streamer.limits = self.speed_limits()
            cap = self._near_margin_cap(res.trajectory, self.streamer.limits.cruise_mps)
            self._tracking_restart()
            self.streamer.set_trajectory(res.trajectory, t_ns, np.array([p.east_m, p.north_m]), v0, extra_cap=cap,
                                         s_vehicle=s_v)
            if self.state is not State.FLYING:
                self._set_state(t_ns, State.FLYING, "path found: flying")
            if plan_id is not None:  # (asked for while flying, or by a hold's retry past the wind limit)
                self._route_started = True
            return self._publish_trajectory(t_ns)
        if self._can_keep(req.from_escape):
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
                out += self._replan(t_ns, trigger="pop-up zone", sync=True)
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
