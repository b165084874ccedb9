"""The paper's general cost (eq. 5): what an arc costs besides its length.

An arc's weight in the graph is

    J = a_L·L + Σ_z c_z·L_z + a_P·∫ max(0, 1 − d(s)/D)² ds + a_C·ascent + a_B·L_outside

* ``L`` its length (m) and ``a_L`` = ``length_per_m`` (1 by default: the pure-length CPG);
* soft zones z (risk, population, noise: flown through, not forbidden) with ``cost_per_m`` c_z ≥ 0
  and ``L_z`` the length flown inside z;
* proximity: d(s) the clearance to the hard zones' margins along the arc (m), D =
  ``proximity_m``; the penalty per metre grows from 0 at d = D to ``proximity_per_m`` a_P at d = 0
  (smooth: its derivative in d is 0 at D);
* 3-D only, ``climb_per_m`` a_C per metre of ascent (z1 − z0 when positive: the profiles between
  layers are monotone), and ``outside_band_per_m`` a_B per metre flown outside the preferred
  altitude band ``preferred_band_m`` [lo, hi] (m above the origin: e.g. where noise matters less),
  the share of the arc outside it taken from its altitude profile at 17 points in u.

Units: cost units are "metres of length equivalent": with the defaults J = L.

Integration (vectorised over arcs): each arc is cut into ``SEGMENTS`` chords at uniform u
(within h²·max|κ|/8 of the polynomial); L_z is the exact length of that polyline inside z
(shapely), scaled by L / polyline length; the proximity integral is the midpoint rule on the same
chords, d read from the clearance grid's nearest node (within half a cell's diagonal of the exact
clearance). A 3-D arc is costed by its horizontal arc (the terms above, scaled by its 3-D over
horizontal length) plus its climb.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Point, Polygon

from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.arcs.polynomials import arc_boxes, to_world

SEGMENTS = 32  # chords per arc for the soft-zone length
PROXIMITY_SEGMENTS = 16  # and for the proximity integral (midpoint rule)
BAND_SAMPLES = 17  # altitudes per 3-D arc for the share outside the preferred band


@dataclass(frozen=True)
class SoftZone:
    """A zone that may be flown through at ``cost_per_m`` per metre inside (ENU m polygon)."""

    polygon: Polygon
    cost_per_m: float
    name: str = ""


@dataclass(frozen=True)
class CostSettings:
    """The ``[cost]`` table (see the module docstring); all optional."""

    length_per_m: float = 1.0
    soft_zones: tuple[SoftZone, ...] = ()
    proximity_m: float = 0.0
    proximity_per_m: float = 0.0
    climb_per_m: float = 0.0
    preferred_band_m: tuple[float, float] | None = None  # 3-D: (lo, hi) m above the origin
    outside_band_per_m: float = 0.0

    @property
    def extra(self) -> bool:
        """Whether any term other than length (times its weight) is on."""
        return bool(any(z.cost_per_m > 0 for z in self.soft_zones)
                    or (self.proximity_m > 0 and self.proximity_per_m > 0) or self.climb_per_m > 0
                    or (self.preferred_band_m is not None and self.outside_band_per_m > 0))

    @property
    def active(self) -> bool:
        """Whether the weights differ from the lengths (a graph then stores its costs)."""
        return self.extra or self.length_per_m != 1.0

    def as_dict(self) -> dict:
        """The settings a graph records (hashed with the others): soft zones with their rings."""
        return {"length_per_m": self.length_per_m, "proximity_m": self.proximity_m,
                "proximity_per_m": self.proximity_per_m, "climb_per_m": self.climb_per_m,
                "preferred_band_m": None if self.preferred_band_m is None else list(self.preferred_band_m),
                "outside_band_per_m": self.outside_band_per_m,
                "soft_zones": [{"name": z.name, "cost_per_m": z.cost_per_m,
                                "exterior": [list(map(float, p)) for p in z.polygon.exterior.coords],
                                "holes": [[list(map(float, p)) for p in r.coords] for r in z.polygon.interiors]}
                               for z in self.soft_zones]}

    @classmethod
    def from_dict(cls, d: dict | None) -> "CostSettings":
        if not d:
            return cls()
        zones = tuple(SoftZone(Polygon(z["exterior"], z.get("holes", [])), float(z["cost_per_m"]), z.get("name", ""))
                      for z in d.get("soft_zones", []))
        band = d.get("preferred_band_m")
        return cls(float(d.get("length_per_m", 1.0)), zones, float(d.get("proximity_m", 0.0)),
                   float(d.get("proximity_per_m", 0.0)), float(d.get("climb_per_m", 0.0)),
                   None if band is None else (float(band[0]), float(band[1])), float(d.get("outside_band_per_m", 0.0)))


def circle_zone(east_m: float, north_m: float, radius_m: float, cost_per_m: float, name: str = "") -> SoftZone:
    """A circular soft zone as a 256-gon (its area within 0.01 % of the circle's)."""
    return SoftZone(Point(east_m, north_m).buffer(radius_m, 64), cost_per_m, name)


def grid_clearance(grid: ClearanceGrid, xy: np.ndarray) -> np.ndarray:
    """Clearance (m) at ``xy`` (..., 2): the exact value at the nearest grid node (off by at most
    half the cell's diagonal; a cost term, not a safety proof)."""
    ny, nx = grid.values.shape
    i = np.clip(np.rint((xy[..., 1] - grid.y0) / grid.cell_m).astype(np.int64), 0, ny - 1)
    j = np.clip(np.rint((xy[..., 0] - grid.x0) / grid.cell_m).astype(np.int64), 0, nx - 1)
    return grid.values[i, j]


def arc_costs(cost: CostSettings, grid: ClearanceGrid, x0, y0, theta, chord, coef, length,
              batch: int = 20_000) -> np.ndarray:
    """Cost J (n,) of horizontal arcs (chord frame as in :mod:`cpgplan.arcs.polynomials`; ``length`` (n,) m)."""
    x0, y0, theta, chord = (np.asarray(v, float) for v in (x0, y0, theta, chord))
    coef, length = np.asarray(coef, float), np.asarray(length, float)
    out = cost.length_per_m * length
    zones = [z for z in cost.soft_zones if z.cost_per_m > 0]
    proximity = cost.proximity_m > 0 and cost.proximity_per_m > 0
    if not zones and not proximity:
        return out

    def chords(idx, k):  # (n, k+1, 2) points, (n, k) chord lengths, (n,) polyline → arc length scale
        pts = to_world(x0[idx], y0[idx], theta[idx], chord[idx], coef[idx], np.linspace(0.0, 1.0, k + 1))
        d = np.diff(pts, axis=1)
        seg = np.hypot(d[..., 0], d[..., 1])
        return pts, seg, length[idx] / np.maximum(seg.sum(axis=1), 1e-12)

    if zones:  # only arcs whose box meets a zone's box are cut into chords
        lo, hi = arc_boxes(x0, y0, theta, chord, coef)
        for z in zones:
            zx0, zy0, zx1, zy1 = z.polygon.bounds
            near = np.nonzero((lo[:, 0] <= zx1) & (hi[:, 0] >= zx0) & (lo[:, 1] <= zy1) & (hi[:, 1] >= zy0))[0]
            shapely.prepare(z.polygon)
            for a in range(0, len(near), batch):
                idx = near[a:a + batch]
                pts, _, scale = chords(idx, SEGMENTS)
                lines = shapely.linestrings(pts)
                meet = shapely.intersects(z.polygon, lines)  # prepared: the cheap test first
                idx, lines, scale = idx[meet], lines[meet], scale[meet]
                inside = shapely.length(shapely.intersection(lines, z.polygon))
                out[idx] += z.cost_per_m * inside * scale
    if proximity:
        # every point of an arc is within L/2 (along it, so in the plane too) of an end: the clearance is
        # 1-Lipschitz, so arcs whose ends are clear by more than D + L/2 (+ a cell of the grid) pay nothing
        ends = np.stack([np.stack([x0, y0], -1), to_world(x0, y0, theta, chord, coef, np.ones(1))[:, 0]], 1)
        c_end = grid_clearance(grid, ends).min(axis=1)
        near = np.nonzero(c_end - length / 2 - grid.cell_m <= cost.proximity_m)[0]
        for a in range(0, len(near), batch):
            idx = near[a:a + batch]
            pts, seg, scale = chords(idx, PROXIMITY_SEGMENTS)
            d = grid_clearance(grid, (pts[:, 1:] + pts[:, :-1]) / 2)
            phi = np.clip(1.0 - d / cost.proximity_m, 0.0, 1.0) ** 2
            out[idx] += cost.proximity_per_m * (phi * seg).sum(axis=1) * scale
    return out


def cost_3d(cost: CostSettings, length, h_extra, h_length, z0, z1, zcoef=None) -> np.ndarray:
    """Cost (n,) of 3-D arcs: ``length`` (3-D, m) times a_L, the horizontal arc's extra terms
    ``h_extra`` (soft zones, proximity, over its horizontal length ``h_length``) scaled to the 3-D
    length, a_C per metre of ascent from ``z0`` to ``z1`` (m), and a_B times the length outside the
    preferred band (``zcoef`` (n, 4): the altitude profiles z(u), needed for that term)."""
    length = np.asarray(length, float)
    ratio = length / np.maximum(np.asarray(h_length, float), 1e-12)
    climb = np.maximum(np.asarray(z1, float) - np.asarray(z0, float), 0.0)
    out = cost.length_per_m * length + np.asarray(h_extra, float) * ratio + cost.climb_per_m * climb
    if cost.preferred_band_m is not None and cost.outside_band_per_m > 0:
        lo, hi = cost.preferred_band_m
        zc = np.asarray(zcoef, float)
        z = zc @ (np.linspace(0.0, 1.0, BAND_SAMPLES)[None, :] ** np.arange(zc.shape[1])[:, None])
        out += cost.outside_band_per_m * length * ((z < lo) | (z > hi)).mean(axis=1)
    return out
