"""Companion settings: the ``[companion]`` section of a config, with units in every name."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

from cpgplan.errors import ConfigError

PROFILES = ("auto", "copter", "plane")
NED_MODELS = ("auto", "wgs84", "ardupilot", "px4")
CLOCKS = ("wall", "autopilot")
STALE_ACTIONS = ("hold", "stop")
# string settings that take one of a few words; the others (file names) take any string
_CHOICES = {"profile": PROFILES, "clock": CLOCKS, "stale_action": STALE_ACTIONS, "ned_model": NED_MODELS}


@dataclass(frozen=True, slots=True)
class CompanionSettings:
    """How the companion flies a plan. Distances m, speeds m/s, times s, rates Hz."""

    cruise_speed_mps: float = 10.0
    accel_max_mps2: float = 2.0
    lat_accel_max_mps2: float = 3.0
    # 3-D graphs: the speed profile's vertical limits (an ArduCopter's WPNAV_SPEED_UP / _DN / ACCEL_Z
    # lower them further; see companion.core.Companion.speed_limits)
    climb_max_mps: float = 2.0
    descent_max_mps: float = 1.0
    vert_accel_max_mps2: float = 0.8
    # 3-D graphs: a measured altitude this far beyond the graph's altitude limits is taken as tracking
    # error at the limit (a path along the ceiling), not as a vehicle out of Δ (setpoints stay within), m
    altitude_limit_slack_m: float = 2.0
    replan_distance_m: float = 50.0  # the paper's feedback period (Sec. V.B)
    setpoint_rate_hz: float = 10.0
    planning_latency_s: float = 0.05  # the measured pose is predicted forward by this much
    # the planner's worker (companion.core.worker): a replan asked for and not taken after this long is said,
    # and a flying vehicle holds rather than fly on the older trajectory, s
    planner_stall_s: float = 2.0
    planner_max_age_s: float = 1.0  # a replan's result taken later than this after it was asked is dropped, s
    # a result taken late is flown from the vehicle's projection on it (re-anchored) when the vehicle is
    # within this of it, else dropped and asked again, m
    planner_reanchor_m: float = 5.0
    stale_telemetry_s: float = 1.0
    request_telemetry: bool = True  # ask for GLOBAL_POSITION_INT, ATTITUDE, origin, home (companion.telemetry)
    telemetry_rate_hz: float = 20.0  # GLOBAL_POSITION_INT and ATTITUDE rate asked for (>= setpoint_rate_hz)
    telemetry_timeout_s: float = 5.0  # no position telemetry this long: announce what was asked and answered
    stale_action: str = "hold"  # 'hold' | 'stop' (stop streaming)
    target_tolerance_m: float = 5.0
    min_course_speed_mps: float = 2.0
    altitude_m: float | None = None  # flight altitude, m above the graph origin (ENU up); None: as measured
    profile: str = "auto"  # 'auto' (from HEARTBEAT) | 'copter' | 'plane'
    carrot_lookahead_m: float = 150.0  # plane profile: the least distance of the DO_REPOSITION point ahead
    # plane profile: ArduPlane's WP_LOITER_RAD, NAVL1_PERIOD, NAVL1_DAMPING until the autopilot reports them
    plane_loiter_radius_m: float = 80.0
    plane_l1_period_s: float = 17.0
    plane_l1_damping: float = 0.75
    carrot_min_step_m: float = 10.0  # plane profile: resend the carrot when it moved this far
    escape_clearance_m: float = 2.0  # hold point when blown into a margin: this far outside it
    tracking_error_share: float = 0.5  # the predicted tracking error may use this share of the margin (0: off)
    # a route is not started in a wind above this, m/s (the autopilot's estimate or wind_mps, the larger;
    # companion.core.wind); 0: no limit. 4 m/s: measured with 8 m margins on ArduCopter SITL (docs/sitl.md)
    max_wind_mps: float = 4.0
    wind_mps: float | None = None  # the wind the operator measured or forecast, m/s; None: the autopilot's only
    wind_from_deg: float = 0.0  # where wind_mps comes from, compass degrees (from north, clockwise)
    retry_s: float = 0.5  # retry period of a failed replan while holding
    request_mode: bool = False  # ask the autopilot for GUIDED/OFFBOARD
    arm: bool = False  # arm and take off if disarmed (needs request_mode)
    takeoff_alt_m: float = 30.0
    target_system: int = 1
    target_component: int = 1
    system_id: int = 1  # our MAVLink system id (component is always 191)
    clock: str = "wall"  # 'wall' (monotonic) | 'autopilot' (time_boot_ms)
    # local NED setpoints: 'auto' = the autopilot's own model (ArduPilot's spherical one, PX4's
    # azimuthal equidistant projection), the exact WGS84 tangent plane for others; or force
    # 'ardupilot' | 'px4' | 'wgs84' (see companion.frames)
    ned_model: str = "auto"
    # the trajectory being flown, as TRAJECTORY_REPRESENTATION_BEZIER for a ground station to draw: after
    # each replan and at least this often while flying, s (0: never)
    publish_trajectory_s: float = 5.0
    # MAVLink 2 signing: a file holding the 32-byte key as 64 hex digits or a passphrase line
    # (hashed with SHA-256, as MAVProxy does; companion.link.read_signing_key), relative to the
    # config file's folder; '' = no signing. With a key, unsigned and wrongly signed frames are refused.
    signing_key_file: str = ""
    signing_link_id: int = 0  # the link id (0..255) written into the signatures of the frames we send

    def __post_init__(self):
        if self.stale_action not in STALE_ACTIONS:
            raise ValueError(f"stale_action must be one of {STALE_ACTIONS}")

    def for_clock_rate(self, rate: float) -> "CompanionSettings":
        """These settings for a loop clock that runs ``rate`` × wall time (the demo's --time-scale, SITL's
        --speedup with --clock autopilot): the worker's staleness rules, which count loop time, scaled
        by it, so that a replan's wall latency is judged as in a real-time flight. Unchanged for
        rate ≤ 1."""
        k = max(float(rate), 1.0)
        return replace(self, planner_max_age_s=self.planner_max_age_s * k, planner_stall_s=self.planner_stall_s * k)

    @classmethod
    def from_dict(cls, d: dict, source: str = "config") -> "CompanionSettings":
        """Validate a ``[companion]`` table: unknown keys and wrong types are ConfigErrors."""
        known = {f.name: f for f in fields(cls)}
        kw = {}
        for key, value in d.items():
            field = f"companion.{key}"
            if key not in known:
                raise ConfigError(source, field, f"unknown key; known keys: {', '.join(sorted(known))}")
            default = known[key].default
            if isinstance(default, bool):
                if not isinstance(value, bool):
                    raise ConfigError(source, field, f"must be true or false, got {value!r}")
            elif isinstance(default, int) and not isinstance(default, bool):
                # every whole-number setting is a MAVLink id (system, component, signing link): one byte
                if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= 255:
                    raise ConfigError(source, field, f"must be a whole number 0..255 (a MAVLink id), got {value!r}")
            elif isinstance(default, float) or default is None:
                if not isinstance(value, (int, float)) or isinstance(value, bool) or value != value:
                    raise ConfigError(source, field, f"must be a number, got {value!r}")
                value = float(value)
                if default is not None and value < 0:
                    raise ConfigError(source, field, f"must be >= 0, got {value}")
            elif key in _CHOICES:
                if value not in _CHOICES[key]:
                    raise ConfigError(source, field, f"must be one of {', '.join(_CHOICES[key])}, got {value!r}")
            elif isinstance(default, str):
                if not isinstance(value, str):
                    raise ConfigError(source, field, f"must be a string (a file name), got {value!r}")
            kw[key] = value
        for key in ("cruise_speed_mps", "setpoint_rate_hz", "replan_distance_m", "accel_max_mps2",
                    "lat_accel_max_mps2", "climb_max_mps", "descent_max_mps", "vert_accel_max_mps2",
                    "stale_telemetry_s", "telemetry_rate_hz", "telemetry_timeout_s"):
            if key in kw and kw[key] <= 0:
                raise ConfigError(source, f"companion.{key}", f"must be > 0, got {kw[key]}")
        return cls(**kw)
