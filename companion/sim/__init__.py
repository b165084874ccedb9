"""A kinematic stand-in for SITL that speaks real MAVLink over UDP.

The simulator is the autopilot (system 1, component 1, ArduPilot copter or
plane). It talks through :mod:`companion.link` like any other peer, so the
companion under test cannot tell it from SITL at the message level.

Frames and units
----------------
* Truth state is kept in ENU metres about ``SimConfig.origin`` (the planner's
  graph origin when the two are the same), velocities m/s, ``psi`` rad from
  east CCW. Home is the start point at ground level (``origin.alt_m``).
* The EKF origin (GPS_GLOBAL_ORIGIN, the frame of SET_POSITION_TARGET_LOCAL_NED)
  is ``SimConfig.ekf_origin`` and may differ from ``origin``. LOCAL_NED x, y are
  read as ArduCopter reads them, metres north/east of the EKF origin in
  ArduPilot's ``Location`` arithmetic (:mod:`companion.ap_location`, which the
  companion does not use), not the WGS84 tangent plane.
* Telemetry: GLOBAL_POSITION_INT vx/vy/vz are the ground velocity in NED axes;
  hdg is the yaw (nose), not the course.

Streams (``SimConfig.streams``)
-------------------------------
* ``requested`` (default), as ArduPilot on a secondary port: HEARTBEAT at 1 Hz,
  one GPS_GLOBAL_ORIGIN and one HOME_POSITION at boot, and GLOBAL_POSITION_INT /
  ATTITUDE only after MAV_CMD_SET_MESSAGE_INTERVAL (acked; -1 stops, 0 restores
  the default) or REQUEST_DATA_STREAM (POSITION, EXTRA1, ALL; not acked).
  MAV_CMD_REQUEST_MESSAGE sends one message once. ``message_interval=False``
  refuses SET_MESSAGE_INTERVAL (UNSUPPORTED), as firmware before it did.
* ``always``, as PX4's onboard link: everything streams unasked.
* PARAM_REQUEST_READ by name is answered from ``SimConfig.params``.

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

Wind
----
* ``paper_drift_per_m`` (the paper's disturbance, -0.1): with v_nom the ground
  velocity the vehicle model produces, the truth position additionally moves
  with drift velocity k·|v_nom,horizontal| on *each* of east and north. After
  flying a distance d the vehicle is therefore displaced by (k·d, k·d) from
  where control alone would have put it (k = -0.1: 10 cm south-west per metre).
  The velocity loop does not see this drift; the copter's position loop does.
* ``constant_enu_mps``: a steady wind (east, north) m/s. The plane drifts with
  it fully (ground = air + wind); the copter's velocity loop rejects it with an
  integrator of time constant ``wind_comp_time_s`` (a transient displacement).
* gusts: ``gust_sigma_mps`` per horizontal axis and ``gust_up_sigma_mps`` vertically, a sum
  of 6 sinusoids per axis (0.02-0.5 Hz) with phases from
  ``numpy.random.default_rng(gust_seed)``: a function of the simulated time only, so any step
  sequence yields the same gusts. The plane moves with the vertical gust (its TECS corrects the
  altitude error it makes); the copter's climb-rate loop rejects it as it does the horizontal wind.
* ``push(east_m, north_m, at_s)``: a one-off displacement of the truth position.

Time
----
``step(dt_s)`` processes received commands, integrates in substeps of at most
``max_substep_s`` and sends every message that falls due inside the step at its
exact time. time_boot_ms comes from the simulated clock (integer µs inside).
``run_realtime(time_scale)`` paces ``step`` on the monotonic clock.

Lock-step: on Linux, loopback UDP ``sendto`` puts the datagram into the
receiver's socket buffer before it returns, so in one thread
``sim.step(dt); envelopes = companion_link.drain()`` sees exactly what the step
sent, and commands the companion sent are seen by the next ``step``: the run is
deterministic.
"""

from __future__ import annotations

import argparse
import collections
import math
import sys
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np

from companion import ap_location as AL
from companion import link as L
from companion import messages as M
from companion.errors import CompanionError, SimError
from companion.sim.missions import MissionStore
from cpgplan.geodesy import GeoOrigin
from cpgplan.poses import compass_deg_to_psi, wrap_angle

