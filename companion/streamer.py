"""Setpoints sampled from the current trajectory by arc length, on a speed profile.

The streamer owns "where along which trajectory are we": given the loop time
it returns a :class:`Setpoint` (graph ENU). A new trajectory from a replan is
taken over *without a jump*: the streamer continues from the point of the new
trajectory nearest to its last setpoint, at its last commanded speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.profile import SpeedLimits, SpeedProfile, speed_profile
from cpgplan.query.trajectory import Trajectory

MAX_LEAD_M = 10.0  # how far the setpoint may run ahead of a lagging vehicle, m


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A commanded state in graph ENU: m, m/s, m/s²; ``psi`` rad from east, CCW."""

    t_ns: int
    east_m: float
    north_m: float
    up_m: float
    v_east_mps: float
    v_north_mps: float
    a_east_mps2: float
    a_north_mps2: float
    psi: float
    s_m: float  # (horizontal) arc length along the current trajectory
    speed_mps: float  # horizontal
    hold: bool = False
    v_up_mps: float = 0.0
    a_up_mps2: float = 0.0

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.east_m, self.north_m])


def hold_setpoint(t_ns: int, east_m: float, north_m: float, up_m: float, psi: float) -> Setpoint:
    return Setpoint(t_ns, east_m, north_m, up_m, 0.0, 0.0, 0.0, 0.0, psi, 0.0, 0.0, hold=True)


