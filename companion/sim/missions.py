"""The simulator's mission store: the autopilot side of the MAVLink mission protocol, as ArduPilot serves it.

Written for :mod:`companion.sim` only, from ArduPilot's behaviour
(GCS_MAVLink / MissionItemProtocol), not from the companion's client
(:mod:`companion.mission`): the SITL tests check the two against the real one.

* Three stores, by MAV_MISSION_TYPE: mission (0), fence (1), rally (2).
* Upload (GCS → autopilot): MISSION_COUNT opens a transfer; the autopilot asks
  for each item in turn with MISSION_REQUEST_INT, re-asks every
  ``REREQUEST_S`` of sim time, gives up after ``UPLOAD_TIMEOUT_S`` with MISSION_ACK
  OPERATION_CANCELLED; the last item stored → MISSION_ACK ACCEPTED, and the new
  list replaces the old one. An item out of sequence is answered with a
  re-request of the one expected.
* Download (autopilot → GCS): MISSION_REQUEST_LIST → MISSION_COUNT; each
  MISSION_REQUEST_INT(seq) → MISSION_ITEM_INT(seq), or MISSION_ACK
  INVALID_SEQUENCE for a seq past the end. A mission's item 0 is home, as
  ArduPilot stores it (the uploaded item 0 is replaced by the home position).
* Fence uploads are checked as ArduPilot's AC_PolyFence_loader does: a
  polygon vertex (5001/5002) run must hold the vertex count its first item
  declares in param1, circles (5003/5004) need a radius > 0; a bad fence is
  refused with MISSION_ACK MAV_MISSION_INVALID and the old one kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from companion import messages as M

REREQUEST_S = 1.0
UPLOAD_TIMEOUT_S = 8.0
MAV_MISSION_INVALID = 5
MAV_MISSION_OPERATION_CANCELLED = 14
FENCE_VERTEX = (5001, 5002)
FENCE_CIRCLE = (5003, 5004)


@dataclass
class _Upload:
    peer: tuple[int, int]  # (system, component) of the uploader
    mission_type: int
    count: int
    items: list = field(default_factory=list)
    asked_s: float = 0.0
    started_s: float = 0.0


def fence_problem(items: list) -> str:
    """Why ArduPilot would refuse this fence, or '' when it is valid."""
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in FENCE_VERTEX:
            n = int(it.param1)
            run = items[i:i + n]
            if n < 3 or len(run) < n or any(r.command != it.command or int(r.param1) != n for r in run):
                return f"polygon at item {i} declares {n} vertices"
            i += n
        elif it.command in FENCE_CIRCLE:
            if not it.param1 > 0:
                return f"circle at item {i} has radius {it.param1}"
            i += 1
        else:
            i += 1
    return ""


class MissionStore:
    """Mission, fence and rally lists behind one autopilot id; ``send`` puts a message on the link."""

    def __init__(self, system_id: int, component_id: int, home_e7: tuple[int, int, float]):
        self.system_id, self.component_id = system_id, component_id
        self.home_e7 = home_e7  # (lat degE7, lon degE7, alt m MSL)
        self.lists: dict[int, list] = {M.MAV_MISSION_TYPE_MISSION: [], M.MAV_MISSION_TYPE_FENCE: [],
                                       M.MAV_MISSION_TYPE_RALLY: []}
        self._upload: _Upload | None = None
        self.acks_sent: list[M.MissionAck] = []

    def on_message(self, env: M.Envelope, t_s: float) -> list:
        """Messages to send in answer to one received message (none if it is not for us)."""
        msg = env.msg
        if getattr(msg, "target_system", None) not in (0, self.system_id):
            return []
        if getattr(msg, "target_component", 0) not in (0, self.component_id):
            return []
        kind = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        if kind not in self.lists:
            return [self._ack(env, kind, M.MAV_MISSION_ERROR)]
        if isinstance(msg, M.MissionRequestList):
            return [M.MissionCount(env.src_system, env.src_component, len(self.lists[kind]), kind)]
        if isinstance(msg, M.MissionRequestInt):
            items = self.lists[kind]
            if not 0 <= msg.seq < len(items):
                return [self._ack(env, kind, M.MAV_MISSION_INVALID_SEQUENCE)]
            return [replace(items[msg.seq], target_system=env.src_system, target_component=env.src_component)]
        if isinstance(msg, M.MissionCount):
            if msg.count == 0:
                self.lists[kind] = self._home_only() if kind == M.MAV_MISSION_TYPE_MISSION else []
                return [self._ack(env, kind, M.MAV_MISSION_ACCEPTED)]
            self._upload = _Upload((env.src_system, env.src_component), kind, msg.count, [], t_s, t_s)
            return [self._request(0)]
        if isinstance(msg, M.MissionItemInt) and self._upload is not None and self._upload.mission_type == kind:
            up = self._upload
            if msg.seq != len(up.items):
                return [self._request(len(up.items))]
            up.items.append(replace(msg, target_system=0, target_component=0))
            up.asked_s = t_s
            if len(up.items) < up.count:
                return [self._request(len(up.items))]
            self._upload = None
            return [self._finish(env, up)]
        return []

    def tick(self, t_s: float) -> list:
        """Re-requests and the upload timeout (call every step)."""
        up = self._upload
        if up is None:
            return []
        if t_s - up.started_s > UPLOAD_TIMEOUT_S and t_s - up.asked_s > REREQUEST_S:
            self._upload = None
            ack = M.MissionAck(up.peer[0], up.peer[1], MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            self.acks_sent.append(ack)
            return [ack]
        if t_s - up.asked_s >= REREQUEST_S:
            up.asked_s = t_s
            return [self._request(len(up.items))]
        return []

    # -- helpers -----------------------------------------------------------------------
    def _request(self, seq: int) -> M.MissionRequestInt:
        up = self._upload
        return M.MissionRequestInt(up.peer[0], up.peer[1], seq, up.mission_type)

    def _finish(self, env: M.Envelope, up: _Upload) -> M.MissionAck:
        items = up.items
        if up.mission_type == M.MAV_MISSION_TYPE_FENCE and fence_problem(items):
            return self._ack(env, up.mission_type, MAV_MISSION_INVALID)
        if up.mission_type == M.MAV_MISSION_TYPE_MISSION:
            items = self._home_only() + [replace(it, seq=i + 1) for i, it in enumerate(items[1:])]
        self.lists[up.mission_type] = items
        return self._ack(env, up.mission_type, M.MAV_MISSION_ACCEPTED)

    def _home_only(self) -> list:
        lat, lon, alt = self.home_e7
        return [M.MissionItemInt(0, 0, 0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                 lat, lon, alt, M.MAV_MISSION_TYPE_MISSION)]

    def _ack(self, env: M.Envelope, kind: int, result: int) -> M.MissionAck:
        ack = M.MissionAck(env.src_system, env.src_component, result, kind)
        self.acks_sent.append(ack)
        return ack
