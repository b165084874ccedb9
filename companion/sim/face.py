"""The simulator's MAVLink face: the commands it obeys and the telemetry it sends (a mixin of
:class:`~companion.sim.simulator.Simulator`).

Streams (``SimConfig.streams``)
-------------------------------
* ``requested`` (default), as ArduPilot on a secondary port: HEARTBEAT at 1 Hz,
  one GPS_GLOBAL_ORIGIN and one HOME_POSITION at boot, and GLOBAL_POSITION_INT /
  ATTITUDE only after MAV_CMD_SET_MESSAGE_INTERVAL (acked; -1 stops, 0 restores
  the default) or REQUEST_DATA_STREAM (POSITION, EXTRA1, ALL; not acked).
  MAV_CMD_REQUEST_MESSAGE sends one message once. ``message_interval=False``
  refuses SET_MESSAGE_INTERVAL (UNSUPPORTED), as firmware before it did.
* WIND, once asked for, as ArduPilot's EKF3 estimates it: a copter's EKF learns the wind only with
  drag fusion (EK3_DRAG_BCOEF_X > 0 among ``SimConfig.params``) and otherwise reports exactly 0 m/s
  (its wind states are inhibited); a plane's always. The estimate is the steady wind at the
  vehicle's height (the gusts are beyond an EKF's bandwidth).
* ``always``, as PX4's onboard link: everything streams unasked.
* PARAM_REQUEST_READ by name is answered from ``SimConfig.params``.
"""

from __future__ import annotations

import math

from companion import ap_location as AL
from companion import messages as M
from companion.link.codec import message_id
from companion.link.commands import custom_mode_for, mode_name
from companion.sim.vehicles import _Target

# messages the simulator can stream or send on request, by MAVLink id
_STREAMABLE = {message_id(n): n for n in ("HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "GPS_GLOBAL_ORIGIN",
                                            "HOME_POSITION", "WIND")}
