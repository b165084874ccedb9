"""Holds and recovery: stale telemetry, holding outside every margin, arrival."""

from __future__ import annotations

import re

from companion import messages as M
from companion.core.base import (
    HOLD_MIN_DWELL_S,
    MARGIN_HOLD_REASONS,
    PLANE_HOLD_RADII,
    State,
)
from companion.streamer import Setpoint, hold_setpoint


class Holds:
    """The holds of :class:`~companion.core.loop.Companion` (a mixin)."""

    def _on_stale(self, t_ns: int) -> list:
        if self.s.stale_action == "stop":
            if self.state is not State.STOPPED:
                self._set_state(t_ns, State.STOPPED, "telemetry stale: setpoints stopped")
                return [self._statustext(M.MAV_SEVERITY_CRITICAL, "CPG: telemetry stale, setpoints stopped")]
            return []
        if self.state is not State.HOLD or self._hold_reason != "stale":
            last = self.streamer.last
            if last is not None and not last.hold:
                hold = hold_setpoint(t_ns, last.east_m, last.north_m, last.up_m, last.psi)
            else:
                hold = self._hold or self._hold_at_vehicle(t_ns)
            self._hold, self._hold_reason = hold, "stale"
            self._hold_since_ns = t_ns
            self.streamer.last = None
            self._set_state(t_ns, State.HOLD, "telemetry stale: holding")
            return [self._statustext(M.MAV_SEVERITY_CRITICAL, "CPG: telemetry stale, holding")] \
                + self._emit(t_ns, self._hold)
        return self._emit(t_ns, self._hold)

    def _enter_hold(self, t_ns: int, why: str) -> list:
        # said once per kind of hold: a reason that differs only in its numbers ("altitude 560 m ...",
        # "altitude 559 m ...") is the same hold (one STATUSTEXT per change, not per metre)
        first = self.state is not State.HOLD or _kind(self._hold_reason) != _kind(why)
        if self.state is not State.HOLD:
            self._hold_since_ns = t_ns
        self._hold = self._hold_at_vehicle(t_ns)
        self._hold_reason = why
        self.streamer.clear()
        self.streamer.last = None
        out = []
        if first:
            self._plan_epoch += 1  # a replan asked for before this hold is not flown (companion.core.replanning)
            self._set_state(t_ns, State.HOLD, why)
            out.append(self._statustext(M.MAV_SEVERITY_WARNING, f"CPG: {why}"))
        return out + self._emit(t_ns, self._hold)

    def _keep_holding(self, t_ns: int, why: str) -> list:
        """Hold for ``why``: at the present hold point if the loop already holds for the same kind of
        reason (a retry that finds the same cause: the point does not follow a drifting vehicle), else
        as :meth:`_enter_hold`."""
        if self.state is State.HOLD and self._hold is not None and _kind(self._hold_reason) == _kind(why):
            self._hold_reason = why
            return self._emit(t_ns, self._hold)
        return self._enter_hold(t_ns, why)

    def _hold_may_end(self, t_ns: int) -> bool:
        """The hysteresis of hold -> fly: the hold has lasted ``HOLD_MIN_DWELL_S``, and one entered in a
        margin (``MARGIN_HOLD_REASONS``) also waits until the vehicle is out of every margin."""
        if t_ns - self._hold_since_ns < HOLD_MIN_DWELL_S * 1e9:
            return False
        if self._hold_reason.startswith(MARGIN_HOLD_REASONS):
            return self._clearance(self._vehicle_xyz()) > 0
        return True

    def _arrive(self, t_ns: int) -> list:
        if self.state is not State.ARRIVED:
            tg = self.target
            self._hold = hold_setpoint(t_ns, tg.east_m, tg.north_m, self._target_up(), tg.psi)
            self._set_state(t_ns, State.ARRIVED, f"target reached ({self._distance_to_target():.1f} m): holding")
            return [self._statustext(M.MAV_SEVERITY_NOTICE, "CPG: target reached, holding")] \
                + self._item_reached() + self._emit(t_ns, self._hold)
        return self._emit(t_ns, self._hold)

    def _hold_at_vehicle(self, t_ns: int) -> Setpoint:
        """Hold at the vehicle, or at the nearest point outside every margin if it is inside one.

        A plane circles its hold point at its loiter radius R (clockwise in ArduPlane): the point
        is put ``PLANE_HOLD_RADII``·R + ``escape_clearance_m`` away from every margin, so the whole
        circle, and the overshoot of entering it, stays clear."""
        clear = self.s.escape_clearance_m
        if self._profile() == "plane":
            clear += PLANE_HOLD_RADII * abs(self._plane_param("WP_LOITER_RAD"))
        xyz = self.space.escape_point(self._vehicle_xyz(), clear)
        up = float(xyz[2]) if self.space.dims == 3 else self._up()
        return hold_setpoint(t_ns, float(xyz[0]), float(xyz[1]), up, self.pose.psi)


def _kind(reason: str) -> str:
    """A hold's reason without its numbers."""
    return re.sub(r"[-+]?\d[\d.]*", "#", reason)
