"""Message codec: our typed dataclasses (:mod:`companion.messages`) <-> pymavlink messages and wire frames.

Sent frames are MAVLink 2 of the ``ardupilotmega`` dialect (the package sets pymavlink up for
it before this module is imported: :mod:`companion.link`).
"""

from __future__ import annotations

import dataclasses
import struct

from pymavlink.dialects.v20 import ardupilotmega as _mav

from companion import messages as M
from companion.errors import LinkError


_MODELLED: dict[str, type] = {
    "HEARTBEAT": M.Heartbeat,
    "GLOBAL_POSITION_INT": M.GlobalPositionInt,
    "ATTITUDE": M.Attitude,
    "WIND": M.Wind,
    "WIND_COV": M.WindCov,
    "GPS_GLOBAL_ORIGIN": M.GpsGlobalOrigin,
    "HOME_POSITION": M.HomePosition,
    "SET_POSITION_TARGET_LOCAL_NED": M.SetPositionTargetLocalNed,
    "SET_POSITION_TARGET_GLOBAL_INT": M.SetPositionTargetGlobalInt,
    "COMMAND_INT": M.CommandInt,
    "COMMAND_LONG": M.CommandLong,
    "COMMAND_ACK": M.CommandAck,
    "SET_MODE": M.SetMode,
    "STATUSTEXT": M.StatusText,
    "REQUEST_DATA_STREAM": M.RequestDataStream,
    "PARAM_REQUEST_READ": M.ParamRequestRead,
    "PARAM_VALUE": M.ParamValue,
    "TRAJECTORY_REPRESENTATION_BEZIER": M.TrajectoryRepresentationBezier,
    "MISSION_REQUEST_LIST": M.MissionRequestList,
    "MISSION_COUNT": M.MissionCount,
    "MISSION_REQUEST_INT": M.MissionRequestInt,
    "MISSION_REQUEST": M.MissionRequest,
    "MISSION_ITEM_INT": M.MissionItemInt,
    "MISSION_ACK": M.MissionAck,
    "MISSION_ITEM_REACHED": M.MissionItemReached,
}
MODELLED_TYPES: tuple[type, ...] = tuple(_MODELLED.values())
_NAME_OF: dict[type, str] = {cls: name for name, cls in _MODELLED.items()}
_FIELDS: dict[type, tuple[str, ...]] = {
    cls: tuple(f.name for f in dataclasses.fields(cls)) for cls in MODELLED_TYPES
}
_CLASS_BY_NAME: dict[str, type] = {c.msgname: c for c in _mav.mavlink_map.values()}
# Non-zero defaults for MAVLink fields we do not model.
_SPECIAL_DEFAULTS = {"HOME_POSITION": {"q": [1.0, 0.0, 0.0, 0.0]}}


def _class_defaults(cls) -> dict:
    out = {}
    for name, ftype, alen in zip(cls.fieldnames, cls.fieldtypes, _array_lengths(cls)):
        if ftype == "char":
            out[name] = b""
        elif alen:
            out[name] = [0] * alen
        else:
            out[name] = 0
    out.update(_SPECIAL_DEFAULTS.get(cls.msgname, {}))
    return out


def _array_lengths(cls) -> list[int]:
    # array_lengths follows ordered_fieldnames (wire order); map to fieldnames.
    by_name = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return [by_name[n] for n in cls.fieldnames]


_DEFAULTS: dict[str, dict] = {}


def _defaults_for(cls) -> dict:
    d = _DEFAULTS.get(cls.msgname)
    if d is None:
        d = _DEFAULTS[cls.msgname] = _class_defaults(cls)
    return d


def _char_fields(cls) -> tuple[str, ...]:
    return tuple(n for n, t in zip(cls.fieldnames, cls.fieldtypes) if t == "char")


def to_typed(m) -> object:
    """pymavlink message → our dataclass (or :class:`~companion.messages.Unmodelled`)."""
    cls = _MODELLED.get(m.get_type())
    if cls is None:
        d = m.to_dict()
        d.pop("mavpackettype", None)
        return M.Unmodelled(m.get_type(), d)
    return cls(*[getattr(m, f) for f in _FIELDS[cls]])


def to_pymavlink(msg) -> object:
    """Our dataclass (or Unmodelled) → a pymavlink message object, unpacked."""
    if isinstance(msg, M.Unmodelled):
        name, values = msg.name, msg.fields
    else:
        name = _NAME_OF.get(type(msg))
        if name is None:
            raise LinkError(
                f"cannot send a {type(msg).__name__}: only the types in companion.messages "
                f"({', '.join(c.__name__ for c in MODELLED_TYPES)}) or Unmodelled can be sent"
            )
        values = {f: getattr(msg, f) for f in _FIELDS[type(msg)]}
    cls = _CLASS_BY_NAME.get(name)
    if cls is None:
        raise LinkError(f"{name!r} is not a message of the ardupilotmega dialect; check the spelling")
    kwargs = dict(_defaults_for(cls))
    for k, v in values.items():
        if k not in kwargs:
            raise LinkError(f"{name} has no field {k!r}; its fields are {', '.join(cls.fieldnames)}")
        kwargs[k] = v
    for k in _char_fields(cls):
        if isinstance(kwargs[k], str):
            kwargs[k] = kwargs[k].encode("ascii", errors="replace")
    return cls(**kwargs)


def _pack(obj, mav) -> bytes:
    try:
        return bytes(obj.pack(mav))
    except (struct.error, TypeError, ValueError, OverflowError) as e:
        raise LinkError(
            f"cannot encode {obj.get_type()}: {e}; integer fields must hold ints in range "
            "(lat/lon as int degE7, hdg as int cdeg) and char fields at most their MAVLink length"
        ) from e


def encode(msg, *, src_system: int = 1, src_component: int = M.MAV_COMP_ID_ONBOARD_COMPUTER, seq: int = 0) -> bytes:
    """Our dataclass → one MAVLink 2 wire frame (bytes), without sending it."""
    _check_text(msg)
    mav = _mav.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    mav.seq = seq % 256
    return _pack(to_pymavlink(msg), mav)


def _check_text(msg) -> None:
    if isinstance(msg, M.StatusText) and len(msg.text) > 50:
        raise LinkError(f"StatusText.text has {len(msg.text)} characters; MAVLink carries 50: shorten it")


def message_id(name: str) -> int:
    """MAVLink message id of ``name`` (e.g. 'GLOBAL_POSITION_INT' → 33)."""
    cls = _CLASS_BY_NAME.get(name.upper())
    if cls is None:
        raise LinkError(f"{name!r} is not a message of the ardupilotmega dialect; check the spelling")
    return cls.id
