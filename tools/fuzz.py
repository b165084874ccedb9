"""Fuzz the companion loop: hostile MAVLink frames fed to a flying Companion through a real link.

Run from the repository root::

    python -m tools.fuzz --frames 100000 --seed 1      # the full run (figures in docs/fuzzing.md)
    python -m tools.fuzz --frames 3000 --seed 7 --json out/fuzz.json

Set-up
------
* Airspace and graph: ``tools/fuzz.toml`` (the small test scenario of ``tests/scenarios.py``:
  1000 m x 800 m, a circle and an L-shaped building, 10 m margin), built by cpgplan.
* Autopilot: :class:`companion.sim.Simulator` (ArduCopter in GUIDED, armed, at 30 m), its EKF origin
  about 190 m south-west of the graph origin. It sends its normal stream (HEARTBEAT, GPS_GLOBAL_ORIGIN,
  GLOBAL_POSITION_INT and ATTITUDE once asked, COMMAND_ACK, PARAM_VALUE) over UDP to the companion's
  :class:`~companion.link.MavlinkLink` (``udpin`` on 127.0.0.1).
* Fuzzer: a second, plain UDP socket sending raw bytes (packed with pymavlink, not with the link's
  encoder) to the same link port, before and after each simulator step (so its frames land before and
  after the real ones).
* Lock step, every ``DT_S`` = 0.05 s: hostile datagrams, ``Simulator.step``, hostile datagrams,
  ``link.drain()``, every envelope to ``Companion.on_message``, then ``tick`` / ``after_tick`` when due.
  The companion's messages are not sent on UDP (the link answers whoever sent last, which would be the
  fuzzer): they are encoded with ``link.encode`` and handed to the simulator as received frames, so the
  truth follows them.

Invariants, checked at every step (a violation raises :class:`FuzzFailure` naming the seed, episode and
step; the run is deterministic, so the same command reproduces it)
-----------------------------------------------------------------------------------------------------
* no exception escapes ``on_message`` / ``tick`` / ``after_tick`` / ``link.encode``;
* every setpoint (SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, COMMAND_INT or COMMAND_LONG DO_REPOSITION)
  is finite, at the flight altitude (±0.5 m), inside the domain, outside every zone and its margin
  (0.05 m slack for float32 / degE7 rounding), judged by ``sitl_tests/oracle.py`` (zones parsed from the
  TOML with tomllib + shapely). The wire bytes are decoded with pymavlink. LOCAL_NED (north, east, down m
  about the EKF origin the autopilot last sent) is turned into lat/lon the way ArduCopter reads it
  (``companion.ap_location``, ArduPilot's Location arithmetic, which shares no code with
  ``companion.frames``; the companion runs with ``ned_model = "ardupilot"``), lat/lon into ENU m about the
  config origin with pymap3d. (With ``ned_model = "wgs84"`` the simulated ArduCopter lands 0.1-0.2 % of its
  distance from the EKF origin off every setpoint: a couple of metres, enough to keep it creeping along a
  margin edge, holding and replanning, for minutes.)
* ``Companion.ekf_origin`` is the last plausible GPS_GLOBAL_ORIGIN the autopilot sent (see below);
* ``Companion.state`` is a member of :class:`companion.core.State`;
* per episode (ARRIVED ends one after ``ARRIVED_TAIL_S`` more of fuzzing): ``clean`` and ``garbage``
  episodes arrive, and a garbage episode sends exactly the bytes a clean one does (``ignore`` and
  ``drop`` mean exactly that); ``implausible`` episodes end in HOLD with telemetry stale; when ARRIVED
  comes, the truth is within the target tolerance + 3 m of the target.

Cases and the behaviour they must produce
-----------------------------------------
"drop" = the link throws the bytes away and counts them in ``LinkStats``, or the companion drops the
message with a ``status`` event; "ignore" = no effect; "use" = taken as the autopilot's; "hold" = the
state machine holds (HOLD, hold setpoint outside every margin) and replans when the cause is gone.

====================  ======================================================================  ============
case                  frames                                                                  behaviour
====================  ======================================================================  ============
random_bytes          1-280 random bytes, half of them starting with a MAVLink start byte     drop
truncated             a valid frame cut short                                                 drop
bad_crc               a valid frame with a CRC byte changed                                   drop
bad_length            a valid frame with its payload length byte changed                      drop
bit_flip              a valid frame with 1-4 bits flipped anywhere                            drop
bad_flags             unknown MAVLink 2 incompat flags, or the signed flag and no signature   drop
unknown_id            a well-formed MAVLink 2 frame with a message id the dialect lacks       drop
empty_datagram        a zero-length UDP datagram                                              ignore [1]
mixed_datagram        garbage, frames from other senders and garbage in one datagram          ignore
other_ids             every modelled message, plausible or extreme, from other sys/comp ids   ignore
mavlink1              MAVLink 1 copies of the autopilot's heartbeat and position; others'     use/ignore
gpi_extreme           GLOBAL_POSITION_INT fields at 0 / min / max of their wire types         drop/hold
gpi_zero              lat = lon = 0 (no position estimate)                                    drop
gpi_alt_extreme       the true position at an altitude out of -1..50 km MSL, or just wrong    drop/use
gpi_hdg_unknown       the true position, hdg = 65535 (UINT16_MAX), velocity 0                 use [2]
gpi_velocity_extreme  the true position, vx/vy/vz at +-327.67 m/s                             use [3]
gpi_jump              a plausible position elsewhere: domain, zone, margin, up to 50 km       use/hold [4]
attitude_extreme      ATTITUDE with NaN / +-inf / extreme floats, any time_boot_ms            ignore/use
heartbeat_mode        the autopilot's HEARTBEAT in another mode (LOITER, RTL, ...), disarmed  hold [5]
heartbeat_kind        HEARTBEAT of another autopilot (PX4, ...) or vehicle (plane, GCS, ...)  ignore [6]
origin_reanchor       a new plausible GPS_GLOBAL_ORIGIN (<= 1 km away); the EKF re-anchored   re-anchor
origin_garbage        GPS_GLOBAL_ORIGIN lat = lon = 0, out of range, alt out of -1..10 km     ignore
origin_late           no GPS_GLOBAL_ORIGIN for the first 5-40 s (none sent: a schedule)       use [12]
param_garbage         PARAM_VALUE WPNAV_*, WP_LOITER_RAD, NAVL1_* NaN/inf/0/negative/huge     ignore [7]
command_ack_flood     5-40 COMMAND_ACKs, any command and result, in one datagram              use [8]
home_extreme          HOME_POSITION with fields at 0 / min / max, NaN / inf                   ignore
statustext_garbage    STATUSTEXT with random bytes and severities                             ignore
other_types           other dialect messages with random fields (the companion's own too)     ignore
replay                a frame the autopilot sent <= 3 s ago, byte for byte (same seq)         use [9]
seq_garbage           copies of the autopilot's last position / heartbeat, random seq         use
reboot                2-5 s of positions with time_boot_ms restarting at 0 (then a jump)      use [10]
gps_loss              2-6 s of positions with lat = lon = 0 (the real stream paused)          hold [11]
====================  ======================================================================  ============

[1] found by this fuzzer and fixed (fdf40e3): ``MavlinkLink._fill`` stopped reading at an empty datagram
    (the transport's read returned b"" for both "nothing waiting" and "empty datagram"), so the datagrams
    behind it waited for the next drain and two per drain grew the backlog without bound; the read now
    returns None for "nothing waiting" and ``_fill`` reads on past an empty one (regression test:
    ``tests/test_fuzz.py::test_empty_datagrams_do_not_hold_back_the_datagrams_behind_them``). The case keeps
    the low rate, and its absence from garbage episodes, chosen while the bug was open.
[2] the direction comes from ATTITUDE (if within 0.5 s), else the position is dropped (FrameError).
[3] the replan start is predicted ``planning_latency_s`` ahead (up to 16 m) along that velocity.
[4] taken until the next real position (one telemetry period): a replan from there, a hold at the nearest
    point outside the margin (until ``retry_s``), or, outside the domain, a blocked setpoint (none sent).
[5] hold until the next real HEARTBEAT; with ``request_mode`` / ``arm`` one DO_SET_MODE GUIDED / one arm
    (+ takeoff) request per flight.
[6] once 3 consecutive HEARTBEATs agreed on MAV_AUTOPILOT and MAV_TYPE, one naming another MAV_AUTOPILOT
    or MAV_TYPE is ignored (status event): firmware and frame do not change in flight, so it is another
    device on the target's ids (two vehicles with system id 1 on one router) or a corrupt frame. Before
    that it is used until the next real one (profile, control mode, mode numbering follow it), so a forged
    one at start-up can still send the one mode request in PX4 numbering (OFFBOARD = main mode 6, which
    ArduCopter reads as RTL). A forged HEARTBEAT of the same kind is "heartbeat_mode"; only MAVLink 2
    signing tells forged frames apart.
[7] outside ``companion.core.PARAM_RANGES`` (NaN, ±inf included): ignored with an event; a plausible value
    is used when it is the first for its name (early ones can beat the autopilot's answer).
[8] matched to the pending telemetry requests in order; a refusal switches that stream to
    REQUEST_DATA_STREAM; the flight is not affected.
[9] sequence numbers and time_boot_ms are not ordered on: the last received message wins; an old position
    moves the pose back until the next one (one telemetry period); an old GPS_GLOBAL_ORIGIN re-anchors.
[10] time_boot_ms is not checked for monotonicity (staleness is measured on the receive time): no hold.
[11] each is dropped; after ``stale_telemetry_s`` without a position the loop holds at the last setpoint,
    and replans when real positions return. (Meanwhile only cases that carry no usable position are drawn:
    staleness is judged on receive time, so replayed or copied old positions would keep a frozen pose
    "fresh" - one more thing only signing can stop.)
[12] SET_POSITION_TARGET_GLOBAL_INT setpoints (no EKF origin needed) until the origin comes (the companion
    asks for it every 2 s), LOCAL_NED about it from then on.

Not a case, a limit found by this fuzzer and narrowed (43ff8ed): one forged position within
``target_tolerance_m`` of the target made the state machine ARRIVED (terminal), so the vehicle flew to the
target in a straight line; an arrival now needs ``ARRIVAL_SAMPLES`` (2) positions in a row within the
tolerance (``tests/test_safety.py::test_one_forged_position_at_the_target_is_not_an_arrival``). Two forged
positions in a row still would, which only MAVLink 2 signing (``--signing-key``) stops: ``gpi_jump`` keeps
``JUMP_TARGET_CLEAR_M`` away from the target, and an ARRIVED episode must have its truth at the target.

"Plausible" GPS_GLOBAL_ORIGIN (the fuzzer's own statement of the rule it checks): not lat = lon = 0,
|lat| <= 90°, |lon| <= 180°, altitude -1000..10000 m MSL. Each delivered plausible one from the
autopilot re-anchors both the truth's EKF and what the fuzzer expects the companion to use.

Episodes (regimes), cycled in ``REGIME_CYCLE`` order until ``frames`` hostile frames have been sent:
``clean`` (no hostile frames: the reference), ``garbage`` (only drop / ignore cases), ``mixed`` (every
case, windows and re-anchors at random times), ``implausible`` (after 10 s of flight the real positions
stop for good and implausible ones come at 20 Hz, with garbage).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import importlib.util
import json
import math
import re
import socket
import sys
import time
import traceback
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pymap3d

from companion import link as L  # first: sets MAVLINK20 / the dialect before pymavlink is imported
from companion import ap_location as AL
from companion import messages as M
from companion.core.base import State
from companion.core.loop import Companion
from companion.settings import CompanionSettings
from companion.sim.simulator import SimConfig, Simulator
from cpgplan.graph.build import build_graph
from cpgplan.config import load_config
from cpgplan.geodesy import GeoOrigin
from cpgplan.query.planner import Planner
from pymavlink.dialects.v10 import ardupilotmega as mav1
from pymavlink.dialects.v20 import ardupilotmega as mav2

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "tools" / "fuzz.toml"
DT_S = 0.05  # lock-step period, s (the telemetry comes at 20 Hz)
SYS, COMP = 1, 1  # the autopilot's ids (the companion's target)
COMPANION_IDS = (1, M.MAV_COMP_ID_ONBOARD_COMPUTER)
FLIGHT_UP_M = 30.0  # the simulator's start altitude above its home (the graph origin's altitude), m
EKF_ORIGIN = GeoOrigin(47.3960, 8.5440, 401.5)  # the autopilot's first EKF origin, ~190 m SW of the graph's
ALT_TOL_M = 0.5  # setpoint altitude vs the flight altitude, m
MARGIN_SLACK_M = 0.05  # float32 LOCAL_NED / degE7 rounding, m
ARRIVE_SLACK_M = 3.0  # an ARRIVED episode's truth is within target_tolerance_m + this of the target, m
JUMP_TARGET_CLEAR_M = 50.0  # gpi_jump positions keep this far from the target (module notes), m
EPISODE_CAP_S = 300.0  # simulated seconds an episode may last
ARRIVED_TAIL_S = 5.0  # simulated seconds of fuzzing after arrival
IMPLAUSIBLE_AFTER_S = 10.0  # implausible regime: the real positions stop this long after take-over of the loop
IMPLAUSIBLE_FOR_S = 10.0
REGIME_CYCLE = ("mixed", "garbage", "mixed", "implausible", "mixed")
RATE_PER_STEP = 6.0  # mean hostile frames per lock-step (Poisson)
MAX_DATAGRAMS_PER_STEP = 64  # well below the link's 256 per drain and the socket buffer
OTHER_IDS = ((1, 0), (1, 2), (1, 154), (1, 191), (1, 250), (2, 1), (3, 1), (0, 0), (255, 190), (254, 1))
INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
              "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
              "uint64_t": (0, 2**64 - 1)}
FLOAT_SPECIALS = (0.0, -0.0, math.nan, math.inf, -math.inf, 3.4028234e38, -3.4028234e38, 1e-45, 1e-38)
PARAM_NAMES = ("WPNAV_SPEED", "WPNAV_ACCEL", "WP_LOITER_RAD", "NAVL1_PERIOD", "NAVL1_DAMPING")
# plausible values the fuzzer may send, so that flights still finish (autopilot units)
PARAM_PLAUSIBLE = {"WPNAV_SPEED": (300.0, 2000.0), "WPNAV_ACCEL": (100.0, 500.0), "WP_LOITER_RAD": (-300.0, 300.0),
                   "NAVL1_PERIOD": (5.0, 30.0), "NAVL1_DAMPING": (0.6, 1.0)}
ORIGIN_ALT_RANGE_M = (-1000.0, 10000.0)


@dataclass(frozen=True)
class Case:
    name: str
    behaviour: str  # as in the module table
    weight: float  # relative frequency per step (0: scheduled, see _EpisodeState)
    # the regimes drawing it per step: g(arbage) only for cases that must leave the companion's output
    # unchanged, i(mplausible) only for cases that cannot hand the companion a usable position
    regimes: str = "m"
    position: bool = False  # a position from the target: only once the companion has a real one


CASES = (
    Case("random_bytes", "drop", 6, "gmi"),
    Case("truncated", "drop", 5, "gmi"),
    Case("bad_crc", "drop", 5, "gmi"),
    Case("bad_length", "drop", 4, "gmi"),
    Case("bit_flip", "drop", 5, "gmi"),
    Case("bad_flags", "drop", 3, "gmi"),
    Case("unknown_id", "drop", 3, "gmi"),
    Case("empty_datagram", "ignore [1]", 0.3, "mi"),
    Case("mixed_datagram", "ignore", 3, "gmi"),
    Case("other_ids", "ignore", 6, "gmi"),
    Case("mavlink1", "use/ignore", 3),
    Case("gpi_extreme", "drop/hold", 3, position=True),
    Case("gpi_zero", "drop", 3, "mi", position=True),
    Case("gpi_alt_extreme", "drop/use", 2, position=True),
    Case("gpi_hdg_unknown", "use [2]", 2, position=True),
    Case("gpi_velocity_extreme", "use [3]", 1, position=True),
    Case("gpi_jump", "use/hold [4]", 0.4, position=True),
    Case("attitude_extreme", "ignore/use", 3, "mi"),
    Case("heartbeat_mode", "hold [5]", 0.06),
    Case("heartbeat_kind", "ignore [6]", 0.06),
    Case("origin_reanchor", "re-anchor", 0.0),  # scheduled, not drawn per step
    Case("origin_garbage", "ignore", 2, "mi"),
    Case("origin_late", "use [12]", 0.0),  # scheduled: the autopilot announces no EKF origin at first
    Case("param_garbage", "ignore [7]", 3, "mi"),
    Case("command_ack_flood", "use [8]", 1, "mi"),
    Case("home_extreme", "ignore", 1, "mi"),
    Case("statustext_garbage", "ignore", 3, "gmi"),
    Case("other_types", "ignore", 5, "gmi"),
    Case("replay", "use [9]", 3),
    Case("seq_garbage", "use", 2),
    Case("reboot", "use [10]", 0.0),  # scheduled windows
    Case("gps_loss", "hold [11]", 0.0),
)
CASE_BY_NAME = {c.name: c for c in CASES}
REGIMES = ("clean", "garbage", "mixed", "implausible")


class FuzzFailure(AssertionError):
    """An invariant broke; the message names seed, episode and step (the run is deterministic)."""


# ---------------------------------------------------------------- the world: config, graph, oracle


def _load_oracle():
    """``sitl_tests/oracle.py`` (not a package): the zone check that shares nothing with cpgplan."""
    name = "_fuzz_oracle"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, ROOT / "sitl_tests" / "oracle.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


@dataclass(frozen=True)
class World:
    config: object  # cpgplan PlannerConfig
    graph: object  # CoreGraph
    zones: object  # oracle.Zones (ENU m about the config origin)


@lru_cache(maxsize=2)
def load_world(config_path: str = str(CONFIG)) -> World:
    """The config, its graph (built in this process) and the independent zone oracle."""
    cfg = load_config(config_path)
    graph, _ = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, cfg.arcs, workers=1)
    return World(cfg, graph, _load_oracle().read_zones(Path(config_path)))


def settings() -> CompanionSettings:
    """The companion under test: defaults, plus asking for the mode and arming (more code paths), and
    ArduPilot's LOCAL_NED model pinned (``auto`` would follow a forged PX4 HEARTBEAT; the oracle decodes
    LOCAL_NED the ArduPilot way)."""
    return CompanionSettings(request_mode=True, arm=True, takeoff_alt_m=FLIGHT_UP_M, ned_model="ardupilot")


def plausible_origin(lat_e7: int, lon_e7: int, alt_mm: int) -> bool:
    """The GPS_GLOBAL_ORIGIN rule this fuzzer checks (module notes), written independently of frames.py."""
    lo, hi = ORIGIN_ALT_RANGE_M
    return (not (lat_e7 == 0 and lon_e7 == 0)) and abs(lat_e7) <= 900_000_000 and abs(lon_e7) <= 1_800_000_000 \
        and lo <= alt_mm / 1000.0 <= hi


# ---------------------------------------------------------------- the setpoint oracle


@dataclass
class SetpointCheck:
    """Decodes the companion's wire bytes with pymavlink and judges every position target."""

    zones: object  # oracle.Zones
    flight_up_m: float | None = None  # ENU up (m, about the config origin) every setpoint must have
    checked: int = 0
    kinds: collections.Counter = field(default_factory=collections.Counter)  # judged targets by message name
    min_margin_m: float = math.inf  # the closest a setpoint came to a zone, m

    def __post_init__(self):
        self._parser = mav2.MAVLink(None)

    def check(self, raw: bytes, ekf_origin: GeoOrigin | None) -> str | None:
        """None if ``raw`` (one frame the companion sends) is acceptable, else what is wrong."""
        try:
            m = self._parser.decode(bytearray(raw))
        except Exception as e:  # noqa: BLE001 - the companion produced bytes pymavlink cannot read
            return f"pymavlink cannot decode the companion's frame {raw.hex()}: {e}"
        name = m.get_type()
        floats = [getattr(m, f) for f, t in zip(m.fieldnames, m.fieldtypes) if t in ("float", "double")]
        if name == "SET_POSITION_TARGET_LOCAL_NED":
            if not all(math.isfinite(v) for v in floats):
                return f"non-finite field in {m}"
            if m.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
                return f"LOCAL_NED setpoint in frame {m.coordinate_frame}"
            if ekf_origin is None:
                return "LOCAL_NED setpoint before any plausible GPS_GLOBAL_ORIGIN was sent"
            if m.type_mask & M.TYPEMASK_POS_IGNORE == M.TYPEMASK_POS_IGNORE:
                return None
            # ArduCopter: a north/east offset from the EKF origin in its Location arithmetic, up = origin - z
            lat_e7, lon_e7 = AL.offset((round(ekf_origin.lat_deg * 1e7), round(ekf_origin.lon_deg * 1e7)), m.x, m.y)
            return self._judge(name, lat_e7 / 1e7, lon_e7 / 1e7, ekf_origin.alt_m - m.z)
        if name == "SET_POSITION_TARGET_GLOBAL_INT":
            if not all(math.isfinite(v) for v in floats):
                return f"non-finite field in {m}"
            alt = self._msl(m.alt, m.coordinate_frame)
            if alt is None:
                return f"GLOBAL_INT setpoint in frame {m.coordinate_frame}"
            if m.type_mask & M.TYPEMASK_POS_IGNORE == M.TYPEMASK_POS_IGNORE:
                return None
            return self._judge(name, m.lat_int / 1e7, m.lon_int / 1e7, alt)
        if name == "COMMAND_INT" and m.command == M.MAV_CMD_DO_REPOSITION:
            if not all(math.isfinite(v) for v in (m.param1, m.param2, m.param3, m.z)):  # param4 NaN: keep yaw
                return f"non-finite field in {m}"
            alt = self._msl(m.z, m.frame)
            if alt is None:
                return f"DO_REPOSITION in frame {m.frame}"
            return self._judge(name, m.x / 1e7, m.y / 1e7, alt)
        if name == "COMMAND_LONG" and m.command == M.MAV_CMD_DO_REPOSITION:
            if not all(math.isfinite(v) for v in (m.param1, m.param2, m.param3, m.param5, m.param6, m.param7)):
                return f"non-finite field in {m}"
            return self._judge(name, m.param5, m.param6, m.param7 + self.zones.alt0)  # relative to home
        if name in ("COMMAND_LONG", "COMMAND_INT") and not all(
                math.isfinite(v) for v in (m.param1, m.param2, m.param3)):
            return f"non-finite parameter in {m}"
        return None

    def _msl(self, alt: float, frame: int) -> float | None:
        if frame in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL):
            return alt
        if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            return alt + self.zones.alt0  # home is at the config origin's altitude
        return None

    def _judge(self, name: str, lat: float, lon: float, alt: float) -> str | None:
        z = self.zones
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt, z.lat0, z.lon0, z.alt0)
        xy = np.array([[float(e), float(n)]])
        self.checked += 1
        self.kinds[name] += 1
        where = f"{name} at ENU ({float(e):.2f}, {float(n):.2f}, {float(u):.2f}) m"
        if not np.all(np.isfinite(xy)) or not math.isfinite(float(u)):
            return f"{where}: not finite"
        if bool(z.inside(xy)[0]):
            return f"{where}: inside a zone or outside the domain"
        d = float(z.distance(xy)[0])
        self.min_margin_m = min(self.min_margin_m, d)
        if d < z.margin_m - MARGIN_SLACK_M:
            return f"{where}: {d:.2f} m from a zone, inside its {z.margin_m} m margin"
        if self.flight_up_m is not None and abs(float(u) - self.flight_up_m) > ALT_TOL_M:
            return f"{where}: not at the flight altitude {self.flight_up_m:.2f} m"
        return None


