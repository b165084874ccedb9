"""The simulator: truth state, stepping in simulated time, pushes and pauses, the background runner.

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

import collections
import math
import threading
import time
from dataclasses import dataclass, field

from companion import messages as M
from companion.errors import CompanionError, SimError
from companion.link.commands import AutopilotState
from companion.link.connection import MavlinkLink, open_link
from companion.sim.face import MavlinkFace, _e7
from companion.sim.missions import MissionStore
from companion.sim.vehicles import CopterParams, PlaneParams, VehicleModels, _inv_sqrt_controller
from companion.sim.wind import WindConfig, _Gusts
from cpgplan.geodesy import GeoOrigin
from cpgplan.poses import compass_deg_to_psi

STREAM_POLICIES = ("requested", "always")
DEFAULT_ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)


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


def _stream_period_us(rate_hz: float) -> int:
    if rate_hz <= 0:
        raise SimError(f"message rates must be > 0 Hz (got {rate_hz}); to silence telemetry use telemetry_pause")
    return max(1, int(round(1e6 / rate_hz)))


class Simulator(MavlinkFace, VehicleModels):
    """Kinematic copter/plane behind a MAVLink link. Drive it with ``step`` or ``run_realtime``."""

    def __init__(self, link: MavlinkLink, config: SimConfig = SimConfig()) -> None:
        if config.vehicle not in ("copter", "plane"):
            raise SimError(f"unknown vehicle {config.vehicle!r}; use 'copter' or 'plane'")
        self.link = link
        self.cfg = config
        self.ekf_origin = config.ekf_origin or config.origin
        self._ekf_origin_e7 = _e7(self.ekf_origin.lat_deg, self.ekf_origin.lon_deg)
        self._ap = AutopilotState(system_id=config.system_id, component_id=config.component_id,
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
        # the copter's NE position controller (vehicles._copter_horizontal): the acceleration demand the
        # lean limit cut (zero when none), the position and (filtered) velocity errors, the integrator
        self._pc_limit, self._pc_pos_err, self._pc_vel_err = (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)
        self._pc_vel_i = [0.0, 0.0]
        c = config.copter
        self._pc_error_max = _inv_sqrt_controller(c.max_speed_mps, c.pos_gain, c.max_accel_mps2)
        self._gusts = _Gusts(config.wind.gust_sigma_mps, config.wind.gust_seed,
                             sigma_up=config.wind.gust_up_sigma_mps)
        self._pushes: list[tuple[int, float, float, float, bool]] = []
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
        link = open_link(conn, source_system=config.system_id, source_component=config.component_id,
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

    def push(self, east_m: float, north_m: float, at_s: float | None = None, up_m: float = 0.0, *,
             target_follows: bool = False) -> None:
        """Displace the truth position by (east, north, up) m once, at sim time ``at_s`` (None = now).

        A gust: the copter's position controller then pulls it back to its (shaped) target. With
        ``target_follows`` the copter's shaped horizontal target moves by as much, keeping its error, as
        ArduCopter's ``AC_PosControl::handle_ekf_NE_reset`` moves it after an EKF position reset: the
        copter goes on from where it now is, where the setpoints it is sent take it."""
        at_us = self._t_us if at_s is None else int(round(at_s * 1e6))
        self._pushes.append((at_us, float(east_m), float(north_m), float(up_m), bool(target_follows)))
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

    def _wind(self) -> tuple[float, float, float]:
        """Wind (east, north, up) m/s: the constant part and the gusts."""
        ce, cn = self.cfg.wind.constant_at(self.pos[2])
        ge, gn, gu = self._gusts.at(self.t_s)
        return ce + ge, cn + gn, gu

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

    # ---------------------------------------------------------------- pushes

    def _next_push_us(self) -> int:
        return self._pushes[0][0] if self._pushes else 1 << 62

    def _apply_pushes(self) -> None:
        while self._pushes and self._pushes[0][0] <= self._t_us:
            _, de, dn, du, follows = self._pushes.pop(0)
            self.pos[0] += de
            self.pos[1] += dn
            self.pos[2] = max(0.0, self.pos[2] + du)
            if follows:
                sp, sv, sa = self._shaped
                self._shaped = ([sp[0] + de, sp[1] + dn], sv, sa)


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
