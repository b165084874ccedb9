"""The target autopilot's state, mode names and vehicle kinds (pymavlink's tables), and the command builders.

The builders are pure: they return the typed message, the caller sends it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink import mavutil

from companion import messages as M
from companion.errors import LinkError
from companion.link.codec import message_id


@dataclass(frozen=True, slots=True)
class AutopilotState:
    """What the target autopilot said about itself in its last HEARTBEAT.

    ``autopilot`` is 'ardupilot' | 'px4' | 'other'; ``vehicle`` is
    'copter' | 'plane' | 'other' (from MAV_TYPE); ``mode`` is pymavlink's mode
    name (ArduCopter/ArduPlane tables, PX4 main/sub mode decoding); ``t_ns`` is
    when that heartbeat was received on the link's clock.
    """

    system_id: int = 1
    component_id: int = 1
    autopilot: str = "ardupilot"
    vehicle: str = "copter"
    mav_type: int = M.MAV_TYPE_QUADROTOR
    mav_autopilot: int = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    base_mode: int = 0
    custom_mode: int = 0
    mode: str = ""
    armed: bool = False
    t_ns: int = 0

    @classmethod
    def from_heartbeat(
        cls, hb: M.Heartbeat, src_system: int, src_component: int, t_ns: int
    ) -> "AutopilotState":
        return cls(
            system_id=src_system,
            component_id=src_component,
            autopilot=autopilot_kind(hb.autopilot),
            vehicle=vehicle_kind(hb.type),
            mav_type=hb.type,
            mav_autopilot=hb.autopilot,
            base_mode=hb.base_mode,
            custom_mode=hb.custom_mode,
            mode=mode_name(hb),
            armed=bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED),
            t_ns=t_ns,
        )


def autopilot_kind(mav_autopilot: int) -> str:
    """MAV_AUTOPILOT → 'ardupilot' | 'px4' | 'other'."""
    if mav_autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    if mav_autopilot == M.MAV_AUTOPILOT_PX4:
        return "px4"
    return "other"


def vehicle_kind(mav_type: int) -> str:
    """MAV_TYPE → 'copter' | 'plane' | 'other' (via pymavlink's ArduPilot mode tables)."""
    table = mavutil.mode_mapping_bynumber(mav_type)
    if table is mavutil.mode_mapping_acm:
        return "copter"
    if table is mavutil.mode_mapping_apm:
        return "plane"
    return "other"


def mode_name(hb: M.Heartbeat) -> str:
    """Flight-mode name from a HEARTBEAT, as pymavlink's ``mode_string_v10`` names it."""
    if hb.autopilot == M.MAV_AUTOPILOT_PX4:
        return mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode)
    if not hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return "Mode(0x%08x)" % hb.base_mode
    table = mavutil.mode_mapping_bynumber(hb.type)
    if table and hb.custom_mode in table:
        return table[hb.custom_mode]
    return "Mode(%u)" % hb.custom_mode


_PX4_ALIASES = {"HOLD": "LOITER", "POSITION": "POSCTL", "ALTITUDE": "ALTCTL", "RETURN": "RTL"}


def _px4_mode(name: str) -> tuple[int, int, int]:
    key = name.upper()
    key = key[5:] if key.startswith("AUTO.") else key
    key = _PX4_ALIASES.get(key, key)
    if key not in mavutil.px4_map:
        raise LinkError(f"unknown PX4 mode {name!r}; use one of {', '.join(sorted(mavutil.px4_map))} "
                        "(AUTO.LOITER, AUTO.RTL ... are accepted too)")
    return mavutil.px4_map[key]


def _ardupilot_mode(state: AutopilotState, name: str) -> int:
    table = mavutil.mode_mapping_byname(state.mav_type)
    if table is None:
        raise LinkError(f"no ArduPilot mode table for MAV_TYPE {state.mav_type}; "
                        "is the target really an ArduPilot copter/plane?")
    key = name.upper()
    if key not in table:
        raise LinkError(f"unknown {state.vehicle} mode {name!r}; use one of {', '.join(sorted(table))}")
    return table[key]


def custom_mode_for(state: AutopilotState, name: str) -> tuple[int, int]:
    """(base_mode, custom_mode) a HEARTBEAT would carry in mode ``name``.

    PX4 packs main mode in bits 16-23 and sub mode in bits 24-31 of custom_mode.
    """
    if state.autopilot == "px4":
        base, main, sub = _px4_mode(name)
        return base, (main << 16) | (sub << 24)
    return M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, _ardupilot_mode(state, name)


