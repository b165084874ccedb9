"""Ask the autopilot for the telemetry the loop needs, and say when it does not come.

ArduPilot streams nothing useful on a secondary port (SERIALn, a UDP client
port) until someone asks: HEARTBEAT, TIMESYNC, one GPS_GLOBAL_ORIGIN and one
HOME_POSITION, no GLOBAL_POSITION_INT or ATTITUDE. The program that owns the
port has to ask on that port (MAVSDK and MAVROS do the same). PX4's onboard
link streams them unasked; asking again there only sets the rate.

What is asked, per message the loop reads:

* streamed (GLOBAL_POSITION_INT, ATTITUDE, at ``telemetry_rate_hz``):
  MAV_CMD_SET_MESSAGE_INTERVAL (interval µs). When the autopilot refuses it
  (COMMAND_ACK other than ACCEPTED) or leaves it unanswered ``MAX_UNANSWERED``
  times, the pre-2017 REQUEST_DATA_STREAM for the message's stream group
  (POSITION, EXTRA1) instead;
* once (GPS_GLOBAL_ORIGIN, HOME_POSITION): MAV_CMD_REQUEST_MESSAGE;
* the wind estimate, of the autopilot that has one (ArduPilot's WIND, PX4's WIND_COV, at
  ``OPTIONAL_RATE_HZ``), once the position streams: SET_MESSAGE_INTERVAL only, given up after a
  refusal or ``MAX_UNANSWERED`` unanswered requests, never announced as missing (the wind limit of
  :mod:`companion.core.wind` says what it does without one).

A request is repeated every ``RETRY_S`` while its message is missing (a
streamed one when nothing came for ``stale_s``), so an autopilot that rebooted
and forgot the intervals is asked again. COMMAND_ACKs are matched to requests
in the order sent, per command (an ack names the command, not the message).

When no GLOBAL_POSITION_INT has come for ``timeout_s`` while the autopilot's
heartbeat is there, :meth:`TelemetryRequests.tick` returns a note naming what
was asked and what was answered; the companion logs it and sends it as
STATUSTEXT. A second note says when it arrives.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

from companion.link.codec import message_id
from companion.link.commands import AutopilotState, message_interval_command
from companion import messages as M

RETRY_S = 1.0  # a missing streamed message is asked for again this often
ONCE_RETRY_S = 2.0  # a missing one-off message (origin, home) is asked for again this often
MAX_UNANSWERED = 3  # SET_MESSAGE_INTERVAL requests without an ack before REQUEST_DATA_STREAM is tried

RESULT_NAMES = {M.MAV_RESULT_ACCEPTED: "ACCEPTED", M.MAV_RESULT_TEMPORARILY_REJECTED: "TEMPORARILY_REJECTED",
                M.MAV_RESULT_DENIED: "DENIED", M.MAV_RESULT_UNSUPPORTED: "UNSUPPORTED",
                M.MAV_RESULT_FAILED: "FAILED"}

# message name → (streamed?, REQUEST_DATA_STREAM group)
WANTED = {
    "GLOBAL_POSITION_INT": (True, M.MAV_DATA_STREAM_POSITION),
    "ATTITUDE": (True, M.MAV_DATA_STREAM_EXTRA1),
    "GPS_GLOBAL_ORIGIN": (False, None),
    "HOME_POSITION": (False, None),
}
# streamed if the autopilot has them: message name → the AutopilotState.autopilot that sends it
OPTIONAL = {"WIND": "ardupilot", "WIND_COV": "px4"}
OPTIONAL_RATE_HZ = 2.0
_TYPE_NAMES = {M.GlobalPositionInt: "GLOBAL_POSITION_INT", M.Attitude: "ATTITUDE",
               M.GpsGlobalOrigin: "GPS_GLOBAL_ORIGIN", M.HomePosition: "HOME_POSITION",
               M.Wind: "WIND", M.WindCov: "WIND_COV"}


@dataclass(slots=True)
class _Want:
    name: str
    streamed: bool
    stream_id: int | None
    last_rx_ns: int | None = None
    last_ask_ns: int | None = None
    first_ask_ns: int | None = None
    asked: int = 0  # requests sent (either kind)
    unanswered: int = 0  # SET_MESSAGE_INTERVAL / REQUEST_MESSAGE requests with no ack yet
    answer: str = "no answer"  # the last COMMAND_ACK result, by name
    fallback: bool = False  # using REQUEST_DATA_STREAM
    optional_for: str | None = None  # an OPTIONAL message: asked only of this autopilot
    given_up: bool = False  # an OPTIONAL message refused or never answered: not asked again


@dataclass(frozen=True, slots=True)
class Note:
    """Something to log and announce; ``severity`` is MAV_SEVERITY."""

    severity: int
    text: str  # the full text, for the log
    status: str  # at most 50 characters, for STATUSTEXT


class TelemetryRequests:
    """Pure: feed it every message from the target (:meth:`observe`), call :meth:`tick` each loop turn."""

    def __init__(self, rate_hz: float = 20.0, stale_s: float = 1.0, timeout_s: float = 5.0) -> None:
        if rate_hz <= 0:
            raise ValueError("telemetry rate must be > 0 Hz")
        self.rate_hz = rate_hz
        self.stale_ns = int(max(stale_s, 3.0 / rate_hz) * 1e9)
        self.timeout_ns = int(timeout_s * 1e9)
        self.wants = {name: _Want(name, streamed, sid) for name, (streamed, sid) in WANTED.items()}
        self.wants.update({name: _Want(name, True, None, optional_for=ap) for name, ap in OPTIONAL.items()})
        self._pending: dict[int, collections.deque] = {M.MAV_CMD_SET_MESSAGE_INTERVAL: collections.deque(),
                                                       M.MAV_CMD_REQUEST_MESSAGE: collections.deque()}
        self._since_ns: int | None = None  # start of the current wait for GLOBAL_POSITION_INT
        self._announced = False

    # -- inputs ------------------------------------------------------------------
    def observe(self, env: M.Envelope) -> None:
        msg = env.msg
        name = _TYPE_NAMES.get(type(msg))
        if name is not None:
            self.wants[name].last_rx_ns = env.t_ns
            self.wants[name].given_up = False
        elif isinstance(msg, M.CommandAck) and msg.command in self._pending:
            queue = self._pending[msg.command]
            if queue:
                w = self.wants[queue.popleft()]
                w.unanswered = 0
                w.answer = RESULT_NAMES.get(msg.result, f"result {msg.result}")
                refused = msg.command == M.MAV_CMD_SET_MESSAGE_INTERVAL and msg.result != M.MAV_RESULT_ACCEPTED
                if w.optional_for is not None:
                    w.given_up = refused
                elif refused:
                    w.fallback = True

    # -- the loop ----------------------------------------------------------------
    def tick(self, t_ns: int, ap: AutopilotState) -> tuple[list, list[Note]]:
        """Requests due at ``t_ns`` for autopilot ``ap``, and notes to announce."""
        out: list = []
        position = self._present(self.wants["GLOBAL_POSITION_INT"], t_ns)
        for w in self.wants.values():
            if self._present(w, t_ns):
                continue
            if w.optional_for is not None and (w.given_up or not position or ap.autopilot != w.optional_for):
                continue
            retry = RETRY_S if w.streamed else ONCE_RETRY_S
            if w.last_ask_ns is not None and t_ns - w.last_ask_ns < retry * 1e9:
                continue
            out.append(self._request(w, ap))
            w.last_ask_ns = t_ns
            w.first_ask_ns = t_ns if w.first_ask_ns is None else w.first_ask_ns
            w.asked += 1
        return out, self._notes(t_ns)

    def _present(self, w: _Want, t_ns: int) -> bool:
        if w.last_rx_ns is None:
            return False
        stale_ns = self.stale_ns if w.optional_for is None else int(3e9 / OPTIONAL_RATE_HZ)
        return not w.streamed or t_ns - w.last_rx_ns <= stale_ns

    def _request(self, w: _Want, ap: AutopilotState):
        if w.optional_for is not None:
            w.given_up = w.unanswered >= MAX_UNANSWERED - 1  # the last try: no fallback for these
            cmd = message_interval_command(ap, w.name, OPTIONAL_RATE_HZ)
        elif w.streamed and (w.fallback or w.unanswered >= MAX_UNANSWERED):
            w.fallback = True
            return M.RequestDataStream(ap.system_id, ap.component_id, w.stream_id, int(round(self.rate_hz)), 1)
        elif w.streamed:
            cmd = message_interval_command(ap, w.name, self.rate_hz)
        else:
            cmd = M.CommandLong(ap.system_id, ap.component_id, M.MAV_CMD_REQUEST_MESSAGE,
                                param1=float(message_id(w.name)))
        queue = self._pending[cmd.command]
        queue.append(w.name)
        if len(queue) > 32:  # acks that never came: forget the oldest
            queue.popleft()
        w.unanswered += 1
        return cmd

    def _notes(self, t_ns: int) -> list[Note]:
        pos = self.wants["GLOBAL_POSITION_INT"]
        if self._present(pos, t_ns):
            self._since_ns = None
            if self._announced:
                self._announced = False
                return [Note(M.MAV_SEVERITY_INFO, "position telemetry streaming", "CPG: position telemetry streaming")]
            return []
        if self._since_ns is None:
            self._since_ns = t_ns
        if self._announced or t_ns - self._since_ns < self.timeout_ns:
            return []
        self._announced = True
        waited = (t_ns - self._since_ns) * 1e-9
        return [Note(M.MAV_SEVERITY_WARNING, f"no GLOBAL_POSITION_INT for {waited:.0f} s; " + self.summary(),
                     f"CPG: no position telemetry after {waited:.0f} s")]

    def summary(self) -> str:
        """What was asked for each message and what the autopilot answered."""
        parts = []
        for w in self.wants.values():
            if w.optional_for is not None and w.asked == 0:
                continue
            how = ("REQUEST_DATA_STREAM" if w.fallback else "SET_MESSAGE_INTERVAL") if w.streamed \
                else "REQUEST_MESSAGE"
            got = "received" if w.last_rx_ns is not None else "never received"
            parts.append(f"{w.name}: asked {w.asked}x ({how}), answer {w.answer}, {got}")
        return "; ".join(parts)
