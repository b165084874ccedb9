"""The 3-D operational space: zones with altitude bands, domain altitude limits (paper Sec. II n = 3, Sec. V.C).

A 3-D airspace is the 2-D :class:`~cpgplan.airspace.planar.Airspace` (domain, all
zones, margin, origin) plus, per zone, an altitude band [floor, ceiling] in
metres above the origin's altitude (``None``: the zone extends over all
altitudes: a cylinder or an infinite prism), and the domain's altitude limits.
Polygons with a band are prisms (a building with a height, an airspace volume
with lower and upper limits); circles with a band are finite cylinders.

A point (x, y, z) is forbidden when, for some zone, (x, y) is within the
margin of the zone *and* z is within the margin of its band: the band is
inflated by the margin too, which contains the 3-D Minkowski inflation (safe side).

Admissibility of a 3-D arc in it is the arcs layer's business
(:func:`cpgplan.arcs.admissibility.admissible_3d`): this module gives it the
zones that meet an altitude range (:meth:`Airspace3D.zones_meeting`, :meth:`Airspace3D.layer`).

Why a module of its own beside :mod:`cpgplan.airspace.planar`: a 3-D Δ *is* a planar Δ (its
``base``: every zone, the margin, the origin) plus bands, so it is built by composition and
reuses the planar geometry; what is here is only what the altitude adds (bands, limits, the
per-altitude zone subsets and their clearance grids).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np
import shapely

from cpgplan.airspace.planar import Airspace, canonical_json
from cpgplan.airspace.clearance import DEFAULT_MAX_NODES, ClearanceGrid
from cpgplan.errors import CpgError

Band = tuple  # (floor_m | None, ceiling_m | None)
LIMIT_TOL_M = 1e-6
QUERY_GRID_BUDGET = 2_400_000  # grid nodes warm_all spends in all (6 build-size grids), split among the subsets
QUERY_GRID_MIN_NODES = 100_000  # and at least this many per grid (coarser grids slow the queries down)


@dataclass(frozen=True)
class Airspace3D:
    """Δ in 3-D: ``base`` (every zone), ``bands`` aligned with ``base.polygons + base.circles``."""

    base: Airspace
    bands: tuple[Band | None, ...]
    floor_m: float
    ceiling_m: float
    _lo: np.ndarray = field(init=False, repr=False, compare=False)
    _hi: np.ndarray = field(init=False, repr=False, compare=False)
    _cache: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        if len(self.bands) != self.base.n_zones:
            raise CpgError(f"3-D airspace: {len(self.bands)} bands for {self.base.n_zones} zones")
        if not self.floor_m < self.ceiling_m:
            raise CpgError(f"3-D airspace: min altitude {self.floor_m} must be below max altitude {self.ceiling_m}")
        m = self.base.margin_m
        lo = np.array([-np.inf if b is None or b[0] is None else b[0] - m for b in self.bands], float)
        hi = np.array([np.inf if b is None or b[1] is None else b[1] + m for b in self.bands], float)
        for i, b in enumerate(self.bands):
            if b is not None and b[0] is not None and b[1] is not None and not b[0] < b[1]:
                raise CpgError(f"zone {i}: floor_m {b[0]} must be below ceiling_m {b[1]}")
        object.__setattr__(self, "_lo", lo)
        object.__setattr__(self, "_hi", hi)
        object.__setattr__(self, "_cache", {})

    @property
    def origin(self):
        return self.base.origin

    @property
    def n_zones(self) -> int:
        return self.base.n_zones

    @property
    def always(self) -> np.ndarray:
        """(n_zones,) bool: zones that block at every altitude of the domain."""
        return (self._lo <= self.floor_m) & (self._hi >= self.ceiling_m)

    def within_limits(self, zmin, zmax) -> np.ndarray:
        """(n,) bool: [zmin, zmax] within the domain's altitude limits (1 µm of rounding allowed)."""
        return (np.asarray(zmin) >= self.floor_m - LIMIT_TOL_M) & (np.asarray(zmax) <= self.ceiling_m + LIMIT_TOL_M)

    def warm(self, altitudes) -> None:
        """Build the zone-subset airspaces and grids that queries at these altitudes (m) use."""
        z = np.asarray(altitudes, float)
        mids = (z[1:] + z[:-1]) / 2 if len(z) > 1 else z
        for key in np.unique(np.concatenate([self.zones_meeting(z, z), self.zones_meeting(mids, mids),
                                             self.zones_meeting(z.min(), z.max()),
                                             np.ones((1, self.n_zones), bool), self.always[None]]), axis=0):
            self.layer(key)

    def interval_masks(self) -> np.ndarray:
        """(k, n_zones) bool: every distinct :meth:`zones_meeting` row of an altitude interval within the
        altitude limits (each query's zone subset is one of these). The mask of [a, b] changes only
        where a or b crosses a band's end, so the ends, the points between them and the limits
        (with their rounding allowance) represent every interval."""
        ends = np.concatenate([self._lo, self._hi])
        ends = ends[np.isfinite(ends) & (ends > self.floor_m - LIMIT_TOL_M) & (ends < self.ceiling_m + LIMIT_TOL_M)]
        pts = np.unique(np.concatenate([ends, [self.floor_m - LIMIT_TOL_M, self.floor_m, self.ceiling_m,
                                               self.ceiling_m + LIMIT_TOL_M]]))
        reps = np.unique(np.concatenate([pts, (pts[1:] + pts[:-1]) / 2]))
        a, b = np.triu_indices(len(reps))
        return np.unique(self.zones_meeting(reps[a], reps[b]), axis=0)

    def warm_all(self, seed: ClearanceGrid | None = None) -> int:
        """Build now the zone-subset airspaces and grids of every altitude interval (see
        :meth:`interval_masks`), of the zones over every altitude (``seed``: the graph's stored grid
        of them, used as it is) and of the domain alone, so that no query builds one mid-flight (a
        grid costs up to a second). The grids share ``QUERY_GRID_BUDGET`` nodes (a build's size
        each when few, coarser when many). Returns how many were built."""
        if seed is not None:
            key = bytes(np.packbits(self.always))
            if key not in self._cache:
                self._cache[key] = (self.layer_airspace(self.always), seed)
        masks = np.unique(np.vstack([self.interval_masks(), np.zeros((1, self.n_zones), bool), self.always[None]]),
                          axis=0)
        todo = [m for m in masks if bytes(np.packbits(m)) not in self._cache]
        nodes = int(min(DEFAULT_MAX_NODES, max(QUERY_GRID_MIN_NODES, QUERY_GRID_BUDGET // max(1, len(todo)))))
        for m in todo:
            self.layer(m, nodes)
        return len(todo)

    def band_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Inflated bands (lo, hi) (n_zones,) m; ±inf where unbounded."""
        return self._lo, self._hi

    def zones_meeting(self, zlo, zhi) -> np.ndarray:
        """(n, n_zones) bool: the zone's inflated band meets the altitude interval [zlo, zhi] (n,)."""
        zlo, zhi = np.atleast_1d(zlo)[:, None], np.atleast_1d(zhi)[:, None]
        return (zhi >= self._lo[None]) & (zlo <= self._hi[None])

    def zones_covering(self, zlo, zhi) -> np.ndarray:
        """(n, n_zones) bool: the zone's inflated band contains all of [zlo, zhi]."""
        zlo, zhi = np.atleast_1d(zlo)[:, None], np.atleast_1d(zhi)[:, None]
        return (self._lo[None] <= zlo) & (zhi <= self._hi[None])

    def layer(self, mask, max_nodes: int = DEFAULT_MAX_NODES) -> tuple[Airspace, ClearanceGrid]:
        """The 2-D airspace of the zones in ``mask`` (n_zones,) bool and its clearance grid (cached;
        ``max_nodes`` applies when it is built here)."""
        key = bytes(np.packbits(np.asarray(mask, bool)))
        got = self._cache.get(key)
        if got is None:
            sub = self.layer_airspace(mask)
            got = (sub, ClearanceGrid.build(sub, max_nodes=max_nodes))
            self._cache[key] = got
        return got

    def layer_airspace(self, mask) -> Airspace:
        """The 2-D airspace of the zones in ``mask`` (n_zones,) bool (not cached)."""
        np_ = len(self.base.polygons)
        m = np.asarray(mask, bool)
        return Airspace(origin=self.base.origin, domain=self.base.domain,
                        polygons=tuple(z for z, k in zip(self.base.polygons, m[:np_]) if k),
                        circles=tuple(c for c, k in zip(self.base.circles, m[np_:]) if k),
                        margin_m=self.base.margin_m)

    def at_altitude(self, z: float) -> tuple[Airspace, ClearanceGrid]:
        """The 2-D airspace (and grid) of the zones that block at altitude ``z`` m."""
        return self.layer(self.zones_meeting(z, z)[0])

    def clearance_3d(self, xyz: np.ndarray) -> np.ndarray:
        """Exact signed horizontal clearance (n,) m of points ``xyz`` (n, 3) at their own altitudes.

        −inf outside the altitude limits. For independent checks and start/goal poses.
        """
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        out = np.full(len(xyz), -np.inf)
        inside = (xyz[:, 2] >= self.floor_m) & (xyz[:, 2] <= self.ceiling_m)
        masks = self.zones_meeting(xyz[:, 2], xyz[:, 2])
        for key in np.unique(masks[inside], axis=0):
            sel = inside & (masks == key).all(axis=1)
            out[sel] = self.layer(key)[0].clearance(xyz[sel, :2])
        return out

    def signed_distance(self, xyz: np.ndarray, reach_m: float = np.inf) -> np.ndarray:
        """Signed 3-D clearance (n,) m of points ``xyz`` (n, 3) ENU: positive, the distance to the
        nearest forbidden point; zero or negative, minus the distance to the nearest free one.

        Forbidden: within the margin of a zone's footprint *and* of its band (the inflated prism,
        as everywhere in this module), within the margin of the domain's edge or outside it, or
        beyond the altitude limits. Unlike :meth:`clearance_3d` it sees zones above and below: a
        point 10 m under a ceiling's margin is 10 m clear, one 10 m into it is −10 m deep (leave
        downwards) however far it is from the footprint's edge.

        Exact (to the zones' distances) below ``reach_m``; a larger value is a lower bound of at
        least ``reach_m``: zones whose bounding box is farther are not measured.
        """
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        out = np.minimum(self.layer(np.zeros(self.n_zones, bool))[0].clearance(xyz[:, :2]),
                         np.minimum(z - self.floor_m, self.ceiling_m - z) + LIMIT_TOL_M)
        if self.n_zones == 0 or len(xyz) == 0:
            return out
        shapes, boxes = self._zone_geometry()
        m = self.base.margin_m
        # lower bounds from the bounding boxes, (n, zones): horizontal and vertical
        gx = np.maximum(np.maximum(boxes[None, :, 0] - x[:, None], x[:, None] - boxes[None, :, 2]), 0.0)
        gy = np.maximum(np.maximum(boxes[None, :, 1] - y[:, None], y[:, None] - boxes[None, :, 3]), 0.0)
        dv = np.maximum(self._lo[None] - z[:, None], z[:, None] - self._hi[None])  # < 0 inside the band
        lower = np.hypot(np.hypot(gx, gy) - m, np.maximum(dv, 0.0))
        lower = np.where(np.hypot(gx, gy) <= m, np.maximum(dv, 0.0), lower)
        i, j = np.nonzero(lower < np.minimum(reach_m, out[:, None]))
        d = lower.copy()
        if len(i):
            px, py = x[i], y[i]
            geo = shapes[j]
            is_circle = np.array([g is None for g in geo], bool)
            dh = np.empty(len(i))
            ci = np.nonzero(is_circle)[0]
            circ = self._circle_rows()[j[ci] - len(self.base.polygons)]
            dh[ci] = np.hypot(px[ci] - circ[:, 0], py[ci] - circ[:, 1]) - circ[:, 2]
            pi = np.nonzero(~is_circle)[0]
            if len(pi):
                polys = geo[pi]
                pts = shapely.points(px[pi], py[pi])
                inside = shapely.contains_xy(polys, px[pi], py[pi])
                dh[pi] = np.where(inside, -shapely.distance(shapely.boundary(polys), pts), shapely.distance(polys, pts))
            dh -= m
            v = dv[i, j]
            d[i, j] = np.where((dh <= 0) & (v <= 0), np.maximum(dh, v),
                               np.hypot(np.maximum(dh, 0.0), np.maximum(v, 0.0)))
        return np.minimum(out, d.min(axis=1))

    def _zone_geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """(shapely polygons, None for circles) (zones,) and bounding boxes (zones, 4), cached."""
        got = self._cache.get("geometry")
        if got is None:
            polys = [z.polygon for z in self.base.polygons]
            shapely.prepare(polys)
            shapes = np.array(polys + [None] * len(self.base.circles), dtype=object)
            boxes = np.array([p.bounds for p in polys]
                             + [(c.east_m - c.radius_m, c.north_m - c.radius_m, c.east_m + c.radius_m,
                                 c.north_m + c.radius_m) for c in self.base.circles], float).reshape(-1, 4)
            got = self._cache["geometry"] = (shapes, boxes)
        return got

    @property
    def zone_boxes(self) -> np.ndarray:
        """(n_zones, 4) exact footprint bounding boxes (min E, min N, max E, max N) m, zones' order."""
        return self._zone_geometry()[1]

    def _circle_rows(self) -> np.ndarray:
        return np.array([[c.east_m, c.north_m, c.radius_m] for c in self.base.circles], float).reshape(-1, 3)

    # -- storage ---------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"base": self.base.to_dict(), "bands": [None if b is None else list(b) for b in self.bands],
                "floor_m": float(self.floor_m), "ceiling_m": float(self.ceiling_m)}

    @classmethod
    def from_dict(cls, d: dict) -> "Airspace3D":
        return cls(Airspace.from_dict(d["base"]), tuple(None if b is None else tuple(b) for b in d["bands"]),
                   d["floor_m"], d["ceiling_m"])

    def fingerprint(self) -> str:
        return hashlib.sha256(canonical_json(self.to_dict()).encode()).hexdigest()