# ---------------------------------------------------------------- the autopilot side


class _Relay:
    """The simulator's link: its own sends go out on UDP (their bytes remembered, so that a mutated frame
    that passed the CRC can be told from a real one), and the companion's messages are handed to it
    here as received envelopes (the fuzzer sends nothing of the companion's on UDP)."""

    def __init__(self, link: L.MavlinkLink):
        self._link = link
        self.inbox: list[M.Envelope] = []
        self.sent_raw: set[bytes] = set()
        self.hide_origin = False  # origin_late: the autopilot has no EKF origin to announce yet

    def send(self, msg) -> bytes:
        if self.hide_origin and isinstance(msg, M.GpsGlobalOrigin):
            return b""
        raw = self._link.send(msg)
        self.sent_raw.add(raw)
        return raw

    def drain(self) -> list[M.Envelope]:
        out = self._link.drain() + self.inbox
        self.inbox = []
        return out

    def __getattr__(self, name):  # wait_readable, close, local_address, ...
        return getattr(self._link, name)


class FuzzAutopilot(Simulator):
    """The simulator, whose EKF can be re-anchored mid-flight (what an EKF origin reset does: the
    autopilot's LOCAL_NED frame moves with its GPS_GLOBAL_ORIGIN)."""

    def reanchor(self, origin: GeoOrigin) -> None:
        if not hasattr(self, "_ekf_origin_e7"):
            raise RuntimeError("companion.sim.Simulator no longer keeps _ekf_origin_e7: update FuzzAutopilot")
        self.ekf_origin = origin
        self._ekf_origin_e7 = (round(origin.lat_deg * 1e7), round(origin.lon_deg * 1e7))


