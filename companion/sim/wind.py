"""Wind: the disturbances the simulator applies to the truth state.

Wind
----
* ``paper_drift_per_m`` (the paper's disturbance, -0.1): with v_nom the ground
  velocity the vehicle model produces, the truth position additionally moves
  with drift velocity k·|v_nom,horizontal| on *each* of east and north. After
  flying a distance d the vehicle is therefore displaced by (k·d, k·d) from
  where control alone would have put it (k = -0.1: 10 cm south-west per metre).
  The velocity loop does not see this drift; the copter's position loop does.
* ``constant_enu_mps``: a steady wind (east, north) m/s. The plane drifts with
  it fully (ground = air + wind); the copter's velocity loop rejects it with an
  integrator of time constant ``wind_comp_time_s`` (a transient displacement).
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
