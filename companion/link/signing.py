"""MAVLink 2 message signing: keys, timestamps, and the decoder that says why it refused a frame.

The rules (which frames are signed and accepted) are in the notes of :mod:`companion.link`.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as _mav

from companion.errors import LinkError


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