# ---------------------------------------------------------------- frame generators


def _clamp_int(v: float, ftype: str) -> int:
    lo, hi = INT_RANGES[ftype]
    return int(max(lo, min(hi, round(v))))


class Frames:
    """Builds hostile frames (wire bytes, packed by pymavlink) from a seeded generator."""

    def __init__(self, rng: np.random.Generator, origin: GeoOrigin):
        self.rng = rng
        self.origin = origin  # the graph / config origin
        self._mav2: dict[tuple[int, int], object] = {}
        self._mav1: dict[tuple[int, int], object] = {}
        self.other_classes = [c for c in mav2.mavlink_map.values()
                              if c.msgname not in ("GLOBAL_POSITION_INT", "GPS_GLOBAL_ORIGIN", "HEARTBEAT",
                                                   "ATTITUDE", "HOME_POSITION", "COMMAND_ACK", "PARAM_VALUE",
                                                   "STATUSTEXT", "BAD_DATA", "UNKNOWN")]
        self.other_classes.sort(key=lambda c: c.id)
        self.modelled_classes = [getattr(mav2, f"MAVLink_{n.lower()}_message") for n in
                                 ("HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "GPS_GLOBAL_ORIGIN", "HOME_POSITION",
                                  "COMMAND_ACK", "PARAM_VALUE", "STATUSTEXT", "SET_POSITION_TARGET_LOCAL_NED",
                                  "SET_POSITION_TARGET_GLOBAL_INT", "COMMAND_LONG", "COMMAND_INT", "SET_MODE")]
        self.unknown_ids = sorted(set(range(0, 1 << 15, 7)) - set(mav2.mavlink_map))
        self.v1_classes = {c.msgname: c for c in mav1.mavlink_map.values()}

    # -- packing
    def pack(self, msg, src=(SYS, COMP), seq: int | None = None) -> bytes:
        mav = self._mav2.get(src)
        if mav is None:
            mav = self._mav2[src] = mav2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        mav.seq = int(self.rng.integers(256)) if seq is None else seq % 256
        return bytes(msg.pack(mav))

    def pack1(self, msg, src=(SYS, COMP)) -> bytes:
        mav = self._mav1.get(src)
        if mav is None:
            mav = self._mav1[src] = mav1.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        mav.seq = int(self.rng.integers(256))
        return bytes(msg.pack(mav))

    # -- field values
    def value(self, ftype: str, extreme: bool):
        rng = self.rng
        if ftype in ("float", "double"):
            if extreme or rng.random() < 0.3:
                return FLOAT_SPECIALS[int(rng.integers(len(FLOAT_SPECIALS)))]
            return float(rng.normal(0.0, 10.0 ** rng.integers(0, 8)))
        if ftype == "char":
            return bytes(rng.integers(0, 256, size=1, dtype=np.uint8))
        lo, hi = INT_RANGES.get(ftype, (0, 255))
        if extreme or rng.random() < 0.3:
            return (0, lo, hi)[int(rng.integers(3))]
        return int(rng.integers(lo, hi, endpoint=True, dtype=np.int64)) if hi < 2**63 \
            else int(rng.integers(0, 2**63 - 1, dtype=np.int64))

    def random_message(self, cls, extreme: bool = False):
        """An instance of pymavlink class ``cls`` with every field random (``extreme``: 0 / min / max / specials)."""
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        vals = []
        for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
            n = lengths[name]
            if ftype == "char":
                k = int(self.rng.integers(0, max(n, 1) + 1))
                vals.append(bytes(self.rng.integers(0, 256, size=k, dtype=np.uint8)))
            elif n:
                vals.append([self.value(ftype, extreme) for _ in range(n)])
            else:
                vals.append(self.value(ftype, extreme))
        return cls(*vals)

    def garbage(self, lo: int = 1, hi: int = 280) -> bytes:
        b = bytearray(self.rng.integers(0, 256, size=int(self.rng.integers(lo, hi + 1)), dtype=np.uint8).tobytes())
        if b and self.rng.random() < 0.5:
            b[0] = 0xFD if self.rng.random() < 0.5 else 0xFE
        return bytes(b)

    def any_valid(self, src=None) -> bytes:
        """A valid MAVLink 2 frame of a random modelled or other type, from ``src`` (default: a random sender)."""
        rng = self.rng
        src = src or (OTHER_IDS[int(rng.integers(len(OTHER_IDS)))] if rng.random() < 0.5 else (SYS, COMP))
        pool = self.modelled_classes if rng.random() < 0.7 else self.other_classes
        return self.pack(self.random_message(pool[int(rng.integers(len(pool)))], extreme=rng.random() < 0.5), src)

    # -- the autopilot's messages from the truth (pymap3d, about the config origin)
    def truth_gpi(self, st, time_boot_ms: int, **override):
        lat, lon, alt = pymap3d.enu2geodetic(st.east_m, st.north_m, st.up_m, self.origin.lat_deg, self.origin.lon_deg,
                                             self.origin.alt_m)
        f = dict(time_boot_ms=int(time_boot_ms) % 2**32, lat=round(float(lat) * 1e7), lon=round(float(lon) * 1e7),
                 alt=round(float(alt) * 1000), relative_alt=round(st.up_m * 1000),
                 vx=_clamp_int(st.v_north_mps * 100, "int16_t"), vy=_clamp_int(st.v_east_mps * 100, "int16_t"),
                 vz=_clamp_int(-st.v_up_mps * 100, "int16_t"),
                 hdg=int(round(math.degrees(math.pi / 2 - st.psi) * 100)) % 36000)
        f.update(override)
        return mav2.MAVLink_global_position_int_message(**f)

    def truth_attitude(self, st, time_boot_ms: int):
        yaw = math.remainder(math.pi / 2 - st.psi, 2 * math.pi)
        return mav2.MAVLink_attitude_message(int(time_boot_ms) % 2**32, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)

    def enu_e7(self, east_m: float, north_m: float, up_m: float = 0.0) -> tuple[int, int, int]:
        lat, lon, alt = pymap3d.enu2geodetic(east_m, north_m, up_m, self.origin.lat_deg, self.origin.lon_deg,
                                             self.origin.alt_m)
        return round(float(lat) * 1e7), round(float(lon) * 1e7), round(float(alt) * 1000)