G = 9.80665
STREAM_POLICIES = ("requested", "always")
# messages the simulator can stream or send on request, by MAVLink id
_STREAMABLE = {L.message_id(n): n for n in ("HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "GPS_GLOBAL_ORIGIN",
                                            "HOME_POSITION")}
_SEND_ORDER = ["HEARTBEAT", "GPS_GLOBAL_ORIGIN", "HOME_POSITION", "GLOBAL_POSITION_INT", "ATTITUDE"]
# REQUEST_DATA_STREAM groups (ArduPilot's GCS_MAVLINK stream tables, the messages we model)
_DATA_STREAM_GROUPS = {M.MAV_DATA_STREAM_ALL: ("GLOBAL_POSITION_INT", "ATTITUDE"),
                       M.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT",),
                       M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",)}
_PLANE_CIRCLE_MODES = frozenset({"LOITER", "CIRCLE", "AUTO", "TAKEOFF", "QLOITER", "QHOVER", "GUIDED"})
_GUIDED_FLAG_MODES = frozenset({"GUIDED", "AUTO", "RTL", "LOITER", "CIRCLE", "LAND", "SMART_RTL", "TAKEOFF"})
DEFAULT_ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)


# ------------------------------------------------------------------ configuration


@dataclass(frozen=True, slots=True)
class WindConfig:
    """Disturbances. ``paper_drift_per_m`` m of error per m flown, on each of E and N."""

    paper_drift_per_m: float = 0.0
    constant_enu_mps: tuple[float, float] = (0.0, 0.0)
    gust_sigma_mps: float = 0.0
    gust_seed: int = 0
    gust_up_sigma_mps: float = 0.0

    @classmethod
    def paper(cls) -> "WindConfig":
        """The paper's disturbance: -0.1 m per metre flown on both east and north."""
        return cls(paper_drift_per_m=-0.1)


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


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Everything the simulator needs; positions ENU m about ``origin``, headings compass deg."""

    vehicle: str = "copter"  # 'copter' | 'plane'
    origin: GeoOrigin = DEFAULT_ORIGIN
    ekf_origin: GeoOrigin | None = None  # None: same as origin
    start_east_m: float = 0.0
    start_north_m: float = 0.0
    start_heading_deg: float = 0.0
    start_alt_m: float = 50.0  # above home; 0 = on the ground
    armed: bool = True
    mode: str = "GUIDED"
    # 'requested': as ArduPilot on a secondary port (SERIALn): HEARTBEAT at 1 Hz and one
    # GPS_GLOBAL_ORIGIN and HOME_POSITION at boot; GLOBAL_POSITION_INT and ATTITUDE only once
    # asked (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM). 'always': as PX4's onboard link, they
    # stream unasked at position_rate_hz, origin and home at origin_rate_hz.
    streams: str = "requested"
    message_interval: bool = True  # False: refuse SET_MESSAGE_INTERVAL (UNSUPPORTED), as old firmware
    position_rate_hz: float = 20.0  # GLOBAL_POSITION_INT and ATTITUDE with streams = 'always'
    heartbeat_rate_hz: float = 1.0
    origin_rate_hz: float = 1.0  # GPS_GLOBAL_ORIGIN and HOME_POSITION with streams = 'always'
    wind: WindConfig = field(default_factory=WindConfig)
    copter: CopterParams = field(default_factory=CopterParams)
    plane: PlaneParams = field(default_factory=PlaneParams)
    params: dict | None = None  # PARAM_VALUE answers by name; None: from copter/plane (see _default_params)
    max_substep_s: float = 0.01
    system_id: int = 1
    component_id: int = 1


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Truth snapshot: ENU m / m/s about the sim origin, psi rad (nose), bank rad."""

    t_s: float
    east_m: float
    north_m: float
    up_m: float
    v_east_mps: float
    v_north_mps: float
    v_up_mps: float
    psi: float
    bank_rad: float
    mode: str
    armed: bool
    flown_m: float  # horizontal distance flown by the model (without the paper drift)


