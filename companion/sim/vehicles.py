"""The vehicle models: a copter and a plane, mixed into :class:`~companion.sim.simulator.Simulator`.

They read and write the simulator's truth state (``pos``, ``vel``, ``psi``, ``bank``, ...) and its
guided target; :mod:`companion.sim.face` sets the targets from MAVLink.

Vehicle models
--------------
* copter, horizontal: ArduCopter's GUIDED NE position controller from its definition
  (AC_PosControl, AP_Math/control.cpp, AC_P_2D, AC_PID_2D; see :meth:`VehicleModels._copter_horizontal`)
  flying an airframe with SITL's drag: the target is shaped into a desired path within WPNAV_ACCEL and
  PSC_JERK_XY (that path waits where the lean limit cut the demand), tracked by a sqrt position loop
  whose error stays within what WPNAV_SPEED needs (21 m) and a PI velocity loop whose integrator takes
  up the drag of cruise and of the wind; the demand is cut to g·tan(ANGLE_MAX 30°), keeping its part
  across the path, and the drag of the air-relative velocity (wind, gusts) acts on the airframe. So the
  copter flies at most ~10 m/s of airspeed: 10 m/s in calm air, 5.8 m/s over the ground into 4.2 m/s of
  wind, and has little lean left at cruise speed to correct sideways. Measured on ArduCopter SITL
  (master 2025-07-21, '+' frame, 30 m, SIM_WIND_SPD 6 from 100° = 4.2 m/s there; simulator in brackets,
  ``tests/test_sim.py::SITL_WIND_RESPONSE``): a target moving at 10 m/s is trailed by 25.7 m (24.1) in
  calm air, by 113 m after 30 s into the wind at 5.9 m/s (115 m, 5.8 m/s), 31.5 m across it at
  9.6-9.8 m/s (32.3, 9.7 m/s), caught up with the wind; a 20 m jump from a hover is within 1 m after
  5.6-5.7 s (5.6-5.8 s); a 20 m sideways shift of a 10 m/s target is 4.9 m done after 10 s in calm air
  (5.1), 2.3 m into the wind (2.1) and 13.8 m with it (10.8). Targets are
  propagated between messages with their velocity/acceleration (as ArduCopter's
  position controller does); velocity/acceleration targets time out after
  ``guided_timeout_s`` (ArduCopter GUID_TIMEOUT) and the copter stops. type_mask
  handling follows ArduCopter's GCS_Mavlink.cpp: pos+vel(+acc), vel(+acc), acc,
  pos; anything else (or FORCE_SET with acceleration) makes it hold position.
  The GLOBAL_INT variant drops the acceleration of a pos+vel target, as
  ArduCopter does. Hold modes (LOITER, POSHOLD, BRAKE, ALT_HOLD, AUTO, ...) hold
  the position where the mode was entered; RTL flies home at its altitude; LAND
  descends at 1 m/s and disarms on the ground.
* copter, vertical: as ArduCopter's GUIDED position controller is set up (ModeGuided,
  AC_WPNav defaults): climb ≤ ``max_climb_mps`` (WPNAV_SPEED_UP 250 cm/s), descent ≤
  ``max_descent_mps`` (WPNAV_SPEED_DN 150 cm/s), vertical acceleration ≤ ``max_accel_z_mps2``
  (WPNAV_ACCEL_Z 100 cm/s²); velocity command = z feed-forward + ``pos_gain`` · z error, followed
  with ``vel_time_const_s``; vertical gusts rejected with ``wind_comp_time_s``.
* plane: constant airspeed, coordinated turn with bank ≤ ``max_bank_deg`` and
  roll rate ≤ ``roll_rate_dps``, navigated by ArduPlane's L1 loiter law
  (AP_L1_Control::update_loiter, from its definition): GUIDED flies to the
  DO_REPOSITION point (initially the point of entry) heading straight at it
  while far, then circles it clockwise at the loiter radius (WP_LOITER_RAD, or
  param3 of the command) — as the real one does, it does not fly through it.
  LOITER/CIRCLE/AUTO circle the entry point, RTL circles home, other modes fly
  straight. SET_POSITION_TARGET_* horizontal targets are ignored, as ArduPlane does.
* plane, vertical (TECS, as ArduPlane's defaults set it): climb rate = ``alt_gain`` · altitude
  error (1 / TECS_TIME_CONST) within ``climb_rate_mps`` (TECS_CLMB_MAX) and ``sink_rate_mps``
  (TECS_SINK_MAX); the airspeed stays the cruise airspeed, so the horizontal air speed is
  √(V² − climb²). A GUIDED reposition point *below* the plane is approached on a glide slope
  (Plane::setup_alt_slope): the altitude goal falls in proportion to the distance flown from
  where the point was given towards it; one above is climbed to at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from cpgplan.poses import wrap_angle

G = 9.80665
_PLANE_CIRCLE_MODES = frozenset({"LOITER", "CIRCLE", "AUTO", "TAKEOFF", "QLOITER", "QHOVER", "GUIDED"})


@dataclass(frozen=True, slots=True)
class CopterParams:
    max_speed_mps: float = 10.0  # WPNAV_SPEED: the shaped path's position-correction speed (the airframe's own limit is its lean)
    max_climb_mps: float = 2.5  # WPNAV_SPEED_UP
    max_descent_mps: float = 1.5  # WPNAV_SPEED_DN
    max_accel_z_mps2: float = 1.0  # WPNAV_ACCEL_Z
    # ArduCopter's GUIDED horizontal control (AC_PosControl, ModeGuided): the target is shaped into a
    # kinematic path within these, then tracked by the position and velocity loops
    max_accel_mps2: float = 2.5  # WPNAV_ACCEL, the shaped path's acceleration limit
    max_jerk_mps3: float = 5.0  # PSC_JERK_XY, the shaped path's jerk limit
    pos_gain: float = 1.0  # 1/s, PSC_POSXY_P (also the vertical position gain)
    vel_p: float = 2.0  # 1/s, PSC_VELXY_P
    vel_i: float = 1.0  # 1/s², PSC_VELXY_I: learns the drag of cruise and of the wind
    vel_imax_mps2: float = 10.0  # PSC_VELXY_IMAX (1000 cm/s²)
    vel_filter_hz: float = 5.0  # PSC_VELXY_FLTE
    angle_max_deg: float = 30.0  # ANGLE_MAX: the lean, so the horizontal thrust, the controller may ask for
    attitude_time_const_s: float = 0.2  # how the lean follows the demand (ATC_INPUT_TC 0.15 s and the rate loops)
    # SITL's '+' frame (SIM_Frame defaults: 3 kg, 15.08 m/s at 45° lean): drag on the air-relative velocity
    # per body axis, ρ·|v|·v/(2·BCOEF) quadratic and MCOEF·v momentum drag (its start-up line 'Suggested
    # EK3_DRAG_BCOEF_* = 17.209, EK3_DRAG_MCOEF = 0.209'); with ANGLE_MAX it flies at most ~10 m/s of airspeed
    drag_bcoef_kg_m2: float = 17.209
    drag_mcoef_per_s: float = 0.209
    # across the nose the drag is this many times that along it: SITL's body leans along its course, not
    # across it, which turns part of the along-course drag away (fit to its 9.6-9.8 m/s across 4.2 m/s of wind)
    drag_side_factor: float = 1.3
    # 1/s, the position gain while the target moves (velocity feed-forward ≠ 0); None = pos_gain.
    # 0 models the paper's tracker, which does not compensate the disturbance along the
    # path (Sec. V.B): the error then grows until the next replan. Holds keep pos_gain.
    moving_pos_gain: float | None = None
    vel_time_const_s: float = 0.4  # vertical: the climb rate follows its command with this
    yaw_rate_dps: float = 90.0
    wind_comp_time_s: float = 2.0  # vertical: the climb-rate loop rejects vertical gusts with this
    guided_timeout_s: float = 3.0
    land_speed_mps: float = 1.0


@dataclass(frozen=True, slots=True)
class PlaneParams:
    """ArduPlane as SITL's plane.parm sets it up (AIRSPEED_CRUISE, WP_LOITER_RAD, NAVL1_*)."""

    airspeed_mps: float = 22.0  # AIRSPEED_CRUISE
    max_bank_deg: float = 45.0  # ROLL_LIMIT_DEG (firmware default 45; plane.parm says 65)
    roll_rate_dps: float = 60.0
    loiter_radius_m: float = 80.0  # WP_LOITER_RAD; loiter clockwise
    l1_period_s: float = 15.0  # NAVL1_PERIOD
    l1_damping: float = 0.75  # NAVL1_DAMPING
    climb_rate_mps: float = 5.0  # TECS_CLMB_MAX
    sink_rate_mps: float = 5.0  # TECS_SINK_MAX
    alt_gain: float = 0.2  # 1/s, 1 / TECS_TIME_CONST