# ---------------------------------------------------------------- results


@dataclass
class EpisodeResult:
    index: int
    regime: str
    final_state: str
    reason: str  # the last state event's text
    sim_s: float
    steps: int
    hostile_frames: int
    real_frames: int  # frames the simulator sent
    sent: int  # messages the companion sent
    setpoints: int  # position targets among them, judged by the oracle
    origin_late_s: float  # the autopilot announced its EKF origin only after this, s (0: at boot)
    replans: int
    reanchors: int
    accidental: int  # mutated frames from the target that passed the CRC (then delivered)
    accidental_types: dict  # ... by message type
    identical_to_clean: bool | None  # garbage regime: byte-identical output to the clean flight
    arrived_truth_m: float | None  # the truth's distance to the target when ARRIVED came, m
    final_truth_m: float  # ... at the end of the episode, m
    truth_in_zone: int  # truth samples (one per step) inside a zone or outside the domain
    truth_in_margin: int  # ... within the margin of a zone
    setpoint_kinds: dict  # judged position targets by message name
    events: dict = field(default_factory=dict)  # companion event counts by kind / text head
    link: dict = field(default_factory=dict)  # LinkStats at the end


@dataclass
class RunResult:
    seed: int
    frames_target: int
    wall_s: float = 0.0
    episodes: list = field(default_factory=list)
    case_frames: collections.Counter = field(default_factory=collections.Counter)
    min_margin_m: float = math.inf

    @property
    def hostile_frames(self) -> int:
        return sum(e.hostile_frames for e in self.episodes)

    def summary(self) -> dict:
        link = collections.Counter()
        events = collections.Counter()
        for e in self.episodes:
            link.update(e.link)
            events.update(e.events)
        return {
            "seed": self.seed, "frames_target": self.frames_target, "hostile_frames": self.hostile_frames,
            "real_frames": sum(e.real_frames for e in self.episodes), "wall_s": round(self.wall_s, 1),
            "sim_s": round(sum(e.sim_s for e in self.episodes), 1), "steps": sum(e.steps for e in self.episodes),
            "setpoints_checked": sum(e.setpoints for e in self.episodes),
            "min_setpoint_distance_to_zone_m": round(self.min_margin_m, 2),
            "final_states": dict(collections.Counter(f"{e.regime}: {e.final_state}" for e in self.episodes)),
            "cases": dict(sorted(self.case_frames.items())),
            "link": dict(link), "events": dict(sorted(events.items())),
            "episodes": [dataclasses.asdict(e) for e in self.episodes],
        }


