"""Independent checks of returned paths against the original shapely shapes.

Nothing here uses cpgplan's polynomial, clearance, grid or admissibility code:
arcs are evaluated with numpy.polynomial, paths are sampled densely and tested
with plain shapely predicates and circle distances.
"""

from __future__ import annotations

import numpy as np
import shapely
from numpy.polynomial import polynomial as P


def poly(coef: np.ndarray, u: np.ndarray, der: int = 0) -> np.ndarray:
    """Chord-frame y(u) (or its ``der``-th u-derivative) of arcs ``coef`` (n, l+1), ascending
    powers of u, at ``u`` (m,) → (n, m)."""
    c = np.asarray(coef, float).T
    return P.polyval(np.asarray(u, float), P.polyder(c, der) if der else c)


def world(x0, y0, theta, chord, coef, u) -> np.ndarray:
    """ENU points (n, m, 2), m, of arcs at ``u``: chord-frame (L·u, y(u)) rotated by θ, moved to (x0, y0)."""
    u = np.asarray(u, float)
    y = poly(coef, u)
    xl = np.asarray(chord, float)[:, None] * u[None, :]
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    return np.stack([x0[:, None] + c * xl - s * y, y0[:, None] + s * xl + c * y], axis=-1)


def dense_path(traj, per_arc: int = 400) -> np.ndarray:
    u = np.linspace(0.0, 1.0, per_arc + 1)
    return world(traj.x0, traj.y0, traj.theta, traj.chord, traj.coef, u).reshape(-1, 2)


def violations(airspace, pts: np.ndarray, tol: float = 1e-6) -> dict:
    """Counts of samples outside the domain or within a zone's margin."""
    x, y = pts[:, 0], pts[:, 1]
    out = {"outside_domain": int((~shapely.contains_xy(airspace.domain, x, y)).sum())}
    p = shapely.points(x, y)
    n = 0
    for z in airspace.polygons:
        n += int((shapely.distance(z.polygon, p) < airspace.margin_m - tol).sum())
        n += int(shapely.contains_xy(z.polygon, x, y).sum())
    for c in airspace.circles:
        n += int((np.hypot(x - c.east_m, y - c.north_m) < c.radius_m + airspace.margin_m - tol).sum())
    out["in_zone"] = n
    return out


def joint_errors(traj) -> tuple[float, float]:
    """Largest position gap (m) and tangent angle jump (rad) between consecutive arcs."""
    ends = world(traj.x0, traj.y0, traj.theta, traj.chord, traj.coef, np.array([0.0, 1.0]))
    gap = np.hypot(*(ends[1:, 0] - ends[:-1, 1]).T) if traj.n_arcs > 1 else np.zeros(1)
    d = poly(traj.coef, np.array([0.0, 1.0]), der=1)
    ang = traj.theta[:, None] + np.arctan2(d, traj.chord[:, None])
    jump = np.abs(np.angle(np.exp(1j * (ang[1:, 0] - ang[:-1, 1])))) if traj.n_arcs > 1 else np.zeros(1)
    return float(gap.max()), float(jump.max())