@dataclass(slots=True)
class _Target:
    kind: str  # 'hold' (brake, then hold where stopped) | 'pos' | 'posvel' | 'vel' | 'accel'
    pos: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    acc: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw: float | None = None  # psi rad
    yaw_rate: float | None = None  # rad/s CCW
    t_us: int = 0


class VehicleModels:
    """The copter and plane dynamics of :class:`~companion.sim.simulator.Simulator` (a mixin)."""

    def _hold_here(self) -> _Target:
        return _Target("hold", list(self.pos), t_us=self._t_us)

    # -- copter

    def _copter_command(self, dt: float):
        """The horizontal input of the position controller and the vertical command.

        ((position E, N or None, velocity E, N or None, acceleration E, N), position loop on,
        climb-rate command m/s, vertical acceleration feed-forward m/s²): velocity None is an
        acceleration-only target, position None a velocity target (whose desired path the position
        loop holds, if on)."""
        p = self.cfg.copter
        t = self.target
        if self.mode == "GUIDED" and t.kind in ("vel", "accel", "posvel") and \
                self._t_us - t.t_us > p.guided_timeout_s * 1e6:
            # ArduCopter zeroes velocity and acceleration: posvel holds its position target,
            # vel/accel decelerate to a stop where they are (no return to an old point)
            t.vel, t.acc = [0.0] * 3, [0.0] * 3
            if t.kind == "accel":
                t.kind = "vel"
        zero = (0.0, 0.0)
        if self.mode == "LAND":
            return ((t.pos[:2], zero, zero), True, -p.land_speed_mps, 0.0)
        if self.mode == "RTL":
            t = _Target("pos", [self.home[0], self.home[1], t.pos[2]])
        if t.kind in ("posvel", "vel", "accel"):  # propagate the target like AC_PosControl
            for i in range(3):
                t.pos[i] += t.vel[i] * dt + 0.5 * t.acc[i] * dt * dt
                t.vel[i] += t.acc[i] * dt
        hold_z = p.pos_gain * (t.pos[2] - self.pos[2])
        moving = t.kind in ("posvel", "vel") and math.hypot(t.vel[0], t.vel[1]) > 0.05
        gain = p.moving_pos_gain if moving and p.moving_pos_gain is not None else p.pos_gain
        # velocity and acceleration targets: the position loop holds the vehicle on the desired path
        # they make (ModeGuided stabilises position and velocity unless GUID_OPTIONS says not to)
        if t.kind == "accel":
            return ((None, None, tuple(t.acc[:2])), True, self.vel[2] + t.acc[2] * dt, t.acc[2])
        if t.kind == "hold":
            # ArduCopter's hold modes and a new GUIDED hold: brake, then hold where it stopped
            if math.hypot(*self._shaped[1]) > 0.05:
                t.pos[0], t.pos[1] = self._shaped[0]
                return ((None, zero, zero), True, hold_z, 0.0)
            t.kind = "pos"
        # the paper's tracker (moving_pos_gain = 0) follows the velocity alone while moving
        if t.kind == "vel":
            return ((None, tuple(t.vel[:2]), tuple(t.acc[:2])), gain != 0.0, t.vel[2], t.acc[2])
        posvel = t.kind == "posvel"
        ff, acc = (tuple(t.vel[:2]), tuple(t.acc[:2])) if posvel else (zero, zero)
        return ((None if gain == 0.0 else t.pos[:2], ff, acc), gain != 0.0,
                (t.vel[2] if posvel else 0.0) + hold_z, t.acc[2] if posvel else 0.0)

    def _copter_horizontal(self, dt: float, target, pos_loop: bool, wind) -> tuple[float, float]:
        """One step of ArduCopter's NE position controller (AC_PosControl, from its definition) and of
        the airframe: the velocity target (E, N m/s) it flew to. Updates ``vel`` and ``acc`` (E, N).

        The desired path (``_shaped``: position, velocity, acceleration) advances, except along the
        direction in which the last acceleration demand was cut by the lean limit
        (update_pos_vel_accel_xy), and is shaped towards the target within WPNAV_ACCEL and PSC_JERK_XY
        (shape_pos_vel_accel_xy; the total velocity not limited, as ModeGuided asks). The position loop
        is a sqrt controller (PSC_POSXY_P, WPNAV_ACCEL) whose error never exceeds what WPNAV_SPEED
        needs (the desired point is dragged within that of the vehicle: AC_P_2D); the velocity loop a
        PI (PSC_VELXY_*, the error low-passed, the integrator not growing into the limit). The demand,
        with the path's acceleration fed forward, is cut to g·tan(ANGLE_MAX) keeping its part across
        the desired velocity (limit_accel_xy); the lean follows it with ``attitude_time_const_s``. The
        airframe feels that thrust and the drag of its velocity through the air (wind and gusts)."""
        p = self.cfg.copter
        pos_in, vel_in, acc_in = target
        (sp, sv, sa), lim, perr, verr = self._shaped, self._pc_limit, self._pc_pos_err, self._pc_vel_err
        sp, sv = _advance(sp, sv, sa, dt, lim, perr, verr)
        if vel_in is None:
            sa = _jerk_limited(acc_in, sa, p.max_jerk_mps3, dt)
        else:
            if pos_in is not None:
                kv, tc = 0.5 * p.max_jerk_mps3 / p.max_accel_mps2, 0.5 * p.max_accel_mps2
                corr = _clip(_sqrt_controller(pos_in[0] - sp[0], pos_in[1] - sp[1], kv, tc, dt), p.max_speed_mps)
                vel_in = (corr[0] + vel_in[0], corr[1] + vel_in[1])
            sa = _shape_vel_accel(vel_in, acc_in, sv, sa, p.max_accel_mps2, p.max_jerk_mps3, dt)
        x, y = self.pos[0], self.pos[1]
        if pos_loop:
            err = (sp[0] - x, sp[1] - y)
            e = math.hypot(*err)
            if e > self._pc_error_max:
                err = (err[0] * self._pc_error_max / e, err[1] * self._pc_error_max / e)
                sp = [x + err[0], y + err[1]]
            corr = _sqrt_controller(err[0], err[1], p.pos_gain, p.max_accel_mps2, 0.0)
        else:
            err, corr, sp = (0.0, 0.0), (0.0, 0.0), [x, y]
        vt = (sv[0] + corr[0], sv[1] + corr[1])
        k = 1.0 - math.exp(-2.0 * math.pi * p.vel_filter_hz * dt)
        verr = (verr[0] + (vt[0] - self.vel[0] - verr[0]) * k, verr[1] + (vt[1] - self.vel[1] - verr[1]) * k)
        vi = self._pc_vel_i
        length = math.hypot(*vi)
        d_i = (verr[0] * p.vel_i * dt, verr[1] * p.vel_i * dt)
        vi = [vi[0] + d_i[0], vi[1] + d_i[1]]
        if d_i[0] * lim[0] + d_i[1] * lim[1] > 0.0:  # no growth into the limit
            vi = list(_clip(vi, length))
        vi = list(_clip(vi, p.vel_imax_mps2))
        demand = (verr[0] * p.vel_p + vi[0] + sa[0], verr[1] * p.vel_p + vi[1] + sa[1])
        cut = _limit_accel(sv, demand, G * math.tan(math.radians(p.angle_max_deg)))
        self._pc_limit = demand if cut != demand else (0.0, 0.0)
        self._shaped, self._pc_pos_err, self._pc_vel_err, self._pc_vel_i = (list(sp), list(sv), list(sa)), err, verr, vi
        lag = 1.0 - math.exp(-dt / p.attitude_time_const_s)
        self.acc[0] += (cut[0] - self.acc[0]) * lag
        self.acc[1] += (cut[1] - self.acc[1]) * lag
        drag = self._drag(self.vel[0] - wind[0], self.vel[1] - wind[1])
        self.vel[0] += (self.acc[0] + drag[0]) * dt
        self.vel[1] += (self.acc[1] + drag[1]) * dt
        return vt

    def _drag(self, ve: float, vn: float) -> tuple[float, float]:
        """Drag acceleration (E, N m/s²) of the horizontal air-relative velocity (E, N m/s), per axis of
        the yawed airframe (along and across the nose): quadratic 1/2·ρ/BCOEF·|v|·v and momentum drag
        MCOEF·√(ρ/1.225)·v, with SITL's SIM_Frame coefficients; ρ of the ISA at the vehicle's height.
        (SIM_Frame works in the tilted body frame, with rotor thrust and inflow effects; this planar form
        gives the speeds SITL flew: 10.05 m/s in calm air at ANGLE_MAX, SITL 10.0; 5.8 m/s into 4.2 m/s
        of wind, SITL 5.9.)"""
        p = self.cfg.copter
        rho = 1.225 * max(0.1, 1.0 - 2.25577e-5 * (self.cfg.origin.alt_m + self.pos[2])) ** 4.2559
        c, s = math.cos(self.psi), math.sin(self.psi)
        fwd, left = ve * c + vn * s, -ve * s + vn * c
        q, m = 0.5 * rho / p.drag_bcoef_kg_m2, p.drag_mcoef_per_s * math.sqrt(rho / 1.225)
        k = p.drag_side_factor
        df, dl = -(q * abs(fwd) + m) * fwd, -(k * q * abs(left) + k * m) * left
        return df * c - dl * s, df * s + dl * c

    def _copter(self, dt: float, wind: tuple[float, float, float]) -> list[float]:
        p = self.cfg.copter
        target, pos_loop, climb, acc_z = self._copter_command(dt)
        self._copter_horizontal(dt, target, pos_loop, wind)
        climb = min(max(climb, -p.max_descent_mps), p.max_climb_mps)
        a_z = min(max((climb - self.vel[2]) / p.vel_time_const_s + acc_z, -p.max_accel_z_mps2), p.max_accel_z_mps2)
        self.vel[2] += a_z * dt
        self.acc[2] = a_z
        self._copter_yaw(dt, self._shaped[1])  # auto-yaw: AC_PosControl faces the desired velocity
        resid = wind[2] - self._wind_comp[2]  # vertical gusts, rejected by the climb-rate loop
        self._wind_comp[2] += resid * dt / p.wind_comp_time_s
        return [self.vel[0], self.vel[1], self.vel[2] + resid]

    def _copter_yaw(self, dt: float, cmd: list[float]) -> None:
        rate_max = math.radians(self.cfg.copter.yaw_rate_dps)
        t = self.target
        if self.mode == "GUIDED" and t.yaw_rate is not None and t.yaw is None:
            rate = max(-rate_max, min(rate_max, t.yaw_rate))
        else:
            goal = t.yaw if self.mode == "GUIDED" and t.yaw is not None else None
            if goal is None and math.hypot(cmd[0], cmd[1]) > 2.0:
                goal = math.atan2(cmd[1], cmd[0])  # auto-yaw: face the direction of travel
            err = 0.0 if goal is None else wrap_angle(goal - self.psi)
            rate = max(-rate_max, min(rate_max, 2.0 * err))
        self.yaw_rate = rate
        self.psi = wrap_angle(self.psi + rate * dt)

    # -- plane

    def _plane_lateral_accel(self, wind: tuple[float, float, float]) -> float | None:
        """ArduPlane's L1 loiter (AP_L1_Control::update_loiter) about ``self.centre``: the lateral
        acceleration demand, m/s², positive to the right (clockwise); None when flying straight.

        Far from the circle it is L1 'capture' (turn to head at the centre); it switches to
        'circle' where the two demands cross, about ``R + V·ζ·P/π`` from the centre with the nose
        on the centre (R loiter radius, V ground speed, ζ damping, P period). GUIDED, LOITER,
        CIRCLE, AUTO and TAKEOFF loiter about their centre, RTL about home; other modes fly straight.
        """
        if self.mode not in _PLANE_CIRCLE_MODES and self.mode != "RTL":
            return None
        p = self.cfg.plane
        omega = 2.0 * math.pi / p.l1_period_s
        kx, kv = omega * omega, 2.0 * p.l1_damping * omega
        k_l1 = 4.0 * p.l1_damping * p.l1_damping
        va = p.airspeed_mps
        # the ground velocity as the EKF measures it (air + wind + any other drift, here the paper's
        # disturbance: AP_L1_Control reads _ahrs.groundspeed_vector()), north-east as the definition
        # is written (x north, y east); at the first step the air velocity plus the wind
        ve, vn = self.v_ground[0], self.v_ground[1]
        if self.t_s == 0.0:
            ve, vn = va * math.cos(self.psi) + wind[0], va * math.sin(self.psi) + wind[1]
        vg = (vn, ve)
        speed = max(math.hypot(*vg), 1.0)
        l1_dist = p.l1_damping * p.l1_period_s * speed / math.pi
        a = (self.pos[1] - self.centre[1], self.pos[0] - self.centre[0])  # centre → aircraft, NE
        dist = math.hypot(*a)
        unit = (a[0] / dist, a[1] / dist) if dist > 0.1 else (vg[0] / speed, vg[1] / speed)
        xtrack_vel_cap = unit[0] * vg[1] - unit[1] * vg[0]  # Vector2f cross product
        ltrack_vel_cap = -(vg[0] * unit[0] + vg[1] * unit[1])
        nu = max(-math.pi / 2.0, min(math.pi / 2.0, math.atan2(xtrack_vel_cap, ltrack_vel_cap)))
        acc_cap = k_l1 * speed * speed / l1_dist * math.sin(nu)
        xtrack_err = dist - self.radius
        pd = xtrack_err * kx - ltrack_vel_cap * kv
        direction = 1.0  # clockwise
        vel_tangent = xtrack_vel_cap * direction
        if ltrack_vel_cap < 0.0 and vel_tangent < 0.0:
            pd = max(pd, 0.0)
        ctr = vel_tangent * vel_tangent / max(0.5 * self.radius, self.radius + xtrack_err)
        acc_circ = direction * (pd + ctr)
        if xtrack_err > 0.0 and direction * acc_cap < direction * acc_circ:
            return acc_cap
        return acc_circ

    def _plane(self, dt: float, wind: tuple[float, float, float]) -> list[float]:
        p = self.cfg.plane
        va = p.airspeed_mps
        lat_acc = self._plane_lateral_accel(wind)
        bank_max = math.radians(p.max_bank_deg)
        bank_goal = 0.0 if lat_acc is None else max(-bank_max, min(bank_max, math.atan(lat_acc / G)))
        dbank = math.radians(p.roll_rate_dps) * dt
        self.bank += max(-dbank, min(dbank, bank_goal - self.bank))  # MAVLink roll: + right wing down
        self.yaw_rate = -G * math.tan(self.bank) / va  # coordinated turn; psi is counter-clockwise
        self.psi = wrap_angle(self.psi + self.yaw_rate * dt)
        alt_goal = self._plane_alt_goal() if lat_acc is not None else self.pos[2]
        climb = max(-p.sink_rate_mps, min(p.climb_rate_mps, p.alt_gain * (alt_goal - self.pos[2])))
        vh = math.sqrt(max(va * va - climb * climb, 0.0))
        self.vel = [vh * math.cos(self.psi), vh * math.sin(self.psi), climb]
        return [self.vel[0] + wind[0], self.vel[1] + wind[1], climb + wind[2]]

    def _plane_alt_goal(self) -> float:
        """The altitude TECS flies to: the loiter centre's, on a glide slope from where a lower
        GUIDED point was given (Plane::setup_alt_slope, set_target_altitude_proportion)."""
        slope = self._glide
        if slope is None or self.mode != "GUIDED":
            return self.centre_alt
        (e0, n0, z0), (e1, n1) = slope, self.centre
        leg = math.hypot(e1 - e0, n1 - n0)
        if leg < 1.0:
            return self.centre_alt
        done = ((self.pos[0] - e0) * (e1 - e0) + (self.pos[1] - n0) * (n1 - n0)) / (leg * leg)
        return self.centre_alt + (z0 - self.centre_alt) * (1.0 - min(1.0, max(0.0, done)))

    def _copter_pitch(self) -> float:
        fwd = self.acc[0] * math.cos(self.psi) + self.acc[1] * math.sin(self.psi)
        return -math.atan2(fwd, G)

    def _copter_roll(self) -> float:
        right = self.acc[0] * math.sin(self.psi) - self.acc[1] * math.cos(self.psi)
        return math.atan2(right, G)