# ---------------------------------------------------------------- the fuzzer


class Fuzzer:
    """One seeded run: episodes of lock-step flight with hostile frames (see the module notes)."""

    def __init__(self, seed: int, world: World | None = None, rate_per_step: float = RATE_PER_STEP,
                 cap_s: float = EPISODE_CAP_S):
        self.seed = seed
        self.cap_s = cap_s
        self.world = world or load_world()
        self.rng = np.random.default_rng(seed)
        self.rate = rate_per_step
        self.origin = self.world.graph.airspace.origin
        self.frames = Frames(self.rng, self.origin)
        self._clean_output: list[bytes] | None = None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self.check = SetpointCheck(self.world.zones)

    def close(self) -> None:
        self._sock.close()

    # -- the run
    def run(self, frames: int, regimes=None, max_episodes: int | None = None, progress=None,
            schedule: list | None = None) -> RunResult:
        """Episodes in ``regimes`` order (default ``REGIME_CYCLE``, cycled) until ``frames`` hostile frames
        were sent (and at least one episode ran), or ``max_episodes``. ``schedule``: (start s, case,
        duration s) events for every mixed episode in place of the random ones (origin_reanchor, reboot,
        gps_loss)."""
        res = RunResult(self.seed, frames)
        t0 = time.perf_counter()
        cycle = tuple(regimes or REGIME_CYCLE)
        i = 0
        while (res.hostile_frames < frames or i == 0) and (max_episodes is None or i < max_episodes):
            ep = self.episode(cycle[i % len(cycle)], i, res.case_frames, schedule=schedule)
            res.episodes.append(ep)
            if progress is not None:
                progress(ep, res)
            i += 1
        res.wall_s = time.perf_counter() - t0
        res.min_margin_m = self.check.min_margin_m
        return res

    def clean_output(self) -> list[bytes]:
        """What the companion sends in a flight without hostile frames (computed once)."""
        if self._clean_output is None:
            out: list[bytes] = []
            self.episode("clean", -1, collections.Counter(), output=out)
            self._clean_output = out
        return self._clean_output

    # -- one episode
    def episode(self, regime: str, index: int, case_frames: collections.Counter,
                output: list[bytes] | None = None, schedule: list | None = None) -> EpisodeResult:
        if regime not in REGIMES:
            raise ValueError(f"unknown regime {regime!r}; use one of {', '.join(REGIMES)}")
        w = self.world
        q = w.config.queries[0]
        clock = {"t": 0}
        link = L.open_link("udpin:127.0.0.1:0", clock=lambda: clock["t"], target_system=SYS, target_component=COMP)
        addr = link.local_address
        sim = FuzzAutopilot.open(f"udpout:127.0.0.1:{addr[1]}", SimConfig(
            vehicle="copter", origin=self.origin, ekf_origin=EKF_ORIGIN, start_east_m=q.start.east_m,
            start_north_m=q.start.north_m, start_heading_deg=q.start.heading_deg, start_alt_m=FLIGHT_UP_M,
            streams="requested", position_rate_hz=20.0))
        relay = _Relay(sim.link)
        sim.link = relay
        comp = Companion(Planner(w.graph), q.goal, settings())
        st = _EpisodeState(regime, index, self.rng, sim, relay, (q.goal.east_m, q.goal.north_m), self.cap_s)
        if schedule is not None and regime == "mixed":
            st.schedule = sorted(schedule)
        self.check.flight_up_m = None
        st.checked0, st.kinds0 = self.check.checked, collections.Counter(self.check.kinds)
        out = [] if output is None else output
        try:
            return self._fly(st, comp, link, sim, relay, addr, clock, case_frames, out)
        finally:
            sim.close()
            link.close()

    def _fly(self, st, comp, link, sim, relay, addr, clock, case_frames, out) -> EpisodeResult:
        rng = self.rng
        track = []
        expected_origin: GeoOrigin | None = None
        recent = collections.deque(maxlen=120)  # (t_ns, raw) of frames from the target: for replays
        intended = set()  # raw frames from the target the fuzzer meant to be valid
        last_gpi = last_hb = None  # the autopilot's last position / heartbeat (pymavlink-free: our dataclasses)
        accidental = seq_out = 0
        hostile = 0
        sim.step(0.0)
        while True:
            t_s = sim.t_s + DT_S
            # ---- what the fuzzer sends this step
            plan = st.plan_step(self, comp, t_s, last_gpi, last_hb, recent) if st.regime != "clean" else []
            pre, post = [], []
            for case, data, valid in plan:
                case_frames[case] += 1
                hostile += 1
                if valid:
                    intended.update(_frames_of(data))
                (pre if rng.random() < 0.5 else post).append(data)
            for data in pre:
                self._sock.sendto(data, addr)
            sim.step(DT_S)
            clock["t"] = t_ns = int(round(sim.t_s * 1e9))
            for data in post:
                self._sock.sendto(data, addr)
            window = st.window_frames(self, sim)
            for case, data in window:
                case_frames[case] += 1
                hostile += 1
                intended.add(data)
                self._sock.sendto(data, addr)
            # ---- the companion's side of the loop
            where = f"t = {sim.t_s:.2f} s"
            envs = link.drain()
            for env in envs:
                if env.from_target:
                    if env.raw not in relay.sent_raw and env.raw not in intended:
                        accidental += 1
                        st.accidental_types[type(env.msg).__name__ if not isinstance(env.msg, M.Unmodelled)
                                            else env.msg.name] += 1
                    recent.append((t_ns, env.raw))
                    msg = env.msg
                    if isinstance(msg, M.GpsGlobalOrigin) and plausible_origin(msg.latitude, msg.longitude,
                                                                                 msg.altitude):
                        new = GeoOrigin(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
                        if new != sim.ekf_origin:
                            sim.reanchor(new)
                            st.reanchors += 1
                        expected_origin = new
                    elif isinstance(msg, M.GlobalPositionInt) and env.raw in relay.sent_raw:
                        last_gpi = msg
                        if self.check.flight_up_m is None:
                            e, n, u = pymap3d.geodetic2enu(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0,
                                                           self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m)
                            self.check.flight_up_m = float(u)
                    elif isinstance(msg, M.Heartbeat) and env.raw in relay.sent_raw:
                        last_hb = msg
                self._guard(st, where, "on_message", comp.on_message, env)
            if comp.ekf_origin != expected_origin and not _same_origin(comp.ekf_origin, expected_origin):
                self._fail(st, where, f"the companion's EKF origin is {comp.ekf_origin}, the autopilot's last "
                                      f"plausible GPS_GLOBAL_ORIGIN was {expected_origin}")
            if self._guard(st, where, "due", comp.due, t_ns):
                for phase in ("tick", "after_tick"):
                    msgs = self._guard(st, where, phase, getattr(comp, phase), t_ns)
                    for m in msgs:
                        raw = self._guard(st, where, f"link.encode({type(m).__name__})", L.encode, m,
                                          src_system=COMPANION_IDS[0], src_component=COMPANION_IDS[1], seq=seq_out)
                        seq_out += 1
                        problem = self.check.check(raw, expected_origin)
                        if problem:
                            self._fail(st, where, f"{phase} sent {m}: {problem}")
                        out.append(L.encode(m, src_system=COMPANION_IDS[0], src_component=COMPANION_IDS[1], seq=0))
                        frame = L.decode_frames(raw).frames[0]
                        relay.inbox.append(M.Envelope(frame.msg, frame.src_system, frame.src_component, t_ns, raw))
                        st.sent += 1
            if not isinstance(comp.state, State):
                self._fail(st, where, f"state {comp.state!r} is not a companion.core.State")
            s = sim.state
            track.append((s.east_m, s.north_m))
            st.steps += 1
            if st.done(comp, sim.t_s):
                break
        return self._result(st, comp, link, sim, track, hostile, accidental, out, relay)

    def _result(self, st, comp, link, sim, track, hostile, accidental, out, relay) -> EpisodeResult:
        z = self.world.zones
        xy = np.array(track)
        in_zone = int(z.inside(xy).sum())
        in_margin = int((z.distance(xy) < z.margin_m).sum())
        states = [e for e in comp.events if e.kind == "state"]
        reason = states[-1].text if states else ""
        events = collections.Counter(_event_key(e) for e in comp.events)
        judged, kinds = self.check.checked - st.checked0, dict(self.check.kinds - st.kinds0)
        identical = None
        if st.regime == "garbage":  # (the clean flight, run once, is judged too but not counted here)
            identical = out == self.clean_output() if accidental == 0 else None
        res = EpisodeResult(st.index, st.regime, comp.state.value, reason, round(sim.t_s, 2), st.steps, hostile,
                            len(relay.sent_raw), st.sent, judged,
                            round(st.origin_late_s, 2), comp.replans, st.reanchors, accidental,
                            dict(st.accidental_types), identical,
                            None if st.arrived_truth_m is None else round(st.arrived_truth_m, 2),
                            round(math.hypot(sim.state.east_m - comp.target.east_m,
                                             sim.state.north_m - comp.target.north_m), 2),
                            in_zone, in_margin, kinds, dict(events),
                            {k: v for k, v in dataclasses.asdict(link.stats).items() if v})
        self._judge_episode(st, comp, sim, res)
        return res

    def _judge_episode(self, st, comp, sim, res: EpisodeResult) -> None:
        where = f"end of episode, t = {sim.t_s:.2f} s"
        if st.arrived_truth_m is not None and st.arrived_truth_m > comp.s.target_tolerance_m + ARRIVE_SLACK_M:
            self._fail(st, where, f"ARRIVED with the vehicle {st.arrived_truth_m:.1f} m from the target")
        if st.regime in ("clean", "garbage") and comp.state is not State.ARRIVED:
            self._fail(st, where, f"a {st.regime} flight ended {comp.state.value}: {res.reason}")
        if st.regime == "garbage" and res.identical_to_clean is False:
            self._fail(st, where, "the garbage flight's output differs from the clean flight's")
        if st.regime in ("clean", "garbage") and res.truth_in_zone:
            self._fail(st, where, f"the vehicle was inside a zone at {res.truth_in_zone} steps")
        if st.regime == "implausible" and (comp.state is not State.HOLD or "stale" not in res.reason):
            self._fail(st, where, f"implausible positions: ended {comp.state.value} ({res.reason}), not a stale hold")

    # -- failures
    def _guard(self, st, where, what, fn, *args, **kw):
        try:
            return fn(*args, **kw)
        except Exception as e:  # noqa: BLE001 - any escaping exception is the finding
            self._fail(st, where, f"{what} raised {type(e).__name__}: {e}\n{traceback.format_exc()}", cause=e)

    def _fail(self, st, where, text, cause=None):
        raise FuzzFailure(f"seed {self.seed}, episode {st.index} ({st.regime}), step {st.steps} ({where}), "
                          f"last cases {st.last_cases}: {text}\nreproduce: python -m tools.fuzz --seed {self.seed} "
                          f"--frames <the same count>") from cause


def _same_origin(a: GeoOrigin | None, b: GeoOrigin | None) -> bool:
    if a is None or b is None:
        return a is b
    return abs(a.lat_deg - b.lat_deg) < 1e-12 and abs(a.lon_deg - b.lon_deg) < 1e-12 and abs(a.alt_m - b.alt_m) < 1e-9


def _frames_of(data: bytes) -> list[bytes]:
    """The valid frames in one datagram (as the link would find them), for the intended-frame set."""
    return [f.raw for f in L.decode_frames(data).frames]


def _event_key(e) -> str:
    """A companion event without its numbers and details, so that counts group by what happened."""
    if e.kind == "replan":
        return f"replan ({e.data.get('trigger')}): {e.data.get('status')}"
    if e.kind == "state":
        return f"state {e.data['from']} -> {e.data['to']}: {_mask(e.data['reason'])}"
    text = e.text
    if e.kind != "mode" or text.startswith("cannot"):
        text = text.split(":")[0]
    return f"{e.kind}: {_mask(text)}"


def _mask(text: str) -> str:
    while "(" in text and ")" in text:
        text, n = re.subn(r"\([^()]*\)", "", text)
        if not n:
            break
    text = re.sub(r"(?<![A-Za-z_\d])[-+]?(?:(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?|nan|inf)(?![A-Za-z_])", "#", text)
    return re.sub(r"\s+", " ", text).strip()


def _draw_table(regime_key: str) -> tuple[list[str], np.ndarray]:
    """The cases drawn per step in a regime (its first letter) and their probabilities."""
    names = [c.name for c in CASES if c.weight > 0 and regime_key in c.regimes]
    weights = np.array([CASE_BY_NAME[n].weight for n in names], float)
    return names, weights / weights.sum()


class _EpisodeState:
    """The schedule and counters of one episode."""

    def __init__(self, regime: str, index: int, rng: np.random.Generator, sim: FuzzAutopilot, relay: _Relay,
                 target: tuple[float, float], cap_s: float):
        self.regime, self.index, self.rng, self.sim, self.relay = regime, index, rng, sim, relay
        self.target, self.cap_s = target, cap_s
        self.origin_late_s = 0.0
        self.steps = self.sent = self.reanchors = 0
        self.checked0 = 0  # SetpointCheck.checked when the episode began
        self.kinds0: collections.Counter = collections.Counter()
        self.accidental_types: collections.Counter = collections.Counter()
        self.last_cases: list[str] = []
        self.arrived_at: float | None = None
        self.arrived_truth_m: float | None = None  # the truth's distance to the target when ARRIVED came, m
        self.window: tuple[str, float, float] | None = None  # (case, start s, end s)
        self.schedule: list[tuple[float, str, float]] = []  # (start s, case, duration s)
        self.flying_since: float | None = None
        if regime == "mixed":
            for _ in range(int(rng.integers(1, 4))):
                self.schedule.append((float(rng.uniform(5.0, 90.0)), "origin_reanchor", 0.0))
            if rng.random() < 0.7:
                self.schedule.append((float(rng.uniform(10.0, 80.0)), "reboot", float(rng.uniform(2.0, 5.0))))
            if rng.random() < 0.7:
                self.schedule.append((float(rng.uniform(10.0, 80.0)), "gps_loss", float(rng.uniform(2.0, 6.0))))
            if rng.random() < 0.4:
                self.origin_late_s = float(rng.uniform(5.0, 40.0))
                relay.hide_origin = True
            self.schedule.sort()
        self.early_params = regime == "mixed" and rng.random() < 0.5
        self.draw = {key: _draw_table(key) for key in {regime[0], "i"}}  # during gps_loss: the "i" cases
        self.implausible_from: float | None = None

    def done(self, comp: Companion, t_s: float) -> bool:
        if comp.state is State.ARRIVED and self.arrived_at is None:
            self.arrived_at = t_s
            s, g = self.sim.state, comp.target
            self.arrived_truth_m = math.hypot(s.east_m - g.east_m, s.north_m - g.north_m)
        if self.arrived_at is not None and t_s - self.arrived_at >= ARRIVED_TAIL_S:
            return True
        if self.implausible_from is not None and t_s - self.implausible_from >= IMPLAUSIBLE_FOR_S:
            return True
        return t_s >= self.cap_s

    # -- per step
    def plan_step(self, fz: Fuzzer, comp: Companion, t_s: float, gpi, hb, recent) -> list[tuple[str, bytes, bool]]:
        """(case, datagram, meant-valid-from-the-target) to send this step."""
        rng, F = self.rng, fz.frames
        out: list[tuple[str, bytes, bool]] = []
        if comp.state is State.FLYING and self.flying_since is None:
            self.flying_since = t_s
        if self.relay.hide_origin and t_s >= self.origin_late_s:
            self.relay.hide_origin = False  # answered from now on (the companion asks every 2 s)
        if self.early_params and t_s < 0.3:
            out += [("param_garbage", d, v) for d, v in self._param(F, early=True)]
        while self.schedule and self.schedule[0][0] <= t_s and self.window is None:
            start, case, dur = self.schedule.pop(0)
            if case == "origin_reanchor":
                out.append((case, self._reanchor(F), True))
            else:
                self.window = (case, t_s, t_s + dur)
                self.sim.telemetry_pause(self.sim.t_s, dur + DT_S, heartbeat=True)
        if self.regime == "implausible" and self.implausible_from is None and self.flying_since is not None \
                and t_s - self.flying_since >= IMPLAUSIBLE_AFTER_S:
            self.implausible_from = t_s
            self.window = ("gps_loss", t_s, math.inf)
            self.sim.telemetry_pause(self.sim.t_s, 1e6, heartbeat=True)
        n = min(int(rng.poisson(fz.rate)), MAX_DATAGRAMS_PER_STEP)
        self.last_cases = []
        names, p = self.draw["i" if self.window is not None and self.window[0] == "gps_loss" else self.regime[0]]
        for _ in range(n):
            name = names[int(rng.choice(len(names), p=p))]
            if CASE_BY_NAME[name].position and comp.pose is None:
                name = "random_bytes"
            for data, valid in self._make(name, F, gpi, hb, recent):
                out.append((name, data, valid))
            self.last_cases.append(name)
        return out

    def window_frames(self, fz: Fuzzer, sim: FuzzAutopilot) -> list[tuple[str, bytes]]:
        """The positions (+ ATTITUDE) the fuzzer sends in place of the paused real stream."""
        if self.window is None:
            return []
        case, start, end = self.window
        t = sim.t_s
        if t >= end:
            self.window = None
            return []
        F, s = fz.frames, sim.state
        if case == "reboot":
            tb = int((t - start) * 1000)
            return [(case, F.pack(F.truth_gpi(s, tb))), (case, F.pack(F.truth_attitude(s, tb)))]
        tb = sim.time_boot_ms  # gps_loss: positions with no fix, attitude as usual
        return [(case, F.pack(F.truth_gpi(s, tb, lat=0, lon=0))), (case, F.pack(F.truth_attitude(s, tb)))]

    # -- the cases
    def _make(self, name: str, F: Frames, gpi, hb, recent) -> list[tuple[bytes, bool]]:
        rng = self.rng
        if name == "random_bytes":
            return [(F.garbage(), False)]
        if name in ("truncated", "bad_crc", "bad_length", "bit_flip", "bad_flags"):
            b = bytearray(F.any_valid())
            if name == "truncated":
                b = b[:int(rng.integers(1, len(b)))]
            elif name == "bad_crc":
                b[-1 - int(rng.integers(2))] ^= int(rng.integers(1, 256))
            elif name == "bad_length":
                b[1] = (b[1] + int(rng.integers(1, 256))) % 256
            elif name == "bit_flip":
                for _ in range(int(rng.integers(1, 5))):
                    b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
            elif b[0] == 0xFD:
                b[2] = int(rng.integers(1, 256))  # 0x01 (signed, no signature) or unknown flags
            return [(bytes(b), False)]
        if name == "unknown_id":
            return [(self._unknown_id(F), False)]
        if name == "empty_datagram":
            return [(b"", False)]
        if name == "mixed_datagram":
            parts = [F.garbage(0, 40)]
            for _ in range(int(rng.integers(1, 4))):
                parts += [F.any_valid(OTHER_IDS[int(rng.integers(len(OTHER_IDS)))]), F.garbage(0, 40)]
            return [(b"".join(parts), False)]
        if name == "other_ids":
            src = OTHER_IDS[int(rng.integers(len(OTHER_IDS)))]
            if gpi is not None and rng.random() < 0.3:  # a plausible position of another vehicle
                return [(F.pack(mav2.MAVLink_global_position_int_message(*_gpi_fields(gpi, lat=gpi.lat + 3000)),
                                src), False)]
            cls = F.modelled_classes[int(rng.integers(len(F.modelled_classes)))]
            return [(F.pack(F.random_message(cls, extreme=rng.random() < 0.5), src), False)]
        if name == "mavlink1":
            if rng.random() < 0.5 or gpi is None or hb is None:
                src = OTHER_IDS[int(rng.integers(len(OTHER_IDS)))]
                cls = F.v1_classes[("HEARTBEAT", "GLOBAL_POSITION_INT", "GPS_GLOBAL_ORIGIN", "STATUSTEXT")[
                    int(rng.integers(4))]]
                return [(F.pack1(F.random_message(cls, extreme=rng.random() < 0.5), src), False)]
            if rng.random() < 0.5:
                return [(F.pack1(mav1.MAVLink_heartbeat_message(hb.type, hb.autopilot, hb.base_mode, hb.custom_mode,
                                                                hb.system_status, hb.mavlink_version)), True)]
            return [(F.pack1(mav1.MAVLink_global_position_int_message(*_gpi_fields(gpi))), True)]
        if name == "gpi_extreme":
            return [(F.pack(F.random_message(mav2.MAVLink_global_position_int_message, extreme=True)), True)]
        if name == "gpi_zero":
            return [(F.pack(mav2.MAVLink_global_position_int_message(*_gpi_fields(gpi, lat=0, lon=0))), True)]
        if name == "gpi_alt_extreme":
            alt = (INT_RANGES["int32_t"][0], INT_RANGES["int32_t"][1], -1_000_001, 50_000_001,
                   int(rng.integers(-500_000, 5_000_000)))[int(rng.integers(5))]
            return [(F.pack(mav2.MAVLink_global_position_int_message(*_gpi_fields(gpi, alt=alt))), True)]
        if name == "gpi_hdg_unknown":
            return [(F.pack(mav2.MAVLink_global_position_int_message(
                *_gpi_fields(gpi, vx=0, vy=0, vz=0, hdg=M.UINT16_MAX))), True)]
        if name == "gpi_velocity_extreme":
            ext = (-32768, 32767, 0)
            return [(F.pack(mav2.MAVLink_global_position_int_message(*_gpi_fields(
                gpi, vx=ext[int(rng.integers(3))], vy=ext[int(rng.integers(3))], vz=ext[int(rng.integers(3))]))), True)]
        if name == "gpi_jump":
            return [(F.pack(self._jump(F, gpi, self.target)), True)]
        if name == "attitude_extreme":
            return [(F.pack(F.random_message(mav2.MAVLink_attitude_message, extreme=rng.random() < 0.7)), True)]
        if name == "heartbeat_mode":
            base = (hb.base_mode if hb else 217) & ~(M.MAV_MODE_FLAG_SAFETY_ARMED if rng.random() < 0.3 else 0)
            mode = (5, 6, 9, 0, 2, 3, 16, 17, int(rng.integers(0, 2**32)))[int(rng.integers(9))]  # LOITER, RTL, ...
            return [(F.pack(mav2.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                           base, mode, M.MAV_STATE_ACTIVE, 3)), True)]
        if name == "heartbeat_kind":
            kind = int(rng.integers(4))
            if kind == 0:  # PX4, in OFFBOARD or POSCTL, armed or not
                base = 157 if rng.random() < 0.5 else 157 & ~M.MAV_MODE_FLAG_SAFETY_ARMED
                hbm = mav2.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                                     (6 << 16) if rng.random() < 0.5 else (3 << 16), 4, 3)
            elif kind == 1:  # ArduPlane in GUIDED
                hbm = mav2.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 217, 15, 4, 3)
            elif kind == 2:  # a GCS / generic / invalid autopilot claiming the autopilot's ids
                hbm = mav2.MAVLink_heartbeat_message((M.MAV_TYPE_GCS, 10, 0)[int(rng.integers(3))],
                                                     (0, M.MAV_AUTOPILOT_INVALID)[int(rng.integers(2))], 0, 0, 4, 3)
            else:
                hbm = F.random_message(mav2.MAVLink_heartbeat_message, extreme=rng.random() < 0.5)
            return [(F.pack(hbm), True)]
        if name == "origin_garbage":
            kind = int(rng.integers(4))
            lat, lon, alt = F.enu_e7(float(rng.uniform(-500, 1500)), float(rng.uniform(-500, 1300)))
            if kind == 0:
                lat = lon = 0
            elif kind == 1:
                lat = int(rng.choice([-1, 1])) * int(rng.integers(900_000_001, 2**31))
            elif kind == 2:
                lon = int(rng.choice([-1, 1])) * int(rng.integers(1_800_000_001, 2**31))
            else:
                alt = (int(rng.integers(10_000_001, 2**31)) if rng.random() < 0.5 else -int(rng.integers(1_000_001, 2**31)))
            return [(F.pack(mav2.MAVLink_gps_global_origin_message(lat, lon, alt, int(rng.integers(0, 2**63)))), True)]
        if name == "param_garbage":
            return self._param(F)
        if name == "command_ack_flood":
            acks = []
            for _ in range(int(rng.integers(5, 41))):
                cmd = (511, 512, 176, 400, 22, 192, int(rng.integers(0, 65536)))[int(rng.integers(7))]
                acks.append(F.pack(mav2.MAVLink_command_ack_message(cmd, int(rng.integers(0, 256)),
                                                                    int(rng.integers(0, 256)),
                                                                    int(rng.integers(-2**31, 2**31)),
                                                                    int(rng.integers(0, 256)), int(rng.integers(0, 256)))))
            return [(b"".join(acks), True)]
        if name == "home_extreme":
            return [(F.pack(F.random_message(mav2.MAVLink_home_position_message, extreme=rng.random() < 0.7)), True)]
        if name == "statustext_garbage":
            return [(F.pack(F.random_message(mav2.MAVLink_statustext_message)), True)]
        if name == "other_types":
            cls = F.other_classes[int(rng.integers(len(F.other_classes)))]
            return [(F.pack(F.random_message(cls, extreme=rng.random() < 0.3)), True)]
        if name == "replay":
            if not recent:
                return [(F.garbage(), False)]
            if rng.random() < 0.5:
                return [(recent[-1][1], True)]  # duplicated: the last frame again, same seq
            return [(recent[int(rng.integers(len(recent)))][1], True)]  # reordered: an older one
        if name == "seq_garbage":
            if gpi is not None and (hb is None or rng.random() < 0.7):
                return [(F.pack(mav2.MAVLink_global_position_int_message(*_gpi_fields(gpi))), True)]
            if hb is not None:
                return [(F.pack(mav2.MAVLink_heartbeat_message(hb.type, hb.autopilot, hb.base_mode, hb.custom_mode,
                                                               hb.system_status, hb.mavlink_version)), True)]
            return [(F.garbage(), False)]
        raise ValueError(f"no generator for case {name!r}")

    def _unknown_id(self, F: Frames) -> bytes:
        rng = self.rng
        msgid = F.unknown_ids[int(rng.integers(len(F.unknown_ids)))]
        payload = rng.integers(0, 256, size=int(rng.integers(1, 60)), dtype=np.uint8).tobytes()
        hdr = bytes([0xFD, len(payload), 0, 0, int(rng.integers(256)), SYS, COMP,
                     msgid & 0xFF, (msgid >> 8) & 0xFF, (msgid >> 16) & 0xFF])
        crc = mav2.x25crc(hdr[1:] + payload)
        crc.accumulate(bytes([int(rng.integers(256))]))  # an arbitrary CRC_EXTRA
        return hdr + payload + bytes([crc.crc & 0xFF, crc.crc >> 8])

    def _jump(self, F: Frames, gpi, target):
        rng = self.rng
        kind = int(rng.integers(4))
        if kind == 0:  # anywhere in and around the domain, but not at the target (see the module notes)
            e, n = target
            while math.hypot(e - target[0], n - target[1]) < JUMP_TARGET_CLEAR_M:
                e, n = rng.uniform(-200, 1200), rng.uniform(-200, 1000)
        elif kind == 1:  # in the circle zone
            r, a = 100 * math.sqrt(rng.random()), rng.uniform(0, 2 * math.pi)
            e, n = 300 + r * math.cos(a), 450 + r * math.sin(a)
        elif kind == 2:  # in a margin: just off the L's west wall
            e, n = rng.uniform(541, 549), rng.uniform(160, 590)
        else:  # far away
            d, a = rng.uniform(2000, 50000), rng.uniform(0, 2 * math.pi)
            e, n = d * math.cos(a), d * math.sin(a)
        lat, lon, alt = F.enu_e7(float(e), float(n), FLIGHT_UP_M)
        return mav2.MAVLink_global_position_int_message(*_gpi_fields(gpi, lat=lat, lon=lon, alt=alt))

    def _reanchor(self, F: Frames) -> bytes:
        rng = self.rng
        lat, lon, alt = F.enu_e7(float(rng.uniform(-1000, 1000)), float(rng.uniform(-1000, 1000)),
                                 float(rng.uniform(-100, 100)))
        return F.pack(mav2.MAVLink_gps_global_origin_message(lat, lon, alt, int(rng.integers(0, 2**40))))

    def _param(self, F: Frames, early: bool = False) -> list[tuple[bytes, bool]]:
        rng = self.rng
        name = PARAM_NAMES[int(rng.integers(len(PARAM_NAMES)))]
        if rng.random() < 0.8:
            value = (math.nan, math.inf, -math.inf, 0.0, -1.0, -1e6, 1e30, 3.4e38, 1e-30, -0.0,
                     float(rng.normal(0, 1e5)))[int(rng.integers(11))]
        else:
            lo, hi = PARAM_PLAUSIBLE[name]
            value = float(rng.uniform(lo, hi))
        ident = name.encode() if rng.random() < 0.9 or early else F.garbage(1, 16)
        msg = mav2.MAVLink_param_value_message(ident, value, M.MAV_PARAM_TYPE_REAL32, int(rng.integers(0, 65536)),
                                               int(rng.integers(0, 65536)))
        return [(F.pack(msg), True)]


