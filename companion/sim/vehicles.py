"""The vehicle models: a kinematic copter and plane, mixed into :class:`~companion.sim.simulator.Simulator`.

They read and write the simulator's truth state (``pos``, ``vel``, ``psi``, ``bank``, ...) and its
guided target; :mod:`companion.sim.face` sets the targets from MAVLink.

Vehicle models
--------------
* copter: velocity command = feed-forward + ``pos_gain`` · position error (on
  the true position), limited to ``max_speed_mps`` horizontally and the climb /
  descent rates; the controlled velocity follows it with time constant
  ``vel_time_const_s`` and acceleration limit ``max_accel_mps2``. Targets are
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
  (WPNAV_ACCEL_Z 100 cm/s²); velocity command = z feed-forward + ``pos_gain`` · z error.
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
    max_speed_mps: float = 10.0
    max_climb_mps: float = 2.5  # WPNAV_SPEED_UP
    max_descent_mps: float = 1.5  # WPNAV_SPEED_DN
    max_accel_z_mps2: float = 1.0  # WPNAV_ACCEL_Z
    # ArduCopter shapes the GUIDED target into a kinematic path with these (AC_PosControl), then
    # tracks that path with its position and velocity loops, which may lean further
    max_accel_mps2: float = 2.5  # WPNAV_ACCEL, the shaped target's acceleration limit
    max_jerk_mps3: float = 5.0  # PSC_JERK_XY, the shaped target's jerk limit
    shape_pos_gain: float = 1.0  # 1/s, PSC_POSXY_P
    shape_vel_gain: float = 2.0  # 1/s, PSC_VELXY_P
    lean_accel_mps2: float = 5.0  # what the vehicle itself can do (ANGLE_MAX ~ 27°)
    pos_gain: float = 1.0  # 1/s, position error → velocity
    # 1/s, the same while the target moves (velocity feed-forward ≠ 0); None = pos_gain.
    # 0 models the paper's tracker, which does not compensate the disturbance along the
    # path (Sec. V.B): the error then grows until the next replan. Holds keep pos_gain.
    moving_pos_gain: float | None = None
    vel_time_const_s: float = 0.4
    yaw_rate_dps: float = 90.0
    wind_comp_time_s: float = 2.0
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

    def _copter_command(self, dt: float) -> tuple[list[float] | None, tuple]:
        """(velocity command m/s ENU or None for acceleration-only, acceleration feed-forward m/s²)."""
        p = self.cfg.copter
        t = self.target
        if self.mode == "GUIDED" and t.kind in ("vel", "accel", "posvel") and \
                self._t_us - t.t_us > p.guided_timeout_s * 1e6:
            # ArduCopter zeroes velocity and acceleration: posvel holds its position target,
            # vel/accel decelerate to a stop where they are (no return to an old point)
            t.vel, t.acc = [0.0] * 3, [0.0] * 3
            if t.kind == "accel":
                t.kind = "vel"
        if self.mode == "LAND":
            return [p.pos_gain * (t.pos[0] - self.pos[0]), p.pos_gain * (t.pos[1] - self.pos[1]),
                    -p.land_speed_mps], (0.0, 0.0, 0.0)
        if self.mode == "RTL":
            t = _Target("pos", [self.home[0], self.home[1], t.pos[2]])
        if t.kind in ("posvel", "vel", "accel"):  # propagate the target like AC_PosControl
            for i in range(3):
                t.pos[i] += t.vel[i] * dt + 0.5 * t.acc[i] * dt * dt
                t.vel[i] += t.acc[i] * dt
        if t.kind == "accel":
            return None, tuple(t.acc)
        if t.kind == "hold" and math.hypot(*self._shaped[1]) > 0.05:
            # ArduCopter's hold modes and a new GUIDED hold: brake, then hold where it stopped
            sp, sv, sa = self._shape(dt, None, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            t.pos[0], t.pos[1] = sp
            ce, cn = _sqrt_controller(sp[0] - self.pos[0], sp[1] - self.pos[1], p.pos_gain, p.lean_accel_mps2)
            return [sv[0] + ce, sv[1] + cn, p.pos_gain * (t.pos[2] - self.pos[2])], (sa[0], sa[1], 0.0)
        if t.kind == "vel":
            _, sv, sa = self._shape(dt, None, t.vel, t.acc)
            return [sv[0], sv[1], t.vel[2]], (sa[0], sa[1], t.acc[2])
        ff = t.vel if t.kind == "posvel" else (0.0, 0.0, 0.0)
        acc = tuple(t.acc) if t.kind == "posvel" else (0.0, 0.0, 0.0)
        moving = t.kind == "posvel" and math.hypot(t.vel[0], t.vel[1]) > 0.05
        gain = p.moving_pos_gain if moving and p.moving_pos_gain is not None else p.pos_gain
        # the paper's tracker (moving_pos_gain = 0) follows the velocity alone while moving
        sp, sv, sa = self._shape(dt, None if gain == 0.0 else t.pos, ff, acc)
        if gain == 0.0:  # no position memory: the shaped target moves with the vehicle (a later hold
            self._shaped = (list(self.pos[:2]), sv, sa)  # brakes from here, not from a point left behind)
        ce, cn = _sqrt_controller(sp[0] - self.pos[0], sp[1] - self.pos[1], gain, p.lean_accel_mps2)
        return [sv[0] + ce, sv[1] + cn, ff[2] + p.pos_gain * (t.pos[2] - self.pos[2])], (sa[0], sa[1], acc[2])

    def _shape(self, dt: float, pos, vel, acc):
        """Move the shaped target towards the commanded one (position ``pos`` or None, velocity,
        acceleration; E, N used) within WPNAV_ACCEL and PSC_JERK_XY, as AC_PosControl shapes a
        GUIDED target: a sqrt controller on position, P on velocity, the acceleration fed forward."""
        p = self.cfg.copter
        sp, sv, sa = self._shaped
        corr = (0.0, 0.0) if pos is None else _sqrt_controller(pos[0] - sp[0], pos[1] - sp[1], p.shape_pos_gain,
                                                              p.max_accel_mps2)
        want = [acc[i] + p.shape_vel_gain * (vel[i] + corr[i] - sv[i]) for i in range(2)]
        h = math.hypot(*want)
        if h > p.max_accel_mps2:
            want = [w * p.max_accel_mps2 / h for w in want]
        da = (want[0] - sa[0], want[1] - sa[1])
        dh = math.hypot(*da)
        if dh > p.max_jerk_mps3 * dt:
            k = p.max_jerk_mps3 * dt / dh
            want = [sa[0] + da[0] * k, sa[1] + da[1] * k]
        sv = [sv[i] + want[i] * dt for i in range(2)]
        vh = math.hypot(*sv)
        if vh > p.max_speed_mps:
            sv = [v * p.max_speed_mps / vh for v in sv]
        sp = [sp[i] + sv[i] * dt for i in range(2)]
        self._shaped = (sp, sv, want)
        return self._shaped

    def _copter(self, dt: float, wind: tuple[float, float, float]) -> list[float]:
        p = self.cfg.copter
        cmd, ff_acc = self._copter_command(dt)
        if cmd is None:
            a = list(ff_acc)
        else:
            h = math.hypot(cmd[0], cmd[1])
            if h > p.max_speed_mps:
                cmd[0], cmd[1] = cmd[0] * p.max_speed_mps / h, cmd[1] * p.max_speed_mps / h
            cmd[2] = min(max(cmd[2], -p.max_descent_mps), p.max_climb_mps)
            a = [(cmd[i] - self.vel[i]) / p.vel_time_const_s + ff_acc[i] for i in range(3)]
        ah = math.hypot(a[0], a[1])
        if ah > p.lean_accel_mps2:
            a[0], a[1] = a[0] * p.lean_accel_mps2 / ah, a[1] * p.lean_accel_mps2 / ah
        a[2] = min(max(a[2], -p.max_accel_z_mps2), p.max_accel_z_mps2)
        for i in range(3):
            self.vel[i] += a[i] * dt
        vh = math.hypot(self.vel[0], self.vel[1])
        if vh > p.max_speed_mps:
            self.vel[0], self.vel[1] = self.vel[0] * p.max_speed_mps / vh, self.vel[1] * p.max_speed_mps / vh
        self.acc = a
        self._copter_yaw(dt, self.vel if cmd is None else cmd)
        resid = [wind[i] - self._wind_comp[i] for i in range(3)]
        for i in range(3):
            self._wind_comp[i] += resid[i] * dt / p.wind_comp_time_s
        return [self.vel[0] + resid[0], self.vel[1] + resid[1], self.vel[2] + resid[2]]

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


def _sqrt_controller(ex: float, ey: float, gain: float, accel: float) -> tuple[float, float]:
    """ArduPilot's sqrt controller: P near the target, sqrt(2·a·d) far away (no overshoot at a)."""
    d = math.hypot(ex, ey)
    if d < 1e-9 or gain <= 0.0:  # gain 0: no position loop (velocity tracking only)
        return 0.0, 0.0
    linear = accel / (gain * gain)
    speed = gain * d if d <= linear else math.sqrt(2.0 * accel * (d - 0.5 * linear))
    return ex / d * speed, ey / d * speed