def _sqrt_controller(ex: float, ey: float, gain: float, limit: float, dt: float) -> tuple[float, float]:
    """ArduPilot's sqrt_controller (AP_Math/control.cpp) on a 2-D error: P near it, sqrt(2·limit·d)
    beyond limit/gain², never more than closes it in ``dt`` (dt > 0); gain 0: no correction."""
    d = math.hypot(ex, ey)
    if d < 1e-9 or gain <= 0.0:
        return 0.0, 0.0
    linear = limit / (gain * gain)
    rate = gain * d if d <= linear else math.sqrt(2.0 * limit * (d - 0.5 * linear))
    if dt > 0.0:
        rate = min(rate, d / dt)
    return ex / d * rate, ey / d * rate


def _inv_sqrt_controller(output: float, gain: float, limit: float) -> float:
    """The error for which :func:`_sqrt_controller` gives ``output`` (inv_sqrt_controller)."""
    if output > limit / gain:
        return output * output / (2.0 * limit) + limit / (2.0 * gain * gain)
    return output / gain


def _clip(v, length: float) -> tuple[float, float]:
    h = math.hypot(v[0], v[1])
    return (v[0] * length / h, v[1] * length / h) if h > length else (v[0], v[1])


def _jerk_limited(want, acc, jerk: float, dt: float) -> list[float]:
    """shape_accel_xy: the acceleration moved towards ``want`` by at most jerk·dt."""
    d = _clip((want[0] - acc[0], want[1] - acc[1]), jerk * dt)
    return [acc[0] + d[0], acc[1] + d[1]]


