"""The link: one MAVLink connection with typed receive/send, the companion heartbeat and the target's state."""

from __future__ import annotations

import collections
import select
import time
from dataclasses import dataclass
from typing import Callable, Iterable

from pymavlink.dialects.v20 import ardupilotmega as _mav

from companion import messages as M
from companion.errors import LinkError
from companion.link.codec import _check_text, _pack, to_pymavlink, to_typed
from companion.link.commands import AutopilotState, companion_heartbeat
from companion.link.framing import _Framer
from companion.link.signing import SIGNING_KEY_BYTES, _refuse_unsigned, signing_timestamp
from companion.link.transports import _TRANSPORTS, DEFAULT_CONNECTION, Endpoint, parse_connection


HEARTBEAT_PERIOD_NS = 1_000_000_000


_MAX_DATAGRAMS_PER_FILL = 256


@dataclass(frozen=True, slots=True)
class Timeout:
    """``recv`` waited ``waited_s`` seconds and nothing arrived. Falsy."""

    waited_s: float

    def __bool__(self) -> bool:
        return False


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
