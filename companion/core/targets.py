"""Mission legs and targets from the ground station (DO_REPOSITION, SET_POSITION_TARGET_GLOBAL_INT)."""

from __future__ import annotations

import math

from companion import frames
from companion import messages as M
from companion.core.base import (
    State,
)
from companion.errors import FrameError
from cpgplan.poses import compass_deg_to_psi
from cpgplan.query.results import QueryStatus


class Targets:
    """The legs and ground-station targets of :class:`~companion.core.loop.Companion` (a mixin)."""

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
        self._plan_epoch += 1  # a replan in flight towards the reached waypoint is not flown
        self._goal_pending, self._pending_trigger = True, "waypoint"  # by the worker, off the setpoint path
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
        self._plan_epoch += 1  # a replan wanted towards the old target is not flown
        self._near_target = 0
        self._event(t_ns, "status", f"new target from the ground station: {pose}")
        out = [M.CommandAck(cmd, M.MAV_RESULT_ACCEPTED, target_system=env.src_system, target_component=env.src_component),
               self._statustext(M.MAV_SEVERITY_INFO, "CPG: new target accepted")]
        if self.state is State.ARRIVED:
            self._set_state(t_ns, State.HOLD, "new target: replanning")
        if self.state is State.HOLD and not self._route_started:
            return out, True  # a route not started yet (the wind limit): the tick starts it when it may
        if self.state in (State.FLYING, State.HOLD):
            self._next_retry_ns = t_ns
            out += self._replan(t_ns, trigger="new target", sync=True)
        return out, True

    def _deny(self, env: M.Envelope, text: str) -> list:
        """COMMAND_ACK DENIED to the ground station's request, and ``text`` as a STATUSTEXT."""
        cmd = getattr(env.msg, "command", M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT)
        return [M.CommandAck(cmd, M.MAV_RESULT_DENIED, target_system=env.src_system, target_component=env.src_component),
                self._statustext(M.MAV_SEVERITY_WARNING, text)]
