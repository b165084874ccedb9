"""Connection strings and the byte transports under a link: UDP (in, out), TCP and serial."""

from __future__ import annotations

import re
import socket
from dataclasses import dataclass

from companion.errors import LinkError


DEFAULT_CONNECTION = "udpin:127.0.0.1:14550"


_ACCEPTED_FORMS = (
    "udpin:HOST:PORT (listen, e.g. udpin:127.0.0.1:14550), "
    "udpout:HOST:PORT (send to, e.g. udpout:127.0.0.1:14550), "
    "tcp:HOST:PORT (connect, e.g. tcp:127.0.0.1:5760), "
    "or a serial device /dev/ttyX[,BAUD] (e.g. /dev/ttyACM0,115200)"
)
_UDP_MAX = 65535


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
