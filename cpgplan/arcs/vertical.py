"""Vertical profiles of 3-D CPG arcs and the certified climb/descent bound (paper eq. 21, Sec. V.C).

A 3-D arc is a 2-D arc (the chord-frame polynomial y'(u) of
:mod:`cpgplan.arcs.polynomials`) plus an altitude profile on the *same* abscissa,

    z(u) = Σ_k zcoef[k] · u^k,   u = x'/L ∈ [0, 1],   zcoef (n, 4), metres,

which is eq. (21) with t = x (the paper writes y(x) and z(x) as polynomials in x).
Two profiles (``VerticalSettings.profile``):

* ``"cubic"`` (default): the Hermite cubic with z(0) = z_i, z(1) = z_j and end
  slopes given by the flight-path angles at the ends (0 at every graph node):
  altitude and flight-path angle are continuous at every joint (C1 in 3-D);
* ``"linear"``: z linear in u, as the paper's "piecewise linear function in the
  z variable": a constant climb along the chord, the flight-path angle jumps at
  the nodes (C0 in altitude only).

The flight-path angle γ is measured against the *horizontal* arc length s_h:
tan γ = dz/ds_h = z_u / sqrt(L² + y_u²). :func:`slope_within` certifies
|tan γ| ≤ tan γmax on all of [0, 1] (rigorous bounds and bisection, as
:func:`cpgplan.arcs.polynomials.curvature_within` does for Σ1); arcs that it cannot
certify are not built.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np

from cpgplan.errors import CpgError
from cpgplan.arcs.polynomials import GL_U, GL_W, abs_bound, polyder, polyval

PROFILES = ("cubic", "linear")


@dataclass(frozen=True, slots=True)
class VerticalSettings:
    """Altitude layers (m above the origin's altitude), climb limit and profile of a 3-D graph.

    ``layers_m``: node altitudes, ascending. ``min_alt_m`` / ``max_alt_m``: the
    domain's vertical limits (every point of every arc stays within them;
    default: the lowest and highest layer). ``max_climb_deg``: γmax, climb and
    descent. ``profile``: ``"cubic"`` or ``"linear"`` (see the module docstring).
    """

    layers_m: tuple[float, ...]
    max_climb_deg: float = 4.0
    profile: str = "cubic"
    min_alt_m: float | None = None
    max_alt_m: float | None = None

    def __post_init__(self):
        z = np.asarray(self.layers_m, float)
        if len(z) == 0 or not np.all(np.isfinite(z)) or np.any(np.diff(z) <= 0):
            raise CpgError("vertical: layers must be a non-empty list of strictly increasing finite altitudes (m)")
        if not (0 < self.max_climb_deg < 90):
            raise CpgError(f"vertical: max_climb_deg must be in (0, 90), got {self.max_climb_deg}")
        if self.profile not in PROFILES:
            raise CpgError(f"vertical: profile must be one of {PROFILES}, got {self.profile!r}")
        if self.floor_m > z[0] or self.ceiling_m < z[-1]:
            raise CpgError("vertical: every layer must lie within [min_alt_m, max_alt_m]")

    @classmethod
    def from_range(cls, floor_m: float, ceiling_m: float, count: int | None = None,
                   spacing_m: float | None = None, **kw) -> "VerticalSettings":
        """Layers from ``floor_m`` to ``ceiling_m``: ``count`` equally spaced ones, or every ``spacing_m``."""
        if (count is None) == (spacing_m is None):
            raise CpgError("vertical: give either a layer count or a layer spacing")
        if count is not None:
            z = np.linspace(floor_m, ceiling_m, int(count)) if count > 1 else np.array([floor_m])
        else:
            z = np.arange(floor_m, ceiling_m + 1e-9 * abs(spacing_m), spacing_m)
        return cls(tuple(float(v) for v in z), **kw)

    @property
    def tan_max(self) -> float:
        return float(np.tan(np.radians(self.max_climb_deg)))

    @property
    def floor_m(self) -> float:
        return float(self.layers_m[0] if self.min_alt_m is None else self.min_alt_m)

    @property
    def ceiling_m(self) -> float:
        return float(self.layers_m[-1] if self.max_alt_m is None else self.max_alt_m)

    def as_dict(self) -> dict:
        return {"layers_m": [float(v) for v in self.layers_m], "max_climb_deg": float(self.max_climb_deg),
                "profile": self.profile, "min_alt_m": self.floor_m, "max_alt_m": self.ceiling_m}

    @classmethod
    def from_dict(cls, d: dict) -> "VerticalSettings":
        return cls(tuple(d["layers_m"]), d["max_climb_deg"], d["profile"], d["min_alt_m"], d["max_alt_m"])


def profile_coef(profile: str, z0, z1, chord=None, coef=None, tan0=0.0, tan1=0.0) -> np.ndarray:
    """Power coefficients (n, 4) of z(u), m, from end altitudes ``z0``, ``z1`` (n,) m.

    ``tan0``, ``tan1`` (n,) or scalars: tan of the flight-path angle at the ends
    (cubic profile only; 0 at graph nodes). Non-zero end angles need the
    horizontal arc: ``chord`` (n,) m and ``coef`` (n, l+1), because
    dz/ds_h = z_u / sqrt(L² + y_u²).
    """
    z0, z1 = np.asarray(z0, float), np.asarray(z1, float)
    z0, z1 = np.broadcast_arrays(z0, z1)
    dz = z1 - z0
    out = np.zeros(z0.shape + (4,))
    out[..., 0] = z0
    if profile == "linear":
        out[..., 1] = dz
        return out
    if profile != "cubic":
        raise CpgError(f"unknown vertical profile {profile!r}")
    d0 = d1 = 0.0
    if np.any(tan0) or np.any(tan1):
        c1 = polyder(coef, 1)
        sp0 = np.hypot(chord, polyval(c1, np.zeros(1))[:, 0])
        sp1 = np.hypot(chord, polyval(c1, np.ones(1))[:, 0])
        d0, d1 = np.asarray(tan0) * sp0, np.asarray(tan1) * sp1
    # Hermite: z = z0 + d0 u + (3dz - 2d0 - d1) u² + (d0 + d1 - 2dz) u³
    out[..., 1] = d0
    out[..., 2] = 3 * dz - 2 * d0 - d1
    out[..., 3] = d0 + d1 - 2 * dz
    return out


def slope_lower_bound_ok(dz, length_2d, tan_max) -> np.ndarray:
    """Necessary condition (n,) bool: the mean slope |Δz|/S_h is within tan γmax (cheap prefilter)."""
    return np.abs(dz) <= length_2d * tan_max * (1 + 1e-12)


def slope_within(chord, coef, zcoef, tan_max: float, n_initial: int = 2, max_rounds: int = 12,
                 rtol: float = 1e-9) -> np.ndarray:
    """Certified |dz/ds_h| ≤ ``tan_max`` on all of u ∈ [0, 1] → (n,) bool.

    ``chord`` (n,) m; ``coef`` (n, l+1) horizontal chord-frame polynomial, m;
    ``zcoef`` (n, d+1) altitude polynomial, m. On a piece of half-width h,
    Z ≥ max|z_u| and U ≥ max|y_uu| (rigorous Taylor bounds) give
    |tan γ| ≤ Z / sqrt(L² + max(0, |y_u(mid)| − h·U)²). Certified pieces are
    done, a midpoint over the limit refutes its arc, the rest are bisected;
    undecided arcs are refused.
    """
    n = len(chord)
    ok = np.ones(n, bool)
    if n == 0:
        return ok
    lim = tan_max * (1 + rtol)
    c1, c2, z1 = polyder(coef, 1), polyder(coef, 2), polyder(zcoef, 1)
    arc = np.repeat(np.arange(n), n_initial)
    a = np.tile(np.arange(n_initial) / n_initial, n)
    b = a + 1.0 / n_initial
    for _ in range(max_rounds + 1):
        mid, h = (a + b) / 2, (b - a) / 2
        L = chord[arc]
        yu = np.abs(polyval(c1[arc], mid[:, None])[:, 0])
        zu = np.abs(polyval(z1[arc], mid[:, None])[:, 0])
        ok[arc[zu / np.hypot(L, yu) > lim]] = False
        Z = abs_bound(z1[arc], a, b)
        U = abs_bound(c2[arc], a, b)
        ub = Z / np.hypot(L, np.maximum(0.0, yu - h * U))
        open_ = (ub > lim) & ok[arc]
        arc, a, b, mid = arc[open_], a[open_], b[open_], mid[open_]
        if len(arc) == 0:
            return ok
        arc = np.concatenate([arc, arc])
        a, b = np.concatenate([a, mid]), np.concatenate([mid, b])
    ok[arc] = False
    return ok


def poly_range(zcoef: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact (min, max) (n,) of cubic-or-lower polynomials ``zcoef`` (n, ≤4) over [a, b] (n,)."""
    zc = np.zeros((len(zcoef), 4))
    zc[:, :zcoef.shape[1]] = zcoef
    c1, c2, c3 = zc[:, 1], 2 * zc[:, 2], 3 * zc[:, 3]  # z' = c1 + c2 u + c3 u²
    cand = [a, b]
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = np.sqrt(c2 * c2 - 4 * c3 * c1)
        quad = np.abs(c3) > 1e-300
        r1 = np.where(quad, (-c2 + disc) / (2 * c3), np.where(c2 != 0, -c1 / c2, a))
        r2 = np.where(quad, (-c2 - disc) / (2 * c3), a)
    for r in (r1, r2):
        cand.append(np.clip(np.where(np.isfinite(r), r, a), a, b))
    vals = np.stack([_rowval(zc, u) for u in cand], axis=1)
    slack = 1e-9 * (1 + np.abs(vals).max(axis=1))
    return vals.min(axis=1) - slack, vals.max(axis=1) + slack


def _rowval(zc: np.ndarray, u: np.ndarray) -> np.ndarray:
    return zc[:, 0] + u * (zc[:, 1] + u * (zc[:, 2] + u * zc[:, 3]))


def arc_length_3d(chord, coef, zcoef) -> np.ndarray:
    """3-D arc length (n,) m: ∫₀¹ sqrt(L² + y_u² + z_u²) du (composite Gauss–Legendre)."""
    dy = polyval(polyder(coef), GL_U)
    dz = polyval(polyder(zcoef), GL_U)
    return np.sqrt(chord[:, None] ** 2 + dy**2 + dz**2) @ GL_W


def shift_scale(coef: np.ndarray, a: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Coefficients (n, d+1) of q(v) = p(a + w·v) for rows p of ``coef``; ``a``, ``w`` (n,)."""
    d = coef.shape[1] - 1
    out = np.zeros_like(coef, dtype=float)
    for k in range(d + 1):
        acc = np.zeros(len(coef))
        for j in range(k, d + 1):
            acc += comb(j, k) * coef[:, j] * a ** (j - k)
        out[:, k] = acc * w**k
    return out