def _shape_vel_accel(vel_in, acc_in, vel, acc, accel_max: float, jerk: float, dt: float) -> list[float]:
    """shape_vel_accel_xy: the desired acceleration that takes ``vel`` to ``vel_in`` (sqrt controller of
    gain jerk/accel_max), within accel_max, keeping a 1/√2 share across ``vel_in`` when the part along
    it would take more, plus ``acc_in``; reached within the jerk limit."""
    a = _sqrt_controller(vel_in[0] - vel[0], vel_in[1] - vel[1], jerk / accel_max, jerk, dt)
    h = math.hypot(*vel_in)
    if h == 0.0:
        a = _clip(a, accel_max)
    else:
        u = (vel_in[0] / h, vel_in[1] / h)
        along = a[0] * u[0] + a[1] * u[1]
        cross = (a[0] - along * u[0], a[1] - along * u[1])
        if along * along <= cross[0] ** 2 + cross[1] ** 2:
            a = _clip(a, accel_max)
        else:
            cross = _clip(cross, accel_max / math.sqrt(2.0))
            top = math.sqrt(max(0.0, accel_max * accel_max - cross[0] ** 2 - cross[1] ** 2))
            along = min(max(along, -top), top)
            a = (cross[0] + along * u[0], cross[1] + along * u[1])
    return _jerk_limited((a[0] + acc_in[0], a[1] + acc_in[1]), acc, jerk, dt)


