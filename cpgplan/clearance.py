"""An exact clearance grid: certified lower and upper bounds of the clearance.

The clearance c(p) of :meth:`cpgplan.airspace.Airspace.clearance` is a
1-Lipschitz function of the position. Stored exactly at the nodes g of a
regular grid, it bounds the clearance anywhere:

    c(g) - |p - g|  <=  c(p)  <=  c(g) + |p - g|

with g the grid node nearest to p. Lookups are a rounding and an indexing, so
millions of arc samples are bounded in milliseconds; only samples whose bounds
straddle zero need the exact (shapely) evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cpgplan.airspace import Airspace

DEFAULT_MAX_NODES = 400_000


@dataclass(frozen=True, slots=True)
class ClearanceGrid:
    """Exact clearance (m) at the nodes of a regular ENU grid."""

    x0: float  # east of node column 0, m
    y0: float  # north of node row 0, m
    cell_m: float
    values: np.ndarray  # (ny, nx) float64, exact clearance at the nodes, m

    @classmethod
    def build(cls, airspace: Airspace, cell_m: float | None = None, max_nodes: int = DEFAULT_MAX_NODES,
              chunk: int = 65536) -> "ClearanceGrid":
        """Evaluate the exact clearance on a grid covering the domain (plus one cell)."""
        xmin, ymin, xmax, ymax = airspace.bounds
        if cell_m is None:
            cell_m = float(np.sqrt((xmax - xmin) * (ymax - ymin) / max_nodes))
        x0, y0 = xmin - cell_m, ymin - cell_m
        nx = int(np.ceil((xmax - x0) / cell_m)) + 2
        ny = int(np.ceil((ymax - y0) / cell_m)) + 2
        gx, gy = np.meshgrid(x0 + cell_m * np.arange(nx), y0 + cell_m * np.arange(ny))
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        vals = np.concatenate([airspace.clearance(pts[i:i + chunk]) for i in range(0, len(pts), chunk)])
        values = vals.reshape(ny, nx)
        values.setflags(write=False)
        return cls(float(x0), float(y0), float(cell_m), values)

    def bounds(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Certified (lower, upper) clearance bounds (m) for points ``xy`` (..., 2)."""
        ny, nx = self.values.shape
        fx = (xy[..., 0] - self.x0) / self.cell_m
        fy = (xy[..., 1] - self.y0) / self.cell_m
        ix = np.clip(np.rint(fx), 0, nx - 1).astype(np.intp)
        iy = np.clip(np.rint(fy), 0, ny - 1).astype(np.intp)
        dist = self.cell_m * np.hypot(fx - ix, fy - iy)
        c = self.values[iy, ix]
        # A relative 1e-9 guard keeps the bound certified through float rounding.
        slack = dist * (1 + 1e-9) + 1e-9 * (abs(self.x0) + abs(self.y0) + self.cell_m)
        return c - slack, c + slack
