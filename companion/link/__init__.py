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

Modules
-------
* :mod:`~companion.link.codec`: our dataclasses <-> pymavlink messages and wire frames;
* :mod:`~companion.link.signing`: signing keys, timestamps, the decoder that refuses frames;
* :mod:`~companion.link.framing`: the frame parser, offline decoding, tlogs;
* :mod:`~companion.link.commands`: the target's state, mode names, the command builders;
* :mod:`~companion.link.transports`: connection strings, UDP/TCP/serial transports;
* :mod:`~companion.link.connection`: :class:`MavlinkLink` and :func:`open_link`.

The names below are re-exported here, so ``from companion.link import open_link`` works.
"""

from __future__ import annotations

import os

# pymavlink reads these at import time: MAVLink 2 framing, ardupilotmega dialect. This package's
# __init__ runs before any of its modules, so they all import pymavlink after this.
os.environ["MAVLINK20"] = "1"
os.environ["MAVLINK_DIALECT"] = "ardupilotmega"

from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("ardupilotmega")

from companion.link.codec import MODELLED_TYPES, encode, message_id, to_pymavlink, to_typed  # noqa: E402
from companion.link.commands import (  # noqa: E402
    AutopilotState, arm_command, autopilot_kind, companion_heartbeat, custom_mode_for, message_interval_command,
    mode_name, reposition_command, set_mode_command, set_mode_message, takeoff_command, vehicle_kind,
)
from companion.link.connection import HEARTBEAT_PERIOD_NS, LinkStats, MavlinkLink, Timeout, open_link  # noqa: E402
from companion.link.framing import DecodeResult, Frame, decode, decode_frames, read_tlog  # noqa: E402
from companion.link.signing import (  # noqa: E402
    SIGNING_KEY_BYTES, parse_signing_key, read_signing_key, signing_timestamp,
)
from companion.link.transports import DEFAULT_CONNECTION, Endpoint, parse_connection  # noqa: E402

__all__ = [
    "AutopilotState", "DecodeResult", "Endpoint", "Frame", "LinkStats", "MavlinkLink", "Timeout",
    "MODELLED_TYPES", "DEFAULT_CONNECTION", "HEARTBEAT_PERIOD_NS", "open_link", "parse_connection", "encode", "decode",
    "decode_frames", "read_tlog", "to_typed", "to_pymavlink", "mode_name", "autopilot_kind", "vehicle_kind",
    "custom_mode_for", "set_mode_command", "set_mode_message", "arm_command", "takeoff_command",
    "reposition_command", "message_interval_command", "message_id", "companion_heartbeat",
    "read_signing_key", "parse_signing_key", "signing_timestamp", "SIGNING_KEY_BYTES",
]
