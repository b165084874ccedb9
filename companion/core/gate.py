"""The gate: the one check every point the companion sends to the autopilot passes (ENU m, graph origin).

A point goes out only if

* **the point** is in Δ: its clearance (:meth:`companion.space.FlightSpace.clearance`: zones with
  their margins, pop-up zones, 3-D bands and altitude limits, the domain's edge) is positive, and at
  least the radius of the circle the vehicle flies about it (a plane's loiter radius for a point it
  holds at: ArduPlane circles a GUIDED point);
* **the way** the vehicle flies to it from where it is measured stays in Δ, or, from inside a margin,
  goes no deeper into it: the certified least clearance along the way
  (:meth:`~companion.space.FlightSpace.way_clearance`) is above ``min(c_vehicle, 0) − GATE_STEP_M / 2``.

The way is modelled as the autopilots fly (issue 29: ArduCopter in wind, 15–20 m off its setpoints, flew
straight at a setpoint across a building's corner):

* to a point of the trajectory being flown (a copter's setpoint at arc length s; a plane's carrot, which
  makes it follow the path up to the carrot distance ahead): the path from the vehicle's projection
  s_v to s, plus the vehicle's present error e₀ = vehicle − path(s_v) fading linearly to zero at s —
  the path itself for a vehicle on it, the straight segment for a straight path;
* to any other point (holds, escape points): the straight segment;
* and for a copter, also the straight segment from the last position target sent: ArduCopter's and
  PX4's position controllers do not jump to a new target but shape their own from where it was towards
  it (AC_PosControl's kinematic shaping), and the vehicle follows that shaped target, so a replan that
  moves the target across a building's corner would lead the vehicle across it.

A refused point is replaced by the first of these that passes: the farthest of a few points of the path
between the vehicle and the refused setpoint, the nearest free point to the refused one, the vehicle's
escape point (outside every margin, a plane's whole loiter circle too), the vehicle's own position
(which needs no way from the last target: see ``_replacement``). When none passes (a vehicle blown deep
into a margin), the escape point whose straight way from the vehicle goes least deep, if less deep than
its way to the last target sent; else nothing (the autopilot keeps the last point). The replacement is a
hold (zero velocity). When the trajectory itself leads into a margin the loop holds (a fault upstream,
see ``_trajectory_blocked``); when only the way is refused (the vehicle is off its path) a replan from
where it is is asked for, and after ``WAY_BLOCKED_HOLD_S`` of refusals the loop holds. Each episode is
announced once (log and STATUSTEXT), not every tick.
"""

from __future__ import annotations

import math

import numpy as np

from companion import messages as M
from companion.core.base import PLANE_HOLD_RADII, State
from companion.streamer import Setpoint, hold_setpoint

GATE_STEP_M = 0.25  # way samples at most this far apart; a way may go at most half of it deeper (m)
GATE_PATH_CANDIDATES = 8  # path points tried between the vehicle and a refused setpoint
WAY_REPLAN_S = 1.0  # a refused way asks for a replan at most this often, s
WAY_BLOCKED_HOLD_S = 3.0  # refusals of the way for this long make the loop hold, s


