"""MAVLink 2 over UDP, TCP or serial: the only module that imports pymavlink.

Everything else in the project sees the typed dataclasses of
:mod:`companion.messages`. This module turns wire frames into those types and
back, tracks the target autopilot's HEARTBEAT, and builds the few commands the
loop needs (mode changes, arming, takeoff, reposition, message rates).

Conventions
-----------
* Times are integer nanoseconds from ``time.monotonic_ns`` (or an injected
  clock); ``recv`` never returns ``None``: it returns an :class:`Envelope` or a
  falsy :class:`Timeout`.
* Wire protocol: frames are sent as MAVLink 2 (``MAVLINK20=1``, dialect
  ``ardupilotmega``); MAVLink 1 and 2 frames are both decoded.
* Framing is ours, not pymavlink's stream parser: we scan for a start byte,
  take the frame length from the header and let pymavlink check the CRC. A
  frame that fails (bad CRC, bad length, unknown incompat flags) costs one
  byte and the scan resumes at the next start byte, so one corrupt frame never
  swallows the good frame behind it. Frames whose message id is unknown to the
  ardupilotmega dialect cannot be CRC-checked (no CRC_EXTRA), so they are
  dropped like corrupt bytes and counted in ``unknown_ids``. Every dropped byte
  is counted in :class:`LinkStats`; nothing here raises on bad input.
* UDP datagrams are framed one by one (a frame never spans datagrams); TCP and
  serial are byte streams and keep an incomplete tail for the next read.
* Senders: an envelope is ``from_target`` when its source system equals the
  configured ``target_system`` and its component equals ``target_component``
  (or ``target_component`` is 0 = any). Other senders' messages are still
  returned (a recorder keeps them) but flagged ``from_target=False``; only
  target HEARTBEATs update :attr:`MavlinkLink.autopilot`.
* ``udpin`` replies to the address the last datagram came from; before any
  datagram arrived it has no peer and ``send`` returns ``b""`` (counted in
  ``send_failures``). The default connection, ``udpin:127.0.0.1:14550``, listens
  on loopback only; another address (``udpin:0.0.0.0:14550``: every interface)
  is bound only when given.
* Signing (MAVLink 2 message signing, ``open_link(signing_key=...)``): every
  frame sent is signed with the 32-byte secret key (incompat flag 0x01 and a
  13-byte signature: link id, 48-bit timestamp, 48-bit SHA-256 signature); the
  timestamp, in 10 µs units since 2015-01-01 00:00:00 UTC, starts at the wall
  clock and grows by at least one per frame (the larger of the last one + 1 and
  the wall clock, and never below the newest accepted incoming timestamp).
  Incoming frames must be signed with the same key: unsigned ones (MAVLink 1
  included; no message is allowed unsigned, RADIO_STATUS neither), wrong
  signatures and timestamps not newer than the last accepted one of the same
  (link id, system, component) stream (replays) are dropped whole and counted
  in ``unsigned_rejected``, ``bad_signature`` and ``old_timestamp``. A new
  stream more than one minute behind this link's timestamp is refused as old,
  as pymavlink does. Key files: :func:`read_signing_key`.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import math
import os
import re
import select
import socket
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

# pymavlink reads these at import time: MAVLink 2 framing, ardupilotmega dialect.
os.environ["MAVLINK20"] = "1"
os.environ["MAVLINK_DIALECT"] = "ardupilotmega"

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as _mav  # noqa: E402

from companion import messages as M  # noqa: E402
from companion.errors import LinkError  # noqa: E402

mavutil.set_dialect("ardupilotmega")

DEFAULT_CONNECTION = "udpin:127.0.0.1:14550"
HEARTBEAT_PERIOD_NS = 1_000_000_000
_ACCEPTED_FORMS = (
    "udpin:HOST:PORT (listen, e.g. udpin:127.0.0.1:14550), "
    "udpout:HOST:PORT (send to, e.g. udpout:127.0.0.1:14550), "
    "tcp:HOST:PORT (connect, e.g. tcp:127.0.0.1:5760), "
    "or a serial device /dev/ttyX[,BAUD] (e.g. /dev/ttyACM0,115200)"
)
_UDP_MAX = 65535
_MAX_DATAGRAMS_PER_FILL = 256

# --------------------------------------------------------------------------
# Typed results
# --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Timeout:
    """``recv`` waited ``waited_s`` seconds and nothing arrived. Falsy."""

    waited_s: float

    def __bool__(self) -> bool:
        return False


@dataclass(frozen=True, slots=True)
class Frame:
    """One valid wire frame: the typed message, its sender and its exact bytes."""

    msg: object
    src_system: int
    src_component: int
    raw: bytes


@dataclass(frozen=True, slots=True)
class DecodeResult:
    """Frames found in a byte string and what was thrown away (counts)."""

    frames: list
    bytes_dropped: int  # bytes that belonged to no valid frame
    frames_rejected: int  # candidate frames that failed CRC/length/flag checks
    unknown_ids: int  # candidates with a message id unknown to the dialect

    @property
    def messages(self) -> list:
        return [f.msg for f in self.frames]


@dataclass(frozen=True, slots=True)
class LinkStats:
    """Counters since the link was opened (bytes and frames)."""

    bytes_received: int = 0
    frames_received: int = 0  # valid frames decoded
    bytes_dropped: int = 0  # garbage, corrupt and truncated bytes
    frames_rejected: int = 0
    unknown_ids: int = 0
    from_other: int = 0  # valid frames from a sender other than the target
    # signing on (open_link(signing_key=...)): intact frames refused, each dropped whole
    unsigned_rejected: int = 0  # frames without a signature (MAVLink 1 frames included)
    bad_signature: int = 0  # signed with another key, or altered after signing
    old_timestamp: int = 0  # good signature, timestamp not newer than its stream's last: replays
    frames_sent: int = 0
    bytes_sent: int = 0
    send_failures: int = 0


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed connection string."""

    kind: str  # 'udpin' | 'udpout' | 'tcp' | 'serial'
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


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


