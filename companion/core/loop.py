"""The replanner's loop: :class:`Companion`, its inputs (messages), the tick and the work after it.

The steps it takes are mixed in from the modules beside this one (see :mod:`companion.core`)."""

from __future__ import annotations

import collections
import logging
import threading

import numpy as np

from companion import frames
from companion import messages as M
from companion.core.autopilot import AutopilotDialogue
from companion.core.gate import Gate
from companion.core.base import (
    ARRIVAL_SAMPLES,
    COPTER_PARAMS,
    GCS_TARGET_MESSAGES,
    KIND_LOCK_HEARTBEATS,
    MARGIN_REJOIN_S,
    PARAM_RANGES,
    PLANE_PARAMS,
    Event,
    State,
)
from companion.core.holds import Holds
from companion.core.output import Output
from companion.core.position import Position
from companion.core.replanning import Replanning
from companion.core.targets import Targets
from companion.core.tracking import Tracking
from companion.core.wind import WIND_REFUSED, WindLimit
from companion.core.worker import InlineWorker
from companion.errors import FrameError
from companion.link.commands import AutopilotState
from companion.popups import POLL_S as POPUP_POLL_S
from companion.profile import SpeedLimits
from companion.settings import CompanionSettings
from companion.space import FlightSpace
from companion.streamer import Setpoint, Streamer, hold_setpoint
from companion.telemetry import TelemetryRequests
from cpgplan.geodesy import GeoOrigin
from cpgplan.poses import Pose2D, Pose3D
from cpgplan.query.results import QueryStatus

log = logging.getLogger("companion")


