"""Output: the airspace check of every setpoint, the copter's position targets, the plane's carrot
(a reposition point), and the published trajectory."""

from __future__ import annotations

import math

import numpy as np

from companion import frames
from companion import messages as M
from companion.bezier import bezier_messages, cubic_pieces
from companion.core.base import (
    BEZIER_TOLERANCE_M,
    CARROT_APPROACH_DEG,
    CARROT_SWITCH_FACTOR,
    MASK_POS_VEL_ACC_YAW,
    MASK_POS_VEL_YAW,
    PLANE_TECS_TIME_CONST_S,
    State,
)
from companion.core.gate import GATE_STEP_M
from companion.link.commands import reposition_command
from companion.streamer import Setpoint


class Output:
    """What :class:`~companion.core.loop.Companion` sends to fly the trajectory (a mixin)."""

    # -- output ------------------------------------------------------------------
    def _emit(self, t_ns: int, sp: Setpoint | None) -> list:
        """Pass a setpoint through the gate (:mod:`companion.core.gate`), then encode what passed for
        the autopilot: a copter's position target, or a plane's carrot."""
        if sp is None:
            return []
        if self._profile() == "plane":
            return self._carrot(t_ns, sp)
        sp = self._gated_setpoint(t_ns, sp)
        if sp is None:
            return []
        self._count_sent(t_ns)
        self._last_target_xyz = self._setpoint_xyz(sp)
        return [self._copter_target(sp)]

    def _count_sent(self, t_ns: int) -> None:
        if self._stream_start_ns is None:
            self._stream_start_ns = t_ns
        self.sent_setpoints += 1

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
        """Plane profile: a DO_REPOSITION point that ArduPlane flies *towards* (see :meth:`carrot_point`),
        through the gate.

        A hold setpoint is sent as it is, with its loiter circle checked: the plane circles it at its
        loiter radius."""
        if sp.hold or not self.streamer.active:
            sp = self._gated_setpoint(t_ns, sp, keep_m=abs(self._plane_param("WP_LOITER_RAD")))
            xyz = None if sp is None else self._setpoint_xyz(sp)
        else:
            xyz = self._checked_carrot(t_ns)
        if xyz is None:
            return []
        self._count_sent(t_ns)
        moved = self._carrot_sent is None or np.linalg.norm(xyz - self._carrot_sent) >= self.s.carrot_min_step_m
        if not moved and t_ns - self._carrot_t_ns < 1e9:
            return []
        self._carrot_sent, self._carrot_t_ns = xyz, t_ns
        lat, lon, alt = frames.enu_to_global_int(float(xyz[0]), float(xyz[1]), float(xyz[2]), self.origin)
        return [reposition_command(self.autopilot, lat, lon, alt, frame=M.MAV_FRAME_GLOBAL_INT)]

    def _checked_carrot(self, t_ns: int) -> np.ndarray | None:
        """The carrot (ENU (3,) m) that passes the gate, or None: the plane follows the path up to the
        carrot distance ahead, so that stretch (with the plane's error fading out) is its way; the
        carrot is the bearing point of :meth:`carrot_point`, else the path's point that far ahead. A
        way refused while a replan is asked for sends nothing (the last carrot, which passed, stands);
        else, and when the path ahead itself is in a margin, the plane's hold point is sent."""
        s_v = self._vehicle_s()
        s_end = min(s_v + self.carrot_distance_m(), self.streamer.traj.length_m)
        ways, paths = self._tracking_ways(s_v, [s_end])
        up = self._carrot_up(None, s_v)
        cands = np.array([[*self.carrot_point(s_v), up], [*self.streamer.point_ahead(s_end), up]])
        ok = self._points_pass(cands)
        way_ok = bool(self._ways_pass(ways)[0])
        if way_ok and ok.any():
            self._gate_clear(t_ns)
            return cands[int(np.argmax(ok))]
        if not ok.any() or self.space.way_clearance(paths, -GATE_STEP_M / 2)[0] <= -GATE_STEP_M / 2:
            self._event(t_ns, "setpoint_blocked", f"carrot ({cands[1][0]:.1f}, {cands[1][1]:.1f}): the path ahead "
                        "leads into a zone margin or out of the domain: not sent")
            self._trajectory_blocked = self.state is State.FLYING
        else:
            self._way_refused(t_ns, "the plane's way to its carrot crosses a zone margin")
            if self._pending_trigger:
                return None
        hold = self._gated_setpoint(t_ns, self._hold_at_vehicle(t_ns), keep_m=abs(self._plane_param("WP_LOITER_RAD")))
        return None if hold is None else self._setpoint_xyz(hold)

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
        is the end (the target), where the plane then loiters. The gate checks it (see
        :meth:`_checked_carrot`). ``s_v``: the plane's projection on the path (arc length, m), when the
        caller has it.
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
        return pos + dist * np.array([math.cos(chi), math.sin(chi)])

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