@dataclass(slots=True)
class _Target:
    kind: str  # 'hold' (brake, then hold where stopped) | 'pos' | 'posvel' | 'vel' | 'accel'
    pos: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    acc: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw: float | None = None  # psi rad
    yaw_rate: float | None = None  # rad/s CCW
    t_us: int = 0


def _stream_period_us(rate_hz: float) -> int:
    if rate_hz <= 0:
        raise SimError(f"message rates must be > 0 Hz (got {rate_hz}); to silence telemetry use telemetry_pause")
    return max(1, int(round(1e6 / rate_hz)))


# ------------------------------------------------------------------ gusts


class _Gusts:
    """Deterministic gusts: per axis Σ a·sin(2πft+φ), seeded; a function of t only."""

    def __init__(self, sigma: float, seed: int, n: int = 6, sigma_up: float = 0.0) -> None:
        rng = np.random.default_rng(seed)
        self.f = np.geomspace(0.02, 0.5, n)
        self.phase = np.vstack([rng.uniform(0.0, 2.0 * np.pi, size=(2, n)), rng.uniform(0.0, 2.0 * np.pi, size=(1, n))])
        self.amp = np.array([sigma, sigma, sigma_up])[:, None] * math.sqrt(2.0 / n)
        self.on = sigma > 0.0 or sigma_up > 0.0

    def at(self, t_s: float) -> tuple[float, float, float]:
        """(east, north, up) gust m/s at simulated time ``t_s``."""
        if not self.on:
            return 0.0, 0.0, 0.0
        s = (np.sin(2.0 * np.pi * self.f * t_s + self.phase) * self.amp).sum(axis=1)
        return float(s[0]), float(s[1]), float(s[2])


# ------------------------------------------------------------------ the simulator