def set_mode_command(state: AutopilotState, name: str) -> M.CommandLong:
    """COMMAND_LONG MAV_CMD_DO_SET_MODE for mode ``name`` on the target.

    ArduPilot: param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = mode number.
    PX4: param1 = base mode flags (armed flag kept), param2 = main mode,
    param3 = sub mode (e.g. OFFBOARD = 6/0, AUTO.LOITER = 4/3).
    """
    if state.autopilot == "px4":
        base, main, sub = _px4_mode(name)
        base |= state.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        return M.CommandLong(state.system_id, state.component_id, M.MAV_CMD_DO_SET_MODE,
                             param1=float(base), param2=float(main), param3=float(sub))
    number = _ardupilot_mode(state, name)
    return M.CommandLong(state.system_id, state.component_id, M.MAV_CMD_DO_SET_MODE,
                         param1=float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), param2=float(number))


def set_mode_message(state: AutopilotState, name: str) -> M.SetMode:
    """SET_MODE message for mode ``name`` (ArduPilot acks it with COMMAND_ACK command=11)."""
    base, custom = custom_mode_for(state, name)
    if state.autopilot == "px4":
        base |= state.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    return M.SetMode(state.system_id, base, custom)


def arm_command(state: AutopilotState, arm: bool = True, *, force: bool = False) -> M.CommandLong:
    """MAV_CMD_COMPONENT_ARM_DISARM; ``force`` sets param2 = 21196 (skip checks / disarm in air)."""
    return M.CommandLong(state.system_id, state.component_id, M.MAV_CMD_COMPONENT_ARM_DISARM,
                         param1=1.0 if arm else 0.0, param2=float(M.ARM_FORCE_MAGIC) if force else 0.0)


def takeoff_command(state: AutopilotState, alt_above_home_m: float, *, home_alt_msl_m: float | None = None) -> M.CommandLong:
    """MAV_CMD_NAV_TAKEOFF to ``alt_above_home_m`` metres above home.

    ArduPilot reads param7 as metres above home; PX4 reads it as metres AMSL,
    so for PX4 ``home_alt_msl_m`` (HOME_POSITION.altitude / 1000) is required.
    """
    alt = float(alt_above_home_m)
    if state.autopilot == "px4":
        if home_alt_msl_m is None:
            raise LinkError("PX4 takes off to an AMSL altitude: pass home_alt_msl_m "
                            "(HOME_POSITION.altitude / 1000) to takeoff_command")
        alt += float(home_alt_msl_m)
    return M.CommandLong(state.system_id, state.component_id, M.MAV_CMD_NAV_TAKEOFF, param7=alt)


def reposition_command(
    state: AutopilotState, lat_e7: int, lon_e7: int, alt_m: float, *,
    frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, ground_speed_mps: float = -1.0,
    loiter_radius_m: float = 0.0, change_mode: bool = True,
) -> M.CommandInt:
    """COMMAND_INT MAV_CMD_DO_REPOSITION: the plane's guided carrot.

    ``lat_e7``/``lon_e7`` degE7; ``alt_m`` metres in ``frame`` (above home for
    GLOBAL_RELATIVE_ALT_INT, AMSL for GLOBAL_INT); ``ground_speed_mps`` -1 keeps
    the current speed; ``loiter_radius_m`` > 0 overrides WP_LOITER_RAD
    (ArduPlane); ``change_mode`` sets MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    (switch to GUIDED). Yaw (param4) is NaN: unchanged.
    """
    return M.CommandInt(
        state.system_id, state.component_id, frame, M.MAV_CMD_DO_REPOSITION,
        param1=float(ground_speed_mps),
        param2=float(M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE if change_mode else 0),
        param3=float(loiter_radius_m), param4=math.nan,
        x=int(lat_e7), y=int(lon_e7), z=float(alt_m),
    )


def message_interval_command(state: AutopilotState, name: str, rate_hz: float) -> M.CommandLong:
    """MAV_CMD_SET_MESSAGE_INTERVAL: stream message ``name`` at ``rate_hz`` (0 stops it)."""
    interval_us = -1.0 if rate_hz <= 0 else 1e6 / float(rate_hz)
    return M.CommandLong(state.system_id, state.component_id, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                         param1=float(message_id(name)), param2=interval_us)


def companion_heartbeat() -> M.Heartbeat:
    """The HEARTBEAT this companion sends: onboard controller, no autopilot."""
    return M.Heartbeat(type=M.MAV_TYPE_ONBOARD_CONTROLLER, autopilot=M.MAV_AUTOPILOT_INVALID,
                       base_mode=0, custom_mode=0, system_status=M.MAV_STATE_ACTIVE)