class Streamer:
    """Samples one trajectory at a time.

    A 2-D trajectory is flown at the altitude given to :meth:`sample`; a 3-D one
    (:class:`cpgplan.query.trajectory.Trajectory3D`) at its own: the setpoint gets z(s), the
    climb rate v·tan γ and the vertical acceleration a·tan γ + v²·d tan γ/ds. Either
    way ``traj`` is the plan view (horizontal arc length s, m) and ``traj3`` the
    3-D trajectory or None.
    """

    def __init__(self, limits: SpeedLimits):
        self.limits = limits
        self.traj: Trajectory | None = None
        self.traj3 = None
        self.profile: SpeedProfile | None = None
        self._t_ns = 0
        self._s = 0.0
        self.last: Setpoint | None = None

    def set_trajectory(self, traj, t_ns: int, vehicle_xy: np.ndarray | None = None,
                       v_start: float | None = None, extra_cap=None, s_vehicle: float = 0.0) -> float:
        """Take over ``traj`` (a 2-D or 3-D trajectory that starts at the vehicle, or that the vehicle
        has flown ``s_vehicle`` m of: a replan taken late, re-anchored) at loop time ``t_ns``.

        No jump: the new setpoint keeps the along-track lead the last one had over
        the vehicle (at most ``MAX_LEAD_M``) and its speed; the cross-track error
        is what the replan removes. Taken over after the last setpoint (a replan's result taken at
        a later tick than the setpoint before it), that lead is the one the last setpoint would have
        now, advanced on its profile to ``t_ns``: the vehicle moved on meanwhile, and measuring it
        against the last setpoint where it was would take that tick's advance off the lead at every
        replan (the setpoint would fall back onto the vehicle). ``extra_cap``: a further speed cap
        v(s) for the profile (:func:`companion.profile.speed_profile`). Returns the arc length where
        streaming starts (m).
        """
        traj3 = traj if hasattr(traj, "horizontal") else None
        traj = getattr(traj, "horizontal", traj)
        s_vehicle = float(np.clip(s_vehicle, 0.0, traj.length_m))
        s0 = s_vehicle
        if self.last is not None and not self.last.hold and self.traj is not None:
            if vehicle_xy is not None:
                lead = self._s_advanced(t_ns) - self.nearest_s(np.asarray(vehicle_xy, float))
                s0 = float(np.clip(s_vehicle + lead, s_vehicle, min(s_vehicle + MAX_LEAD_M, traj.length_m)))
            v_start = self.last.speed_mps if v_start is None else v_start
        v_start = 0.0 if v_start is None else v_start
        self.traj, self.traj3 = traj, traj3
        self.profile = speed_profile(traj if traj3 is None else traj3, self.limits, v_start, 0.0, s_start=s0,
                                     extra_cap=extra_cap)
        self._t_ns = t_ns
        self._s = s0
        return s0

    def _s_advanced(self, t_ns: int) -> float:
        """Arc length (m) the last setpoint would reach at ``t_ns`` on the current profile (its own
        before or at its time)."""
        dt = (t_ns - self.last.t_ns) * 1e-9
        if dt <= 0.0 or self.profile is None:
            return self.last.s_m
        pr = self.profile
        return float(pr.s_at(np.interp(self.last.s_m, pr.s, pr.t) + dt))

    def clear(self) -> None:
        self.traj = self.traj3 = self.profile = None

    @property
    def active(self) -> bool:
        return self.traj is not None

    def remaining_m(self) -> float:
        if self.traj is None or self.last is None:
            return 0.0
        return self.traj.length_m - self.last.s_m

    def sample(self, t_ns: int, up_m: float, vehicle_xy: np.ndarray | None = None,
               vehicle_v: np.ndarray | None = None) -> Setpoint:
        """Setpoint at loop time ``t_ns``: advanced by the profile speed, never more than
        ``MAX_LEAD_M`` ahead of the vehicle's projection on the trajectory; at ``up_m`` (m) on a
        2-D trajectory, at the trajectory's altitude on a 3-D one.

        3-D: the climb rate is tan γ times the horizontal speed the vehicle makes along the path
        (``vehicle_v``, ENU m/s), and the setpoint is never behind the vehicle's projection: wind
        that slows the vehicle over the ground would otherwise steepen the flown path beyond the
        planned angle while the setpoint waits for it, and wind that pushes it along would leave
        its altitude behind (distance flown without the climb planned for it)."""
        tr, pr = self.traj, self.profile
        dt = max(0.0, (t_ns - self._t_ns) * 1e-9)
        s = float(pr.s_at(np.interp(self._s, pr.s, pr.t) + dt))  # the profile's own s(t)
        if vehicle_xy is not None:
            s_v = self.nearest_s(np.asarray(vehicle_xy, float))
            s = max(self._s, min(s, s_v + MAX_LEAD_M))
            if self.traj3 is not None:
                s = max(s, s_v)
        self._s, self._t_ns = s, t_ns
        pos, tan, kap = tr.evaluate([s])
        p, t, kappa = pos[0], tan[0], float(kap[0])
        v = float(pr.speed(s))
        a_long = float(pr.accel(s))
        normal = np.array([-t[1], t[0]])
        a = a_long * t + v * v * kappa * normal
        v_up = a_up = 0.0
        if self.traj3 is not None:
            z, tg, dtg = (float(q[0]) for q in self.traj3.vertical([s]))
            v_along = v if vehicle_v is None else max(0.0, float(np.asarray(vehicle_v, float)[:2] @ t))
            v_along = min(v_along, self.limits.climb_max_mps / max(tg, 1e-9), self.limits.descent_max_mps / max(-tg, 1e-9))
            up_m, v_up, a_up = z, v_along * tg, a_long * tg + v_along * v_along * dtg
        sp = Setpoint(t_ns, float(p[0]), float(p[1]), up_m, v * t[0], v * t[1], float(a[0]), float(a[1]),
                      float(np.arctan2(t[1], t[0])), s, v, v_up_mps=v_up, a_up_mps2=a_up)
        self.last = sp
        return sp

    def up_at(self, s_m: float, default: float) -> float:
        """Altitude (m) of the trajectory at arc length ``s_m``: its own for a 3-D one, else ``default``."""
        if self.traj3 is None:
            return default
        return float(self.traj3.up([min(max(s_m, 0.0), self.traj.length_m)])[0])

    def point_ahead(self, s_m: float) -> np.ndarray:
        """ENU point (2,) at arc length ``s_m`` (clipped to the trajectory)."""
        return self.traj.position([min(max(s_m, 0.0), self.traj.length_m)])[0]

    def nearest_s(self, xy: np.ndarray, guess: float | None = None, window_m: float = 40.0) -> float:
        """Arc length (m) of the trajectory point nearest ``xy``: Newton steps on
        (P(s) - xy)·T(s) = 0 from ``guess`` (default: the last setpoint), falling back
        to a coarse-then-fine search within ``window_m`` when they do not settle."""
        L = self.traj.length_m
        s = float(self.last.s_m if guess is None and self.last is not None else (guess or 0.0))
        for _ in range(4):
            p, t, k = self.traj.evaluate([s])
            d = xy - p[0]
            along = float(d @ t[0])
            across = float(d[0] * -t[0][1] + d[1] * t[0][0])
            denom = 1.0 - float(k[0]) * across
            step = along / denom if denom > 0.2 else along
            s_new = min(max(s + step, 0.0), L)
            if abs(s_new - s) < 0.01:
                return s_new
            s = s_new
        lo, hi = max(0.0, s - window_m), min(L, s + window_m)
        best = s
        for step in (2.0, 0.1):
            grid = np.linspace(lo, hi, max(2, int(np.ceil((hi - lo) / step)) + 1))
            best = float(grid[np.argmin(np.hypot(*(self.traj.position(grid) - xy).T))])
            lo, hi = max(0.0, best - step), min(L, best + step)
        return best
