"""The wind limit (issue 29): a route is not started in a wind above ``max_wind_mps``, and the loop says so
before, not after.

In wind a position controller trails its setpoints and is blown across the path; above some wind the
error outgrows the margin whatever the speed profile does (ArduCopter SITL with 8 m margins: 4 m/s
kept every flight within half the margin; 6 m/s, 4.2 m/s at the 30 m flown, took flights 4.8 m into
it and once into a building's corner). So:

* **The wind** (east, north) m/s, the way the air moves, is the larger of
  - the autopilot's estimate (ArduPilot's WIND, PX4's WIND_COV; :mod:`companion.telemetry` asks for
    it at 2 Hz): the strongest of the estimates of the last ``WIND_FRESH_S`` (an EKF's estimate wanders:
    ArduCopter SITL once said 1.3 m/s in 5.7 m/s of wind, and 5.0 m/s a few seconds later); an
    ArduPilot WIND of exactly 0 m/s is *no* estimate (a copter's EKF3 without drag fusion,
    EK3_DRAG_BCOEF_X = 0, keeps its wind states at zero);
  - the wind the operator declared (``wind_mps`` from ``wind_from_deg``, compass, where it comes
    from), when set.
* **Before a route starts** (the first plan of a flight) the loop waits for the autopilot's wind: until
  its estimates span ``WIND_WINDOW_S``, for at most ``WIND_WAIT_S`` after the first position once the
  autopilot has accepted the request, ``WIND_ACK_WAIT_S`` after asking while it has not answered. With a
  wind above ``max_wind_mps`` it does not start: it holds where the vehicle is, says why (STATUSTEXT and
  a ``wind`` event), and starts once the wind has been at most ``max_wind_mps`` − ``WIND_HYSTERESIS_MPS``
  for the hold's dwell. With no wind known it starts and says once that the limit is not checked, and
  how to make it so.
* **In flight** a wind that rises ``WIND_HYSTERESIS_MPS`` above the limit (the route was accepted: an
  estimate that wanders just over it is no reason to stop) makes a copter hold where it is (a hovering copter
  holds its point in a wind it could not track a path in) until it is below the limit less the
  hysteresis; a plane, which cannot stop, flies on, slowed near margins by the tracking-error speed cap
  (:mod:`companion.core.tracking`). Either is said once per rise.

``max_wind_mps`` = 0 turns the limit off.
"""

from __future__ import annotations

import math

from companion import messages as M

WIND_FRESH_S = 5.0  # the autopilot's estimate is used this long after it came, s
WIND_WAIT_S = 4.0  # before a route: wait at most this long after the first position for the autopilot's wind, s
WIND_WINDOW_S = 2.0  # ... until its estimates span this long, s
WIND_ACK_WAIT_S = 0.3  # ... but only this long after asking when the autopilot has not acknowledged the request, s
WIND_HYSTERESIS_MPS = 0.5  # a route refused for wind starts once the wind is this far below the limit, m/s
WIND_REFUSED = "wind"  # the start of every reason for a wind hold


def wind_from_message(msg) -> tuple[float, float] | None:
    """The wind velocity (east, north) m/s (the way the air moves) of a WIND or WIND_COV message, or
    None if it is not finite. WIND: ``direction`` deg is where it comes from (compass); WIND_COV:
    ``wind_x``/``wind_y`` are north/east velocity (NED)."""
    if isinstance(msg, M.Wind):
        to = math.radians(msg.direction) + math.pi
        e, n = msg.speed * math.sin(to), msg.speed * math.cos(to)
    else:
        e, n = msg.wind_y, msg.wind_x
    return (float(e), float(n)) if math.isfinite(e) and math.isfinite(n) and math.hypot(e, n) < 100.0 else None


def wind_text(enu: tuple[float, float]) -> str:
    """'7.1 m/s from 100°' for a wind (east, north) m/s, the way the air moves (compass from-direction)."""
    frm = math.degrees(math.atan2(-enu[0], -enu[1])) % 360.0
    return f"{math.hypot(*enu):.1f} m/s from {frm:03.0f}°"


