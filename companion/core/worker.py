"""The planner's worker: replans and goal searches run off the loop's thread; their results are taken at a tick.

The loop (:class:`~companion.core.loop.Companion`) hands a job to the worker with :meth:`submit` only
when nothing is in flight (it keeps the newest replan it wants itself), and takes a finished one with
:meth:`poll` at the start of a tick, before that tick's setpoint. So the only thing timing decides is
*which tick* takes a result; the loop records it (the ``plan_id`` of the event that takes it), and a
replay takes each result at the tick the recording says.

Two kinds, chosen by the runner:

* :class:`ThreadedWorker` (live runs): one background thread runs the job; a slow or stuck planner
  delays no setpoint;
* :class:`InlineWorker` (lock step, replay, tests): the job runs when submitted, on the caller's
  thread; its result is taken at the next tick, or at the tick ``schedule`` gives (a replay).

Times are loop-clock integer ns.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True, slots=True)
class Done:
    """A finished job: ``request`` as submitted, what ``fn`` returned (or raised) and how long it ran."""

    plan_id: int
    request: object
    result: object
    error: BaseException | None
    submitted_ns: int
    run_ms: float  # wall ms spent in the job


class InlineWorker:
    """Runs each job at :meth:`submit`, in the caller's thread; :meth:`poll` hands it back at the first
    tick after the submit, or, for a job in ``schedule`` (plan_id -> (submitted ns, taken ns or None),
    loop time), at the first tick at or after the time it was taken, never if it was not (a replay
    taking results where the recorded flight took them; a job submitted at another time than
    recorded, as in a replay with other settings, is taken at the next tick)."""

    mode = "inline"

    def __init__(self, schedule: dict[int, tuple[int, int | None]] | None = None) -> None:
        self._schedule = dict(schedule or {})
        self._last_id = 0
        self._done: Done | None = None

    @property
    def in_flight(self) -> tuple[int, int] | None:
        """(plan_id, submitted ns) of the job not yet taken, or None."""
        return None if self._done is None else (self._done.plan_id, self._done.submitted_ns)

    def submit(self, fn: Callable[[object], object], request, t_ns: int) -> int:
        """Run ``fn(request)``; returns its plan_id (1, 2, ... in submit order)."""
        if self._done is not None:
            raise RuntimeError("a job is in flight: poll it first")
        self._last_id += 1
        self._done = _run(self._last_id, fn, request, t_ns)
        return self._last_id

    def poll(self, t_ns: int) -> Done | None:
        """The finished job due at tick ``t_ns``, or None."""
        d = self._done
        if d is None:
            return None
        asked, due = self._schedule.get(d.plan_id, (None, None))
        if (due is not None and t_ns >= due) if asked == d.submitted_ns else (t_ns > d.submitted_ns):
            self._done = None
            return d
        return None

    def close(self) -> None:
        pass


class ThreadedWorker:
    """One daemon thread that runs one job at a time; :meth:`poll` takes it once finished."""

    mode = "threaded"

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._job: tuple | None = None  # (plan_id, fn, request, submitted_ns) waiting for the thread
        self._flight: tuple[int, int] | None = None
        self._done: Done | None = None
        self._last_id = 0
        self._closed = False
        self._thread = threading.Thread(target=self._serve, name="planner worker", daemon=True)
        self._thread.start()

    @property
    def in_flight(self) -> tuple[int, int] | None:
        with self._cv:
            return self._flight

    def submit(self, fn: Callable[[object], object], request, t_ns: int) -> int:
        with self._cv:
            if self._flight is not None:
                raise RuntimeError("a job is in flight: poll it first")
            self._last_id += 1
            self._flight = (self._last_id, t_ns)
            self._job = (self._last_id, fn, request, t_ns)
            self._cv.notify()
            return self._last_id

    def poll(self, t_ns: int) -> Done | None:
        with self._cv:
            d, self._done = self._done, None
            if d is not None:
                self._flight = None
            return d

    def close(self) -> None:
        """Stop the thread once its job (if any) returns; a stuck job is left to the daemon thread."""
        with self._cv:
            self._closed = True
            self._cv.notify()

    def _serve(self) -> None:
        while True:
            with self._cv:
                while self._job is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                (plan_id, fn, request, t_ns), self._job = self._job, None
            done = _run(plan_id, fn, request, t_ns)
            with self._cv:
                self._done = done


def _run(plan_id: int, fn, request, t_ns: int) -> Done:
    t0 = time.perf_counter()
    try:
        result, error = fn(request), None
    except Exception as e:  # handed to the loop's thread, which raises it (programmer error, not "no path")
        result, error = None, e
    return Done(plan_id, request, result, error, t_ns, (time.perf_counter() - t0) * 1e3)