def _gpi_fields(gpi, **override) -> list:
    """GLOBAL_POSITION_INT fields (pymavlink order) of ``gpi`` (our dataclass) with some replaced."""
    names = ("time_boot_ms", "lat", "lon", "alt", "relative_alt", "vx", "vy", "vz", "hdg")
    return [override.get(n, getattr(gpi, n)) for n in names]


# ---------------------------------------------------------------- command line


def format_summary(res: RunResult) -> str:
    s = res.summary()
    lines = [f"seed {s['seed']}: {s['hostile_frames']} hostile frames ({s['real_frames']} real), "
             f"{len(res.episodes)} episodes, {s['sim_s']} simulated s, {s['steps']} steps, wall {s['wall_s']} s",
             f"setpoints checked: {s['setpoints_checked']}, none inside a zone, its margin or outside the domain; "
             f"closest to a zone {s['min_setpoint_distance_to_zone_m']} m",
             "episodes:"]
    for e in res.episodes:
        extra = f", identical to the clean flight: {e.identical_to_clean}" if e.regime == "garbage" else ""
        lines.append(f"  #{e.index} {e.regime:<11} {e.final_state:<8} after {e.sim_s:6.1f} s, {e.hostile_frames} frames, "
                     f"{e.replans} replans, {e.reanchors} re-anchors, truth in zone/margin {e.truth_in_zone}/"
                     f"{e.truth_in_margin}, accidental {e.accidental_types or 0}, origin late "
                     f"{e.origin_late_s} s, setpoints {e.setpoint_kinds}{extra}; {e.reason}")
    lines.append("frames per case:")
    for name, n in s["cases"].items():
        lines.append(f"  {name:<22} {n:>7}   {CASE_BY_NAME[name].behaviour}")
    lines.append("link counters: " + ", ".join(f"{k} {v}" for k, v in s["link"].items()))
    lines.append("companion events:")
    for k, v in s["events"].items():
        lines.append(f"  {v:>7}  {k}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.fuzz", description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=100_000, help="hostile frames to send at least (default 100000)")
    ap.add_argument("--seed", type=int, default=1, help="numpy Generator seed (default 1)")
    ap.add_argument("--rate", type=float, default=RATE_PER_STEP, help=f"mean hostile frames per {DT_S} s step")
    ap.add_argument("--regimes", default=",".join(REGIME_CYCLE), help="episode regimes, cycled (comma-separated)")
    ap.add_argument("--json", type=Path, help="write the summary as JSON here")
    args = ap.parse_args(argv)
    fz = Fuzzer(args.seed, rate_per_step=args.rate)

    def progress(ep, res):
        print(f"episode {ep.index} {ep.regime}: {ep.final_state} after {ep.sim_s} s; "
              f"{res.hostile_frames} frames so far", file=sys.stderr, flush=True)

    try:
        res = fz.run(args.frames, regimes=args.regimes.split(","), progress=progress)
    except FuzzFailure as e:
        print(f"FAIL: {e}".replace("<the same count>", str(args.frames)), file=sys.stderr)
        return 1
    finally:
        fz.close()
    print(format_summary(res))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res.summary(), indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
