"""The companion's control loop as a pure state machine (paper Sec. III.B steps 1–5).

Inputs are typed MAVLink messages with their receive time and the loop time;
outputs are typed messages to send and :class:`Event` records. The same
object runs beside a real autopilot (:mod:`companion.runner`), in lock step
with the simulator, and in replay, so all three behave identically.

Per tick (``setpoint_rate_hz``):

1. telemetry older than ``stale_telemetry_s`` → HOLD (stop advancing) or
   stop streaming, announced with STATUSTEXT;
2. every ``replan_distance_m`` flown (and at start, and after a hold): the
   measured pose, predicted forward by ``planning_latency_s``, is joined to the
   cached goal through the stored graph (:meth:`cpgplan.query.Planner.replan`);
   no admissible path → HOLD at a point outside every margin, retry;
3. a setpoint sampled from the trajectory is checked against the airspace and
   sent through the output profile (copter: position+velocity+acceleration
   targets; plane: a DO_REPOSITION carrot ahead on the path);
4. within ``target_tolerance_m`` of the target → HOLD at the target.

On a 3-D graph (:class:`cpgplan.query3d.Planner3D`, paper Sec. V.C) the same loop flies in 3-D:
the measured pose has its altitude (GLOBAL_POSITION_INT ``alt`` minus the config origin's
altitude: the graph's altitude reference) and flight-path angle, setpoints take the
trajectory's altitude, climb rate and vertical acceleration, every check is against the zones
at their altitude bands (:mod:`companion.space`), and distances (arrival, replanning) are 3-D.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from companion import frames
from companion import messages as M
from companion.link.commands import arm_command, AutopilotState, reposition_command, set_mode_command, takeoff_command
from companion.bezier import bezier_messages, cubic_pieces
from companion.errors import FrameError, LinkError
from companion.popups import POLL_S as POPUP_POLL_S
from companion.profile import SpeedLimits
from companion.settings import CompanionSettings
from companion.space import FlightSpace
from companion.streamer import Setpoint, Streamer, hold_setpoint
from companion.telemetry import TelemetryRequests
from cpgplan.errors import CpgError
from cpgplan.geodesy import GeoOrigin
from cpgplan.poses import Pose2D, Pose3D, compass_deg_to_psi
from cpgplan.query import QueryStatus

log = logging.getLogger("companion")

# type_mask for position + velocity + acceleration + yaw (ignore yaw rate): 2048.
MASK_POS_VEL_ACC_YAW = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# hold: position + zero velocity, no acceleration feed-forward.
MASK_POS_VEL_YAW = MASK_POS_VEL_ACC_YAW | 64 | 128 | 256
OFFBOARD_PRESTREAM_S = 1.0
HOVER_DEPARTURES = 12  # departure headings tried when a copter replans from a hover
COPTER_TURN_DEPARTURES_DEG = (15.0, -15.0, 30.0, -30.0, 45.0, -45.0)  # tried when a moving copter has no start arc
MARGIN_LOOKAHEAD_S = 1.0  # replan early when braking after this long would end in a margin, s
MARGIN_REJOIN_S = 2.0  # a vehicle still in a (shallow) margin this long after a rejoin replans it again, s
ARRIVAL_SAMPLES = 2  # positions in a row within the tolerance make an arrival (one forged position does not)
BEZIER_TOLERANCE_M = 0.5  # published trajectory: cubic Bézier pieces within this of the arcs, m
GCS_TARGET_MESSAGES = (M.CommandInt, M.CommandLong, M.SetPositionTargetGlobalInt)
PLANE_HOLD_RADII = 1.5  # a plane's hold point is this many loiter radii outside every margin
# ArduPlane parameters the plane carrot law reads (PARAM_REQUEST_READ), and the settings used until they come
PLANE_PARAMS = {"WP_LOITER_RAD": "plane_loiter_radius_m", "NAVL1_PERIOD": "plane_l1_period_s",
                "NAVL1_DAMPING": "plane_l1_damping"}
# ArduCopter's GUIDED position controller shapes the target with these (AC_WPNav): setpoints that ask
# for more make it lag and overshoot corners. The copter profile keeps within a share of them.
# 3-D: WPNAV_SPEED_UP / WPNAV_SPEED_DN (cm/s) and WPNAV_ACCEL_Z (cm/s²) limit its climb in GUIDED (ModeGuided).
COPTER_PARAMS = ("WPNAV_SPEED", "WPNAV_ACCEL", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "WPNAV_ACCEL_Z")
COPTER_SPEED_SHARE = 0.9  # of WPNAV_SPEED (and of WPNAV_SPEED_UP / _DN)
COPTER_ACCEL_SHARE = 0.4  # of WPNAV_ACCEL, along the path
COPTER_LAT_ACCEL_SHARE = 0.6  # of WPNAV_ACCEL, across it (both together stay within 0.72 of it)
COPTER_VERT_ACCEL_SHARE = 0.5  # of WPNAV_ACCEL_Z (the along-path term a·tan γ comes on top)
# PARAM_VALUE answers outside these (autopilot units) are ignored as corrupt, as are NaN and ±inf: the
# profiles divide by NAVL1_PERIOD and NAVL1_DAMPING and scale with the rest. NAVL1_* are ArduPlane's
# documented ranges; WP_LOITER_RAD (m, the sign is the loiter direction) beyond 1 km would put the carrot
# past any graph-sized area; WPNAV_SPEED (cm/s) / WPNAV_ACCEL (cm/s²) from ArduCopter's documented minimum
# up to well above its maximum (only their share below the settings is used).
PARAM_RANGES = {"WPNAV_SPEED": (10.0, 5000.0), "WPNAV_ACCEL": (50.0, 2000.0), "WPNAV_SPEED_UP": (10.0, 2000.0),
                "WPNAV_SPEED_DN": (10.0, 2000.0), "WPNAV_ACCEL_Z": (50.0, 1000.0), "WP_LOITER_RAD": (-1000.0, 1000.0),
                "NAVL1_PERIOD": (1.0, 60.0), "NAVL1_DAMPING": (0.6, 1.0)}
PARAM_RETRY_S = 2.0
KIND_LOCK_HEARTBEATS = 3  # consecutive HEARTBEATs of one autopilot and vehicle type fix them for the flight
CARROT_SWITCH_FACTOR = 1.5  # the carrot stays this many times the L1 capture/circle switch distance away
KEEP_TRAJECTORY_MIN_M = 100.0  # a failed replan keeps the current trajectory while this much of it is left
PLANE_TECS_TIME_CONST_S = 5.0  # ArduPlane's TECS_TIME_CONST default: the lag of its climb to a new altitude
CARROT_APPROACH_DEG = 60.0  # the plane's course crosses towards the path at most this steeply
START_GAMMA_SHARE = 0.9  # a 3-D start's flight-path angle is the measured one within this share of the climb limit


class State(enum.Enum):
    WAITING = "waiting"  # no telemetry, graph origin or autopilot yet
    FLYING = "flying"
    HOLD = "hold"
    STOPPED = "stopped"  # streaming stopped (stale telemetry with stale_action = stop)
    ARRIVED = "arrived"


@dataclass(frozen=True, slots=True)
class Event:
    """Something the log and the recorder should know about; ``t_ns`` loop time."""

    t_ns: int
    kind: str  # 'replan' | 'state' | 'status' | 'setpoint_blocked' | 'mode'
    text: str
    data: dict = field(default_factory=dict)


class Companion:
    """One flight towards one target pose on one stored graph."""

    def __init__(self, planner, target: Pose2D | Pose3D, settings: CompanionSettings = CompanionSettings(),
                 replanning: bool = True, waypoints: tuple = (), waypoint_seq: tuple = ()):
        """``planner``: a :class:`cpgplan.query.Planner` (2-D graph, poses Pose2D) or a
        :class:`cpgplan.query3d.Planner3D` (3-D graph, poses Pose3D); ``waypoints``: poses flown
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
        if hasattr(planner, "prepare"):  # the distance tables' transpose, beside the start-up (~1 s at 15 M arcs)
            threading.Thread(target=planner.prepare, name="planner prepare", daemon=True).start()
        for pose in reversed(self.legs):  # every leg end must be plannable; the first one is left the goal
            if planner.set_goal(pose) is not QueryStatus.OK:
                raise ValueError(f"target {pose} cannot be planned to: {planner.goal_reason}")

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
            (self.state is State.HOLD and t_ns >= self._next_retry_ns)
            or self._flown_since_replan >= self.s.replan_distance_m))
        # While flying, this tick's setpoint goes out first and the replan runs after it,
        # so the setpoint stream keeps its period whatever the replan costs.
        deferred = need and self.state is State.FLYING
        if need and not deferred:
            out += self._replan(t_ns, trigger="start" if self.state is State.WAITING else "retry")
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
        if self.state is State.FLYING:
            # (a mission's next leg is planned in after_tick: until then the last leg's end is the setpoint)
            if self.streamer.remaining_m() <= 0.5 and self.streamer.last is not None and not self._goal_pending:
                if self._distance_to_target() > 3 * self.s.target_tolerance_m:
                    return out + self._enter_hold(t_ns, "end of trajectory short of the target: replanning")
                # the setpoint is at the target: hold it there until the vehicle is within tolerance
                tg = self.target
                return out + self._emit(t_ns, hold_setpoint(t_ns, tg.east_m, tg.north_m, self._target_up(), tg.psi))
            p = self.pose
            sp = self.streamer.sample(t_ns, self._up(), np.array([p.east_m, p.north_m]),
                                      np.array([p.v_east_mps, p.v_north_mps]))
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
        messages): a new target from the ground station, the goal search of a mission's next leg,
        and the replan due; so the setpoint stream keeps its period whatever they cost."""
        out = []
        if self.popups is not None and t_ns >= self._next_popup_poll_ns:
            self._next_popup_poll_ns = t_ns + int(POPUP_POLL_S * 1e9)
            change = self.popups.poll()
            if change:
                out += self.on_popups(t_ns, change)
        if self._gcs_request is not None:
            msgs, accepted = self._gcs_target(t_ns)
            out += msgs
            if accepted:  # planned to the new target already: a leg switch or replan due is moot
                self._goal_pending, self._pending_trigger = False, ""
        trigger, self._pending_trigger = self._pending_trigger, ""
        if self._goal_pending:
            self._goal_pending = False
            self.planner.set_goal(self.target)  # checked plannable when the legs were given
        if trigger and self.state is State.FLYING:
            out += self._replan(t_ns, trigger=trigger)
        return out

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
            self.streamer.set_trajectory(res.trajectory, t_ns, np.array([p.east_m, p.north_m]), v0)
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

    def _on_stale(self, t_ns: int) -> list:
        if self.s.stale_action == "stop":
            if self.state is not State.STOPPED:
                self._set_state(t_ns, State.STOPPED, "telemetry stale: setpoints stopped")
                return [self._statustext(M.MAV_SEVERITY_CRITICAL, "CPG: telemetry stale, setpoints stopped")]
            return []
        if self.state is not State.HOLD or self._hold_reason != "stale":
            last = self.streamer.last
            if last is not None and not last.hold:
                hold = hold_setpoint(t_ns, last.east_m, last.north_m, last.up_m, last.psi)
            else:
                hold = self._hold or self._hold_at_vehicle(t_ns)
            self._hold, self._hold_reason = hold, "stale"
            self.streamer.last = None
            self._set_state(t_ns, State.HOLD, "telemetry stale: holding")
            return [self._statustext(M.MAV_SEVERITY_CRITICAL, "CPG: telemetry stale, holding")] \
                + self._emit(t_ns, self._hold)
        return self._emit(t_ns, self._hold)

    def _enter_hold(self, t_ns: int, why: str) -> list:
        first = self.state is not State.HOLD or self._hold_reason != why
        self._hold = self._hold_at_vehicle(t_ns)
        self._hold_reason = why
        self.streamer.clear()
        self.streamer.last = None
        out = []
        if first:
            self._set_state(t_ns, State.HOLD, why)
            out.append(self._statustext(M.MAV_SEVERITY_WARNING, f"CPG: {why}"))
        return out + self._emit(t_ns, self._hold)

    def _arrive(self, t_ns: int) -> list:
        if self.state is not State.ARRIVED:
            tg = self.target
            self._hold = hold_setpoint(t_ns, tg.east_m, tg.north_m, self._target_up(), tg.psi)
            self._set_state(t_ns, State.ARRIVED, f"target reached ({self._distance_to_target():.1f} m): holding")
            return [self._statustext(M.MAV_SEVERITY_NOTICE, "CPG: target reached, holding")] \
                + self._item_reached() + self._emit(t_ns, self._hold)
        return self._emit(t_ns, self._hold)

    def _can_keep(self, from_escape: bool) -> bool:
        """After a failed replan, whether the trajectory being flown may be kept (see :meth:`_replan`)."""
        return self.state is State.FLYING and not from_escape and self.streamer.active \
            and self.streamer.remaining_m() > KEEP_TRAJECTORY_MIN_M and self._on_trajectory()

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

    def _hold_at_vehicle(self, t_ns: int) -> Setpoint:
        """Hold at the vehicle, or at the nearest point outside every margin if it is inside one.

        A plane circles its hold point at its loiter radius R (clockwise in ArduPlane): the point
        is put ``PLANE_HOLD_RADII``·R + ``escape_clearance_m`` away from every margin, so the whole
        circle, and the overshoot of entering it, stays clear."""
        clear = self.s.escape_clearance_m
        if self._profile() == "plane":
            clear += PLANE_HOLD_RADII * abs(self._plane_param("WP_LOITER_RAD"))
        xyz = self.space.escape_point(self._vehicle_xyz(), clear)
        up = float(xyz[2]) if self.space.dims == 3 else self._up()
        return hold_setpoint(t_ns, float(xyz[0]), float(xyz[1]), up, self.pose.psi)

    # -- output ------------------------------------------------------------------
    def _emit(self, t_ns: int, sp: Setpoint | None) -> list:
        """Check a setpoint against the airspace, then encode it for the autopilot."""
        if sp is None:
            return []
        if self._clearance(self._setpoint_xyz(sp)) <= 0:
            self._event(t_ns, "setpoint_blocked", f"setpoint ({sp.east_m:.1f}, {sp.north_m:.1f}, {sp.up_m:.1f}) is "
                        "inside a zone margin or outside the domain: not sent")
            self._trajectory_blocked = not sp.hold and self.state is State.FLYING
            safe = self.space.escape_point(self._setpoint_xyz(sp), self.s.escape_clearance_m)
            up = float(safe[2]) if self.space.dims == 3 else sp.up_m
            sp = hold_setpoint(t_ns, float(safe[0]), float(safe[1]), up, sp.psi)
            if self._clearance(self._setpoint_xyz(sp)) <= 0:
                return []
        if self._stream_start_ns is None:
            self._stream_start_ns = t_ns
        self.sent_setpoints += 1
        if self._profile() == "plane":
            return self._carrot(t_ns, sp)
        return [self._copter_target(sp)]

    def _copter_target(self, sp: Setpoint):
        mask = MASK_POS_VEL_YAW if sp.hold else MASK_POS_VEL_ACC_YAW
        tb = self.pose.t_ms if self.pose else 0
        ap = self.autopilot
        if self.ekf_origin is not None:
            msg = frames.setpoint_local_ned(
                (sp.east_m, sp.north_m, sp.up_m), self.origin, self.ekf_origin,
                velocity_enu=(sp.v_east_mps, sp.v_north_mps, sp.v_up_mps),
                acceleration_enu=None if sp.hold else (sp.a_east_mps2, sp.a_north_mps2, sp.a_up_mps2),
                psi=sp.psi, time_boot_ms=tb, target_system=ap.system_id, target_component=ap.component_id,
                ned_model=self._ned_model())
            return msg
        lat, lon, alt = frames.enu_to_global_int(sp.east_m, sp.north_m, sp.up_m, self.origin)
        vn, ve, vd = frames.enu_to_ned(sp.v_east_mps, sp.v_north_mps, sp.v_up_mps)
        an, ae, ad = frames.enu_to_ned(sp.a_east_mps2, sp.a_north_mps2, sp.a_up_mps2)
        return M.SetPositionTargetGlobalInt(
            tb, ap.system_id, ap.component_id, M.MAV_FRAME_GLOBAL_INT, mask, lat, lon, alt,
            float(vn), float(ve), float(vd), float(an), float(ae), float(ad),
            float(frames.psi_to_mavlink_yaw(sp.psi)), 0.0)

    def _carrot(self, t_ns: int, sp: Setpoint) -> list:
        """Plane profile: a DO_REPOSITION point that ArduPlane flies *towards* (see :meth:`carrot_point`).

        A hold setpoint is sent as it is: the plane circles it at its loiter radius.
        """
        if sp.hold or not self.streamer.active:
            xy, up = sp.xy, sp.up_m
        else:
            s_v = self.streamer.nearest_s(np.array([self.pose.east_m, self.pose.north_m]))  # once per tick
            xy, up = self.carrot_point(s_v), self._carrot_up(sp, s_v)
        xyz = np.array([*xy, up])
        moved = self._carrot_sent is None or np.linalg.norm(xyz - self._carrot_sent) >= self.s.carrot_min_step_m
        if not moved and t_ns - self._carrot_t_ns < 1e9:
            return []
        self._carrot_sent, self._carrot_t_ns = xyz, t_ns
        lat, lon, alt = frames.enu_to_global_int(float(xy[0]), float(xy[1]), up, self.origin)
        return [reposition_command(self.autopilot, lat, lon, alt, frame=M.MAV_FRAME_GLOBAL_INT)]

    def carrot_point(self, s_v: float | None = None) -> np.ndarray:
        """The plane's carrot (ENU, m): a path-following law expressed as a far reposition point.

        ArduPlane in GUIDED navigates to the reposition point with its L1 loiter law
        (AP_L1_Control::update_loiter). Far from the point it is in 'capture': lateral
        acceleration K·V²/L1·sin ν, with ν the angle between the ground velocity and the bearing
        to the point, K = 4ζ², L1 = ζ·P·V/π (NAVL1_DAMPING ζ, NAVL1_PERIOD P, ground speed V): the
        course turns towards that bearing with time constant P/(4πζ). It switches to circling the
        point once within about R + V·ζ·P/π (R = WP_LOITER_RAD): a carrot that close makes it
        circle, which is what a carrot on the path a fixed distance ahead did.

        So the carrot is put :meth:`carrot_distance_m` away from the plane (beyond that switch),
        in the bearing a path-following law wants: the path's course at the plane's projection
        (taken one course time constant ahead, for the lag), plus the ν that gives the path's
        turn rate in capture (sin ν = κ·L1/K), minus a cross-track correction of at most
        ``CARROT_APPROACH_DEG`` (2/π·atan(e/L1)). Within that distance of the path's end the carrot
        is the end (the target), where the plane then loiters. A bearing point inside a margin is
        replaced by the point on the path that far ahead (admissible, so clear). ``s_v``: the plane's
        projection on the path (arc length, m), when the caller has it.
        """
        tr = self.streamer.traj
        pos = np.array([self.pose.east_m, self.pose.north_m])
        s_v = self.streamer.nearest_s(pos) if s_v is None else s_v
        dist = self.carrot_distance_m()
        if tr.length_m - s_v <= dist:
            return tr.position([tr.length_m])[0]
        speed, period, damping = self._l1_terms()
        l1 = damping * period * speed / math.pi
        lag_s = period / (4.0 * math.pi * damping)
        p_v, t_v, _ = tr.evaluate([s_v])
        _, t_a, k_a = tr.evaluate([min(s_v + speed * lag_s, tr.length_m)])
        normal = np.array([-t_v[0][1], t_v[0][0]])  # left of the path
        cross = float((pos - p_v[0]) @ normal)  # > 0: the plane is left of the path
        lead = math.asin(max(-1.0, min(1.0, float(k_a[0]) * l1 / (4.0 * damping * damping))))
        correction = math.radians(CARROT_APPROACH_DEG) * (2.0 / math.pi) * math.atan(cross / l1)
        chi = math.atan2(t_a[0][1], t_a[0][0]) + lead - correction
        xy = pos + dist * np.array([math.cos(chi), math.sin(chi)])
        if self._clearance(np.array([*xy, self._carrot_up(None, s_v)])) <= 0:
            xy = tr.position([min(s_v + dist, tr.length_m)])[0]
        return xy

    def _carrot_up(self, sp: Setpoint | None, s_v: float) -> float:
        """The carrot's altitude (m); 2-D: the setpoint's (the flight altitude).

        On a 3-D trajectory, as ArduPlane flies a GUIDED point's altitude (Plane::setup_alt_slope):
        a point below the plane is approached on a glide slope, reached at the point, so the carrot
        gets the path's altitude one carrot distance ahead of the plane's projection; a point above
        is climbed to at once with TECS's time constant, so it gets the path's altitude that time
        ahead (``PLANE_TECS_TIME_CONST_S``, TECS_TIME_CONST). ``s_v``: the plane's projection (m)."""
        if self.streamer.traj3 is None:
            return sp.up_m if sp is not None else self._up()
        ahead = self.streamer.up_at(s_v + self.carrot_distance_m(), self._up())
        if ahead < self.pose.up_m:
            return ahead
        return self.streamer.up_at(s_v + self._l1_terms()[0] * PLANE_TECS_TIME_CONST_S, self._up())

    def carrot_distance_m(self) -> float:
        """How far from the plane its carrot goes (m): beyond ArduPlane's L1 capture/circle
        switch, R + V·ζ·P/π (see :meth:`carrot_point`)."""
        speed, period, damping = self._l1_terms()
        switch = abs(self._plane_param("WP_LOITER_RAD")) + speed * damping * period / math.pi
        return max(self.s.carrot_lookahead_m, CARROT_SWITCH_FACTOR * switch)

    def _l1_terms(self) -> tuple[float, float, float]:
        """(ground speed m/s, at least the cruise speed; NAVL1_PERIOD s; NAVL1_DAMPING)."""
        speed = max(self.s.cruise_speed_mps, self.pose.ground_speed_mps if self.pose else 0.0)
        return speed, self._plane_param("NAVL1_PERIOD"), self._plane_param("NAVL1_DAMPING")

    def _plane_param(self, name: str) -> float:
        return self.autopilot_params.get(name, getattr(self.s, PLANE_PARAMS[name]))

    def _wanted_params(self) -> tuple[str, ...]:
        if self.autopilot.autopilot != "ardupilot":
            return ()
        return tuple(PLANE_PARAMS) if self._profile() == "plane" else COPTER_PARAMS

    def _param_requests(self, t_ns: int) -> list:
        """Ask ArduPilot for the parameters the profiles use (see :meth:`speed_limits`,
        :meth:`carrot_point`), until all have come."""
        ap = self.autopilot
        missing = [name for name in self._wanted_params() if name not in self.autopilot_params]
        if not missing or (self._param_asked_ns is not None and t_ns - self._param_asked_ns < PARAM_RETRY_S * 1e9):
            return []
        self._param_asked_ns = t_ns
        return [M.ParamRequestRead(ap.system_id, ap.component_id, name) for name in missing]

    def speed_limits(self) -> SpeedLimits:
        """The speed profile's limits: the settings, and for an ArduCopter within a share of
        the WPNAV_SPEED / WPNAV_ACCEL its position controller shapes targets with (and of
        WPNAV_SPEED_UP / _DN / WPNAV_ACCEL_Z, its GUIDED vertical limits)."""
        s = self.s
        lim = SpeedLimits(s.cruise_speed_mps, s.accel_max_mps2, s.lat_accel_max_mps2, climb_max_mps=s.climb_max_mps,
                          descent_max_mps=s.descent_max_mps, vert_accel_max_mps2=s.vert_accel_max_mps2)
        if self._profile() != "copter":
            return lim
        ap = {k: v / 100.0 for k, v in self.autopilot_params.items() if k in COPTER_PARAMS}  # m/s, m/s²
        share = {"WPNAV_SPEED": ("cruise_mps", COPTER_SPEED_SHARE), "WPNAV_SPEED_UP": ("climb_max_mps", COPTER_SPEED_SHARE),
                 "WPNAV_SPEED_DN": ("descent_max_mps", COPTER_SPEED_SHARE),
                 "WPNAV_ACCEL_Z": ("vert_accel_max_mps2", COPTER_VERT_ACCEL_SHARE)}
        kw = {f: min(getattr(lim, f), k * ap[name]) for name, (f, k) in share.items() if name in ap}
        if "WPNAV_ACCEL" in ap:
            kw["accel_max_mps2"] = min(lim.accel_max_mps2, COPTER_ACCEL_SHARE * ap["WPNAV_ACCEL"])
            kw["lat_accel_max_mps2"] = min(lim.lat_accel_max_mps2, COPTER_LAT_ACCEL_SHARE * ap["WPNAV_ACCEL"])
        return dataclasses.replace(lim, **kw)

    def _telemetry_requests(self, t_ns: int) -> list:
        """Ask for the streams the loop reads until they come (see :mod:`companion.telemetry`)."""
        if not self.s.request_telemetry:
            return []
        out, notes = self.telemetry.tick(t_ns, self.autopilot)
        for note in notes:
            self._event(t_ns, "status", note.text)
            out.append(self._statustext(note.severity, note.status))
        return out

    def _mode_requests(self, t_ns: int) -> list:
        ap = self.autopilot
        if not self.s.request_mode or ap is None:
            return []
        out = []
        want = self._control_mode()
        if ap.autopilot == "px4" and want == "OFFBOARD":
            ready = self._stream_start_ns is not None and (t_ns - self._stream_start_ns) * 1e-9 >= OFFBOARD_PRESTREAM_S
        else:
            ready = True
        if ready and ap.mode != want and not self._mode_requested:
            self._mode_requested = True
            try:
                out.append(set_mode_command(ap, want))
                self._event(t_ns, "mode", f"requested mode {want}")
            except LinkError as e:  # the HEARTBEAT names a vehicle type without an ArduPilot mode table
                self._event(t_ns, "mode", f"cannot request mode {want}: {e}")
        if self.s.arm and not ap.armed and not self._armed_requested and ap.mode == want:
            out.append(arm_command(ap, True))
            if self._profile() == "copter" and ap.autopilot != "px4":
                # PX4 in OFFBOARD climbs to the streamed setpoint once armed: no NAV_TAKEOFF (which would
                # need the home altitude, PX4 reading param7 as AMSL)
                out.append(takeoff_command(ap, self.s.takeoff_alt_m))
            self._armed_requested = True
            self._event(t_ns, "mode", "requested arm and takeoff")
        return out

    # -- legs, and targets from the ground station -------------------------------
    def _item_reached(self) -> list:
        return [M.MissionItemReached(self.leg_seq[self.leg])] if self.leg < len(self.leg_seq) else []

    def _next_leg(self, t_ns: int) -> list:
        """The waypoint ending this leg is reached: announce it, plan the next leg from here
        without stopping the setpoint stream."""
        n = self.leg + 1
        out = [self._statustext(M.MAV_SEVERITY_INFO, f"CPG: waypoint {n} of {len(self.legs)} reached")]
        out += self._item_reached()
        self._event(t_ns, "status", f"waypoint {n} of {len(self.legs)} reached ({self._distance_to_target():.1f} m)",
                    {"leg": n, "seq": self.leg_seq[self.leg] if self.leg < len(self.leg_seq) else None})
        self.leg = n
        self.target = self.legs[n]
        self._near_target = 0
        self._goal_pending, self._pending_trigger = True, "waypoint"  # in after_tick, off the setpoint path
        return out

    def _addressed_to_me(self, msg) -> bool:
        return getattr(msg, "target_system", None) == self.s.system_id and \
            getattr(msg, "target_component", None) == M.MAV_COMP_ID_ONBOARD_COMPUTER

    def _take_gcs_target(self, env: M.Envelope) -> None:
        """A new target from the ground station (DO_REPOSITION as COMMAND_INT/LONG, or
        SET_POSITION_TARGET_GLOBAL_INT addressed to the companion): kept for the next tick."""
        msg = env.msg
        if isinstance(msg, (M.CommandInt, M.CommandLong)) and msg.command != M.MAV_CMD_DO_REPOSITION:
            self._pending_out.append(M.CommandAck(msg.command, M.MAV_RESULT_UNSUPPORTED,
                                                  target_system=env.src_system, target_component=env.src_component))
            return
        try:
            if isinstance(msg, M.CommandInt):
                lat_e7, lon_e7, yaw_deg, alt, frame = int(msg.x), int(msg.y), msg.param4, msg.z, msg.frame
            elif isinstance(msg, M.CommandLong):  # DO_REPOSITION as COMMAND_LONG: param7 above sea level
                lat_e7, lon_e7, yaw_deg = int(round(msg.param5 * 1e7)), int(round(msg.param6 * 1e7)), msg.param4
                alt, frame = msg.param7, M.MAV_FRAME_GLOBAL
            else:
                lat_e7, lon_e7, alt, frame = int(msg.lat_int), int(msg.lon_int), msg.alt, msg.coordinate_frame
                yaw_deg = math.nan if msg.type_mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE else math.degrees(msg.yaw)
            frames.check_geodetic("the target", lat_e7, lon_e7, 0, (0.0, 0.0))
            e, n, _ = (float(v) for v in frames.global_position_to_enu(lat_e7, lon_e7, 0, self.origin))
            up = self._gcs_target_up(alt, frame)
        except (ValueError, OverflowError, TypeError, FrameError) as err:
            self._event(env.t_ns, "status", f"ground station request denied: target not understood ({err})")
            self._pending_out += self._deny(env, "CPG: target not understood")
            return
        if math.isfinite(yaw_deg):  # a heading given (compass deg)
            psi = float(compass_deg_to_psi(yaw_deg))
        elif self.pose is not None:  # none: keep the direction from the vehicle to the point
            psi = math.atan2(n - self.pose.north_m, e - self.pose.east_m)
        else:
            psi = self.target.psi
        self._gcs_request = (env, self.space.pose(e, n, up, psi))

    def _gcs_target_up(self, alt, frame: int) -> float:
        """A ground-station target's altitude (m above the origin) on a 3-D graph: its altitude
        above sea level (MAV_FRAME_GLOBAL*) or above home (*_RELATIVE_ALT*, with HOME_POSITION's);
        none given (NaN), or a 2-D graph: the vehicle's (the target's). ValueError when it cannot be read."""
        keep = self.pose.up_m if self.pose is not None else self._target_up()
        if self.space.dims == 2 or alt is None or not math.isfinite(float(alt)):
            return keep
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            return float(alt) - self.origin.alt_m
        if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            if self._home_alt_m is None:
                raise ValueError("an altitude above home, and the home altitude (HOME_POSITION) is not known yet")
            return float(alt) + self._home_alt_m - self.origin.alt_m
        raise ValueError(f"altitude frame {frame} (terrain?) cannot be read on a 3-D graph; use MAV_FRAME_GLOBAL_INT")

    def _gcs_target(self, t_ns: int) -> tuple[list, bool]:
        """Plan to the ground station's new target: (messages, accepted)."""
        env, pose = self._gcs_request
        self._gcs_request = None
        cmd = getattr(env.msg, "command", M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT)
        status = self.planner.set_goal(pose)
        why = self.planner.goal_reason
        if status is QueryStatus.OK and self.pose is not None:
            p = self.pose
            res = self._plan_from(self.space.pose(*self._vehicle_xyz(), p.psi, self._measured_gamma()))
            if not res and self._profile() == "copter":
                res = self._plan_from(self.space.pose(*self._vehicle_xyz(), pose.psi))
            if not res:
                status, why = res.status, f"no path from the vehicle ({res.reason})"
        if status is not QueryStatus.OK:
            self.planner.set_goal(self.target)  # keep flying to the target it had
            self._event(t_ns, "status", f"new target {pose} denied: {why}")
            return self._deny(env, "CPG: target denied: in a zone or unreachable"), False
        self.legs, self.leg_seq, self.leg, self.target = [pose], [], 0, pose  # replaces the rest of a mission
        self._near_target = 0
        self._event(t_ns, "status", f"new target from the ground station: {pose}")
        out = [M.CommandAck(cmd, M.MAV_RESULT_ACCEPTED, target_system=env.src_system, target_component=env.src_component),
               self._statustext(M.MAV_SEVERITY_INFO, "CPG: new target accepted")]
        if self.state is State.ARRIVED:
            self._set_state(t_ns, State.HOLD, "new target: replanning")
        if self.state in (State.FLYING, State.HOLD):
            self._next_retry_ns = t_ns
            out += self._replan(t_ns, trigger="new target")
        return out, True

    def _deny(self, env: M.Envelope, text: str) -> list:
        """COMMAND_ACK DENIED to the ground station's request, and ``text`` as a STATUSTEXT."""
        cmd = getattr(env.msg, "command", M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT)
        return [M.CommandAck(cmd, M.MAV_RESULT_DENIED, target_system=env.src_system, target_component=env.src_component),
                self._statustext(M.MAV_SEVERITY_WARNING, text)]

    def _publish_trajectory(self, t_ns: int) -> list:
        """The trajectory being flown as TRAJECTORY_REPRESENTATION_BEZIER (see companion.bezier), in
        LOCAL_NED about the EKF origin (the graph origin until it is known)."""
        if self.s.publish_trajectory_s <= 0 or not self.streamer.active:
            return []
        self._published_ns = t_ns
        st = self.streamer
        traj, pr = (st.traj if st.traj3 is None else st.traj3), st.profile
        ctrl, span = cubic_pieces(traj, BEZIER_TOLERANCE_M)
        ned_origin = self.ekf_origin or self.origin
        e, n = ctrl[..., 0].ravel(), ctrl[..., 1].ravel()
        u = ctrl[..., 2].ravel() if ctrl.shape[-1] == 3 else np.full(e.shape, self._up())
        x, y, z = frames.enu_to_ekf_ned(e, n, u, self.origin, ned_origin, self._ned_model())
        ned = np.stack([np.asarray(x), np.asarray(y), np.asarray(z)], axis=-1).reshape(ctrl.shape[0], 4, 3)
        ts = np.interp(span, pr.s, pr.t)  # profile time at the piece ends (the profile starts where streaming did)
        durations = np.where(span[:, 1] > pr.s[0], ts[:, 1] - ts[:, 0], np.nan)
        t_us = (self.pose.t_ms * 1000) if self.pose is not None else t_ns // 1000
        return bezier_messages(ned, durations, t_us)

    # -- helpers -----------------------------------------------------------------
    def _clearance(self, xyz: np.ndarray) -> float:
        """Signed clearance (m) of one ENU point (3,) (see :meth:`FlightSpace.clearance`: its sign is
        always right; 2-D ignores the altitude)."""
        return float(self.space.clearance(xyz)[0])

    def _vehicle_xyz(self) -> np.ndarray:
        """The measured position (3,) ENU m; in 2-D at the flight altitude; in 3-D within
        ``altitude_limit_slack_m`` of an altitude limit, on it (see :meth:`FlightSpace.within_limits`)."""
        p = self.pose
        xyz = np.array([p.east_m, p.north_m, p.up_m if self.space.dims == 3 else self._up()])
        return self.space.within_limits(xyz, self.s.altitude_limit_slack_m)[0]

    def _setpoint_xyz(self, sp: Setpoint) -> np.ndarray:
        return np.array([sp.east_m, sp.north_m, sp.up_m])

    def _path_vertical(self, xyz: np.ndarray) -> tuple[float, float] | None:
        """(altitude m, flight-path angle rad) of the 3-D trajectory being flown at the vehicle's
        projection, when the vehicle is within half a margin of that altitude; else None.

        A replan while tracking starts there, not at the measured altitude: the setpoint leads
        the vehicle along the path (up to ``MAX_LEAD_M``), so on a climb the vehicle is about
        lead · tan γ above the path where it is, and a start at the measured altitude would add
        that offset at every replan (the flown path steepening replan after replan). The
        autopilot's own altitude loop takes out what is left."""
        st = self.streamer
        if self.space.dims == 2 or st.traj3 is None or self.state is not State.FLYING or st.last is None \
                or st.last.hold:
            return None
        s_v = st.nearest_s(xyz[:2])
        z, tg, _ = st.traj3.vertical([s_v])
        if abs(xyz[2] - float(z[0])) > self.space.margin_m / 2:
            return None
        return float(z[0]), self._start_gamma(math.atan(float(tg[0])))

    def _altitude_problem(self) -> str:
        """Why the measured altitude cannot be planned from (3-D: beyond the graph's altitude limits by
        more than ``altitude_limit_slack_m``), '' if it can."""
        return self.space.altitude_problem(self.pose.up_m, self.s.altitude_limit_slack_m)

    def _measured_gamma(self) -> float:
        """The measured flight-path angle (rad, up > 0) for a 3-D start pose: atan(v_up / ground
        speed), within ``START_GAMMA_SHARE`` of the graph's climb limit (the planner refuses
        steeper starts, and a copter's climb in place says nothing of its path); 0 below the
        course speed or in 2-D."""
        p = self.pose
        if self.space.dims == 2 or p.ground_speed_mps < self.s.min_course_speed_mps:
            return 0.0
        return self._start_gamma(math.atan2(p.v_up_mps, p.ground_speed_mps))

    def _start_gamma(self, gamma: float) -> float:
        """``gamma`` (rad) within ``START_GAMMA_SHARE`` of the graph's climb limit: a start pose's angle."""
        lim = START_GAMMA_SHARE * math.atan(self.space.max_climb_tan)
        return float(min(lim, max(-lim, gamma)))

    def _target_up(self) -> float:
        """The target's altitude (m): its own on a 3-D graph, the flight altitude on a 2-D one."""
        return float(self.target.up_m) if self.space.dims == 3 else self._up()

    def _control_mode(self) -> str:
        """The mode the companion flies the vehicle in: OFFBOARD (PX4 multicopter) or GUIDED."""
        ap = self.autopilot
        return "OFFBOARD" if ap is not None and ap.autopilot == "px4" and self._profile() == "copter" else "GUIDED"

    def _control_lost(self) -> bool:
        return self._had_control and self.autopilot.mode != self._control_mode()

    def _profile(self) -> str:
        if self.s.profile != "auto":
            return self.s.profile
        return "plane" if self.autopilot is not None and self.autopilot.vehicle == "plane" else "copter"

    def _ned_model(self) -> str:
        """How this autopilot maps its EKF NED to lat/lon: its own model (see companion.frames)."""
        if self.s.ned_model != "auto":
            return self.s.ned_model
        kind = self.autopilot.autopilot if self.autopilot is not None else "other"
        return {"ardupilot": "ardupilot", "px4": "px4"}.get(kind, "wgs84")

    def _up(self) -> float:
        return self._up_m if self._up_m is not None else 0.0

    def _distance_to_target(self) -> float:
        """Distance (m) from the vehicle to the target: 3-D on a 3-D graph, horizontal on a 2-D one."""
        d = math.hypot(self.pose.east_m - self.target.east_m, self.pose.north_m - self.target.north_m)
        if self.space.dims == 3:
            d = math.hypot(d, self.pose.up_m - self.target.up_m)
        return float(d)

    def _statustext(self, severity: int, text: str) -> M.StatusText:
        return M.StatusText(severity, text[:50])

    def _set_state(self, t_ns: int, state: State, why: str) -> None:
        if state is not self.state:
            self._event(t_ns, "state", f"{self.state.value} -> {state.value}: {why}",
                        {"from": self.state.value, "to": state.value, "reason": why})
            self.state = state

    def _event(self, t_ns: int, kind: str, text: str, data: dict | None = None) -> None:
        ev = Event(t_ns, kind, text, data or {})
        self.events.append(ev)
        log.info("%s %s", kind, text)

