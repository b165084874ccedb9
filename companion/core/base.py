"""The replanner's states, the events it records, and its tuning constants (one place for all of them)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from companion import messages as M

# type_mask for position + velocity + acceleration + yaw (ignore yaw rate): 2048.
MASK_POS_VEL_ACC_YAW = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# hold: position + zero velocity, no acceleration feed-forward.
MASK_POS_VEL_YAW = MASK_POS_VEL_ACC_YAW | 64 | 128 | 256
OFFBOARD_PRESTREAM_S = 1.0
HOVER_DEPARTURES = 12  # departure headings tried when a copter replans from a hover
COPTER_TURN_DEPARTURES_DEG = (15.0, -15.0, 30.0, -30.0, 45.0, -45.0)  # tried when a moving copter has no start arc
MARGIN_LOOKAHEAD_S = 1.0  # replan early when braking after this long would end in a margin, s
MARGIN_REJOIN_S = 2.0  # a vehicle still in a (shallow) margin this long after a rejoin replans it again, s
# hold <-> fly hysteresis: a hold lasts at least this long, s; one entered in a margin (blown deep into it,
# enters at clearance < -margin/2) ends only once the vehicle is out of every margin (clearance > 0)
HOLD_MIN_DWELL_S = 2.0
MARGIN_HOLD_REASONS = ("blown deep into a zone margin", "trajectory leads into a zone margin",
                       "no safe way back to the path")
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