class Simulator:
    """Kinematic copter/plane behind a MAVLink link. Drive it with ``step`` or ``run_realtime``."""

    def __init__(self, link: L.MavlinkLink, config: SimConfig = SimConfig()) -> None:
        if config.vehicle not in ("copter", "plane"):
            raise SimError(f"unknown vehicle {config.vehicle!r}; use 'copter' or 'plane'")
        self.link = link
        self.cfg = config
        self.ekf_origin = config.ekf_origin or config.origin
        self._ekf_origin_e7 = _e7(self.ekf_origin.lat_deg, self.ekf_origin.lon_deg)
        self._ap = L.AutopilotState(system_id=config.system_id, component_id=config.component_id,
                                    vehicle=config.vehicle,
                                    mav_type=M.MAV_TYPE_QUADROTOR if config.vehicle == "copter" else M.MAV_TYPE_FIXED_WING)
        self.mode = ""
        self._mode_number = 0
        try:
            self._set_mode_name(config.mode)
        except CompanionError as e:
            raise SimError(f"SimConfig.mode: {e}") from e
        self.armed = config.armed
        self._t_us = 0
        e, n = config.start_east_m, config.start_north_m
        self.home = (e, n, 0.0)
        self._home_geo = tuple(float(c) for c in config.origin.to_geodetic(e, n, 0.0))
        self.pos = [e, n, max(0.0, config.start_alt_m)]
        self.psi = compass_deg_to_psi(config.start_heading_deg)
        speed = config.plane.airspeed_mps if config.vehicle == "plane" and self.pos[2] > 0 else 0.0
        self.vel = [speed * math.cos(self.psi), speed * math.sin(self.psi), 0.0]  # controlled / air velocity
        self.v_ground = list(self.vel)
        self.acc = [0.0, 0.0, 0.0]
        self.bank = 0.0
        self.yaw_rate = 0.0
        self.flown_m = 0.0
        self._wind_comp = [0.0, 0.0, 0.0]
        self._shaped = ([e, n], list(self.vel[:2]), [0.0, 0.0])  # the shaped target: pos, vel, acc (E, N)
        self._gusts = _Gusts(config.wind.gust_sigma_mps, config.wind.gust_seed,
                             sigma_up=config.wind.gust_up_sigma_mps)
        self._pushes: list[tuple[int, float, float, float]] = []
        self._pauses: list[tuple[int, int, bool]] = []
        self.target = self._hold_here()
        self.centre = (self.pos[0], self.pos[1])  # plane loiter centre / carrot
        self.centre_alt = self.pos[2]
        self._glide: tuple | None = None  # (east, north, up) where a lower GUIDED point was given
        self.radius = config.plane.loiter_radius_m
        if config.streams not in STREAM_POLICIES:
            raise SimError(f"unknown streams {config.streams!r}; use one of {', '.join(STREAM_POLICIES)}")
        self._default_period = {"HEARTBEAT": _stream_period_us(config.heartbeat_rate_hz)}
        pos_us, origin_us = _stream_period_us(config.position_rate_hz), _stream_period_us(config.origin_rate_hz)
        if config.streams == "always":
            self._default_period.update({"GLOBAL_POSITION_INT": pos_us, "ATTITUDE": pos_us,
                                         "GPS_GLOBAL_ORIGIN": origin_us, "HOME_POSITION": origin_us})
        self._period: dict[str, int] = dict(self._default_period)  # message name → period µs (absent: off)
        self._next = dict.fromkeys(self._period, 0)
        # sent once, at the next send: the boot announcements (ArduPilot sends them when its EKF
        # origin is set) and what MAV_CMD_REQUEST_MESSAGE asks for
        self._once: list[str] = [] if config.streams == "always" else ["GPS_GLOBAL_ORIGIN", "HOME_POSITION"]
        self.params = dict(config.params or _default_params(config))
        self.acks: collections.deque = collections.deque(maxlen=100)  # last acks sent, for tests
        lat_e7, lon_e7 = _e7(*self._home_geo[:2])
        self.missions = MissionStore(config.system_id, config.component_id, (lat_e7, lon_e7, self._home_geo[2]))
        self.sent = 0
        self._snap()

    # ---------------------------------------------------------------- construction

    @classmethod
    def open(cls, conn: str, config: SimConfig = SimConfig(), *, companion_system: int = 1,
             companion_component: int = M.MAV_COMP_ID_ONBOARD_COMPUTER, signing_key: bytes | None = None,
             signing_link_id: int = 0) -> "Simulator":
        """Open the sim's own link (e.g. ``udpout:127.0.0.1:14550``) and build the simulator.

        ``signing_key`` (32 bytes, :func:`companion.link.read_signing_key`): sign
        what the sim sends with link id ``signing_link_id`` and refuse unsigned or
        wrongly signed frames, as an autopilot with signing on does.
        """
        link = L.open_link(conn, source_system=config.system_id, source_component=config.component_id,
                           target_system=companion_system, target_component=companion_component,
                           signing_key=signing_key, signing_link_id=signing_link_id)
        try:
            return cls(link, config)
        except BaseException:
            link.close()
            raise

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> "Simulator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- public controls

    @property
    def t_s(self) -> float:
        return self._t_us / 1e6

    @property
    def time_boot_ms(self) -> int:
        return self._t_us // 1000

    @property
    def state(self) -> VehicleState:
        """Truth at the end of the last step (safe to read from another thread)."""
        return self._snapshot

    def _snap(self) -> None:
        p, v = self.pos, self.v_ground
        self._snapshot = VehicleState(self.t_s, p[0], p[1], p[2], v[0], v[1], v[2], self.psi, self.bank,
                                      self.mode, self.armed, self.flown_m)

    def push(self, east_m: float, north_m: float, at_s: float | None = None, up_m: float = 0.0) -> None:
        """Displace the truth position by (east, north, up) m once, at sim time ``at_s`` (None = now)."""
        at_us = self._t_us if at_s is None else int(round(at_s * 1e6))
        self._pushes.append((at_us, float(east_m), float(north_m), float(up_m)))
        self._pushes.sort()

    def telemetry_pause(self, start_s: float, duration_s: float, *, heartbeat: bool = True) -> None:
        """Send no position/attitude/origin messages in [start, start+duration) s (heartbeats go on)."""
        s = int(round(start_s * 1e6))
        self._pauses.append((s, s + int(round(duration_s * 1e6)), heartbeat))

    def set_mode(self, name: str) -> bool:
        """Change mode as a pilot would; False if the name is unknown for this vehicle."""
        try:
            self._set_mode_name(name)
        except CompanionError:
            return False
        return True

    # ---------------------------------------------------------------- stepping

    def step(self, dt_s: float) -> None:
        """Process received commands, advance ``dt_s`` simulated seconds, send what fell due."""
        if dt_s < 0:
            raise SimError(f"step(dt_s={dt_s}): time only goes forward; pass dt_s >= 0")
        self._handle_inbound()
        end_us = self._t_us + int(round(dt_s * 1e6))
        max_us = max(1, int(round(self.cfg.max_substep_s * 1e6)))
        self._send_due()
        while self._t_us < end_us:
            nxt = min(end_us, self._t_us + max_us, self._next_due_us(), self._next_push_us())
            nxt = max(nxt, self._t_us + 1)
            self._integrate((nxt - self._t_us) / 1e6)
            self._t_us = nxt
            self._apply_pushes()
            self._send_due()
        self._snap()

    def run_realtime(self, time_scale: float = 1.0, duration_s: float | None = None,
                     stop: threading.Event | None = None) -> None:
        """Pace ``step`` on the monotonic clock: ``time_scale`` simulated seconds per real second.

        Runs until ``duration_s`` simulated seconds have passed or ``stop`` is set.
        If the CPU cannot keep up, it runs as fast as it can (steps of at most 0.25 s).
        """
        if time_scale <= 0:
            raise SimError(f"time_scale must be > 0 (got {time_scale})")
        t0, sim0 = time.monotonic(), self.t_s
        end = None if duration_s is None else sim0 + duration_s
        while not (stop is not None and stop.is_set()):
            target = sim0 + (time.monotonic() - t0) * time_scale
            if end is not None:
                target = min(target, end)
            if target > self.t_s:
                self.step(min(target - self.t_s, 0.25))
            if end is not None and self.t_s >= end:
                return
            wait = (self._next_due_us() / 1e6 - self.t_s) / time_scale
            self.link.wait_readable(min(max(wait, 0.0), 0.05))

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
        name = L.mode_name(M.Heartbeat(self._ap.mav_type, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                       M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode))
        if name.startswith("Mode("):
            return M.MAV_RESULT_FAILED
        self._set_mode_name(name)
        return M.MAV_RESULT_ACCEPTED

    def _set_mode_name(self, name: str) -> None:
        _, number = L.custom_mode_for(self._ap, name)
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

    # ---------------------------------------------------------------- dynamics

    def _hold_here(self) -> _Target:
        return _Target("hold", list(self.pos), t_us=self._t_us)

    def _wind(self) -> tuple[float, float, float]:
        """Wind (east, north, up) m/s: the constant part and the gusts."""
        w = self.cfg.wind
        ge, gn, gu = self._gusts.at(self.t_s)
        return w.constant_enu_mps[0] + ge, w.constant_enu_mps[1] + gn, gu

    def _integrate(self, dt: float) -> None:
        on_ground = self.pos[2] <= 0.0 and not self.armed
        if on_ground:
            self.vel, self.v_ground, self.acc = [0.0] * 3, [0.0] * 3, [0.0] * 3
            return
        wind = self._wind()
        if self.cfg.vehicle == "copter":
            v_nom = self._copter(dt, wind)
        else:
            v_nom = self._plane(dt, wind)
        speed = math.hypot(v_nom[0], v_nom[1])
        k = self.cfg.wind.paper_drift_per_m
        v_g = [v_nom[0] + k * speed, v_nom[1] + k * speed, v_nom[2]]
        self.flown_m += speed * dt
        for i in range(3):
            self.pos[i] += v_g[i] * dt
        if self.pos[2] < 0.0:
            self.pos[2], v_g[2] = 0.0, max(0.0, v_g[2])
            if self.mode == "LAND" and self.cfg.vehicle == "copter":
                self.armed = False
        self.v_ground = v_g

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

    # ---------------------------------------------------------------- pushes

    def _next_push_us(self) -> int:
        return self._pushes[0][0] if self._pushes else 1 << 62

    def _apply_pushes(self) -> None:
        while self._pushes and self._pushes[0][0] <= self._t_us:
            _, de, dn, du = self._pushes.pop(0)
            self.pos[0] += de
            self.pos[1] += dn
            self.pos[2] = max(0.0, self.pos[2] + du)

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


