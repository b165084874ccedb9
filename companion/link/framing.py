"""Framing: valid MAVLink 1 and 2 frames out of bytes (datagrams, streams, recorded frames, tlogs).

Ours, not pymavlink's stream parser: scan for a start byte, take the frame length from the
header and let pymavlink check the CRC; a frame that fails costs one byte and the scan resumes
at the next start byte (see the notes of :mod:`companion.link`).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from pymavlink.dialects.v20 import ardupilotmega as _mav

from companion.link.codec import to_typed
from companion.link.signing import _Parser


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


_REFUSED = object()  # an intact frame that signing refused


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
