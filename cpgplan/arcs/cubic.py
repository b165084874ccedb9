"""CPG arc solvers (paper eq. 11–20): chord-frame polynomials between two poses.

``solve_arcs`` is the single entry point used by the offline build and by the
online enlargement. For ``order == 3`` without inequality constraints the
problem (20) degenerates into the linear system (14) with a closed-form
solution (case 1 of Sec. V.A); orders 4–10 are the QPs of
:mod:`cpgplan.arcs.qp` (cases 2 and 3). The solver knows no airspace: obstacle
sides arrive as bounds on y' (see :mod:`cpgplan.arcs.sides`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cpgplan.errors import CpgError
from cpgplan.arcs.qp import ArcBatch, ArcStatus, solve_qp_arcs
from cpgplan.arcs.qp_matrices import MAX_ORDER, MIN_ORDER, obstacle_nodes

__all__ = ["ArcSettings", "ArcBatch", "ArcStatus", "solve_arcs", "obstacle_nodes"]


@dataclass(frozen=True, slots=True)
class ArcSettings:
    """How arcs are shaped (all recorded in the graph file and its settings hash).

    * ``order``: polynomial order l, 3 (closed-form cubic, case 1) to 10;
    * ``min_radius_m``: Σ1 minimum turn radius R, m (0 = no curvature limit);
    * ``curvature_samples``: N2 points of (15), ≥ l − 1 (None: 3·l);
    * ``obstacle_samples``: N_o points of the side constraints (16);
    * ``length_segments``: M segments of the length surrogate (17)–(19);
    * ``curvature_margin``: (15) is imposed as |y''| ≤ (1 − margin)/R;
    * ``side_pad_m``: extra clearance (m) of the side constraints beyond the
      inflated zone; ``side_zones``: most zones given sides per arc (2^k QPs);
    * ``qp_eps``, ``qp_max_iter``: OSQP absolute = relative tolerance, iteration cap.
    """

    order: int = 3
    min_radius_m: float = 0.0
    curvature_samples: int | None = None
    obstacle_samples: int = 16
    length_segments: int = 32
    curvature_margin: float = 0.02
    side_pad_m: float = 10.0
    side_zones: int = 2
    qp_eps: float = 1e-4
    qp_max_iter: int = 4000

    def __post_init__(self):
        if not (isinstance(self.order, (int, np.integer)) and MIN_ORDER <= self.order <= MAX_ORDER):
            raise CpgError(f"arc order must be an integer in [{MIN_ORDER}, {MAX_ORDER}], got {self.order!r}")
        checks = [
            (np.isfinite(self.min_radius_m) and self.min_radius_m >= 0, "min_radius_m must be >= 0 (0 = no limit)"),
            (self.curvature_samples is None or self.curvature_samples >= self.order - 1,
             f"curvature_samples must be >= order - 1 = {self.order - 1} (fewer leave |y''| unbounded)"),
            (self.obstacle_samples >= 1, "obstacle_samples must be >= 1"),
            (self.length_segments > self.order, "length_segments must be > order"),
            (0 <= self.curvature_margin < 1, "curvature_margin must be in [0, 1)"),
            (self.side_pad_m >= 0, "side_pad_m must be >= 0"),
            (0 <= self.side_zones <= 4, "side_zones must be in [0, 4]"),
            (0 < self.qp_eps < 1, "qp_eps must be in (0, 1)"),
            (self.qp_max_iter >= 1, "qp_max_iter must be >= 1"),
        ]
        for ok, msg in checks:
            if not ok:
                raise CpgError(f"arc settings: {msg}")

    @property
    def n_curvature(self) -> int:
        """N2, resolved (default 3·l: enough that the dense Σ1 check rarely rejects, even at l = 10)."""
        return int(self.curvature_samples) if self.curvature_samples is not None else 3 * int(self.order)

    @property
    def has_freedom(self) -> bool:
        """Whether the QP has decision variables left after eq. (14) (l > 3)."""
        return self.order > 3

    def as_dict(self) -> dict:
        return {
            "order": int(self.order),
            "min_radius_m": float(self.min_radius_m),
            "curvature_samples": self.n_curvature,
            "obstacle_samples": int(self.obstacle_samples),
            "length_segments": int(self.length_segments),
            "curvature_margin": float(self.curvature_margin),
            "side_pad_m": float(self.side_pad_m),
            "side_zones": int(self.side_zones),
            "qp_eps": float(self.qp_eps),
            "qp_max_iter": int(self.qp_max_iter),
        }


def solve_arcs(settings: ArcSettings, chord: np.ndarray, m0: np.ndarray, m1: np.ndarray,
               y_lo: np.ndarray | None = None, y_hi: np.ndarray | None = None) -> ArcBatch:
    """Chord-frame arcs for every candidate → :class:`ArcBatch` (``.coef`` (n, l+1), ``.ok`` (n,)).

    ``chord`` (n,) m; ``m0``, ``m1`` (n,) end slopes in the chord frame;
    ``y_lo``, ``y_hi`` optional (n, N_o) side bounds on y' (m) at
    :func:`obstacle_nodes`. ``ok`` is False where no arc exists (infeasible,
    not converged, or over the curvature limit: see ``status``).
    """
    return solve_qp_arcs(
        settings.order, chord, m0, m1, min_radius_m=settings.min_radius_m,
        curvature_samples=settings.n_curvature, obstacle_samples=settings.obstacle_samples,
        length_segments=settings.length_segments, curvature_margin=settings.curvature_margin,
        y_lo=y_lo, y_hi=y_hi, eps=settings.qp_eps, max_iter=settings.qp_max_iter)
