"""Wind: the disturbances the simulator applies to the truth state.

Wind
----
* ``paper_drift_per_m`` (the paper's disturbance, -0.1): with v_nom the ground
  velocity the vehicle model produces, the truth position additionally moves
  with drift velocity k·|v_nom,horizontal| on *each* of east and north. After
  flying a distance d the vehicle is therefore displaced by (k·d, k·d) from
  where control alone would have put it (k = -0.1: 10 cm south-west per metre).
  The velocity loop does not see this drift; the copter's position loop does.
* ``constant_enu_mps``: a steady wind (east, north) m/s, optionally weaker near the ground as
  ArduPilot SITL's (``profile_alt_m``; :meth:`WindConfig.sitl` takes SIM_WIND_SPD / SIM_WIND_DIR).
  The plane drifts with it fully (ground = air + wind); the copter feels it as drag on its
  air-relative velocity, which its velocity loop's integrator takes up, within its lean limit
  (``companion.sim.vehicles``: into the wind it flies at most ~10 m/s of airspeed, as SITL's copter).
* gusts: ``gust_sigma_mps`` per horizontal axis and ``gust_up_sigma_mps`` vertically, a sum
  of 6 sinusoids per axis (0.02-0.5 Hz) with phases from
  ``numpy.random.default_rng(gust_seed)``: a function of the simulated time only, so any step
  sequence yields the same gusts. The plane moves with the vertical gust (its TECS corrects the
  altitude error it makes); the copter's climb-rate loop rejects it as it does the horizontal wind.
* ``push(east_m, north_m, at_s)``: a one-off displacement of the truth position (``target_follows``:
  the copter's position target moves with it, as after an EKF position reset).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class WindConfig:
    """Disturbances. ``paper_drift_per_m`` m of error per m flown, on each of E and N."""

    paper_drift_per_m: float = 0.0
    constant_enu_mps: tuple[float, float] = (0.0, 0.0)
    gust_sigma_mps: float = 0.0
    gust_seed: int = 0
    gust_up_sigma_mps: float = 0.0
    # m: below this height (above home) the constant wind is constant_enu_mps·sqrt(height / profile_alt_m),
    # as ArduPilot SITL's default SIM_WIND_T (sqrt) with SIM_WIND_T_ALT = 60 m blows SIM_WIND_SPD; None:
    # the same at every height
    profile_alt_m: float | None = None

    @classmethod
    def sitl(cls, speed_mps: float, from_deg: float, **kw) -> "WindConfig":
        """ArduPilot SITL's SIM_WIND_SPD ``speed_mps`` from SIM_WIND_DIR ``from_deg`` (compass, where it
        comes from), with its default height profile (SIM_WIND_T = sqrt, SIM_WIND_T_ALT = 60 m)."""
        w = math.radians(from_deg)
        return cls(constant_enu_mps=(-speed_mps * math.sin(w), -speed_mps * math.cos(w)), profile_alt_m=60.0, **kw)

    def constant_at(self, up_m: float) -> tuple[float, float]:
        """The constant wind (east, north) m/s at ``up_m`` above home."""
        if self.profile_alt_m is None or up_m >= self.profile_alt_m:
            return self.constant_enu_mps
        k = math.sqrt(max(0.0, up_m) / self.profile_alt_m)
        return self.constant_enu_mps[0] * k, self.constant_enu_mps[1] * k

    @classmethod
    def paper(cls) -> "WindConfig":
        """The paper's disturbance: -0.1 m per metre flown on both east and north."""
        return cls(paper_drift_per_m=-0.1)


class _Gusts:
    """Deterministic gusts: per axis Σ a·sin(2πft+φ), seeded; a function of t only."""

    def __init__(self, sigma: float, seed: int, n: int = 6, sigma_up: float = 0.0) -> None:
        rng = np.random.default_rng(seed)
        self.f = np.geomspace(0.02, 0.5, n)
        self.phase = np.vstack([rng.uniform(0.0, 2.0 * np.pi, size=(2, n)), rng.uniform(0.0, 2.0 * np.pi, size=(1, n))])
        self.amp = np.array([sigma, sigma, sigma_up])[:, None] * math.sqrt(2.0 / n)
        self.on = sigma > 0.0 or sigma_up > 0.0

    def at(self, t_s: float) -> tuple[float, float, float]:
        """(east, north, up) gust m/s at simulated time ``t_s``."""
        if not self.on:
            return 0.0, 0.0, 0.0
        s = (np.sin(2.0 * np.pi * self.f * t_s + self.phase) * self.amp).sum(axis=1)
        return float(s[0]), float(s[1]), float(s[2])
