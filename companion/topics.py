"""Every MCAP topic and schema the recorder writes and the replay reads: one table.

File layout (what :mod:`companion.recorder` writes, :mod:`companion.replay` reads)
----------------------------------------------------------------------------------
* Header profile ``""`` (no ROS profile), library ``cpgplan-companion``.
* Metadata record ``companion`` (written first, outside any chunk, so it
  survives truncation): ``format`` = :data:`FORMAT`, ``source`` ('live' |
  'lockstep' | 'tlog' | 'replay'), and when known ``target`` (JSON
  ``[east_m, north_m, psi_rad]``), ``settings`` (JSON of
  :class:`~companion.settings.CompanionSettings`), ``airspace_hash`` (SHA-256,
  :meth:`cpgplan.airspace.planar.Airspace.fingerprint`).
* Attachment ``airspace.json`` (``application/json``): ``Airspace.to_dict()``.
* Raw channels (:data:`RAW_ENCODING`, no schema): one MAVLink 1 or 2 wire frame
  per message, exactly the bytes received / sent. ``log_time`` = receive or
  send time on the loop clock (integer ns), ``sequence`` = running count per
  channel (0, 1, 2, ...). These are the source of truth for replay.
* ``/companion/tick``: one message per ``Companion.tick`` call, with the
  number of inbound messages delivered before it, so replay ticks exactly
  when the live loop did.
* Decoded JSON channels (message encoding ``json``, schema encoding
  ``jsonschema``) for people and Foxglove: key MAVLink messages, planner
  events, and Foxglove's well-known ``foxglove.LocationFix``,
  ``foxglove.GeoJSON`` and ``foxglove.SceneUpdate``.

Times in JSON payloads are integer ns (``t_ns``) on the loop clock; Foxglove
``timestamp`` fields are the same instant split into ``{sec, nsec}``.
Non-finite floats (NaN, e.g. DO_REPOSITION yaw) are written as ``null``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

FORMAT = "cpgplan-companion-mcap/1"
METADATA_NAME = "companion"
AIRSPACE_ATTACHMENT = "airspace.json"
LIBRARY = "cpgplan-companion"
RAW_ENCODING = "mavlink"  # raw MAVLink v1/v2 frame bytes, one frame per message
JSON = "json"
JSONSCHEMA = "jsonschema"
LOCAL_FRAME = "enu"  # SceneUpdate frame: x east, y north, z up, metres about the graph origin


# --------------------------------------------------------------------------- schemas
# Foxglove's well-known schemas (names must match exactly; field names and
# types follow https://github.com/foxglove/schemas). SceneUpdate lists only the
# primitives we write (lines); extra properties are allowed, as in Foxglove's.

def _obj(props: dict, required: tuple = (), title: str | None = None, **kw) -> dict:
    d = {"type": "object", "properties": props, **kw}
    if required:
        d["required"] = list(required)
    if title:
        d["title"] = title
    return d


_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_TIME = _obj({"sec": {"type": "integer", "minimum": 0},
              "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}, ("sec", "nsec"), "time")
_DURATION = _obj({"sec": _INT, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
                 ("sec", "nsec"), "duration")
_VEC3 = _obj({"x": _NUM, "y": _NUM, "z": _NUM}, ("x", "y", "z"), "foxglove.Vector3")
_POINT3 = _obj({"x": _NUM, "y": _NUM, "z": _NUM}, ("x", "y", "z"), "foxglove.Point3")
_QUAT = _obj({"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}, ("x", "y", "z", "w"), "foxglove.Quaternion")
_POSE = _obj({"position": _VEC3, "orientation": _QUAT}, ("position", "orientation"), "foxglove.Pose")
_COLOR = _obj({"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}, ("r", "g", "b", "a"), "foxglove.Color")

LOCATION_FIX = {
    **_obj({
        "timestamp": _TIME,
        "frame_id": _STR,
        "latitude": _NUM,  # deg
        "longitude": _NUM,  # deg
        "altitude": _NUM,  # m
        "position_covariance": {"type": "array", "items": _NUM, "minItems": 9, "maxItems": 9},
        "position_covariance_type": {"enum": [0, 1, 2, 3]},  # UNKNOWN, APPROXIMATED, DIAGONAL_KNOWN, KNOWN
    }, ("timestamp", "frame_id", "latitude", "longitude", "altitude")),
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix (WGS84 degrees, altitude m)",
}

GEOJSON = {
    **_obj({"geojson": _STR}, ("geojson",)),
    "title": "foxglove.GeoJSON",
    "description": "GeoJSON data (a UTF-8 string) for annotating maps",
}

_LINE = _obj({
    "type": {"enum": [0, 1, 2]},  # LINE_STRIP, LINE_LOOP, LINE_LIST
    "pose": _POSE,
    "thickness": _NUM,
    "scale_invariant": _BOOL,
    "points": {"type": "array", "items": _POINT3},
    "color": _COLOR,
    "colors": {"type": "array", "items": _COLOR},
    "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}},
}, ("type", "pose", "thickness", "scale_invariant", "points"), "foxglove.LinePrimitive")

_KV = _obj({"key": _STR, "value": _STR}, ("key", "value"), "foxglove.KeyValuePair")

SCENE_UPDATE = {
    **_obj({
        "deletions": {"type": "array", "items": _obj(
            {"timestamp": _TIME, "type": {"enum": [0, 1]}, "id": _STR},  # MATCHING_ID, ALL
            ("timestamp", "type", "id"), "foxglove.SceneEntityDeletion")},
        "entities": {"type": "array", "items": _obj({
            "timestamp": _TIME, "frame_id": _STR, "id": _STR, "lifetime": _DURATION, "frame_locked": _BOOL,
            "metadata": {"type": "array", "items": _KV},
            "lines": {"type": "array", "items": _LINE},
        }, ("timestamp", "frame_id", "id", "lifetime", "frame_locked"), "foxglove.SceneEntity")},
    }, ("deletions", "entities")),
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene",
}

TICK = {**_obj({"t_ns": _INT, "received": {"type": "integer", "minimum": 0}}, ("t_ns", "received")),
        "title": "companion.Tick",
        "description": "Companion.tick(t_ns) was called after `received` inbound messages had been delivered"}

_MAV_COMMON = {"t_ns": _INT, "direction": {"enum": ["in", "out"]}, "src_system": _INT, "src_component": _INT,
               "name": _STR}


def _mav_schema(name: str, fields: dict, description: str) -> dict:
    return {**_obj({**_MAV_COMMON, **fields}, ("t_ns", "direction", "name", *fields)),
            "title": f"mavlink.{name}", "description": description + " (MAVLink wire units)"}


GLOBAL_POSITION_INT = _mav_schema("GLOBAL_POSITION_INT", {
    "time_boot_ms": _INT, "lat": _INT, "lon": _INT, "alt": _INT, "relative_alt": _INT,
    "vx": _INT, "vy": _INT, "vz": _INT, "hdg": _INT}, "lat/lon degE7, alt mm, v cm/s NED, hdg cdeg")
HEARTBEAT = _mav_schema("HEARTBEAT", {
    "type": _INT, "autopilot": _INT, "base_mode": _INT, "custom_mode": _INT, "system_status": _INT,
    "mavlink_version": _INT}, "HEARTBEAT")
STATUSTEXT = _mav_schema("STATUSTEXT", {"severity": _INT, "text": _STR}, "STATUSTEXT")
SETPOINT = {**_obj({**_MAV_COMMON, "fields": {"type": "object",
                                              "additionalProperties": {"type": ["number", "null", "string"]}}},
                   ("t_ns", "direction", "name", "fields")),
            "title": "companion.Setpoint",
            "description": "An outbound setpoint: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT or "
                           "COMMAND_INT DO_REPOSITION, fields in MAVLink wire units"}

EVENT = {**_obj({"t_ns": _INT, "kind": _STR, "text": _STR, "data": {"type": "object"}}, ("t_ns", "kind", "text", "data")),
         "title": "companion.Event",
         "description": "A planner event (companion.core.Event): replan, state, status, mode, setpoint_blocked"}

REPLAN = {**_obj({
    "t_ns": _INT, "trigger": _STR, "status": _STR, "reason": _STR,
    "start": {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3},  # east m, north m, heading deg
    "length_m": _NUM_OR_NULL, "latency_ms": _NUM, "flown_m": _NUM,
    "path": {"type": "array", "items": {"type": "array", "items": _NUM, "minItems": 2}},  # ENU m
}, ("t_ns", "trigger", "status", "start", "length_m", "latency_ms", "path")),
    "title": "companion.Replan",
    "description": "One replan: measured (predicted) start pose, status, latency ms, new path polyline ENU m"}


# --------------------------------------------------------------------------- topics


@dataclass(frozen=True, slots=True)
class Topic:
    name: str
    message_encoding: str
    schema_name: str = ""  # "" = no schema (raw channels)
    schema: dict | None = None
    description: str = ""

    @property
    def schema_encoding(self) -> str:
        return JSONSCHEMA if self.schema is not None else ""

    def schema_bytes(self) -> bytes:
        return json.dumps(self.schema).encode() if self.schema is not None else b""


RAW_IN = Topic("/mavlink/in", RAW_ENCODING, description="every frame received, raw bytes")
RAW_OUT = Topic("/mavlink/out", RAW_ENCODING, description="every frame sent, raw bytes")
TICK_T = Topic("/companion/tick", JSON, "companion.Tick", TICK, "loop tick times (replay clock)")
POSITION_T = Topic("/mavlink/global_position_int", JSON, "mavlink.GLOBAL_POSITION_INT", GLOBAL_POSITION_INT,
                   "GLOBAL_POSITION_INT received")
HEARTBEAT_T = Topic("/mavlink/heartbeat", JSON, "mavlink.HEARTBEAT", HEARTBEAT, "HEARTBEATs in and out")
STATUSTEXT_T = Topic("/mavlink/statustext", JSON, "mavlink.STATUSTEXT", STATUSTEXT, "STATUSTEXTs in and out")
SETPOINT_T = Topic("/companion/setpoint", JSON, "companion.Setpoint", SETPOINT, "setpoints sent")
FIX_T = Topic("/vehicle/fix", JSON, "foxglove.LocationFix", LOCATION_FIX, "vehicle position (Map panel)")
EVENT_T = Topic("/planner/event", JSON, "companion.Event", EVENT, "every planner event")
REPLAN_T = Topic("/planner/replan", JSON, "companion.Replan", REPLAN, "each replan with its path")
PATH_GEO_T = Topic("/planner/path_geojson", JSON, "foxglove.GeoJSON", GEOJSON, "planned path (Map panel)")
PATH_SCENE_T = Topic("/planner/path_scene", JSON, "foxglove.SceneUpdate", SCENE_UPDATE,
                     "planned path, local ENU frame (3D panel)")
ZONES_GEO_T = Topic("/airspace/geojson", JSON, "foxglove.GeoJSON", GEOJSON, "domain and zones at start (Map)")
ZONES_SCENE_T = Topic("/airspace/scene", JSON, "foxglove.SceneUpdate", SCENE_UPDATE,
                      "domain, zones and margins at start, local ENU frame (3D panel; a 3-D graph's zones also "
                      "at their band's floor and ceiling, with uprights)")

ALL_TOPICS: tuple[Topic, ...] = (RAW_IN, RAW_OUT, TICK_T, POSITION_T, HEARTBEAT_T, STATUSTEXT_T, SETPOINT_T,
                                 FIX_T, EVENT_T, REPLAN_T, PATH_GEO_T, PATH_SCENE_T, ZONES_GEO_T, ZONES_SCENE_T)
BY_NAME: dict[str, Topic] = {t.name: t for t in ALL_TOPICS}


# --------------------------------------------------------------------------- helpers

def foxglove_time(t_ns: int) -> dict:
    """Integer ns → Foxglove ``{sec, nsec}`` (negative clamps to 0)."""
    t = max(0, int(t_ns))
    return {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000}


def finite(obj):
    """``obj`` with NaN/inf floats replaced by None and tuples by lists (strict JSON)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    if isinstance(obj, bytes):
        return obj.decode("utf-8", "replace")
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalar
        return finite(obj.item())
    return obj


def dumps(obj) -> bytes:
    return json.dumps(finite(obj), separators=(",", ":"), allow_nan=False).encode()


def markdown_table() -> str:
    """The topic table for the README."""
    rows = ["| topic | message encoding | schema (jsonschema) | content |", "|---|---|---|---|"]
    for t in ALL_TOPICS:
        rows.append(f"| `{t.name}` | `{t.message_encoding}` | {('`' + t.schema_name + '`') if t.schema_name else '—'} "
                    f"| {t.description} |")
    return "\n".join(rows)


__all__ = ["Topic", "ALL_TOPICS", "BY_NAME", "FORMAT", "METADATA_NAME", "AIRSPACE_ATTACHMENT", "RAW_ENCODING",
           "foxglove_time", "finite", "dumps", "markdown_table"]
