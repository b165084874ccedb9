"""Drive a :class:`~companion.core.Companion` from a link: live, or in lock step with the simulator.

The planner's worker (:mod:`companion.core.worker`): :func:`run_live` gives the companion a
threaded one (replans never delay a setpoint); :func:`run_lockstep` and the replay keep the
inline one (deterministic: a result is taken at the next tick, or the recorded one).

Clocks (``--clock``):

* ``wall``: the monotonic clock, for a real autopilot flying in real time;
* ``autopilot``: the autopilot's ``time_boot_ms``, extrapolated with the
  monotonic clock between messages, so the loop keeps pace with a simulator
  or SITL running faster than real time. Staleness is measured on this clock
  too: when telemetry stops, it advances at wall-clock rate.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

from companion import messages as M
from companion.core.base import State
from companion.core.loop import Companion
from companion.core.worker import InlineWorker, ThreadedWorker


class Observer(Protocol):
    """What a recorder implements: every message in and out, and every event."""

    def on_received(self, env: M.Envelope) -> None: ...
    def on_sent(self, msg, raw: bytes, t_ns: int) -> None: ...
    def on_event(self, event) -> None: ...

    # Optional: ``on_tick(t_ns)`` is called right before each ``Companion.tick(t_ns)``
    # when the observer has it (the recorder stores tick times so replay reproduces them).


class Observers:
    """Several observers as one (the recorder and the live view), in order."""

    def __init__(self, *observers) -> None:
        self._obs = [o for o in observers if o is not None]

    def on_received(self, env) -> None:
        for o in self._obs:
            o.on_received(env)

    def on_sent(self, msg, raw: bytes, t_ns: int) -> None:
        for o in self._obs:
            o.on_sent(msg, raw, t_ns)

    def on_event(self, event) -> None:
        for o in self._obs:
            o.on_event(event)

    def on_tick(self, t_ns: int) -> None:
        for o in self._obs:
            _tick_hook(o, t_ns)


def _tick_hook(observer, t_ns: int) -> None:
    hook = getattr(observer, "on_tick", None)
    if hook is not None:
        hook(t_ns)


class AutopilotClock:
    """Loop time from the target's time_boot_ms, extrapolated on the monotonic clock (ns).

    Until the first time_boot_ms arrives it counts monotonic time from its creation, so
    the loop can already tick: an ArduPilot secondary port sends nothing with a
    time_boot_ms until the companion has asked for it. It only moves forward: a stamp
    behind the extrapolated time (an autopilot that rebooted, or a late datagram) is
    not taken, and the clock goes on at wall-clock rate until the autopilot catches up.
    """

    def __init__(self, monotonic: Callable[[], int] = time.monotonic_ns):
        self._mono = monotonic
        self._base_ap_ns = 0
        self._base_wall_ns = monotonic()
        # ns the clock jumped at the first time_boot_ms (from time since creation to the autopilot's
        # time since boot): not time that passed. None until then.
        self.sync_jump_ns: int | None = None

    def observe(self, env: M.Envelope) -> None:
        tb = getattr(env.msg, "time_boot_ms", None)
        if tb is not None and env.from_target:
            ap = int(tb) * 1_000_000
            before = self.now()
            if ap >= before:
                self._base_ap_ns, self._base_wall_ns = ap, self._mono()
                if self.sync_jump_ns is None:
                    self.sync_jump_ns = self.now() - before

    def now(self) -> int:
        return self._base_ap_ns + (self._mono() - self._base_wall_ns)


STALL_MIN_S = 0.5  # a loop turn this late (wall time) is a stall, announced
STALL_PERIODS = 5  # ... or this many setpoint periods late, whichever is longer


@dataclass
class RunStats:
    received: int = 0
    sent: int = 0
    ticks: int = 0
    tick_times_ns: list = field(default_factory=list)  # loop time of each tick, for jitter


def _deliver(companion: Companion, link, envs, t_ns: int, observer, stats: RunStats) -> None:
    for env in envs:
        stats.received += 1
        if observer is not None:
            observer.on_received(env)
        companion.on_message(env)


def _send(companion: Companion, link, msgs, t_ns: int, observer, stats: RunStats, n_events: int) -> int:
    for m in msgs:
        raw = link.send(m)
        stats.sent += 1
        if observer is not None:
            observer.on_sent(m, raw, t_ns)
    if observer is not None:
        for ev in companion.events[n_events:]:
            observer.on_event(ev)
    return len(companion.events)


def loop_turn(companion: Companion, link, envs, t: int, observer, stats: RunStats, n_events: int) -> int:
    """One turn of the loop, the same live, in lock step and in replay: deliver the
    received messages, send the heartbeat when due, tick when due (setpoint first,
    then the deferred replan). Returns the number of events already observed."""
    _deliver(companion, link, envs, t, observer, stats)
    hb = link.heartbeat_tick(t)
    if hb and observer is not None:
        observer.on_sent(link.heartbeat_message, hb, t)
    if companion.due(t):
        stats.ticks += 1
        _tick_hook(observer, t)
        n_events = _send(companion, link, companion.tick(t), t, observer, stats, n_events)
        stats.tick_times_ns.append(time.monotonic_ns())  # when this tick's setpoint left
        n_events = _send(companion, link, companion.after_tick(t), t, observer, stats, n_events)
    return n_events


def run_live(companion: Companion, link, *, clock: str = "wall", duration_s: float | None = None,
             stop: threading.Event | None = None, observer: Observer | None = None,
             until_arrived: bool = False) -> RunStats:
    """Run the loop on ``link`` until ``duration_s`` (loop clock), ``stop``, or arrival; replans on a
    :class:`~companion.core.worker.ThreadedWorker` (on return: stopped, and the inline one back, unless a
    job is still running: then it stays for the next call)."""
    if companion.worker.mode != "threaded" and companion.worker.in_flight is None:
        companion.worker = ThreadedWorker()
    try:
        return _run_live(companion, link, clock, duration_s, stop, observer, until_arrived)
    finally:
        if companion.worker.in_flight is None:
            companion.worker.close()
            companion.worker = InlineWorker()


def _run_live(companion: Companion, link, clock, duration_s, stop, observer, until_arrived) -> RunStats:
    stats = RunStats()
    ap_clock = AutopilotClock() if clock == "autopilot" else None
    now = ap_clock.now if ap_clock else time.monotonic_ns
    t_start = None
    n_events = len(companion.events)  # events before this call were observed by the last one
    period_s = 1.0 / companion.s.setpoint_rate_hz
    stall_ns = int(max(STALL_MIN_S, STALL_PERIODS * period_s) * 1e9)
    last_turn_ns = time.monotonic_ns()
    while stop is None or not stop.is_set():
        turn_ns = time.monotonic_ns()
        if turn_ns - last_turn_ns > stall_ns:
            companion.on_stall(now(), (turn_ns - last_turn_ns) * 1e-9)
        last_turn_ns = turn_ns
        wait_s = (companion._next_tick_ns - now()) * 1e-9 if companion._next_tick_ns else 0.0
        link.wait_readable(min(max(wait_s, 0.0), period_s))
        envs = link.drain()
        if ap_clock:
            unsynced = ap_clock.sync_jump_ns is None
            for env in envs:
                ap_clock.observe(env)
            if unsynced and ap_clock.sync_jump_ns is not None and t_start is not None:
                t_start += ap_clock.sync_jump_ns  # --duration counts loop time flown, not the autopilot's uptime
        t = now()
        if ap_clock:  # stamp receptions on the loop clock, so staleness and recordings use one clock
            envs = [dataclasses.replace(e, t_ns=t) for e in envs]
        t_start = t if t_start is None else t_start
        n_events = loop_turn(companion, link, envs, t, observer, stats, n_events)
        if duration_s is not None and (t - t_start) * 1e-9 >= duration_s:
            break
        if until_arrived and companion.state is State.ARRIVED:
            break
    return stats


def run_lockstep(companion: Companion, link, sim, *, dt_s: float = 0.01, duration_s: float = 120.0,
                 observer: Observer | None = None, until_arrived: bool = True,
                 on_step: Callable[[float], None] | None = None) -> RunStats:
    """Alternate ``sim.step(dt_s)`` and one loop turn in this thread: deterministic.

    ``link`` must stamp envelopes with the simulated clock (``open_link(clock=...)``).
    """
    stats = RunStats()
    n_events = len(companion.events)  # events before this call were observed by the last one
    steps = int(round(duration_s / dt_s))
    for _ in range(steps):
        sim.step(dt_s)
        t = int(round(sim.t_s * 1e9))
        n_events = loop_turn(companion, link, link.drain(), t, observer, stats, n_events)
        if on_step is not None:
            on_step(sim.t_s)
        if until_arrived and companion.state is State.ARRIVED:
            break
    return stats
