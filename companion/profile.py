"""Speed profile along a trajectory: cruise, curvature and acceleration limits.

The setpoints follow v(s) instead of a speed step, so that an autopilot with
its own acceleration and jerk limits does not lag tens of metres behind:

* v(s) ≤ cruise speed;
* v(s)²·|κ(s)| ≤ ``lat_accel_max`` (slow down in tight turns);
* |dv/dt| = |v dv/ds| ≤ ``accel_max`` (forward pass from the start speed,
  backward pass into the end speed: 0 when the path ends at the target).

On a 3-D trajectory (:class:`cpgplan.query.trajectory.Trajectory3D`) ``s`` and ``v``
are horizontal (the arcs are parametrised by horizontal arc length) and
three more caps hold, with tan γ = dz/ds the path's climb slope:

* v·√(1 + tan²γ) ≤ cruise speed (the 3-D speed);
* v·tan γ ≤ ``climb_max`` when climbing, −v·tan γ ≤ ``descent_max`` when
  descending (vertical speed);
* v²·|d tan γ/ds| ≤ ``vert_accel_max`` (the vertical acceleration of
  following the profile's bends at speed v; the along-path term a·tan γ
  adds at most ``accel_max``·tan γ_max, 0.14 m/s² at 2 m/s² and 4°).

Everything is sampled on a uniform grid of arc length (m); pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cpgplan.query.trajectory import Trajectory


@dataclass(frozen=True, slots=True)
class SpeedLimits:
    """Speeds m/s, accelerations m/s²."""

    cruise_mps: float = 10.0
    accel_max_mps2: float = 2.0
    lat_accel_max_mps2: float = 3.0
    min_speed_mps: float = 0.5  # never plan to stop before the end
    climb_max_mps: float = np.inf  # 3-D trajectories: vertical speed up, m/s
    descent_max_mps: float = np.inf  # and down, m/s (> 0)
    vert_accel_max_mps2: float = np.inf  # vertical acceleration, m/s²


@dataclass(frozen=True, eq=False)
class SpeedProfile:
    """v(s) on a grid: ``s`` (n,) m, ``v`` (n,) m/s, ``t`` (n,) s from the profile start."""

    s: np.ndarray
    v: np.ndarray
    t: np.ndarray
    a: np.ndarray  # (n,) longitudinal acceleration dv/dt = v·dv/ds, m/s²

    def speed(self, s) -> np.ndarray:
        return np.interp(s, self.s, self.v)

    def accel(self, s) -> np.ndarray:
        """Longitudinal acceleration dv/dt (m/s²) at ``s``."""
        return np.interp(s, self.s, self.a)

    def s_at(self, t) -> np.ndarray:
        """Arc length reached after ``t`` seconds."""
        return np.interp(t, self.t, self.s)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])


def speed_profile(traj: Trajectory, limits: SpeedLimits, v_start: float, v_end: float | None = 0.0,
                  s_start: float = 0.0, ds: float = 1.0, extra_cap=None) -> SpeedProfile:
    """Profile from ``s_start`` to the end of ``traj``, starting at ``v_start`` m/s.

    ``v_end`` is the speed at the end of the trajectory (None: none; every cap is still met by slowing
    down before it); ``extra_cap``, a further
    speed cap v(s) m/s as a function of arc length arrays (m), e.g. near margins in wind
    (:mod:`companion.core.tracking`).
    """
    horizontal = getattr(traj, "horizontal", traj)  # a Trajectory3D's plan view
    n = max(2, int(np.ceil((horizontal.length_m - s_start) / ds)) + 1)
    s = np.linspace(s_start, horizontal.length_m, n)
    h = s[1] - s[0]
    kappa = np.abs(horizontal.curvature(s))
    cap = np.minimum(limits.cruise_mps, _bend_cap(kappa, limits.lat_accel_max_mps2))
    if horizontal is not traj:
        _, tg, dtg = traj.vertical(s)
        with np.errstate(divide="ignore"):
            vz = np.where(tg >= 0, limits.climb_max_mps, limits.descent_max_mps) / np.abs(tg)
        cap = np.minimum.reduce([cap, limits.cruise_mps / np.sqrt(1 + tg**2), vz,
                                 _bend_cap(np.abs(dtg), limits.vert_accel_max_mps2)])
    if extra_cap is not None:
        cap = np.minimum(cap, extra_cap(s))
    cap = np.maximum(cap, limits.min_speed_mps)
    v = cap.copy()
    v[0] = min(max(v_start, 0.0), cap[0])
    a2h = 2 * limits.accel_max_mps2 * h
    k = np.arange(n) * a2h
    # forward pass v²[i] = min_j≤i (v²[j] + 2a·h·(i-j)), as a running minimum; its j = i term is taken
    # exactly (the running form's - k + k rounds by an ulp of k: 1e-13 m²/s² at 800 m, a start speed of
    # 1 µm/s then grew by 1 %)
    v2 = np.minimum(np.minimum.accumulate(v**2 - k) + k, v**2)
    if v_end is not None:
        v2[-1] = min(v2[-1], v_end**2)
    # backward pass, the same from the end: slow down *before* every cap (a turn, a stretch near a margin)
    v2 = np.minimum((np.minimum.accumulate((v2 - k[::-1])[::-1]) + k)[::-1], v2)
    v = np.sqrt(np.maximum(v2, 0.0))
    # time by trapezoidal 1/v; a zero end speed makes the last step finite with the mean speed
    vm = np.maximum((v[1:] + v[:-1]) / 2, 1e-3)
    t = np.concatenate([[0.0], np.cumsum(h / vm)])
    # at the very end of the trajectory (s_start = its length) the grid is one point twice: no slope
    a = v * np.gradient(v, s) if h > 0 else np.zeros_like(v)
    return SpeedProfile(s, v, t, a)


def _bend_cap(rate: np.ndarray, accel_max: float) -> np.ndarray:
    """The speed (n,) m/s at which v²·rate = ``accel_max`` (rate: |κ| or |d tan γ/ds|, 1/m); inf where flat."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(rate > 1e-9, np.sqrt(accel_max / np.maximum(rate, 1e-12)), np.inf)
