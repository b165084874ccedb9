"""Typed MAVLink messages the companion reads and writes.

These mirror the MAVLink common message set field for field (same names, same
integer units) so that :mod:`companion.link` can convert them to and from
pymavlink without judgement. Nothing outside ``link`` sees pymavlink objects.

Units are the wire units: lat/lon degE7, altitudes mm, velocities cm/s (NED),
``hdg`` cdeg (65535 = unknown), angles rad, times ms since boot.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# MAVLink enum values used by the project (common.xml / ardupilotmega.xml).
MAV_TYPE_FIXED_WING = 1
MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_FRAME_LOCAL_NED = 1
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6
UINT16_MAX = 65535
MAV_TYPE_HELICOPTER = 4
MAV_TYPE_HEXAROTOR = 13
MAV_TYPE_OCTOROTOR = 14
MAV_STATE_STANDBY = 3
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_TERRAIN_ALT = 10
MAV_FRAME_GLOBAL_TERRAIN_ALT_INT = 11
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_DO_REPOSITION_FLAGS_CHANGE_MODE = 1
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAVLINK_MSG_ID_SET_MODE = 11  # ArduPilot acks SET_MODE with COMMAND_ACK(command=11)
MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT = 86  # the COMMAND_ACK.command answering a target sent as that message
ARM_FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: force (skip checks)
MAV_CMD_REQUEST_MESSAGE = 512  # param1 = message id: send that message once
MAV_CMD_GUIDED_CHANGE_ALTITUDE = 43001  # ArduPlane GUIDED: param3 = altitude, frame of the command
# REQUEST_DATA_STREAM stream groups (MAV_DATA_STREAM; ArduPilot's SRn_* groups)
MAV_DATA_STREAM_ALL = 0
MAV_DATA_STREAM_EXTENDED_STATUS = 2
MAV_DATA_STREAM_POSITION = 6  # GLOBAL_POSITION_INT, LOCAL_POSITION_NED
MAV_DATA_STREAM_EXTRA1 = 10  # ATTITUDE
MAV_PARAM_TYPE_REAL32 = 9

# POSITION_TARGET_TYPEMASK: a set bit means "ignore this field".
POSITION_TARGET_TYPEMASK_X_IGNORE = 1
POSITION_TARGET_TYPEMASK_Y_IGNORE = 2
POSITION_TARGET_TYPEMASK_Z_IGNORE = 4
POSITION_TARGET_TYPEMASK_VX_IGNORE = 8
POSITION_TARGET_TYPEMASK_VY_IGNORE = 16
POSITION_TARGET_TYPEMASK_VZ_IGNORE = 32
POSITION_TARGET_TYPEMASK_AX_IGNORE = 64
POSITION_TARGET_TYPEMASK_AY_IGNORE = 128
POSITION_TARGET_TYPEMASK_AZ_IGNORE = 256
POSITION_TARGET_TYPEMASK_FORCE_SET = 512
POSITION_TARGET_TYPEMASK_YAW_IGNORE = 1024
POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE = 2048
TYPEMASK_POS_IGNORE = 0b000000000111
TYPEMASK_VEL_IGNORE = 0b000000111000
TYPEMASK_ACC_IGNORE = 0b000111000000


@dataclass(frozen=True, slots=True)
class Heartbeat:
    type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int = MAV_STATE_ACTIVE
    mavlink_version: int = 3


@dataclass(frozen=True, slots=True)
class GlobalPositionInt:
    time_boot_ms: int
    lat: int  # degE7
    lon: int  # degE7
    alt: int  # mm, MSL
    relative_alt: int  # mm above home
    vx: int  # cm/s, north
    vy: int  # cm/s, east
    vz: int  # cm/s, down
    hdg: int  # cdeg, vehicle yaw (not course); UINT16_MAX = unknown


@dataclass(frozen=True, slots=True)
class Attitude:
    time_boot_ms: int
    roll: float  # rad
    pitch: float  # rad
    yaw: float  # rad, from north, clockwise (NED)
    rollspeed: float = 0.0
    pitchspeed: float = 0.0
    yawspeed: float = 0.0


@dataclass(frozen=True, slots=True)
class Wind:
    """ArduPilot's wind estimate (ardupilotmega WIND)."""

    direction: float  # deg, compass: where the wind comes from
    speed: float  # m/s, horizontal
    speed_z: float  # m/s, vertical


