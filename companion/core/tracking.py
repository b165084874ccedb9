"""Tracking error as a measured quantity, and the speed limits that follow from it (issue 29).

In wind ArduCopter trails its setpoints (SITL, 6 m/s: 15–20 m) and is blown across the path; an
error the size of the margin is an entry into it. So the loop measures, at every tick it flies a
trajectory (graph ENU, m):

* the cross-track error e⊥ (> 0: the vehicle is left of the path), the along-track lag (the
  setpoint's arc length minus the vehicle's projection's) and de⊥/dt (m/s, over one tick);
* the peak |e⊥| on the trajectory being flown, remembered with a decay time ``TRACKING_MEMORY_S``;
  a new trajectory starts it afresh (once its speed cap has taken it), and a jump of more than
  ``TRACKING_JUMP_M`` in one tick (a re-anchored position, not the controller's error) is not counted;
* the wind the autopilot reports: ArduPilot's WIND (speed, the direction it comes from), PX4's
  WIND_COV (its velocity, NED), when they come; logged with the errors.

The speed profile follows (at each replan): the error predicted along the new trajectory, the peak
error (a position controller's lag grows with speed), may use ``tracking_error_share`` of the margin.
Where the trajectory's clearance c(s) outside the margins is below the peak, the speed is capped at
cruise × (c(s) + share·margin) / peak (at least ``TRACKING_MIN_SPEED_SHARE`` of it): on a stretch
along a margin (c = 0) the predicted error is then share·margin; away from margins the vehicle flies
at full speed. The profile's backward pass makes it slow *before* such a stretch, not after.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


TRACKING_MEMORY_S = 20.0  # the peak cross-track error decays with this time constant, s
TRACKING_MIN_SPEED_SHARE = 0.3  # the adapted cruise speed is never below this share of the set one
TRACKING_EVENT_S = 5.0  # the tracking state goes to the log this often while it limits the speed, s
CLEARANCE_SAMPLE_M = 2.0  # the trajectory's clearance is sampled this often for the near-margin cap, m
TRACKING_JUMP_M = 5.0  # a cross-track error that changes more than this from one tick to the next is a jump, m


@dataclass(frozen=True, slots=True)
class TrackingError:
    """One measurement: ``cross_m`` (> 0 left of the path), ``along_m`` (setpoint ahead of the
    vehicle's projection, m), ``cross_rate_mps``, ``peak_m`` (the decayed peak |cross|), at ``t_ns``."""

    t_ns: int
    cross_m: float
    along_m: float
    cross_rate_mps: float
    peak_m: float


class Tracking:
    """The tracking-error measurement of :class:`~companion.core.loop.Companion` (a mixin)."""

    def _measure_tracking(self, t_ns: int, sp_s_m: float, s_v: float) -> TrackingError:
        """Measure the error of the vehicle at projection ``s_v`` (m) to the trajectory, with the
        setpoint at ``sp_s_m`` (m); keeps the decayed peak."""
        st = self.streamer
        p, t, _ = st.traj.evaluate([s_v])
        d = np.array([self.pose.east_m, self.pose.north_m]) - p[0]
        cross = float(-d[0] * t[0][1] + d[1] * t[0][0])
        prev = self.tracking
        dt = (t_ns - prev.t_ns) * 1e-9 if prev is not None else 0.0
        rate = (cross - prev.cross_m) / dt if prev is not None and 0.0 < dt < 1.0 else 0.0
        peak = abs(cross)
        if prev is not None:
            if abs(cross - prev.cross_m) > TRACKING_JUMP_M:  # a position that jumped (a re-anchor, a reboot),
                peak, rate = 0.0, 0.0  # not tracking: it is not the controller's error
            peak = max(peak, prev.peak_m * math.exp(-max(dt, 0.0) / TRACKING_MEMORY_S))
        self.tracking = TrackingError(t_ns, cross, float(sp_s_m - s_v), float(rate), float(peak))
        if self._speed_share() < 1.0 and t_ns - self._tracking_logged_ns >= TRACKING_EVENT_S * 1e9:
            self._tracking_logged_ns = t_ns
            w = self.wind_enu
            self._event(t_ns, "tracking", f"tracking error {cross:+.1f} m across, {sp_s_m - s_v:.1f} m behind, peak "
                        f"{peak:.1f} m: speed at {self._speed_share():.0%}"
                        + (f"; wind {math.hypot(*w):.1f} m/s" if w is not None else ""),
                        {"cross_m": cross, "along_m": sp_s_m - s_v, "cross_rate_mps": rate, "peak_m": peak,
                         "speed_share": self._speed_share(), "wind_enu_mps": list(w) if w is not None else None})
        return self.tracking

    def _tracking_restart(self) -> None:
        """A new trajectory (a replan, after its speed cap took the peak): measure afresh on it, so that
        one episode (a gust, a re-anchored position) slows one replan's trajectory, not the flight."""
        if self.tracking is not None:
            self.tracking = TrackingError(self.tracking.t_ns, 0.0, 0.0, 0.0, 0.0)

    def _speed_share(self) -> float:
        """The share of the cruise speed flown along a margin (c = 0), from the peak tracking error."""
        allowed = self.s.tracking_error_share * self.space.margin_m
        peak = self.tracking.peak_m if self.tracking is not None else 0.0
        if allowed <= 0 or peak <= allowed:
            return 1.0
        return max(TRACKING_MIN_SPEED_SHARE, allowed / peak)

    def _near_margin_cap(self, traj, cruise_mps: float):
        """The speed cap (a function of horizontal arc length m → m/s) near margins (see the module),
        or None when the peak error is within the allowed share of the margin."""
        allowed = self.s.tracking_error_share * self.space.margin_m
        peak = self.tracking.peak_m if self.tracking is not None else 0.0
        if allowed <= 0 or peak <= allowed:  # (share 0: off)
            return None
        horizontal = getattr(traj, "horizontal", traj)
        s = np.linspace(0.0, horizontal.length_m, max(2, int(horizontal.length_m / CLEARANCE_SAMPLE_M) + 1))
        up = traj.up(s) if horizontal is not traj else np.full(len(s), self._up())
        c = self.space.clearance(np.column_stack([horizontal.position(s), up]))
        cap = cruise_mps * np.clip((np.maximum(c, 0.0) + allowed) / peak, TRACKING_MIN_SPEED_SHARE, 1.0)
        return lambda q: np.interp(q, s, cap)
