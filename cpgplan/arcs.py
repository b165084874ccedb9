"""CPG arc solvers (paper eq. 11–20): chord-frame polynomials between two poses.

``solve_arcs`` is the single entry point used by the offline build and by the
online enlargement. For ``order == 3`` the problem (20) degenerates into the
linear system (14) with a closed-form solution (case 1 of Sec. V.A).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cpgplan.polynomials import cubic_coef


@dataclass(frozen=True, slots=True)
class ArcSettings:
    """How arcs are shaped: polynomial order l (3 = closed-form cubic)."""

    order: int = 3

    def as_dict(self) -> dict:
        return {"order": self.order}


def solve_arcs(settings: ArcSettings, chord: np.ndarray, m0: np.ndarray, m1: np.ndarray):
    """Chord-frame coefficients for every candidate arc → (coef (n, l+1), ok (n,) bool).

    ``chord`` (n,) m; ``m0``, ``m1`` (n,) end slopes in the chord frame.
    ``ok`` is False where no arc exists (infeasible or unsolved problem).
    """
    if settings.order == 3:
        return cubic_coef(chord, m0, m1), np.ones(len(chord), bool)
    raise NotImplementedError(f"polynomial order {settings.order} is not available yet; use order = 3")