@dataclass(frozen=True, slots=True)
class WindCov:
    """PX4's wind estimate (common WIND_COV); NED m/s, the air's velocity."""

    time_usec: int
    wind_x: float  # m/s, north
    wind_y: float  # m/s, east
    wind_z: float  # m/s, down
    var_horiz: float = 0.0  # m²/s²
    var_vert: float = 0.0
    wind_alt: float = 0.0  # m AMSL
    horiz_accuracy: float = 0.0  # m/s
    vert_accuracy: float = 0.0


@dataclass(frozen=True, slots=True)
class GpsGlobalOrigin:
    latitude: int  # degE7
    longitude: int  # degE7
    altitude: int  # mm, MSL
    time_usec: int = 0


@dataclass(frozen=True, slots=True)
class HomePosition:
    latitude: int  # degE7
    longitude: int  # degE7
    altitude: int  # mm, MSL
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


@dataclass(frozen=True, slots=True)
class SetPositionTargetLocalNed:
    time_boot_ms: int
    target_system: int
    target_component: int
    coordinate_frame: int  # MAV_FRAME_LOCAL_NED
    type_mask: int
    x: float  # m north of the EKF origin
    y: float  # m east
    z: float  # m down
    vx: float = 0.0  # m/s
    vy: float = 0.0
    vz: float = 0.0
    afx: float = 0.0  # m/s²
    afy: float = 0.0
    afz: float = 0.0
    yaw: float = 0.0  # rad, from north, clockwise
    yaw_rate: float = 0.0


@dataclass(frozen=True, slots=True)
class SetPositionTargetGlobalInt:
    time_boot_ms: int
    target_system: int
    target_component: int
    coordinate_frame: int  # MAV_FRAME_GLOBAL_INT / GLOBAL_RELATIVE_ALT_INT
    type_mask: int
    lat_int: int  # degE7
    lon_int: int  # degE7
    alt: float  # m
    vx: float = 0.0  # m/s, north
    vy: float = 0.0  # m/s, east
    vz: float = 0.0  # m/s, down
    afx: float = 0.0
    afy: float = 0.0
    afz: float = 0.0
    yaw: float = 0.0
    yaw_rate: float = 0.0


@dataclass(frozen=True, slots=True)
class CommandInt:
    target_system: int
    target_component: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 0
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0  # degE7 latitude for global frames
    y: int = 0  # degE7 longitude for global frames
    z: float = 0.0  # m


@dataclass(frozen=True, slots=True)
class CommandLong:
    target_system: int
    target_component: int
    command: int
    confirmation: int = 0
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    param5: float = 0.0
    param6: float = 0.0
    param7: float = 0.0


@dataclass(frozen=True, slots=True)
class CommandAck:
    command: int
    result: int  # MAV_RESULT
    progress: int = 0
    result_param2: int = 0
    target_system: int = 0  # who the ack answers (MAVLink 2 extension)
    target_component: int = 0


@dataclass(frozen=True, slots=True)
class SetMode:
    target_system: int
    base_mode: int
    custom_mode: int


@dataclass(frozen=True, slots=True)
class StatusText:
    severity: int
    text: str  # at most 50 characters on the wire


@dataclass(frozen=True, slots=True)
class RequestDataStream:
    """The pre-2017 stream request (MAVLink 1 era): the fallback when MESSAGE_INTERVAL is refused."""

    target_system: int
    target_component: int
    req_stream_id: int  # MAV_DATA_STREAM_*
    req_message_rate: int  # Hz
    start_stop: int = 1  # 1 start, 0 stop


