"""Independent checks of returned paths against the original shapely shapes.

Nothing here uses cpgplan's clearance, grid or admissibility code: paths are
sampled densely and tested with plain shapely predicates and circle distances.
"""

from __future__ import annotations

import numpy as np
import shapely

from cpgplan.polynomials import polyder, polyval, to_world


def dense_path(traj, per_arc: int = 400) -> np.ndarray:
    u = np.linspace(0.0, 1.0, per_arc + 1)
    return to_world(traj.x0, traj.y0, traj.theta, traj.chord, traj.coef, u).reshape(-1, 2)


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
    ends = to_world(traj.x0, traj.y0, traj.theta, traj.chord, traj.coef, np.array([0.0, 1.0]))
    gap = np.hypot(*(ends[1:, 0] - ends[:-1, 1]).T) if traj.n_arcs > 1 else np.zeros(1)
    d = polyval(polyder(traj.coef), np.array([0.0, 1.0]))
    ang = traj.theta[:, None] + np.arctan2(d, traj.chord[:, None])
    jump = np.abs(np.angle(np.exp(1j * (ang[1:, 0] - ang[:-1, 1])))) if traj.n_arcs > 1 else np.zeros(1)
    return float(gap.max()), float(jump.max())