class Companion(Replanning, Holds, Output, Gate, Tracking, WindLimit, AutopilotDialogue, Targets, Position):
    """One flight towards one target pose on one stored graph."""

    def __init__(self, planner, target: Pose2D | Pose3D, settings: CompanionSettings = CompanionSettings(),
                 replanning: bool = True, waypoints: tuple = (), waypoint_seq: tuple = ()):
        """``planner``: a :class:`cpgplan.query.planner.Planner` (2-D graph, poses Pose2D) or a
        :class:`cpgplan.query.planner3d.Planner3D` (3-D graph, poses Pose3D); ``waypoints``: poses flown
        through, in order, before ``target`` (a mission's legs); ``waypoint_seq``: the mission
        item seq of each waypoint and then of the target, reported in MISSION_ITEM_REACHED
        (empty: none is sent)."""
        self.planner = planner
        self.space = FlightSpace.of(planner.graph)
        self.origin: GeoOrigin = self.space.origin
        self.legs: list = [*waypoints, target]
        self.leg_seq: list[int] = list(waypoint_seq)
        self.leg = 0  # index of the leg being flown (its end is self.target)
        self.target = self.legs[0]
        self.s = settings
        self.replanning = replanning
        self.streamer = Streamer(SpeedLimits())  # the limits are set at each replan (speed_limits)
        self.state = State.WAITING
        self.events: list[Event] = []
        self.autopilot: AutopilotState | None = None
        self.ekf_origin: GeoOrigin | None = None
        self.pose: frames.MeasuredPose | None = None
        self._attitude: M.Attitude | None = None
        self._t_pose_ns: int | None = None
        self._flown_since_replan = 0.0
        self._last_xy: np.ndarray | None = None
        self._next_tick_ns = 0
        self._next_retry_ns = 0
        self._hold: Setpoint | None = None
        self._hold_reason = ""
        self._up_m: float | None = settings.altitude_m
        self._carrot_sent: np.ndarray | None = None
        self._carrot_t_ns = 0
        self.autopilot_params: dict[str, float] = {}  # PARAM_VALUE answers, by name
        self._param_asked_ns: int | None = None
        self._stream_start_ns: int | None = None
        self._mode_requested = False
        self._had_control = False  # the autopilot has been seen in the mode the companion flies in
        self._kind: tuple[int, int] | None = None  # (MAV_AUTOPILOT, MAV_TYPE) once KIND_LOCK_HEARTBEATS agreed
        self._kind_streak = 0
        self._pending_out: list = []  # messages to send at the next tick (announcements from outside tick)
        self._replanned_in_margin = False
        self._margin_rejoin_ns = 0
        self._trajectory_blocked = False  # _emit refused a setpoint of the trajectory being flown
        self._way_blocked_ns: int | None = None  # since when the gate refuses the way to the setpoints
        self._next_way_replan_ns = 0
        self._last_target_xyz: np.ndarray | None = None  # the last copter position target sent (ENU m)
        self.tracking = None  # the last companion.core.tracking.TrackingError
        # the autopilot's wind estimates (t_ns, (E, N) m/s, air motion) of the last WIND_FRESH_S (companion.core.wind)
        self._wind_samples: collections.deque = collections.deque()
        self._wind_unestimated = False  # the autopilot says it has no estimate (companion.core.wind)
        self._wind_said = False  # the wind at the route's start (or that it is unknown) was said
        self._wind_over = False  # in flight, the wind is above the limit (said once per rise)
        self._first_pose_ns: int | None = None  # the first position's receive time
        self._route_started = False  # a trajectory of this flight has been flown (the wind limit is behind)
        self._tracking_logged_ns = 0
        self._hold_since_ns = 0  # when the present hold began (loop time)
        self._pending_trigger = ""  # a replan left for after_tick ('distance', 'waypoint'), '' none
        self._goal_pending = False  # a goal search left for after_tick (a mission's next leg)
        self._next_margin_replan_ns = 0
        self._armed_requested = False
        self.replans = 0
        self.sent_setpoints = 0
        self.telemetry = TelemetryRequests(settings.telemetry_rate_hz, settings.stale_telemetry_s,
                                           settings.telemetry_timeout_s)
        self._gcs_request = None  # (envelope, pose) of a new target from the ground station, for tick
        self._near_target = 0  # consecutive positions within target_tolerance_m of the target
        self._home_alt_m: float | None = None  # HOME_POSITION altitude, m MSL (ground-station targets above home)
        self._published_ns: int | None = None
        self.popups = None  # a companion.popups.PopupFolder: pop-up zones, polled in after_tick
        self._next_popup_poll_ns = 0
        self._popup_worker: threading.Thread | None = None
        self._popup_replan = False  # the replan of a pop-up zone's arrival is running
        # the planner's worker (companion.core.worker): the runner makes it threaded for live runs
        self.worker = InlineWorker()
        self._plan_wanted: tuple | None = None  # (trigger, from_escape, epoch) of the replan to hand over next
        self._plan_epoch = 0  # bumped when the loop's state changes: a replan asked for before is not flown
        self._plan_asked_ns: int | None = None  # since when a replan is asked for and none taken (stall check)
        self._stall_said = False
        for pose in reversed(self.legs):  # every leg end must be plannable; the first one is left the goal
            if planner.set_goal(pose) is not QueryStatus.OK:
                raise ValueError(f"target {pose} cannot be planned to: {planner.goal_reason}")
        if hasattr(planner, "prepare"):
            # the distance tables' transpose (~1 s at 15 M arcs) and the first load of the compiled search
            # (~1.8 s on 2 cores, in any process): done here, before the loop runs, so that the first
            # replan does not stall it (ArduCopter SITL logged "loop stalled 1.4 s" at take-off when this
            # ran in a thread beside the loop, holding the interpreter while numba loaded)
            planner.prepare()

    # -- inputs ------------------------------------------------------------------
    def on_message(self, env: M.Envelope) -> None:
        """Take one received message (only the configured target's are used; target_component 0 = any
        component of the target system, as in :mod:`companion.link`)."""
        msg = env.msg
        if self._addressed_to_me(msg) and isinstance(msg, GCS_TARGET_MESSAGES):
            self._take_gcs_target(env)
            return
        if env.src_system != self.s.target_system or self.s.target_component not in (0, env.src_component):
            return
        self.telemetry.observe(env)
        if isinstance(msg, M.Heartbeat):
            prev = self.autopilot
            kind = (msg.autopilot, msg.type)
            if self._kind is not None and kind != self._kind:
                # firmware and frame do not change in flight: another device using the target's ids, or a
                # corrupt frame. Taking it would switch profile, control mode and the mode numbering.
                self._event(env.t_ns, "status", f"HEARTBEAT ignored: MAV_AUTOPILOT {msg.autopilot}, MAV_TYPE "
                            f"{msg.type} from the autopilot, which is {self._kind[0]}, {self._kind[1]}")
                return
            same = prev is not None and kind == (prev.mav_autopilot, prev.mav_type)
            self._kind_streak = self._kind_streak + 1 if same else 1
            if self._kind_streak >= KIND_LOCK_HEARTBEATS:
                self._kind = kind
            self.autopilot = AutopilotState.from_heartbeat(msg, env.src_system, env.src_component, env.t_ns)
            if self.autopilot.mode == self._control_mode():
                self._had_control = True
            if prev is None or prev.mode != self.autopilot.mode or prev.armed != self.autopilot.armed:
                self._event(env.t_ns, "mode", f"autopilot {self.autopilot.autopilot} {self.autopilot.vehicle}: "
                            f"mode {self.autopilot.mode}, {'armed' if self.autopilot.armed else 'disarmed'}")
        elif isinstance(msg, M.GpsGlobalOrigin):
            try:
                new = frames.origin_from_gps_global_origin(msg)
            except FrameError as e:  # no autopilot has that origin: keep the last plausible one
                self._event(env.t_ns, "status", f"EKF origin ignored: {e}")
                return
            if self.ekf_origin != new:
                self.ekf_origin = new
                self._event(env.t_ns, "status", f"EKF origin {new.lat_deg:.7f}, {new.lon_deg:.7f}, {new.alt_m:.1f} m")
        elif isinstance(msg, M.Attitude):
            self._attitude = msg
        elif isinstance(msg, (M.Wind, M.WindCov)):
            self._take_wind(env)
        elif isinstance(msg, M.HomePosition):
            if -1000.0 <= msg.altitude * 1e-3 <= 10000.0:  # MSL m; a corrupt one is left out
                self._home_alt_m = msg.altitude * 1e-3
        elif isinstance(msg, M.ParamValue) and (msg.param_id in PLANE_PARAMS or msg.param_id in COPTER_PARAMS):
            lo, hi = PARAM_RANGES[msg.param_id]
            if not lo <= msg.param_value <= hi:  # NaN and ±inf fail too
                self._event(env.t_ns, "status", f"autopilot parameter {msg.param_id} = {msg.param_value:g} "
                            f"ignored: outside {lo:g}..{hi:g}")
            elif msg.param_id not in self.autopilot_params:
                self.autopilot_params[msg.param_id] = float(msg.param_value)
                self._event(env.t_ns, "status", f"autopilot parameter {msg.param_id} = {msg.param_value:g}")
        elif isinstance(msg, M.GlobalPositionInt):
            try:
                pose = frames.measured_pose(msg, self.origin, attitude=self._attitude,
                                            min_course_speed_mps=self.s.min_course_speed_mps)
            except FrameError as e:
                self._event(env.t_ns, "status", f"position dropped: {e}")
                return
            xy = np.array([pose.east_m, pose.north_m, pose.up_m if self.space.dims == 3 else 0.0])
            if self._last_xy is not None:
                self._flown_since_replan += float(np.linalg.norm(xy - self._last_xy))
            self._last_xy = xy
            self.pose = pose
            self._t_pose_ns = env.t_ns
            if self._first_pose_ns is None:
                self._first_pose_ns = env.t_ns
            if self._up_m is None:
                self._up_m = pose.up_m
            near = self._distance_to_target() <= self.s.target_tolerance_m
            self._near_target = self._near_target + 1 if near else 0

    # -- the loop ----------------------------------------------------------------
    def due(self, t_ns: int) -> bool:
        return t_ns >= self._next_tick_ns

    def tick(self, t_ns: int) -> list:
        """Run one loop step at loop time ``t_ns``; returns the messages to send."""
        period = int(1e9 / self.s.setpoint_rate_hz)
        self._next_tick_ns = max(self._next_tick_ns + period, t_ns) if self._next_tick_ns else t_ns + period
        if self.autopilot is None:
            return []
        out: list = self._pending_out + self._telemetry_requests(t_ns) + self._param_requests(t_ns)
        self._pending_out = []
        if self.pose is None:
            return out
        out += self._mode_requests(t_ns)
        stale = (t_ns - self._t_pose_ns) * 1e-9 > self.s.stale_telemetry_s
        if stale:
            return out + self._on_stale(t_ns)
        if self.state is State.STOPPED:
            self._set_state(t_ns, State.HOLD, "telemetry is back: replanning")
            self._hold = None
        out += self._take_plans(t_ns)  # the worker's finished replan, at the tick boundary
        if self._control_lost() and self.state is not State.ARRIVED:
            # a pilot, a failsafe (PX4's offboard loss) or a GCS took the vehicle out of GUIDED /
            # OFFBOARD: do not fight it; hold, and replan once the mode is back
            self._next_retry_ns = t_ns + int(self.s.retry_s * 1e9)
            return out + self._enter_hold(t_ns, f"autopilot left {self._control_mode()} "
                                                f"(now {self.autopilot.mode}): holding")
        if self.state is State.ARRIVED:
            return out + self._emit(t_ns, self._hold)
        if self._near_target >= ARRIVAL_SAMPLES:
            if self.leg + 1 < len(self.legs):
                out += self._next_leg(t_ns)
            else:
                return out + self._arrive(t_ns)
        need = (self.state is State.WAITING and t_ns >= self._next_retry_ns) or (self.replanning and (
            (self.state is State.HOLD and t_ns >= self._next_retry_ns and self._hold_may_end(t_ns)
             and not self._plan_busy())
            or (self.state is not State.HOLD and self._flown_since_replan >= self.s.replan_distance_m
                and not self._on_final_leg())))
        # While flying, this tick's setpoint goes out first and the replan is asked for after it
        # (the worker makes it), so the setpoint stream keeps its period whatever the replan costs.
        deferred = need and self.state is State.FLYING
        if need and not deferred and (not self._route_started or self._hold_reason.startswith(WIND_REFUSED)):
            # before the route: the wind limit (companion.core.wind) first, the autopilot's wind awaited
            if self._wind_pending(t_ns):
                return out + (self._emit(t_ns, self._hold) if self.state is State.HOLD and self._hold else [])
            refusal = self._wind_refusal(t_ns)
            if refusal:
                self._next_retry_ns = t_ns + int(self.s.retry_s * 1e9)
                return out + self._keep_holding(t_ns, refusal)
        if need and not deferred:
            out += self._replan(t_ns, trigger="start" if self.state is State.WAITING else "retry")
            self._route_started = self._route_started or self.state is State.FLYING
        problem = self._altitude_problem()
        if problem and self.state is State.FLYING:
            self._next_retry_ns = t_ns + int(self.s.retry_s * 1e9)
            return out + self._enter_hold(t_ns, f"{problem}: holding")
        if self.state is State.FLYING:
            c = self._clearance(self._vehicle_xyz())
            if c <= 0 and (c < -self.space.margin_m / 2 or not self.replanning):
                self._next_retry_ns = t_ns + int(self.s.retry_s * 1e9)
                why = "blown deep into a zone margin" if self.replanning else "in a zone margin, replanning off"
                return out + self._enter_hold(t_ns, f"{why}: holding outside it")
            if c <= 0 and not self._replanned_in_margin:
                # shallow: rejoin from the nearest free point without stopping, then fly that rejoin
                # out of the margin (a hold if it goes deeper; a new rejoin after MARGIN_REJOIN_S)
                self._replanned_in_margin = True
                self._margin_rejoin_ns = t_ns
                out += self._replan(t_ns, from_escape=True, trigger="margin")
            elif c <= 0 and t_ns - self._margin_rejoin_ns >= MARGIN_REJOIN_S * 1e9:
                self._replanned_in_margin = False  # still in it: rejoin again at the next tick
            elif c > 0:
                self._replanned_in_margin = False
                # drifting towards a margin: replan now, from here, rather than 50 m later
                if self.replanning and self._clearance(self._stopping_point()) <= 0 \
                        and t_ns >= self._next_margin_replan_ns:
                    self._next_margin_replan_ns = t_ns + int(1e9)
                    out += self._replan(t_ns, trigger="margin ahead")
        if self.state is State.FLYING and self._trajectory_blocked:
            # the trajectory itself leads into a margin (a fault upstream of the loop): stop following it
            self._trajectory_blocked = False
            self._next_retry_ns = t_ns + int(self.s.retry_s * 1e9)
            return out + self._enter_hold(t_ns, "trajectory leads into a zone margin: holding")
        if self.state is State.FLYING and self._way_blocked_too_long(t_ns):
            # the gate has refused the way back to the path for a while and replans did not mend it
            self._way_blocked_ns = None
            self._next_retry_ns = t_ns + int(self.s.retry_s * 1e9)
            return out + self._enter_hold(t_ns, "no safe way back to the path: holding")
        if self.state is State.FLYING:
            # (a mission's next leg is planned in after_tick: until then the last leg's end is the setpoint)
            if self.streamer.remaining_m() <= 0.5 and self.streamer.last is not None and not self._goal_pending:
                if self._trajectory_end_off_target() > 3 * self.s.target_tolerance_m:
                    return out + self._enter_hold(t_ns, "end of trajectory short of the target: replanning")
                # the setpoint is at the target: hold it there until the vehicle, which may lag its
                # setpoints by tens of metres (ArduCopter in wind), is within tolerance
                tg = self.target
                return out + self._emit(t_ns, hold_setpoint(t_ns, tg.east_m, tg.north_m, self._target_up(), tg.psi))
            windy = self._wind_in_flight(t_ns)
            if windy:
                self._next_retry_ns = t_ns + int(self.s.retry_s * 1e9)
                return out + self._enter_hold(t_ns, windy)
            p = self.pose
            sp = self.streamer.sample(t_ns, self._up(), np.array([p.east_m, p.north_m]),
                                      np.array([p.v_east_mps, p.v_north_mps]))
            self._measure_tracking(t_ns, sp.s_m, self._vehicle_s())
            if deferred:
                self._pending_trigger = self._pending_trigger or "distance"
            out += self._emit(t_ns, sp)
            if self._published_ns is not None and t_ns - self._published_ns >= self.s.publish_trajectory_s * 1e9:
                out += self._publish_trajectory(t_ns)
            return out
        if self.state is State.HOLD and self._hold is not None:
            return out + self._emit(t_ns, self._hold)
        return out

    def on_stall(self, t_ns: int, gap_s: float) -> None:
        """The loop itself did not run for ``gap_s`` wall seconds (the host was busy, the process was
        stopped): no setpoint went out meanwhile, so the autopilot may have failsafed (PX4 leaves
        OFFBOARD after COM_OF_LOSS_T, ArduCopter stops after GUID_TIMEOUT). Announced; the mode
        it reports next decides what happens (see :meth:`_control_lost`)."""
        text = f"loop stalled {gap_s:.1f} s: no setpoints sent meanwhile"
        self._event(t_ns, "status", text)
        self._pending_out.append(self._statustext(M.MAV_SEVERITY_CRITICAL, f"CPG: {text}"))

    def after_tick(self, t_ns: int) -> list:
        """The work :meth:`tick` leaves until its setpoint is out (call right after sending tick's
        messages): pop-up zones and a new target from the ground station (both here, on the loop's
        thread, and only while the planner's worker is idle: they change the planner), and the replan
        due, with a mission's next goal, handed to the worker (:mod:`companion.core.worker`)."""
        out = []
        idle = self.worker.in_flight is None
        if self.popups is not None and t_ns >= self._next_popup_poll_ns and idle:
            self._next_popup_poll_ns = t_ns + int(POPUP_POLL_S * 1e9)
            change = self.popups.poll()
            if change:
                out += self.on_popups(t_ns, change)
        if self._gcs_request is not None and idle:
            msgs, accepted = self._gcs_target(t_ns)
            out += msgs
            if accepted:  # planned to the new target already: a leg switch or replan due is moot
                self._goal_pending, self._pending_trigger = False, ""
        trigger, self._pending_trigger = self._pending_trigger, ""
        if trigger and self.state is State.FLYING:
            self._want_plan(trigger)  # (with the next leg's goal while _goal_pending)
        return out + self._submit_wanted(t_ns)

    def _statustext(self, severity: int, text: str) -> M.StatusText:
        return M.StatusText(severity, text[:50])

    def _set_state(self, t_ns: int, state: State, why: str) -> None:
        if state is not self.state:
            self._plan_epoch += 1
            self._event(t_ns, "state", f"{self.state.value} -> {state.value}: {why}",
                        {"from": self.state.value, "to": state.value, "reason": why})
            self.state = state

    def _event(self, t_ns: int, kind: str, text: str, data: dict | None = None) -> None:
        ev = Event(t_ns, kind, text, data or {})
        self.events.append(ev)
        log.info("%s %s", kind, text)