def _default_params(cfg: SimConfig) -> dict:
    """The parameters the simulator answers PARAM_REQUEST_READ with (ArduPilot names and units)."""
    if cfg.vehicle == "plane":
        p = cfg.plane
        return {"WP_LOITER_RAD": p.loiter_radius_m, "NAVL1_PERIOD": p.l1_period_s, "NAVL1_DAMPING": p.l1_damping,
                "AIRSPEED_CRUISE": p.airspeed_mps, "ROLL_LIMIT_DEG": p.max_bank_deg}
    c = cfg.copter
    return {"WPNAV_SPEED": c.max_speed_mps * 100.0, "WPNAV_ACCEL": c.max_accel_mps2 * 100.0,
            "WPNAV_SPEED_UP": c.max_climb_mps * 100.0, "WPNAV_SPEED_DN": c.max_descent_mps * 100.0,
            "WPNAV_ACCEL_Z": c.max_accel_z_mps2 * 100.0, "GUID_TIMEOUT": c.guided_timeout_s}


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
    M.SetMode: Simulator._on_set_mode,
    M.CommandLong: Simulator._on_command_long,
    M.CommandInt: Simulator._on_command_int,
    M.SetPositionTargetLocalNed: Simulator._on_local_ned,
    M.SetPositionTargetGlobalInt: Simulator._on_global_int,
    M.RequestDataStream: Simulator._on_request_data_stream,
    M.ParamRequestRead: Simulator._on_param_request_read,
}