def _advance(pos, vel, acc, dt: float, limit, pos_err, vel_err) -> tuple[list[float], list[float]]:
    """update_pos_vel_accel_xy: the desired path moved on by dt, except a step along ``limit`` (the
    acceleration demand the lean limit cut) that would grow the position / velocity error."""
    step = [vel[0] * dt + 0.5 * acc[0] * dt * dt, vel[1] * dt + 0.5 * acc[1] * dt * dt]
    dv = [acc[0] * dt, acc[1] * dt]
    if limit[0] or limit[1]:
        dot = lambda a, b: a[0] * b[0] + a[1] * b[1]  # noqa: E731
        if dot(step, limit) > 0.0 and dot(pos_err, limit) > 0.0:
            step = [0.0, 0.0]
        if dot(dv, limit) > 0.0 and dot(vel_err, limit) > 0.0 and dot(vel, limit) >= 0.0:
            dv = [0.0, 0.0]
    return [pos[0] + step[0], pos[1] + step[1]], [vel[0] + dv[0], vel[1] + dv[1]]


def _limit_accel(vel, accel, accel_max: float) -> tuple[float, float]:
    """limit_accel_xy: ``accel`` within accel_max, its part across ``vel`` kept first."""
    if accel[0] ** 2 + accel[1] ** 2 <= accel_max * accel_max:
        return accel
    h = math.hypot(*vel)
    if h == 0.0:
        return _clip(accel, accel_max)
    u = (vel[0] / h, vel[1] / h)
    along = accel[0] * u[0] + accel[1] * u[1]
    cross = (accel[0] - along * u[0], accel[1] - along * u[1])
    if math.hypot(*cross) > accel_max:
        return _clip(cross, accel_max)
    top = math.sqrt(max(0.0, accel_max * accel_max - cross[0] ** 2 - cross[1] ** 2))
    along = min(max(along, -top), top)
    return cross[0] + along * u[0], cross[1] + along * u[1]
