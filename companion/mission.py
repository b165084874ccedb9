"""Downloading a mission or a fence from the autopilot: the MAVLink mission protocol, client side.

The exchange (https://mavlink.io/en/services/mission.html, "Download a Mission
from the Vehicle")::

    companion                          autopilot
    MISSION_REQUEST_LIST(type)  ──►
                                ◄──    MISSION_COUNT(n, type)
    MISSION_REQUEST_INT(0)      ──►
                                ◄──    MISSION_ITEM_INT(0)
    ...                                ...
    MISSION_REQUEST_INT(n-1)    ──►
                                ◄──    MISSION_ITEM_INT(n-1)
    MISSION_ACK(ACCEPTED)       ──►

Every request that waits for an answer is re-sent after ``timeout_s`` (the
protocol's 1.5 s) at most ``retries`` times (5); then the download fails with
a reason. An item with another sequence number than the one asked for is
ignored (a late answer to a retry); a MISSION_ACK with an error from the
autopilot ends the download as failed. :class:`MissionDownload` is a pure state
machine like :class:`companion.telemetry.TelemetryRequests`: messages in, messages
to send out, times in ns on the loop clock.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from companion import messages as M

TIMEOUT_S = 1.5
RETRIES = 5
TYPE_NAMES = {M.MAV_MISSION_TYPE_MISSION: "mission", M.MAV_MISSION_TYPE_FENCE: "fence",
              M.MAV_MISSION_TYPE_RALLY: "rally points"}


class DownloadState(enum.Enum):
    IDLE = "idle"
    LISTING = "listing"  # MISSION_REQUEST_LIST sent, waiting for MISSION_COUNT
    ITEMS = "items"  # requesting items one by one
    DONE = "done"
    FAILED = "failed"


@dataclass
class MissionDownload:
    """Download the items of one mission type from ``target_system``/``target_component``."""

    mission_type: int
    target_system: int = 1
    target_component: int = 1
    timeout_s: float = TIMEOUT_S
    retries: int = RETRIES
    state: DownloadState = DownloadState.IDLE
    items: list = field(default_factory=list)  # MissionItemInt, by seq, once DONE
    error: str = ""
    _count: int = 0
    _next: int = 0
    _sent_ns: int = 0
    _tries: int = 0

    @property
    def what(self) -> str:
        return TYPE_NAMES.get(self.mission_type, f"mission type {self.mission_type}")

    @property
    def finished(self) -> bool:
        return self.state in (DownloadState.DONE, DownloadState.FAILED)

    def start(self, t_ns: int) -> list:
        """Begin (or restart) the download; the first message to send."""
        self.state, self.items, self.error, self._tries = DownloadState.LISTING, [], "", 0
        return self._ask(t_ns)

    def on_message(self, msg, t_ns: int) -> list:
        """Take one message from the target (others must be filtered by the caller); what to send."""
        if self.finished or self.state is DownloadState.IDLE:
            return []
        if getattr(msg, "mission_type", self.mission_type) != self.mission_type:
            return []
        if isinstance(msg, M.MissionAck) and msg.type != M.MAV_MISSION_ACCEPTED:
            return self._fail(f"the autopilot refused the {self.what} download (MAV_MISSION_RESULT {msg.type})")
        if isinstance(msg, M.MissionCount) and self.state is DownloadState.LISTING:
            if msg.count == 0:
                self.state = DownloadState.DONE
                return [self._ack()]
            self._count, self._next, self.state, self._tries = msg.count, 0, DownloadState.ITEMS, 0
            return self._ask(t_ns)
        if isinstance(msg, M.MissionItemInt) and self.state is DownloadState.ITEMS and msg.seq == self._next:
            self.items.append(msg)
            self._next += 1
            self._tries = 0
            if self._next == self._count:
                self.state = DownloadState.DONE
                return [self._ack()]
            return self._ask(t_ns)
        return []

    def tick(self, t_ns: int) -> list:
        """Re-send the pending request after a timeout; fail after ``retries`` re-sends."""
        if self.state not in (DownloadState.LISTING, DownloadState.ITEMS):
            return []
        if (t_ns - self._sent_ns) * 1e-9 < self.timeout_s:
            return []
        if self._tries >= self.retries:
            waiting = "MISSION_COUNT" if self.state is DownloadState.LISTING else f"item {self._next} of {self._count}"
            return self._fail(f"no answer from the autopilot to the {self.what} download ({waiting}) after "
                              f"{self.retries} retries of {self.timeout_s:g} s")
        self._tries += 1
        return self._ask(t_ns)

    # -- helpers ---------------------------------------------------------------------
    def _ask(self, t_ns: int) -> list:
        self._sent_ns = t_ns
        if self.state is DownloadState.LISTING:
            return [M.MissionRequestList(self.target_system, self.target_component, self.mission_type)]
        return [M.MissionRequestInt(self.target_system, self.target_component, self._next, self.mission_type)]

    def _ack(self):
        return M.MissionAck(self.target_system, self.target_component, M.MAV_MISSION_ACCEPTED, self.mission_type)

    def _fail(self, why: str) -> list:
        self.state, self.error = DownloadState.FAILED, why
        return []
