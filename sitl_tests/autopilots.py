"""Real autopilots in software for closed-loop tests: ArduPilot SITL and PX4 SITL with SIH.

They are found through environment variables, and the tests that need them are
skipped without (CI runs on a fresh machine that has none):

* ``ARDUPILOT_SITL_BIN``: ArduPilot's ``build/sitl/bin`` folder (``arducopter``,
  ``arduplane``); the parameter defaults are taken from the source tree it is in
  (``Tools/autotest/...``), or from ``ARDUPILOT_HOME`` if set;
* ``PX4_SITL_BUILD``: PX4's ``build/px4_sitl_default`` folder (``bin/px4``, ``rootfs/``).

``../shared/sitl/README.md`` (in the workspace) says how to build both. The
test's own control link (arm, take off, parameters, the track it checks) is
plain pymavlink, not :mod:`companion.link`: what the tests check shares no code
with what they test. Everything is on 127.0.0.1; each process is ended by the
PID it was started with.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402  (after MAVLINK20)

MAV = mavutil.mavlink
PREARM_BIT = MAV.MAV_SYS_STATUS_PREARM_CHECK


def ardupilot_bin() -> Path:
    """The SITL binaries' folder, or skip the test."""
    d = os.environ.get("ARDUPILOT_SITL_BIN")
    if not d or not (Path(d) / "arducopter").exists():
        pytest.skip("ArduPilot SITL not found: set ARDUPILOT_SITL_BIN to its build/sitl/bin folder")
    return Path(d)


def ardupilot_home_dir(bin_dir: Path) -> Path:
    if os.environ.get("ARDUPILOT_HOME"):
        return Path(os.environ["ARDUPILOT_HOME"])
    return bin_dir.resolve().parents[2]  # ardupilot/build/sitl/bin → ardupilot