class WindLimit:
    """The wind limit of :class:`~companion.core.loop.Companion` (a mixin)."""

    @property
    def wind_enu(self) -> tuple[float, float] | None:
        """The autopilot's last wind estimate (east, north) m/s, the way the air moves, or None."""
        return self._wind_samples[-1][1] if self._wind_samples else None

    def _take_wind(self, env: M.Envelope) -> None:
        msg = env.msg
        if isinstance(msg, M.Wind) and msg.speed == 0.0:
            self._wind_unestimated = True  # ArduPilot without a wind estimate (see the module)
            return
        w = wind_from_message(msg)
        if w is not None:
            self._wind_unestimated = False
            self._wind_samples.append((env.t_ns, w))
            while env.t_ns - self._wind_samples[0][0] > WIND_FRESH_S * 1e9:
                self._wind_samples.popleft()

    def _wind(self, t_ns: int) -> tuple[tuple[float, float] | None, str]:
        """The wind (east, north) m/s the limit judges, and where it comes from ('autopilot',
        'declared'), or (None, why there is none)."""
        fresh = [w for t, w in self._wind_samples if t_ns - t <= WIND_FRESH_S * 1e9]
        measured = max(fresh, key=lambda w: math.hypot(*w)) if fresh else None
        declared = None
        if self.s.wind_mps is not None:
            w = math.radians(self.s.wind_from_deg)
            declared = (-self.s.wind_mps * math.sin(w), -self.s.wind_mps * math.cos(w))
        if measured is not None and (declared is None or math.hypot(*measured) >= math.hypot(*declared)):
            return measured, "autopilot"
        if declared is not None:
            return declared, "declared"
        if self._wind_unestimated:
            return None, ("the autopilot does not estimate the wind (ArduCopter: set EK3_DRAG_BCOEF_X/Y and "
                          "EK3_DRAG_MCOEF); declare it with companion.wind_mps")
        return None, "the autopilot reports no wind; declare it with companion.wind_mps"

    def _wind_pending(self, t_ns: int) -> bool:
        """Before a route: the autopilot was asked for its wind and may still answer."""
        if not self.s.request_telemetry or self.s.max_wind_mps <= 0 or self._wind_unestimated \
                or self._first_pose_ns is None:
            return False
        want = next((w for w in self.telemetry.wants.values() if w.optional_for == self.autopilot.autopilot
                     and w.name in ("WIND", "WIND_COV")), None)
        if want is None or want.given_up or want.first_ask_ns is None:
            return False
        if want.answer == "ACCEPTED":  # it comes at 2 Hz: a window of it
            span = self._wind_samples[-1][0] - self._wind_samples[0][0] if self._wind_samples else -1
            return span < WIND_WINDOW_S * 1e9 and t_ns - self._first_pose_ns < WIND_WAIT_S * 1e9
        return want.answer == "no answer" and t_ns - want.first_ask_ns < WIND_ACK_WAIT_S * 1e9

    def _wind_refusal(self, t_ns: int) -> str | None:
        """Before a route: the reason not to start it (the wind is above the limit), or None."""
        limit = self.s.max_wind_mps
        if limit <= 0:
            return None
        wind, source = self._wind(t_ns)
        if wind is None:
            if not self._wind_said:
                self._wind_said = True
                self._event(t_ns, "wind", f"wind limit {limit:.1f} m/s not checked: {source}", {"limit_mps": limit})
                self._pending_out.append(self._statustext(M.MAV_SEVERITY_WARNING, "CPG: wind unknown, limit not checked"))
            return None
        speed = math.hypot(*wind)
        refused = self._hold_reason.startswith(WIND_REFUSED)
        if speed <= limit - (WIND_HYSTERESIS_MPS if refused else 0.0):
            if not self._wind_said:
                self._wind_said = True
                self._event(t_ns, "wind", f"wind {wind_text(wind)} ({source}) within the {limit:.1f} m/s limit: "
                            "flying", {"wind_enu_mps": list(wind), "source": source, "limit_mps": limit})
            return None
        if not refused:
            self._event(t_ns, "wind", f"wind {wind_text(wind)} ({source}) above the {limit:.1f} m/s limit: the route "
                        f"is not started (it starts below {limit - WIND_HYSTERESIS_MPS:.1f} m/s)",
                        {"wind_enu_mps": list(wind), "source": source, "limit_mps": limit, "refused": True})
        return f"{WIND_REFUSED} {speed:.1f} m/s > {limit:.1f} m/s limit: " + ("holding" if self._route_started else "not flying")

    def _wind_in_flight(self, t_ns: int) -> str | None:
        """In flight: the reason for a copter to hold (the wind rose above the limit), or None; a rise
        is said once (see the module)."""
        limit = self.s.max_wind_mps
        if limit <= 0:
            return None
        wind, source = self._wind(t_ns)
        if wind is None:
            return None
        speed = math.hypot(*wind)
        if self._wind_over and speed <= limit - WIND_HYSTERESIS_MPS:
            self._wind_over = False
        if speed <= limit + (0.0 if self._wind_over else WIND_HYSTERESIS_MPS):
            return None
        copter = self._profile() == "copter"
        if not self._wind_over:
            self._wind_over = True
            self._event(t_ns, "wind", f"wind {wind_text(wind)} ({source}) rose above the {limit:.1f} m/s limit in "
                        "flight: " + ("holding" if copter else "flying on, slower near margins"),
                        {"wind_enu_mps": list(wind), "source": source, "limit_mps": limit})
            if not copter:
                self._pending_out.append(self._statustext(M.MAV_SEVERITY_WARNING,
                                                          f"CPG: wind {speed:.1f} m/s above {limit:.1f} limit"))
        return f"{WIND_REFUSED} {speed:.1f} m/s > {limit:.1f} m/s limit: holding" if copter else None