_SEND_ORDER = ["HEARTBEAT", "GPS_GLOBAL_ORIGIN", "HOME_POSITION", "GLOBAL_POSITION_INT", "ATTITUDE", "WIND"]
# REQUEST_DATA_STREAM groups (ArduPilot's GCS_MAVLINK stream tables, the messages we model)
_DATA_STREAM_GROUPS = {M.MAV_DATA_STREAM_ALL: ("GLOBAL_POSITION_INT", "ATTITUDE"),
                       M.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT",),
                       M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",)}
_GUIDED_FLAG_MODES = frozenset({"GUIDED", "AUTO", "RTL", "LOITER", "CIRCLE", "LAND", "SMART_RTL", "TAKEOFF"})


class MavlinkFace:
    """Inbound commands and outbound telemetry of :class:`~companion.sim.simulator.Simulator` (a mixin)."""

    # ---------------------------------------------------------------- inbound

    def _handle_inbound(self) -> None:
        for env in self.link.drain():
            handler = _HANDLERS.get(type(env.msg))
            if handler is not None:
                handler(self, env)
            elif type(env.msg) in _MISSION_MESSAGES:
                for m in self.missions.on_message(env, self.t_s):
                    self._send(m)
        for m in self.missions.tick(self.t_s):
            self._send(m)

    def _for_me(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.cfg.system_id):
            return False
        return target_component is None or target_component in (0, self.cfg.component_id)

    def _ack(self, env: M.Envelope, command: int, result: int) -> None:
        ack = M.CommandAck(command, result, target_system=env.src_system, target_component=env.src_component)
        self.acks.append(ack)
        self._send(ack)

    def _on_set_mode(self, env: M.Envelope) -> None:
        m: M.SetMode = env.msg
        if not self._for_me(m.target_system):
            return
        self._ack(env, M.MAVLINK_MSG_ID_SET_MODE, self._mode_from_numbers(m.base_mode, m.custom_mode))

    def _on_command_long(self, env: M.Envelope) -> None:
        c: M.CommandLong = env.msg
        if not self._for_me(c.target_system, c.target_component):
            return
        self._ack(env, c.command, self._command(c.command, c.param1, c.param2, c.param7, c.param3))

    def _on_command_int(self, env: M.Envelope) -> None:
        c: M.CommandInt = env.msg
        if not self._for_me(c.target_system, c.target_component):
            return
        if c.command == M.MAV_CMD_DO_REPOSITION:
            result = self._reposition(c)
        elif c.command == M.MAV_CMD_DO_SET_MODE:
            result = self._mode_from_numbers(int(c.param1), int(c.param2))
        else:
            result = M.MAV_RESULT_UNSUPPORTED
        self._ack(env, c.command, result)

    def _command(self, cmd: int, p1: float, p2: float, p7: float, p3: float) -> int:
        if cmd == M.MAV_CMD_DO_SET_MODE:
            return self._mode_from_numbers(int(p1), int(p2))
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm(p1 > 0.5, int(p2) == M.ARM_FORCE_MAGIC)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p7)
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._message_interval(int(p1), p2)
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            name = _STREAMABLE.get(int(p1))
            if name is None:
                return M.MAV_RESULT_UNSUPPORTED
            self._once.append(name)
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

    def _mode_from_numbers(self, base_mode: int, custom_mode: int) -> int:
        if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_UNSUPPORTED
        name = mode_name(M.Heartbeat(self._ap.mav_type, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                       M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode))
        if name.startswith("Mode("):
            return M.MAV_RESULT_FAILED
        self._set_mode_name(name)
        return M.MAV_RESULT_ACCEPTED

    def _set_mode_name(self, name: str) -> None:
        _, number = custom_mode_for(self._ap, name)
        name = name.upper()
        entering = name != self.mode
        self.mode, self._mode_number = name, number
        if entering and hasattr(self, "pos"):
            self.target = self._hold_here()
            self._shaped = (list(self.pos[:2]), list(self.vel[:2]), [0.0, 0.0])
            self.centre, self.centre_alt = (self.pos[0], self.pos[1]), self.pos[2]
            self._glide = None
            self.radius = self.cfg.plane.loiter_radius_m
            if name == "RTL":
                self.centre = self.home[:2]

    def _arm(self, arm: bool, force: bool) -> int:
        if arm:
            self.armed = True
            return M.MAV_RESULT_ACCEPTED
        if self.pos[2] <= 0.0 or force:
            self.armed = False
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_FAILED  # ArduPilot refuses to disarm in flight without force

    def _takeoff(self, alt_above_home_m: float) -> int:
        if self.cfg.vehicle != "copter":
            return M.MAV_RESULT_UNSUPPORTED
        if self.mode != "GUIDED" or not self.armed or self.pos[2] > 0.0 or alt_above_home_m <= 0:
            return M.MAV_RESULT_FAILED
        self.target = _Target("pos", [self.pos[0], self.pos[1], float(alt_above_home_m)], t_us=self._t_us)
        return M.MAV_RESULT_ACCEPTED

    def _message_interval(self, msg_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: µs > 0 sets the period, -1 stops, 0 restores the default."""
        name = _STREAMABLE.get(msg_id)
        if not self.cfg.message_interval or name is None:
            return M.MAV_RESULT_UNSUPPORTED
        if interval_us > 0:
            self._set_period(name, int(interval_us))
        elif interval_us == 0 and name in self._default_period:
            self._set_period(name, self._default_period[name])
        else:
            self._set_period(name, None)
        return M.MAV_RESULT_ACCEPTED

    def _set_period(self, name: str, period_us: int | None) -> None:
        if period_us is None:
            self._period.pop(name, None)
            self._next.pop(name, None)
        else:
            self._period[name] = max(1, period_us)
            self._next[name] = self._t_us

    def _on_request_data_stream(self, env: M.Envelope) -> None:
        """REQUEST_DATA_STREAM (no ack, as ArduPilot): a stream group at a rate in Hz, or stop it."""
        r: M.RequestDataStream = env.msg
        if not self._for_me(r.target_system, r.target_component):
            return
        for name in _DATA_STREAM_GROUPS.get(r.req_stream_id, ()):
            on = r.start_stop and r.req_message_rate > 0
            self._set_period(name, int(1e6 / r.req_message_rate) if on else None)

    def _on_param_request_read(self, env: M.Envelope) -> None:
        """PARAM_REQUEST_READ by name: a PARAM_VALUE if the parameter is known, else nothing."""
        r: M.ParamRequestRead = env.msg
        if not self._for_me(r.target_system, r.target_component) or r.param_id not in self.params:
            return
        names = sorted(self.params)
        self._send(M.ParamValue(r.param_id, float(self.params[r.param_id]), M.MAV_PARAM_TYPE_REAL32, len(names),
                                names.index(r.param_id)))

    def _reposition(self, c: M.CommandInt) -> int:
        if self.mode != "GUIDED":
            if not int(c.param2) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return M.MAV_RESULT_FAILED
            self._set_mode_name("GUIDED")
        point = self._global_to_enu(c.x, c.y, c.z, c.frame)
        if point is None:
            return M.MAV_RESULT_UNSUPPORTED
        if self.cfg.vehicle == "plane":
            # below the plane: a glide slope from here (ArduPlane GUIDED); above: climb at once
            self._glide = tuple(self.pos[:3]) if point[2] < self.pos[2] else None
            self.centre, self.centre_alt = (point[0], point[1]), point[2]
            if c.param3 > 0:
                self.radius = float(c.param3)
        else:
            self.target = _Target("pos", list(point), t_us=self._t_us)
        return M.MAV_RESULT_ACCEPTED

    def _global_to_enu(self, lat_e7: int, lon_e7: int, alt_m: float, frame: int):
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            alt_msl = alt_m
        elif frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt_msl = alt_m + self.cfg.origin.alt_m
        else:
            return None  # terrain frames: no terrain model
        e, n, u = self.cfg.origin.to_enu(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_msl)
        return float(e), float(n), float(u)

    def _on_local_ned(self, env: M.Envelope) -> None:
        m: M.SetPositionTargetLocalNed = env.msg
        if not self._for_me(m.target_system, m.target_component):
            return
        if self.cfg.vehicle != "copter" or self.mode != "GUIDED":
            return
        if m.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            self.target = self._hold_here()
            return
        # ArduCopter: x, y are metres north and east of the EKF origin in its Location arithmetic
        lat_e7, lon_e7 = AL.offset(self._ekf_origin_e7, float(m.x), float(m.y))
        e, n, u = self.cfg.origin.to_enu(lat_e7 * 1e-7, lon_e7 * 1e-7, self.ekf_origin.alt_m - float(m.z))
        self._set_guided(m.type_mask, (float(e), float(n), float(u)), (m.vx, m.vy, m.vz), (m.afx, m.afy, m.afz),
                         m.yaw, m.yaw_rate, keep_acc_with_pos=True)

    def _on_global_int(self, env: M.Envelope) -> None:
        m: M.SetPositionTargetGlobalInt = env.msg
        if not self._for_me(m.target_system, m.target_component) or self.mode != "GUIDED":
            return
        pos = None
        if not m.type_mask & M.TYPEMASK_POS_IGNORE:
            pos = self._global_to_enu(m.lat_int, m.lon_int, m.alt, m.coordinate_frame)
            if pos is None:
                self.target = self._hold_here()
                return
        if self.cfg.vehicle == "plane":  # ArduPlane GUIDED: only the altitude of a position target is used
            if pos is not None:
                self.centre_alt = pos[2]
            return
        self._set_guided(m.type_mask, pos, (m.vx, m.vy, m.vz), (m.afx, m.afy, m.afz), m.yaw, m.yaw_rate,
                         keep_acc_with_pos=False)

    def _set_guided(self, mask: int, pos, vel_ned, acc_ned, yaw: float, yaw_rate: float, *,
                    keep_acc_with_pos: bool) -> None:
        pos_ok = not mask & M.TYPEMASK_POS_IGNORE
        vel_ok = not mask & M.TYPEMASK_VEL_IGNORE
        acc_ok = not mask & M.TYPEMASK_ACC_IGNORE
        if mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET and acc_ok:
            self.target = self._hold_here()  # ArduCopter: force inputs not supported → stop
            return
        # NED components → the sim's ENU axes (the < 1 mrad turn between tangent planes within 10 km is ignored)
        vel = [float(vel_ned[1]), float(vel_ned[0]), -float(vel_ned[2])] if vel_ok else [0.0] * 3
        acc = [float(acc_ned[1]), float(acc_ned[0]), -float(acc_ned[2])] if acc_ok else [0.0] * 3
        if pos_ok and vel_ok:
            kind = "posvel"
            if not keep_acc_with_pos:
                acc = [0.0] * 3
        elif vel_ok:
            kind = "vel"
        elif acc_ok and not pos_ok:
            kind = "accel"
        elif pos_ok:
            kind = "pos"
        else:
            self.target = self._hold_here()
            return
        t = _Target(kind, list(pos) if pos_ok else list(self.pos), vel, acc, t_us=self._t_us)
        if not mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE:
            t.yaw = _wrap_pi(math.pi / 2.0 - float(yaw))  # MAVLink yaw: from north, clockwise
        if not mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE:
            t.yaw_rate = -float(yaw_rate)  # MAVLink yaw rate is clockwise-positive
        self.target = t

    # ---------------------------------------------------------------- outbound

    def _send(self, msg) -> None:
        if self.link.send(msg):
            self.sent += 1

    def _paused(self, heartbeat: bool = False) -> bool:
        for s, e, hb_goes_on in self._pauses:
            if s <= self._t_us < e and not (heartbeat and hb_goes_on):
                return True
        return False

    def _next_due_us(self) -> int:
        return min(self._next.values()) if self._next else self._t_us + 1_000_000

    def _send_due(self) -> None:
        t = self._t_us
        for name in sorted(self._next, key=_SEND_ORDER.index):
            if name != "HEARTBEAT":
                self._send_once()  # one-off messages go out after the heartbeat, before the streams
            if self._next[name] > t:
                continue
            self._next[name] = t + self._period[name]
            if self._paused(heartbeat=name == "HEARTBEAT"):
                continue
            self._send(self._message(name))
        self._send_once()

    def _send_once(self) -> None:
        while self._once and not self._paused():
            self._send(self._message(self._once.pop(0)))

    def _message(self, name: str):
        return getattr(self, "_msg_" + name.lower())()

    def _geodetic(self) -> tuple[float, float, float]:
        lat, lon, alt = self.cfg.origin.to_geodetic(*self.pos)
        return float(lat), float(lon), float(alt)

    def _msg_heartbeat(self):
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode in _GUIDED_FLAG_MODES:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        return M.Heartbeat(self._ap.mav_type, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self._mode_number, status)

    def _msg_gps_global_origin(self):
        o = self.ekf_origin
        return M.GpsGlobalOrigin(round(o.lat_deg * 1e7), round(o.lon_deg * 1e7), round(o.alt_m * 1000), self._t_us)

    def _msg_home_position(self):
        home_lat, home_lon, home_alt = self._home_geo
        north, east = AL.distance_ne(self._ekf_origin_e7, _e7(home_lat, home_lon))
        return M.HomePosition(round(home_lat * 1e7), round(home_lon * 1e7), round(home_alt * 1000),
                              float(north), float(east), float(self.ekf_origin.alt_m - home_alt))

    def _msg_global_position_int(self):
        lat, lon, alt = self._geodetic()
        ve, vn, vu = self.v_ground  # ENU axes at the sim origin; NED at the vehicle differs by < 1 mrad within 10 km
        return M.GlobalPositionInt(self.time_boot_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                                   round((alt - self._home_geo[2]) * 1000), _cms(vn), _cms(ve), _cms(-vu),
                                   _hdg_cdeg(self.psi))

    def _msg_attitude(self):
        pitch = 0.0 if self.cfg.vehicle == "plane" else self._copter_pitch()
        roll = self.bank if self.cfg.vehicle == "plane" else self._copter_roll()
        # MAVLink yaw: rad from north, clockwise; yawspeed clockwise-positive
        return M.Attitude(self.time_boot_ms, roll, pitch, _wrap_pi(math.pi / 2.0 - self.psi), 0.0, 0.0, -self.yaw_rate)

    def _msg_wind(self):
        if self.cfg.vehicle == "copter" and not self.params.get("EK3_DRAG_BCOEF_X", 0.0) > 0.0:
            east, north = 0.0, 0.0  # no drag fusion: EKF3's wind states stay inhibited at zero
        else:
            east, north = self.cfg.wind.constant_at(self.pos[2])
        # ArduPilot's GCS send_wind: direction = degrees(atan2(-y, -x)) of the NED wind, where it comes from
        return M.Wind(math.degrees(math.atan2(-east, -north)), math.hypot(east, north), 0.0)


def _e7(lat_deg: float, lon_deg: float) -> tuple[int, int]:
    return round(lat_deg * 1e7), round(lon_deg * 1e7)


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _hdg_cdeg(psi: float) -> int:
    """GLOBAL_POSITION_INT.hdg: yaw in centidegrees from north, clockwise, 0..35999."""
    return int(round(math.degrees(math.pi / 2.0 - psi) * 100.0)) % 36000


def _cms(v_mps) -> int:
    return max(-32768, min(32767, int(round(float(v_mps) * 100.0))))


_MISSION_MESSAGES = (M.MissionRequestList, M.MissionRequestInt, M.MissionCount, M.MissionItemInt)
_HANDLERS = {
    M.SetMode: MavlinkFace._on_set_mode,
    M.CommandLong: MavlinkFace._on_command_long,
    M.CommandInt: MavlinkFace._on_command_int,
    M.SetPositionTargetLocalNed: MavlinkFace._on_local_ned,
    M.SetPositionTargetGlobalInt: MavlinkFace._on_global_int,
    M.RequestDataStream: MavlinkFace._on_request_data_stream,
    M.ParamRequestRead: MavlinkFace._on_param_request_read,
}