def px4_build() -> Path:
    d = os.environ.get("PX4_SITL_BUILD")
    if not d or not (Path(d) / "bin" / "px4").exists():
        pytest.skip("PX4 SITL not found: set PX4_SITL_BUILD to its build/px4_sitl_default folder")
    return Path(d)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def _tcp_free(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


@dataclass
class Sample:
    """One GLOBAL_POSITION_INT from the autopilot itself: s since boot, degrees, m MSL, m/s NED."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    rel_alt_m: float
    vn: float
    ve: float


@dataclass
class Recording:
    track: list[Sample] = field(default_factory=list)
    statustexts: list[tuple[float, str]] = field(default_factory=list)
    modes: list[tuple[float, int]] = field(default_factory=list)  # (wall s, custom_mode) on change
    local: list[tuple] = field(default_factory=list)  # LOCAL_POSITION_NED: s, N, E, D m, vN, vE m/s


class ControlLink:
    """The test's own MAVLink link to the autopilot (pymavlink); a thread reads, the test sends."""

    def __init__(self, conn: str, *, source_system: int = 245, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.m = mavutil.mavlink_connection(conn, source_system=source_system, source_component=190,
                                                    autoreconnect=False)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.rec = Recording()
        self._lock = threading.Condition()
        self._last: dict[str, object] = {}
        self._acks: list = []
        self._params: dict[str, float] = {}
        self._mission: list = []  # mission-protocol requests and acks, for upload()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        self.wait("HEARTBEAT", timeout_s)
        hb = self.last("HEARTBEAT")
        self.target = (self._hb_src[0], self._hb_src[1])
        self.autopilot = hb.autopilot

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.m.recv_match(blocking=True, timeout=0.2)
            except Exception:  # a closed socket at the end of a test
                if self._stop.is_set():
                    return
                continue
            if msg is None:
                continue
            kind = msg.get_type()
            with self._lock:
                if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    self._hb_src = (msg.get_srcSystem(), msg.get_srcComponent())
                    if not self.rec.modes or self.rec.modes[-1][1] != msg.custom_mode:
                        self.rec.modes.append((time.monotonic(), msg.custom_mode))
                elif kind == "HEARTBEAT":
                    continue
                if kind == "GLOBAL_POSITION_INT":
                    self.rec.track.append(Sample(msg.time_boot_ms / 1000.0, msg.lat * 1e-7, msg.lon * 1e-7,
                                                 msg.alt / 1000.0, msg.relative_alt / 1000.0, msg.vx / 100.0,
                                                 msg.vy / 100.0))
                elif kind == "LOCAL_POSITION_NED":
                    self.rec.local.append((msg.time_boot_ms / 1000.0, msg.x, msg.y, msg.z, msg.vx, msg.vy))
                elif kind == "STATUSTEXT":
                    self.rec.statustexts.append((time.monotonic(), msg.text))
                elif kind == "COMMAND_ACK":
                    self._acks.append(msg)
                elif kind == "PARAM_VALUE":
                    self._params[msg.param_id] = msg.param_value
                elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
                    self._mission.append(msg)
                self._last[kind] = msg
                self._lock.notify_all()

    def last(self, kind: str):
        with self._lock:
            return self._last.get(kind)

    def wait(self, kind: str, timeout_s: float, cond=lambda m: True):
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while True:
                m = self._last.get(kind)
                if m is not None and cond(m):
                    return m
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no {kind} meeting the condition within {timeout_s} s")
                self._lock.wait(min(left, 0.5))

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0) -> int | None:
        """COMMAND_LONG; the COMMAND_ACK result, or None if none came."""
        p = list(params) + [0.0] * (7 - len(params))
        return self._acked(cmd, lambda: self.m.mav.command_long_send(*self.target, cmd, 0, *p), timeout_s)

    def command_int(self, cmd: int, frame: int, *params: float, x: int = 0, y: int = 0, z: float = 0.0,
                    timeout_s: float = 3.0) -> int | None:
        """COMMAND_INT (params 1-4, x, y, z); the COMMAND_ACK result, or None if none came."""
        p = list(params) + [0.0] * (4 - len(params))
        return self._acked(cmd, lambda: self.m.mav.command_int_send(*self.target, frame, cmd, 0, 0, *p, x, y, z),
                           timeout_s)

    def upload(self, items, mission_type: int, timeout_s: float = 30.0) -> int:
        """Upload ``items`` (gcs.Item) with the mission protocol, as a ground station does; the
        MISSION_ACK result (0 accepted). ArduPilot asks with MISSION_REQUEST_INT or MISSION_REQUEST."""
        with self._lock:
            self._mission.clear()
        self.m.mav.mission_count_send(*self.target, len(items), mission_type)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                got, self._mission = self._mission, []
                if not got:
                    self._lock.wait(0.1)
            for msg in got:
                if getattr(msg, "mission_type", mission_type) != mission_type:
                    continue
                if msg.get_type() == "MISSION_ACK":
                    return msg.type
                it = items[msg.seq]
                self.m.mav.mission_item_int_send(*self.target, msg.seq, it.frame, it.command, 0, 1, it.param1,
                                                 it.param2, it.param3, it.param4, int(round(it.lat_deg * 1e7)),
                                                 int(round(it.lon_deg * 1e7)), it.alt_m, mission_type)
        raise TimeoutError(f"upload of {len(items)} items (type {mission_type}) not acknowledged in {timeout_s:.0f} s")

    def _acked(self, cmd: int, send, timeout_s: float) -> int | None:
        with self._lock:
            self._acks.clear()
        send()
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while time.monotonic() < deadline:
                for a in self._acks:
                    if a.command == cmd:
                        return a.result
                self._lock.wait(0.1)
        return None

    def interval(self, name: str, rate_hz: float) -> int | None:
        msg_id = getattr(MAV, f"MAVLINK_MSG_ID_{name}")
        return self.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)

    def set_param(self, name: str, value: float, timeout_s: float = 5.0, *, integer: bool = False) -> None:
        """PARAM_SET until PARAM_VALUE confirms it; ``integer``: a PX4 INT32 parameter."""
        ptype = MAV.MAV_PARAM_TYPE_INT32 if integer else MAV.MAV_PARAM_TYPE_REAL32
        if integer:  # PX4 carries integer parameters bytewise in the float field
            import struct

            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        else:
            wire = float(value)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                self._params.pop(name, None)
            self.m.mav.param_set_send(self.target[0], self.target[1], name.encode(), wire, ptype)
            t = time.monotonic() + 1.0
            with self._lock:
                while time.monotonic() < t:
                    if name in self._params:
                        return
                    self._lock.wait(0.1)
        raise TimeoutError(f"parameter {name} was not confirmed")

    def wait_prearm(self, timeout_s: float) -> None:
        self.wait("SYS_STATUS", timeout_s, lambda m: m.onboard_control_sensors_health & PREARM_BIT)

    def arm(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED:
                self.wait("HEARTBEAT", 10, lambda m: m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
                return
            time.sleep(1.0)
        raise TimeoutError("the autopilot refused to arm")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        with contextlib.suppress(Exception):
            self.m.close()


class Process:
    """A child process in its own process group, with its output in a log file; ended by its PID."""

    def __init__(self, argv: list[str], cwd: Path, log: Path, env: dict | None = None) -> None:
        self.log = log
        self._out = open(log, "wb")
        self.p = subprocess.Popen(argv, cwd=cwd, stdout=self._out, stderr=subprocess.STDOUT, env=env,
                                  stdin=subprocess.DEVNULL, start_new_session=True)

    def alive(self) -> bool:
        return self.p.poll() is None

    def stop(self) -> None:
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.p.pid, signal.SIGTERM)
            try:
                self.p.wait(5.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait(5.0)
        self._out.close()

    def output(self) -> str:
        if not self._out.closed:
            self._out.flush()
        return self.log.read_text(errors="replace")


@contextlib.contextmanager
def ardupilot(vehicle: str, home: tuple[float, float, float, float], *, speedup: float, companion_port: int,
              workdir: Path):
    """ArduPilot SITL (``vehicle`` 'copter' | 'plane') at ``home`` (lat, lon, alt MSL, heading deg)
    with serial0 on TCP (the test's control link) and serial1 sending to the companion's UDP port."""
    bin_dir = ardupilot_bin()
    ap = ardupilot_home_dir(bin_dir)
    if vehicle == "copter":
        exe, model, defaults = "arducopter", "+", ap / "Tools/autotest/default_params/copter.parm"
    else:
        exe, model, defaults = "arduplane", "plane", ap / "Tools/autotest/models/plane.parm"
    if not (bin_dir / exe).exists() or not defaults.exists():
        pytest.skip(f"{bin_dir / exe} or {defaults} is missing")
    instance = next(i for i in range(10) if _tcp_free(5760 + 10 * i))
    argv = [str(bin_dir / exe), "--model", model, "--defaults", str(defaults), f"-I{instance}", "--wipe",
            "--sim-address=127.0.0.1", "--home", ",".join(f"{v:.7f}" for v in home), "--speedup", f"{speedup:g}",
            "--serial0", "tcp:0", "--serial1", f"udpclient:127.0.0.1:{companion_port}", "--serial2", "none"]
    proc = Process(argv, workdir, workdir / f"ardu{vehicle}.log")
    with _controlled(proc, f"tcp:127.0.0.1:{5760 + 10 * instance}", ("SYS_STATUS", "GPS_RAW_INT")) as link:
        yield link, proc


@contextlib.contextmanager
def _controlled(proc: Process, conn: str, status_messages: tuple[str, ...]):
    """The control link to a started autopilot, with the streams the tests read; ends both."""
    link = None
    try:
        link = ControlLink(conn, timeout_s=60.0)
        for name in status_messages:
            link.interval(name, 2)
        link.interval("GLOBAL_POSITION_INT", 10)
        link.interval("HOME_POSITION", 1)
        yield link
    finally:
        if link is not None:
            link.close()
        proc.stop()


@contextlib.contextmanager
def px4_sih(workdir: Path, speed_factor: float = 1.0):
    """PX4 SITL with SIH (quadrotor) in a copy of its rootfs; GCS link on UDP 14550 (the
    test's control link), onboard link sending to UDP 14540 (the companion's)."""
    build = px4_build()
    root = workdir / "rootfs"
    shutil.copytree(build / "rootfs", root, symlinks=True, ignore=shutil.ignore_patterns(
        "parameters*", "dataman", "log", "*.ulg"))  # a clean start: no stored parameters or missions
    env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim")
    if speed_factor != 1.0:
        env["PX4_SIM_SPEED_FACTOR"] = f"{speed_factor:g}"
    if not all(_udp_free(p) for p in (14550, 14540, 18570, 14580)):
        pytest.skip("PX4's fixed UDP ports (14540, 14550, 18570, 14580) are in use")
    proc = Process([str(build / "bin" / "px4"), "-d", str(root)], root, workdir / "px4.log", env=env)
    with _controlled(proc, "udpin:127.0.0.1:14550", ("SYS_STATUS",)) as link:
        yield link, proc


def sleep_sim(link: ControlLink, seconds: float, timeout_s: float = 600.0) -> None:
    """Wait ``seconds`` of the autopilot's own time (time_boot_ms)."""
    t0 = link.wait("GLOBAL_POSITION_INT", 30).time_boot_ms
    link.wait("GLOBAL_POSITION_INT", timeout_s, lambda m: m.time_boot_ms >= t0 + seconds * 1000)