class Gate:
    """The airspace check of :class:`~companion.core.loop.Companion`'s output (a mixin)."""

    def _vehicle_s(self) -> float:
        """The vehicle's projection on the trajectory being flown (arc length, m), found once per position
        and trajectory: the gate, the carrot and the tracking error all need it each tick."""
        key = (id(self.streamer.traj), self.pose.t_ms, self.pose.east_m, self.pose.north_m)
        if getattr(self, "_vehicle_s_key", None) != key:
            self._vehicle_s_key = key
            self._vehicle_s_m = self.streamer.nearest_s(np.array([self.pose.east_m, self.pose.north_m]))
        return self._vehicle_s_m

    # -- ways ------------------------------------------------------------------------
    def _straight_ways(self, ends: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
        """Straight ways (m, k, 3) from ``start`` (3,) (default: the vehicle) to each of ``ends`` (m, 3),
        samples at most GATE_STEP_M apart."""
        a = self._vehicle_xyz() if start is None else np.asarray(start, float)
        ends = np.asarray(ends, float).reshape(-1, 3)
        n = int(np.ceil(np.linalg.norm(ends - a, axis=1).max(initial=0.0) / GATE_STEP_M)) + 1
        u = np.linspace(0.0, 1.0, max(n, 2))[None, :, None]
        return a + u * (ends[:, None, :] - a)

    def _tracking_ways(self, s_v: float, s_ends) -> tuple[np.ndarray, np.ndarray]:
        """(ways, paths) (m, k, 3) to the trajectory's points at arc lengths ``s_ends`` (m,) from the
        vehicle at projection ``s_v`` (m): the path from s_v with the vehicle's error fading out by the
        end (the module's docstring); ``paths`` the same without the error."""
        st = self.streamer
        s_ends = np.clip(np.asarray(s_ends, float).reshape(-1), s_v, st.traj.length_m)
        v = self._vehicle_xyz()
        e0_len = float(np.linalg.norm(v - self._path_xyz(np.array([s_v]))[0]))
        span = float((s_ends - s_v).max(initial=0.0))
        n = max(2, int(np.ceil(math.hypot(span, e0_len) / GATE_STEP_M)) + 1)
        u = np.linspace(0.0, 1.0, n)
        sig = s_v + u[None, :] * (s_ends - s_v)[:, None]  # (m, k)
        paths = self._path_xyz(sig.ravel()).reshape(len(s_ends), n, 3)
        e0 = v - paths[:, :1, :]
        return paths + (1.0 - u)[None, :, None] * e0, paths

    def _path_xyz(self, s) -> np.ndarray:
        """Trajectory points (n, 3) at horizontal arc lengths ``s`` (n,): its own altitude in 3-D,
        the flight altitude in 2-D."""
        st = self.streamer
        s = np.asarray(s, float)
        xy = st.traj.position(s)
        up = st.traj3.up(s) if st.traj3 is not None else np.full(len(s), self._up())
        return np.column_stack([xy, up])

    def _ways_pass(self, ways: np.ndarray, ends: np.ndarray | None = None) -> np.ndarray:
        """Which ``ways`` (m, k, 3) from the vehicle the gate lets through: no deeper than the vehicle is
        (see the module); with ``ends`` (m, 3), the ways' end points, also the straight way to each from
        the last position target sent (a copter's: the module says why)."""
        floor = min(self._clearance(self._vehicle_xyz()), 0.0) - GATE_STEP_M / 2
        ok = self.space.way_clearance(ways, floor) > floor
        last = self._last_target_xyz if ends is not None else None
        if last is not None:  # (a pop-up zone may have come over it since: then no deeper than it is)
            floor = min(self._clearance(last), 0.0) - GATE_STEP_M / 2
            ok &= self.space.way_clearance(self._straight_ways(ends, last), floor) > floor
        return ok

    def _points_pass(self, pts: np.ndarray, keep_m: float = 0.0) -> np.ndarray:
        """Which points (m, 3) are in Δ with at least ``keep_m`` m of clearance (and > 0)."""
        return self.space.clearance(pts) > max(keep_m, 0.0)

    # -- the gate ----------------------------------------------------------------------
    def _gated_setpoint(self, t_ns: int, sp: Setpoint, keep_m: float = 0.0) -> Setpoint | None:
        """``sp`` if it passes the gate, else a checked replacement hold or None (see the module)."""
        xyz = self._setpoint_xyz(sp)[None, :]
        s_v = None
        if not sp.hold and self.streamer.active:
            s_v = self._vehicle_s()
            ways, paths = self._tracking_ways(s_v, [sp.s_m])
        else:
            ways = paths = self._straight_ways(xyz)
        point_ok = bool(self._points_pass(xyz, keep_m)[0])
        if point_ok and self._ways_pass(ways, xyz)[0]:
            self._gate_clear(t_ns)
            return sp
        if not point_ok or (s_v is not None and self.space.way_clearance(paths, -GATE_STEP_M / 2)[0] <= -GATE_STEP_M / 2):
            # the trajectory itself (or a hold point) is in a margin: a fault upstream of the gate
            self._event(t_ns, "setpoint_blocked", f"setpoint ({sp.east_m:.1f}, {sp.north_m:.1f}, {sp.up_m:.1f}) is "
                        "inside a zone margin or outside the domain" + (f" or within {keep_m:.0f} m of one" if keep_m
                                                                         else "") + ": not sent")
            self._trajectory_blocked = not sp.hold and self.state is State.FLYING
        else:
            self._way_refused(t_ns, "the way to the setpoint crosses a zone margin")
        return self._replacement(t_ns, sp, s_v, keep_m)

    def _replacement(self, t_ns: int, sp: Setpoint, s_v: float | None, keep_m: float) -> Setpoint | None:
        """The first checked hold of: points of the path between the vehicle and ``sp`` (farthest first),
        the nearest free point to ``sp``, the vehicle's escape point, the vehicle's position; None if none
        passes."""
        cands, ways = [], []
        if s_v is not None and sp.s_m > s_v:
            s_k = s_v + (sp.s_m - s_v) * np.arange(GATE_PATH_CANDIDATES - 1, 0, -1) / GATE_PATH_CANDIDATES
            w, _ = self._tracking_ways(s_v, s_k)
            cands += list(w[:, -1, :])
            ways += list(w)
        clear = self.s.escape_clearance_m + (PLANE_HOLD_RADII * keep_m if keep_m > 0 else 0.0)
        own = self.space.escape_point(self._setpoint_xyz(sp), clear)  # the nearest free point to the one refused
        escape = self.space.escape_point(self._vehicle_xyz(), clear)
        cands += [own, escape, self._vehicle_xyz()]
        ways += list(self._straight_ways(np.array(cands[-3:])))
        k = max(len(w) for w in ways)
        padded = np.array([np.vstack([w, np.repeat(w[-1:], k - len(w), axis=0)]) for w in ways])
        ok = self._points_pass(np.array(cands), keep_m) & self._ways_pass(padded, np.array(cands))
        # a hold where the vehicle is needs no way from the last target: the autopilot's own shaped target,
        # between that target and the vehicle, comes back towards the vehicle along the way it came
        ok[-1] = self._points_pass(np.array(cands[-1:]), keep_m)[0]
        if not ok.any():
            return self._least_deep(t_ns, sp, np.array(cands[-3:-1]), keep_m)
        e, n, u = (float(v) for v in cands[int(np.argmax(ok))])
        return hold_setpoint(t_ns, e, n, u if self.space.dims == 3 else sp.up_m, sp.psi)

    def _least_deep(self, t_ns: int, sp: Setpoint, escapes: np.ndarray, keep_m: float) -> Setpoint | None:
        """No replacement passes (a vehicle blown deep into a margin, its last target round a corner): of
        the escape points ``escapes`` (m, 3), which are clear, the one whose straight way from the vehicle
        goes least deep into a margin, if less deep than its way to the last target sent, which it flies
        when nothing is sent (ArduCopter SITL, 6 m/s wind: 2.7 s of nothing sent took the copter from 4.5
        to 7.2 m into a building's margin); else None."""
        score = np.where(self._points_pass(escapes, keep_m), self.space.way_clearance(self._straight_ways(escapes), np.inf),
                         -np.inf)
        last = self._last_target_xyz
        keep = -np.inf if last is None else float(self.space.way_clearance(self._straight_ways(last[None]), np.inf)[0])
        i = int(np.argmax(score))
        if not score[i] > keep:
            self._event(t_ns, "setpoint_blocked", "no reachable point outside the margins: nothing sent")
            return None
        self._event(t_ns, "setpoint_blocked", f"no way out of the margins is clear: the least deep one "
                    f"({max(-score[i], 0.0):.1f} m into a margin; {max(-keep, 0.0):.1f} m on the way to the last target)")
        e, n, u = (float(v) for v in escapes[i])
        return hold_setpoint(t_ns, e, n, u if self.space.dims == 3 else sp.up_m, sp.psi)

    def _way_refused(self, t_ns: int, why: str) -> None:
        """A way refused (the vehicle is off its path): announce the episode once, ask for a replan
        from where the vehicle is (at most every WAY_REPLAN_S)."""
        if self._way_blocked_ns is None:
            self._way_blocked_ns = t_ns
            self._event(t_ns, "way_blocked", f"{why}: sending a point the vehicle can reach safely")
            self._pending_out.append(self._statustext(M.MAV_SEVERITY_WARNING, "CPG: way blocked, flying a safe point"))
        if self.replanning and self.state is State.FLYING and t_ns >= self._next_way_replan_ns:
            self._next_way_replan_ns = t_ns + int(WAY_REPLAN_S * 1e9)
            self._pending_trigger = self._pending_trigger or "way blocked"

    def _gate_clear(self, t_ns: int) -> None:
        if self._way_blocked_ns is not None:
            self._event(t_ns, "status", f"way clear again after {(t_ns - self._way_blocked_ns) * 1e-9:.1f} s")
            self._way_blocked_ns = None

    def _way_blocked_too_long(self, t_ns: int) -> bool:
        return self._way_blocked_ns is not None and t_ns - self._way_blocked_ns >= WAY_BLOCKED_HOLD_S * 1e9
