"""An exact clearance grid: certified lower and upper bounds of the clearance.

The clearance c(p) of :meth:`cpgplan.airspace.planar.Airspace.clearance` is a
1-Lipschitz function of the position. Stored exactly at the nodes g of a
regular grid, it bounds the clearance anywhere:

    c(g) - |p - g|  <=  c(p)  <=  c(g) + |p - g|

with g the grid node nearest to p. Lookups are a rounding and an indexing, so
millions of arc samples are bounded in milliseconds; only samples whose bounds
straddle zero need the exact evaluation. The slack adds a rounding guard
(see ``_guard``) so the bounds stay certified in floating point.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cpgplan.airspace.planar import Airspace

DEFAULT_MAX_NODES = 400_000


@dataclass(frozen=True, slots=True)
class ClearanceGrid:
    """Exact clearance (m) at the nodes of a regular ENU grid."""

    x0: float  # east of node column 0, m
    y0: float  # north of node row 0, m
    cell_m: float
    values: np.ndarray  # (ny, nx) float64, exact clearance at the nodes, m
    _pad: list = field(default_factory=list, init=False, repr=False, compare=False)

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
        xy = np.asarray(xy, float)
        return self._bounds_xy(xy[..., 0], xy[..., 1])

    # The rounding guard: ``slack = |p - g| * (1 + 1e-9) + guard``, with |p - g| the
    # float distance to the node. Its relative 1e-9 covers the few roundings of the
    # index and distance arithmetic (each ~1e-16 relative), the absolute term those
    # of the node coordinates x0 + i·cell and of the stored exact values.
    @property
    def _guard(self) -> float:
        return 1e-9 * (abs(self.x0) + abs(self.y0) + self.cell_m)

    def _bounds_xy(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`bounds` for coordinate arrays ``x``, ``y`` of one shape → (lower, upper)."""
        ny, nx = self.values.shape
        inv = 1.0 / self.cell_m
        fx = (x - self.x0) * inv
        fy = (y - self.y0) * inv
        ix = np.rint(fx)
        np.clip(ix, 0, nx - 1, out=ix)
        iy = np.rint(fy)
        np.clip(iy, 0, ny - 1, out=iy)
        fx -= ix
        fy -= iy
        fx *= fx
        fy *= fy
        fx += fy
        np.sqrt(fx, out=fx)
        slack = fx
        slack *= self.cell_m * (1 + 1e-9)
        slack += self._guard
        iy *= nx
        iy += ix
        c = self.values.ravel().take(iy.astype(np.intp))
        return c - slack, c + slack

    def _padded(self) -> np.ndarray:
        """``values`` with a border of −inf, flattened ((ny+2)·(nx+2),), made on first use."""
        if not self._pad:
            ny, nx = self.values.shape
            p = np.full((ny + 2, nx + 2), -np.inf)
            p[1:-1, 1:-1] = self.values
            self._pad.append(p.ravel())
        return self._pad[0]

    def _surely_blocked(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Points (any shape) that are certainly not free: upper bound ≤ 0 (cheap form).

        Uses the largest slack of the nearest node, cell·√2/2, instead of the
        point's own distance, so it refuses a little less than ``upper <= 0``.
        A point off the grid lies outside the domain's bounding box by at least
        half a cell (for a grid made by :meth:`build`, which covers the domain
        plus a cell), so it is not free either. On a hand-made grid that does
        not cover the domain this refuses more, never less.
        """
        ny, nx = self.values.shape
        inv = 1.0 / self.cell_m
        fx = (x - self.x0) * inv
        np.rint(fx, out=fx)
        np.clip(fx, -1, nx, out=fx)
        fy = (y - self.y0) * inv
        np.rint(fy, out=fy)
        np.clip(fy, -1, ny, out=fy)
        fy *= nx + 2
        fy += fx
        fy += nx + 3
        c = self._padded().take(fy.astype(np.intp))
        return c <= -(self.cell_m * 0.7072 * (1 + 1e-9) + self._guard)
