"""The replay's link and loop: recorded envelopes through a fresh Companion on a simulated clock.

:class:`ReplayLink` stands in for the live link (recorded envelopes in, encoded frames out, the
clock in integer ns); :func:`turns_for` gives the loop turns of a recording (the recorded ticks,
else one per distinct receive time and one every 20 ms of idle gap); :func:`run_replay` runs the
live loop's turn at each.
"""

from __future__ import annotations

from companion.link.codec import encode
from companion.link.commands import companion_heartbeat
from companion.link.connection import HEARTBEAT_PERIOD_NS
from companion import messages as M
from companion.core.loop import Companion
from companion.runner import RunStats, loop_turn
from companion.replay.recording import Recording


IDLE_TURN_NS = 20_000_000  # live loop: wait_readable(min(period, 0.02 s))


class ReplayLink:
    """A :class:`~companion.link.MavlinkLink` stand-in that reads recorded envelopes.

    :meth:`advance` moves the simulated clock to ``t_ns`` and makes the first
    ``limit`` envelopes available; ``send`` encodes like the live link (MAVLink
    2, our system id, component 191, running sequence number) and keeps the
    frames in :attr:`sent` as ``(t_ns, msg, raw)``.
    """

    def __init__(self, envelopes: list, *, source_system: int = 1,
                 source_component: int = M.MAV_COMP_ID_ONBOARD_COMPUTER) -> None:
        self._in = envelopes
        self._next = 0
        self._limit = 0
        self.t_ns = 0
        self.source_system = source_system
        self.source_component = source_component
        self._seq = 0
        self._last_heartbeat_ns: int | None = None
        self._heartbeat = companion_heartbeat()
        self.sent: list = []

    def advance(self, t_ns: int, limit: int) -> None:
        self.t_ns = t_ns
        self._limit = max(self._next, min(limit, len(self._in)))

    def drain(self) -> list:
        out = self._in[self._next:self._limit]
        self._next = self._limit
        return out

    def wait_readable(self, timeout_s: float) -> bool:  # never blocks: the clock is simulated
        return self._next < self._limit

    def send(self, msg) -> bytes:
        raw = encode(msg, src_system=self.source_system, src_component=self.source_component, seq=self._seq)
        self._seq = (self._seq + 1) % 256
        self.sent.append((self.t_ns, msg, raw))
        return raw

    def heartbeat_tick(self, t_ns: int | None = None) -> bytes:
        t = self.t_ns if t_ns is None else t_ns
        if self._last_heartbeat_ns is None or t - self._last_heartbeat_ns >= HEARTBEAT_PERIOD_NS:
            self._last_heartbeat_ns = t
            return self.send(self._heartbeat)
        return b""

    @property
    def heartbeat_message(self) -> M.Heartbeat:
        return self._heartbeat

    @property
    def exhausted(self) -> bool:
        return self._next >= len(self._in)


def turns_for(rec: Recording, n_envelopes: int, n_frames_by_record: list[int] | None = None) -> list:
    """Loop turns ``(t_ns, envelopes delivered so far)``: the recorded ticks, else synthesized."""
    if rec.ticks:
        if n_frames_by_record is None:
            return list(rec.ticks)
        # recorded counts are raw records; map to envelope counts (one frame per record in practice)
        cum = [0]
        for k in n_frames_by_record:
            cum.append(cum[-1] + k)
        return [(t, cum[min(n, len(cum) - 1)]) for t, n in rec.ticks]
    turns = []
    times = [t for t, _ in rec.inbound]
    cum = 0
    prev = None
    for i, t in enumerate(times):
        cum += n_frames_by_record[i] if n_frames_by_record else 1
        if prev is not None and t - prev > IDLE_TURN_NS:
            turns.extend((tt, turns[-1][1]) for tt in range(prev + IDLE_TURN_NS, t, IDLE_TURN_NS))
        if i + 1 < len(times) and times[i + 1] == t:
            continue
        turns.append((t, cum))
        prev = t
    return turns


def run_replay(companion: Companion, link: ReplayLink, turns: list, observer=None) -> RunStats:
    """The live loop's turn (deliver, heartbeat, tick when due) at each recorded turn."""
    stats = RunStats()
    n_events = 0
    for t, limit in turns:
        link.advance(t, limit)
        n_events = loop_turn(companion, link, link.drain(), t, observer, stats, n_events)
    return stats