@dataclass(frozen=True, slots=True)
class ParamRequestRead:
    target_system: int
    target_component: int
    param_id: str  # at most 16 characters
    param_index: int = -1  # -1: look up by param_id


@dataclass(frozen=True, slots=True)
class ParamValue:
    param_id: str
    param_value: float
    param_type: int = MAV_PARAM_TYPE_REAL32
    param_count: int = 0
    param_index: int = 0


# -- the mission protocol (MAV_MISSION_TYPE_MISSION 0, _FENCE 1, _RALLY 2) --------------
MAV_MISSION_TYPE_MISSION = 0
MAV_MISSION_TYPE_FENCE = 1
MAV_MISSION_TYPE_RALLY = 2
MAV_MISSION_ACCEPTED = 0
MAV_MISSION_ERROR = 1
MAV_MISSION_INVALID_SEQUENCE = 13
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_CMD_NAV_WAYPOINT = 16


@dataclass(frozen=True, slots=True)
class MissionRequestList:
    target_system: int
    target_component: int
    mission_type: int = MAV_MISSION_TYPE_MISSION


@dataclass(frozen=True, slots=True)
class MissionCount:
    target_system: int
    target_component: int
    count: int
    mission_type: int = MAV_MISSION_TYPE_MISSION


@dataclass(frozen=True, slots=True)
class MissionRequestInt:
    target_system: int
    target_component: int
    seq: int
    mission_type: int = MAV_MISSION_TYPE_MISSION


@dataclass(frozen=True, slots=True)
class MissionRequest:
    """The float form of MISSION_REQUEST_INT (deprecated; ArduPilot still sends it to GCSs that use it)."""

    target_system: int
    target_component: int
    seq: int
    mission_type: int = MAV_MISSION_TYPE_MISSION


@dataclass(frozen=True, slots=True)
class MissionItemInt:
    target_system: int
    target_component: int
    seq: int
    frame: int
    command: int  # MAV_CMD
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0  # degE7 latitude (global frames)
    y: int = 0  # degE7 longitude
    z: float = 0.0  # m, in the frame's altitude reference
    mission_type: int = MAV_MISSION_TYPE_MISSION


@dataclass(frozen=True, slots=True)
class MissionAck:
    target_system: int
    target_component: int
    type: int  # MAV_MISSION_RESULT
    mission_type: int = MAV_MISSION_TYPE_MISSION


@dataclass(frozen=True, slots=True)
class MissionItemReached:
    seq: int


@dataclass(frozen=True, slots=True)
class TrajectoryRepresentationBezier:
    """Up to 5 Bézier control points in MAV_FRAME_LOCAL_NED (m); unused slots NaN."""

    time_usec: int
    pos_x: list  # (5,) m, north
    pos_y: list  # (5,) m, east
    pos_z: list  # (5,) m, down
    delta: list  # (5,) s, the curve's time horizon
    pos_yaw: list  # (5,) rad, NaN = unchanged
    valid_points: int


@dataclass(frozen=True, slots=True)
class Unmodelled:
    """A valid MAVLink message of a type this module does not model.

    ``name`` is the MAVLink message name (``"VFR_HUD"``); ``fields`` maps the
    MAVLink field names to their wire values (char arrays decoded to ``str``,
    arrays as lists). Kept so that a recorder can store everything it saw.
    """

    name: str
    fields: dict = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Envelope:
    """A message with where it came from and when it was received.

    ``from_target`` is False when the sender is not the configured target
    autopilot (another vehicle, a GCS, a gimbal): such messages are kept for
    recording but must not be used as telemetry.
    """

    msg: object
    src_system: int
    src_component: int
    t_ns: int  # receive time on the loop's monotonic clock
    raw: bytes = field(default=b"", repr=False)  # the wire frame, for recording
    from_target: bool = True