# ------------------------------------------------------------------ background runner


class SimThread:
    """``run_realtime`` in a daemon thread; ``stop()`` ends it and joins."""

    def __init__(self, sim: Simulator, time_scale: float = 1.0, duration_s: float | None = None) -> None:
        self.sim = sim
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(time_scale, duration_s), daemon=True,
                                        name="companion-sim")
        self._thread.start()

    def _run(self, time_scale: float, duration_s: float | None) -> None:
        try:
            self.sim.run_realtime(time_scale, duration_s, self._stop)
        except BaseException as e:  # surfaced by stop()
            self._error = e

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)
        if self._error is not None:
            raise self._error

    def __enter__(self) -> "SimThread":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


# ------------------------------------------------------------------ CLI


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != n:
        raise argparse.ArgumentTypeError(f"{what}: expected {n} comma-separated numbers, got {text!r}")
    return vals


def _wind_arg(text: str) -> WindConfig:
    if text == "paper":
        return WindConfig.paper()
    if text == "none":
        return WindConfig()
    e, n = _floats(text, 2, "--wind")
    return WindConfig(constant_enu_mps=(e, n))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion sim", description=(
        "Kinematic ArduPilot copter/plane that speaks MAVLink 2 over UDP (system 1, component 1)."))
    p.add_argument("--connect", default="udpout:127.0.0.1:14550",
                   help="where to send MAVLink (default udpout:127.0.0.1:14550; the companion listens with udpin)")
    p.add_argument("--vehicle", choices=("copter", "plane"), default="copter", help="vehicle model")
    p.add_argument("--origin", default=f"{DEFAULT_ORIGIN.lat_deg},{DEFAULT_ORIGIN.lon_deg},{DEFAULT_ORIGIN.alt_m}",
                   help="local frame origin LAT,LON,ALT (deg, deg, m MSL); home is at its altitude")
    p.add_argument("--ekf-origin", default=None,
                   help="EKF origin LAT,LON,ALT (deg, deg, m MSL) sent as GPS_GLOBAL_ORIGIN (default: --origin)")
    p.add_argument("--start", default="0,0,0",
                   help="start E,N,HDG: metres east and north of the origin, compass heading in degrees")
    p.add_argument("--alt", type=float, default=50.0, help="start altitude above home, m (0 = on the ground)")
    p.add_argument("--mode", default="GUIDED", help="initial flight mode name (ArduCopter/ArduPlane), e.g. GUIDED")
    p.add_argument("--disarmed", action="store_true", help="start disarmed (default: armed)")
    p.add_argument("--wind", default="none",
                   help="paper (-0.1 m per m flown on E and N) | none | E,N constant wind in m/s (ENU)")
    p.add_argument("--gust-seed", type=int, default=None, help="enable seeded gusts with this seed (deterministic)")
    p.add_argument("--gust-sigma", type=float, default=1.0, help="gust RMS per axis in m/s (with --gust-seed)")
    p.add_argument("--gust-up-sigma", type=float, default=0.0,
                   help="vertical gust RMS in m/s (with --gust-seed; default 0: horizontal gusts only)")
    p.add_argument("--rate", type=float, default=20.0, help="GLOBAL_POSITION_INT and ATTITUDE rate, Hz (>= 10)")
    p.add_argument("--time-scale", type=float, default=1.0,
                   help="simulated seconds per real second (> 1 runs faster than real time)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    p.add_argument("--airspeed", type=float, default=PlaneParams().airspeed_mps, help="plane airspeed, m/s")
    p.add_argument("--max-bank", type=float, default=PlaneParams().max_bank_deg, help="plane bank limit, degrees")
    p.add_argument("--streams", choices=STREAM_POLICIES, default="requested",
                   help="requested: GLOBAL_POSITION_INT/ATTITUDE only once asked, as on an ArduPilot secondary "
                        "port (default); always: streamed unasked, as on PX4's onboard link")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: sign what the sim sends and refuse unsigned or wrongly signed frames; "
                        "FILE holds the 32-byte key as 64 hex digits or one passphrase line (hashed with SHA-256, "
                        "as MAVProxy's `signing setup` does)")
    return p