# --------------------------------------------------------------------------
# Conversion tables: our dataclasses <-> pymavlink message classes
# --------------------------------------------------------------------------

_MODELLED: dict[str, type] = {
    "HEARTBEAT": M.Heartbeat,
    "GLOBAL_POSITION_INT": M.GlobalPositionInt,
    "ATTITUDE": M.Attitude,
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


# --------------------------------------------------------------------------
# Signing (MAVLink 2 message signing, https://mavlink.io/en/guide/message_signing.html)
# --------------------------------------------------------------------------

SIGNING_KEY_BYTES = 32
SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01 00:00:00 UTC in Unix seconds
SIGNING_TICKS_PER_S = 100_000  # signing timestamps count 10 µs units
_HEX_KEY = re.compile(r"[0-9A-Fa-f]{64}")
_KEY_FORMS = (
    "64 hex digits (the 32-byte key itself, e.g. `openssl rand -hex 32 > FILE`) or one passphrase line "
    "(hashed with SHA-256 into the key, as MAVProxy's `signing setup PASSPHRASE` does)"
)


def signing_timestamp(unix_s: float) -> int:
    """MAVLink 2 signing timestamp of Unix time ``unix_s`` (s): 10 µs units since 2015-01-01 UTC, >= 0."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * SIGNING_TICKS_PER_S))


def parse_signing_key(text: str, source: str = "signing key") -> bytes:
    """The 32-byte MAVLink 2 secret key that ``text`` (a key file's content) stands for.

    ``text`` stripped of surrounding whitespace (the line end included) is
    either exactly 64 hex digits, the key itself, or a passphrase of one line,
    whose SHA-256 digest of its UTF-8 bytes is the key (so MAVProxy's
    ``signing setup PASSPHRASE`` and this file give the same key). A
    passphrase of 64 hex digits is read as hex. Empty or several lines:
    LinkError naming ``source`` and what to put in it.
    """
    key = text.strip()
    if not key:
        raise LinkError(f"{source} is empty; put the signing key in it: {_KEY_FORMS}")
    if "\n" in key or "\r" in key:
        raise LinkError(f"{source} holds several lines; put the signing key on one line: {_KEY_FORMS}")
    if _HEX_KEY.fullmatch(key):
        return bytes.fromhex(key)
    return hashlib.sha256(key.encode("utf-8")).digest()


def read_signing_key(path: str | os.PathLike) -> bytes:
    """The 32-byte MAVLink 2 secret key in the file ``path`` (forms: :func:`parse_signing_key`).

    A missing, unreadable or non-UTF-8 file raises LinkError naming it and
    saying what to put in it.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise LinkError(f"signing key file {path} is not text; put the signing key in it: {_KEY_FORMS}") from None
    except OSError as e:
        raise LinkError(f"cannot read signing key file {path}: {e.strerror or e}; create it (readable by this "
                        f"user only) holding {_KEY_FORMS}") from None
    return parse_signing_key(text, f"signing key file {path}")


def _refuse_unsigned(parser, msg_id: int) -> bool:
    """pymavlink's allow_unsigned_callback: no message is accepted unsigned (RADIO_STATUS neither)."""
    if isinstance(parser, _Parser) and not parser.refusal:
        parser.refusal = "unsigned_rejected"
    return False


class _Parser(_mav.MAVLink):
    """pymavlink's decoder that records why signing refused a frame (``refusal``).

    The signature is checked before pymavlink's replay check touches the
    stream's timestamp, as the MAVLink C library does: a forged frame with a
    far-future timestamp cannot lock the real sender out.
    """

    def __init__(self) -> None:
        super().__init__(None)
        self.refusal = ""  # '' | 'unsigned_rejected' | 'bad_signature' | 'old_timestamp'

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        digest = hashlib.sha256(self.signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if digest != bytes(msgbuf[-6:]):
            self.refusal = "bad_signature"
            return False
        if not super().check_signature(msgbuf, srcSystem, srcComponent):
            self.refusal = "old_timestamp"
            return False
        return True


_REFUSED = object()  # an intact frame that signing refused

# --------------------------------------------------------------------------
# Framing
# --------------------------------------------------------------------------

_MAGIC = re.compile(b"[\xfd\xfe]")


class _Framer:
    """Splits bytes into valid frames; keeps an incomplete tail for streams.

    With ``signing`` (a pymavlink MAVLinkSigning holding the key) only frames
    signed with that key are returned; refused ones are counted in ``refused``.
    """

    __slots__ = ("_buf", "_parser", "_datagram", "dropped", "rejected", "unknown", "refused")

    def __init__(self, datagram: bool, signing=None) -> None:
        self._buf = bytearray()
        self._parser = _Parser()
        if signing is not None:
            self._parser.signing = signing
        self._datagram = datagram
        self.dropped = 0
        self.rejected = 0
        self.unknown = 0
        self.refused = dict.fromkeys(("unsigned_rejected", "bad_signature", "old_timestamp"), 0)

    def feed(self, data: bytes, final: bool | None = None) -> list[tuple[object, bytes]]:
        """Append ``data``; return the (pymavlink msg, frame bytes) found."""
        final = self._datagram if final is None else final
        buf = self._buf
        buf += data
        out: list[tuple[object, bytes]] = []
        i, n, kept = 0, len(buf), 0
        while True:
            hit = _MAGIC.search(buf, i)
            if hit is None:
                i = n
                break
            i = hit.start()
            flen = _frame_length(buf, i, n)
            if flen is None or (flen > n - i and not final):
                break  # a stream: wait for the rest of this frame
            if flen < 0:  # unknown incompat flags: not a frame start
                self.rejected += 1
                i += 1
                continue
            if flen > n - i:  # truncated candidate in a datagram / at the end
                i += 1
                continue
            frame = buf[i:i + flen]
            msg = self._decode(frame)
            if msg is None:
                i += 1
                continue
            if msg is _REFUSED:  # intact (its CRC is good) but refused by signing: skip it whole
                i += flen
                continue
            out.append((msg, bytes(frame)))
            kept += flen
            i += flen
        if final:
            i = n
        self.dropped += i - kept
        del buf[:i]
        return out

    def _decode(self, frame: bytearray):
        parser = self._parser
        parser.refusal = ""
        try:
            msg = parser.decode(frame)
        except _mav.MAVError:
            if parser.refusal:
                self.refused[parser.refusal] += 1
                return _REFUSED
            self.rejected += 1
            return None
        if isinstance(msg, _mav.MAVLink_unknown):
            self.unknown += 1
            return None
        return msg


def _frame_length(buf: bytearray, i: int, n: int) -> int | None:
    """Frame length starting at ``i``; None if the header is incomplete, -1 if invalid."""
    if n - i < 3:
        return None
    if buf[i] == 0xFE:
        return 6 + buf[i + 1] + 2
    flags = buf[i + 2]
    if flags & ~M_IFLAG_SIGNED:
        return -1
    return 10 + buf[i + 1] + 2 + (13 if flags & M_IFLAG_SIGNED else 0)


M_IFLAG_SIGNED = 0x01


def decode_frames(raw: bytes) -> DecodeResult:
    """All valid frames in ``raw`` (a datagram, recorded frames, a whole tlog).

    Pure and offline: replaying recorded ``Envelope.raw`` bytes yields exactly
    the typed messages the live link produced.
    """
    fr = _Framer(datagram=True)
    frames = [
        Frame(to_typed(m), m.get_srcSystem(), m.get_srcComponent(), raw_frame)
        for m, raw_frame in fr.feed(raw, final=True)
    ]
    return DecodeResult(frames, fr.dropped, fr.rejected, fr.unknown)


def decode(raw: bytes) -> list:
    """Typed messages (our dataclasses / Unmodelled) in ``raw``; bad bytes dropped."""
    return decode_frames(raw).messages


# tlog timestamps: µs since the Unix epoch; 2000-01-01 .. 2100-01-01 is plausible.
_TLOG_MIN_US, _TLOG_MAX_US = 946_684_800_000_000, 4_102_444_800_000_000
_TLOG_MAX_JUMP_US = 3_600_000_000  # while resynchronising, a timestamp within 1 h of the last


def read_tlog(path) -> Iterator[tuple[int, bytes]]:
    """The frames of a MAVProxy/Mission Planner telemetry log: ``(t_ns, raw frame)``, in file order.

    A tlog is a sequence of records: an 8-byte big-endian timestamp (µs since
    the Unix epoch) followed by one raw MAVLink 1 or 2 frame. ``t_ns`` is that
    timestamp in ns. Records whose frame fails the CRC/length checks, or whose
    message id the ardupilotmega dialect does not know, are skipped; after
    garbage the reader resynchronises on the next start byte preceded by a
    plausible timestamp (within an hour of the last good one). Never raises on
    bad content; an unreadable file raises ``OSError``.
    """
    data = bytes(Path(path).read_bytes())
    fr = _Framer(datagram=True)
    n = len(data)
    pos = 0
    last_us: int | None = None
    while pos + 8 + 3 <= n:
        ts = struct.unpack_from(">Q", data, pos)[0]
        i = pos + 8
        if data[i] in (0xFD, 0xFE) and _TLOG_MIN_US <= ts <= _TLOG_MAX_US and (
                last_us is None or abs(ts - last_us) <= _TLOG_MAX_JUMP_US):
            flen = _frame_length(data, i, n)
            if flen is not None and 0 < flen <= n - i:
                unknown = fr.unknown
                msg = fr._decode(bytearray(data[i:i + flen]))
                if msg is not None:
                    yield ts * 1000, data[i:i + flen]
                    last_us, pos = ts, i + flen
                    continue
                if fr.unknown != unknown:  # well-formed frame of an unknown type: skip the record
                    last_us, pos = ts, i + flen
                    continue
        pos += 1


# --------------------------------------------------------------------------
# Mode names and vehicle kinds (pymavlink's tables)
# --------------------------------------------------------------------------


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


# --------------------------------------------------------------------------
# Command builders (pure; the caller sends the result)
# --------------------------------------------------------------------------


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


def message_id(name: str) -> int:
    """MAVLink message id of ``name`` (e.g. 'GLOBAL_POSITION_INT' → 33)."""
    cls = _CLASS_BY_NAME.get(name.upper())
    if cls is None:
        raise LinkError(f"{name!r} is not a message of the ardupilotmega dialect; check the spelling")
    return cls.id


def message_interval_command(state: AutopilotState, name: str, rate_hz: float) -> M.CommandLong:
    """MAV_CMD_SET_MESSAGE_INTERVAL: stream message ``name`` at ``rate_hz`` (0 stops it)."""
    interval_us = -1.0 if rate_hz <= 0 else 1e6 / float(rate_hz)
    return M.CommandLong(state.system_id, state.component_id, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                         param1=float(message_id(name)), param2=interval_us)


def companion_heartbeat() -> M.Heartbeat:
    """The HEARTBEAT this companion sends: onboard controller, no autopilot."""
    return M.Heartbeat(type=M.MAV_TYPE_ONBOARD_CONTROLLER, autopilot=M.MAV_AUTOPILOT_INVALID,
                       base_mode=0, custom_mode=0, system_status=M.MAV_STATE_ACTIVE)


# --------------------------------------------------------------------------
# Connection strings and transports
# --------------------------------------------------------------------------

_HOSTPORT = re.compile(r"^(udpin|udpout|tcp):([^:\s]+):(\d{1,5})$")
_SERIAL = re.compile(r"^(/dev/[^,\s]+|COM\d+)(?:,(\d+))?$")


def parse_connection(conn: str) -> Endpoint:
    """Parse a connection string; LinkError naming the accepted forms otherwise."""
    conn = conn.strip()
    m = _HOSTPORT.match(conn)
    if m:
        kind, host, port = m.group(1), m.group(2), int(m.group(3))
        if port > 65535 or (port == 0 and kind != "udpin"):
            raise LinkError(f"bad port in {conn!r}: use 1..65535 (0 = any free port, udpin only)")
        return Endpoint(kind, host=host, port=port)
    m = _SERIAL.match(conn)
    if m:
        baud = int(m.group(2)) if m.group(2) else 115200
        if baud <= 0:
            raise LinkError(f"bad baud rate in {conn!r}: use e.g. /dev/ttyACM0,115200")
        return Endpoint("serial", device=m.group(1), baud=baud)
    raise LinkError(f"cannot understand connection {conn!r}; use {_ACCEPTED_FORMS}")


class _UdpIn:
    def __init__(self, ep: Endpoint) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((ep.host, ep.port))
        except OSError as e:
            self.sock.close()
            raise LinkError(f"cannot listen on {ep}: {e}; another GCS or companion may hold the port: "
                            "close it or choose another port") from e
        self.sock.setblocking(False)
        self.peer = None

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> bytes | None:
        """One datagram (b"" for an empty one), or None when nothing is waiting."""
        try:
            data, self.peer = self.sock.recvfrom(_UDP_MAX)
        except (BlockingIOError, ConnectionRefusedError):
            return None
        return data

    def write(self, buf: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            self.sock.sendto(buf, self.peer)
        except OSError:
            return False
        return True

    @property
    def local_address(self):
        return self.sock.getsockname()

    def close(self) -> None:
        self.sock.close()


class _UdpOut(_UdpIn):
    def __init__(self, ep: Endpoint) -> None:  # _UdpIn.__init__ (bind) is not called on purpose: udpout connects
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.connect((ep.host, ep.port))
        except OSError as e:
            self.sock.close()
            raise LinkError(f"cannot send to {ep}: {e}; check the host name") from e
        self.sock.setblocking(False)
        self.peer = (ep.host, ep.port)

    def read(self) -> bytes | None:
        try:
            return self.sock.recv(_UDP_MAX)
        except (BlockingIOError, ConnectionRefusedError):
            return None

    def write(self, buf: bytes) -> bool:
        try:
            self.sock.send(buf)
        except OSError:  # ECONNREFUSED: nobody listening yet
            return False
        return True


class _Tcp:
    def __init__(self, ep: Endpoint, timeout_s: float = 5.0) -> None:
        self.ep = ep
        try:
            self.sock = socket.create_connection((ep.host, ep.port), timeout=timeout_s)
        except OSError as e:
            raise LinkError(f"cannot connect to {ep}: {e}; is SITL or MAVProxy listening there "
                            "(ArduPilot SITL serves tcp:127.0.0.1:5760)?") from e
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> bytes:
        try:
            data = self.sock.recv(_UDP_MAX)
        except BlockingIOError:
            return None
        except OSError as e:
            raise LinkError(f"{self.ep} failed: {e}; reconnect with open_link") from e
        if not data:
            raise LinkError(f"{self.ep} was closed by the autopilot side; reconnect with open_link")
        return data

    def write(self, buf: bytes) -> bool:
        try:
            self.sock.sendall(buf)
        except OSError:
            return False
        return True

    @property
    def local_address(self):
        return self.sock.getsockname()

    def close(self) -> None:
        self.sock.close()


class _Serial:
    def __init__(self, ep: Endpoint) -> None:
        try:
            import serial  # pyserial
        except ImportError as e:
            raise LinkError("serial links need pyserial: pip install pyserial") from e
        try:
            self.port = serial.Serial(ep.device, ep.baud, timeout=0)
        except (OSError, serial.SerialException) as e:
            raise LinkError(f"cannot open {ep}: {e}; check the device name and that you may use it "
                            "(e.g. add yourself to the dialout group)") from e

    def fileno(self) -> int:
        return self.port.fileno()

    def read(self) -> bytes | None:
        return bytes(self.port.read(self.port.in_waiting or 1)) or None

    def write(self, buf: bytes) -> bool:
        try:
            self.port.write(buf)
        except OSError:
            return False
        return True

    local_address = None

    def close(self) -> None:
        self.port.close()


_TRANSPORTS = {"udpin": _UdpIn, "udpout": _UdpOut, "tcp": _Tcp, "serial": _Serial}

# --------------------------------------------------------------------------
# The link
# --------------------------------------------------------------------------


class MavlinkLink:
    """One MAVLink connection: typed receive/send, heartbeat, target state.

    Not thread-safe: use one link per thread (the simulator owns its own).
    With ``signing_key`` (32 bytes) it signs what it sends and accepts only
    frames signed with that key (see the module notes); ``wall_clock`` gives
    Unix seconds for the signing timestamps.
    """

    def __init__(self, transport, endpoint: Endpoint, *, source_system: int, source_component: int,
                 target_system: int, target_component: int, clock: Callable[[], int],
                 signing_key: bytes | None = None, signing_link_id: int = 0,
                 wall_clock: Callable[[], float] = time.time) -> None:
        self._t = transport
        self.endpoint = endpoint
        self.source_system = source_system
        self.source_component = source_component
        self.target_system = target_system
        self.target_component = target_component
        self._clock = clock
        self._wall_clock = wall_clock
        self._mav = _mav.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        signing = None
        if signing_key is not None:
            signing = self._mav.signing  # one state: incoming timestamps move the outgoing one on
            signing.secret_key = bytes(signing_key)
            signing.link_id = signing_link_id
            signing.sign_outgoing = True
            signing.allow_unsigned_callback = _refuse_unsigned
            signing.timestamp = signing_timestamp(wall_clock())
        self._signing = signing
        self._framer = _Framer(datagram=endpoint.kind in ("udpin", "udpout"), signing=signing)
        self._pending: collections.deque = collections.deque()
        self._c = dict.fromkeys(("bytes_received", "frames_received", "from_other",
                                 "frames_sent", "bytes_sent", "send_failures"), 0)
        self._autopilot: AutopilotState | None = None
        self._last_heartbeat_ns: int | None = None
        self._heartbeat = companion_heartbeat()

    # ---- receiving -------------------------------------------------------

    def recv(self, timeout_s: float) -> M.Envelope | Timeout:
        """Next message, waiting up to ``timeout_s`` seconds (0 = poll); a falsy Timeout if none.

        Bad bytes never raise (they are counted in ``stats``); a TCP peer that
        closes the connection raises LinkError.
        """
        if self._pending:
            return self._pending.popleft()
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            remaining = deadline - time.monotonic()
            self._fill(max(0.0, remaining))
            if self._pending:
                return self._pending.popleft()
            if remaining <= 0.0:
                return Timeout(timeout_s)

    def drain(self) -> list[M.Envelope]:
        """Everything already received (no waiting), oldest first."""
        self._fill(0.0)
        out = list(self._pending)
        self._pending.clear()
        return out

    def wait_readable(self, timeout_s: float) -> bool:
        """Block until bytes are waiting (or a message is pending) or ``timeout_s`` passes."""
        if self._pending:
            return True
        r, _, _ = select.select([self._t], [], [], max(0.0, timeout_s))
        return bool(r)

    def _fill(self, timeout_s: float) -> None:
        if not self.wait_readable(timeout_s):
            return
        for _ in range(_MAX_DATAGRAMS_PER_FILL):
            data = self._t.read()
            if data is None:  # nothing waiting
                return
            if not data:  # an empty datagram: nothing in it, but the ones behind it count
                continue
            self._c["bytes_received"] += len(data)
            t_ns = self._clock()
            for m, raw in self._framer.feed(data):
                self._pending.append(self._envelope(m, raw, t_ns))
            if self.endpoint.kind in ("tcp", "serial") and not self.wait_readable(0.0):
                return

    def _envelope(self, m, raw: bytes, t_ns: int) -> M.Envelope:
        src_sys, src_comp = m.get_srcSystem(), m.get_srcComponent()
        ours = src_sys == self.target_system and (self.target_component == 0 or src_comp == self.target_component)
        msg = to_typed(m)
        self._c["frames_received"] += 1
        if not ours:
            self._c["from_other"] += 1
        elif isinstance(msg, M.Heartbeat):
            self._autopilot = AutopilotState.from_heartbeat(msg, src_sys, src_comp, t_ns)
        return M.Envelope(msg, src_sys, src_comp, t_ns, raw, ours)

    # ---- sending ---------------------------------------------------------

    def send(self, msg) -> bytes:
        """Encode and send ``msg``; the wire bytes sent, or b"" if it could not go out."""
        _check_text(msg)
        if self._signing is not None:  # monotonic, and not behind the wall clock (pack adds 1 per frame)
            self._signing.timestamp = max(self._signing.timestamp, signing_timestamp(self._wall_clock()))
        buf = _pack(to_pymavlink(msg), self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        if not self._t.write(buf):
            self._c["send_failures"] += 1
            return b""
        self._c["frames_sent"] += 1
        self._c["bytes_sent"] += len(buf)
        return buf

    def send_all(self, msgs: Iterable) -> list[bytes]:
        return [self.send(m) for m in msgs]

    # ---- heartbeat -------------------------------------------------------

    def heartbeat_due(self, t_ns: int) -> bool:
        """True when the 1 Hz companion heartbeat should go out at ``t_ns``."""
        return self._last_heartbeat_ns is None or t_ns - self._last_heartbeat_ns >= HEARTBEAT_PERIOD_NS

    def send_heartbeat(self, t_ns: int | None = None) -> bytes:
        """Send the companion HEARTBEAT (type 18, autopilot 8) now."""
        self._last_heartbeat_ns = self._clock() if t_ns is None else t_ns
        return self.send(self._heartbeat)

    def heartbeat_tick(self, t_ns: int | None = None) -> bytes:
        """Send the heartbeat if due; the bytes sent or b"" (call it every loop turn)."""
        t = self._clock() if t_ns is None else t_ns
        return self.send_heartbeat(t) if self.heartbeat_due(t) else b""

    @property
    def heartbeat_message(self) -> M.Heartbeat:
        """The HEARTBEAT this link sends (for recorders)."""
        return self._heartbeat

    # ---- state -----------------------------------------------------------

    @property
    def autopilot(self) -> AutopilotState | None:
        """The target's state from its last HEARTBEAT; None until one arrived."""
        return self._autopilot

    @property
    def signing_link_id(self) -> int | None:
        """The link id this link signs with; None when it does not sign (no key)."""
        return None if self._signing is None else self._signing.link_id

    @property
    def stats(self) -> LinkStats:
        f = self._framer
        return LinkStats(bytes_dropped=f.dropped, frames_rejected=f.rejected, unknown_ids=f.unknown,
                         **f.refused, **self._c)

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) this end is bound to (useful with udpin:127.0.0.1:0)."""
        return self._t.local_address

    def fileno(self) -> int:
        return self._t.fileno()

    def close(self) -> None:
        self._t.close()

    def __enter__(self) -> "MavlinkLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_link(
    conn: str = DEFAULT_CONNECTION, *, source_system: int = 1,
    source_component: int = M.MAV_COMP_ID_ONBOARD_COMPUTER, target_system: int = 1,
    target_component: int = M.MAV_COMP_ID_AUTOPILOT1, clock: Callable[[], int] = time.monotonic_ns,
    signing_key: bytes | None = None, signing_link_id: int = 0, wall_clock: Callable[[], float] = time.time,
) -> MavlinkLink:
    """Open a MAVLink 2 link.

    ``conn``: udpin:HOST:PORT | udpout:HOST:PORT | tcp:HOST:PORT | /dev/ttyX[,BAUD];
    the default listens on 127.0.0.1 only (``udpin:0.0.0.0:14550`` listens on
    every interface).
    ``source_system`` defaults to 1: a companion shares its vehicle's system id
    and identifies itself by component 191 (MAV_COMP_ID_ONBOARD_COMPUTER).
    ``clock`` gives the ``t_ns`` stamped on received envelopes.
    ``signing_key``: the 32-byte MAVLink 2 secret key (:func:`read_signing_key`
    reads a key file): sign every frame sent with link id ``signing_link_id``
    (0..255) and accept only frames signed with it; None (default): no signing.
    ``wall_clock``: Unix seconds, the base of the signing timestamps.
    """
    if signing_key is not None and len(signing_key) != SIGNING_KEY_BYTES:
        raise LinkError(f"a MAVLink signing key has {SIGNING_KEY_BYTES} bytes, got {len(signing_key)}; "
                        "read it from a key file with read_signing_key")
    if not 0 <= signing_link_id <= 255:
        raise LinkError(f"signing link id {signing_link_id} is not a byte: use 0..255")
    ep = parse_connection(conn)
    transport = _TRANSPORTS[ep.kind](ep)
    return MavlinkLink(transport, ep, source_system=source_system, source_component=source_component,
                       target_system=target_system, target_component=target_component, clock=clock,
                       signing_key=signing_key, signing_link_id=signing_link_id, wall_clock=wall_clock)


__all__ = [
    "AutopilotState", "DecodeResult", "Endpoint", "Frame", "LinkStats", "MavlinkLink", "Timeout",
    "MODELLED_TYPES", "DEFAULT_CONNECTION", "open_link", "parse_connection", "encode", "decode",
    "decode_frames", "read_tlog", "to_typed", "to_pymavlink", "mode_name", "autopilot_kind", "vehicle_kind",
    "custom_mode_for", "set_mode_command", "set_mode_message", "arm_command", "takeoff_command",
    "reposition_command", "message_interval_command", "message_id", "companion_heartbeat",
    "read_signing_key", "parse_signing_key", "signing_timestamp", "SIGNING_KEY_BYTES",
]
