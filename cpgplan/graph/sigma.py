"""Σ properties (paper Sec. II, Σ2–Σ4) and the candidate pairs they allow.

* Σ2: chord length d₂(s_i, s_j) ≤ ``max_chord_m`` (and > ``min_chord_m``);
* Σ3: heading change |ψ_i − ψ_j| ≤ ``max_turn_deg``;
* the local function y'(x') exists: both end tangents within
  90° − ``tangent_margin_deg`` of the chord direction (Fig. 4a).

Candidates come from a k-d tree over *positions*; no N² loop over nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from cpgplan.poses import wrap_angle


@dataclass(frozen=True, slots=True)
class Sigma:
    """Σ settings: chord (m) and angle (deg) limits of a CPG arc."""

    max_chord_m: float
    max_turn_deg: float = 70.0
    tangent_margin_deg: float = 10.0
    min_chord_m: float = 1e-3

    def as_dict(self) -> dict:
        return {
            "max_chord_m": self.max_chord_m,
            "max_turn_deg": self.max_turn_deg,
            "tangent_margin_deg": self.tangent_margin_deg,
            "min_chord_m": self.min_chord_m,
        }


def compatible(sigma: Sigma, xi, yi, psii, xj, yj, psij):
    """Elementwise Σ test of arcs i → j; returns (mask, theta, chord, m0, m1).

    ``theta`` is the chord direction (rad, from east, CCW), ``chord`` its length
    (m), ``m0``/``m1`` the end slopes in the chord frame.
    """
    dx, dy = xj - xi, yj - yi
    chord = np.hypot(dx, dy)
    theta = np.arctan2(dy, dx)
    a0 = wrap_angle(psii - theta)
    a1 = wrap_angle(psij - theta)
    lim = np.radians(90.0 - sigma.tangent_margin_deg)
    mask = (
        (chord > sigma.min_chord_m)
        & (chord <= sigma.max_chord_m)
        & (np.abs(wrap_angle(psii - psij)) <= np.radians(sigma.max_turn_deg) + 1e-12)
        & (np.abs(a0) < lim)
        & (np.abs(a1) < lim)
    )
    return mask, theta, chord, np.tan(a0), np.tan(a1)


def position_pairs(positions: np.ndarray, max_chord_m: float) -> np.ndarray:
    """Ordered position pairs (m, 2) int within ``max_chord_m`` of each other."""
    tree = cKDTree(positions)
    pairs = tree.query_pairs(max_chord_m, output_type="ndarray")
    return np.concatenate([pairs, pairs[:, ::-1]]).astype(np.int64)