def config_from_args(args: argparse.Namespace) -> SimConfig:
    origin = GeoOrigin(*_floats(args.origin, 3, "--origin"))
    ekf = GeoOrigin(*_floats(args.ekf_origin, 3, "--ekf-origin")) if args.ekf_origin else None
    e, n, hdg = _floats(args.start, 3, "--start")
    wind = _wind_arg(args.wind)
    if args.gust_seed is not None:
        wind = replace(wind, gust_sigma_mps=args.gust_sigma, gust_seed=args.gust_seed, gust_up_sigma_mps=args.gust_up_sigma)
    return SimConfig(vehicle=args.vehicle, origin=origin, ekf_origin=ekf, start_east_m=e, start_north_m=n,
                     start_heading_deg=hdg, start_alt_m=args.alt, armed=not args.disarmed, mode=args.mode.upper(),
                     position_rate_hz=args.rate, wind=wind, streams=args.streams,
                     plane=PlaneParams(airspeed_mps=args.airspeed, max_bank_deg=args.max_bank))


def sim_main(argv: list[str] | None = None) -> int:
    """Entry point for ``companion sim``; returns the process exit code."""
    from cpgplan.cli import _fix_negative_values

    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(_fix_negative_values(argv, ("--start", "--origin", "--ekf-origin", "--wind")))
    if args.rate < 10.0:
        parser.error(f"--rate {args.rate} Hz is too slow: the replanner needs GLOBAL_POSITION_INT at >= 10 Hz")
    try:
        cfg = config_from_args(args)
    except argparse.ArgumentTypeError as e:
        parser.error(str(e))
    try:
        key = L.read_signing_key(args.signing_key) if args.signing_key else None
        with Simulator.open(args.connect, cfg, signing_key=key) as sim:
            print(f"sim: {cfg.vehicle} in {cfg.mode} at E{cfg.start_east_m:.0f} N{cfg.start_north_m:.0f} "
                  f"alt {cfg.start_alt_m:.0f} m, sending to {args.connect} (x{args.time_scale} real time"
                  f"{', signed' if key else ''})", file=sys.stderr)
            sim.run_realtime(args.time_scale, args.duration)
    except KeyboardInterrupt:
        return 0
    except CompanionError as e:
        print(f"companion sim: {e}", file=sys.stderr)
        return 2
    return 0


__all__ = ["Simulator", "SimConfig", "WindConfig", "CopterParams", "PlaneParams", "VehicleState", "SimThread",
           "sim_main", "build_parser", "config_from_args", "DEFAULT_ORIGIN"]
