"""The node set N_CPG: positions × directions, Δ-compatible pairs only (Sec. III.A step 1).

Positions come from rules so that a graph can be built for any airspace:

* ``grid``: a uniform grid over the free area at ``grid_spacing_m``;
* ``contour``: points on every zone contour offset by ``contour_offset_m``
  beyond the safety margin, every ``contour_spacing_m`` and at every corner of
  the offset contour (dense near obstacles, as the paper recommends);
* ``explicit``: a list of (east, north) points in metres.

Positions closer than ``min_separation_m`` are merged. Directions are K
equally spaced angles ψ_k = 2πk/K (rad from east, CCW). A pair (s, ψ) is kept
when it is Δ-compatible (Definition 2): the straight segment from s along ψ
of length ``compat_distance_m`` lies in Δ.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from cpgplan.airspace import Airspace
from cpgplan.poses import wrap_angle


@dataclass(frozen=True, slots=True)
class NodeRules:
    """How to place CPG node positions and directions (metres, counts)."""

    directions: int = 36
    grid_spacing_m: float | None = None
    contour_offset_m: float | None = None
    contour_spacing_m: float | None = None
    explicit: tuple[tuple[float, float], ...] = field(default_factory=tuple)
    min_separation_m: float = 0.0
    compat_distance_m: float = 0.0

    def as_dict(self) -> dict:
        return {
            "directions": self.directions,
            "grid_spacing_m": self.grid_spacing_m,
            "contour_offset_m": self.contour_offset_m,
            "contour_spacing_m": self.contour_spacing_m,
            "explicit": [list(p) for p in self.explicit],
            "min_separation_m": self.min_separation_m,
            "compat_distance_m": self.compat_distance_m,
        }


@dataclass(frozen=True, slots=True)
class Nodes:
    """Node arrays: ``xy`` (N, 2) ENU m, ``psi`` (N,) rad, ``pos`` (N,) index into ``positions``."""

    positions: np.ndarray  # (P, 2) m
    pos: np.ndarray  # (N,) int32
    psi: np.ndarray  # (N,) rad

    @property
    def xy(self) -> np.ndarray:
        return self.positions[self.pos]

    def __len__(self) -> int:
        return len(self.pos)


def grid_positions(airspace: Airspace, spacing_m: float) -> np.ndarray:
    """Uniform grid (m) over the domain's bounding box, centred, free points only."""
    xmin, ymin, xmax, ymax = airspace.bounds
    nx = int(np.floor((xmax - xmin) / spacing_m))
    ny = int(np.floor((ymax - ymin) / spacing_m))
    xs = xmin + (xmax - xmin - nx * spacing_m) / 2 + spacing_m * np.arange(nx + 1)
    ys = ymin + (ymax - ymin - ny * spacing_m) / 2 + spacing_m * np.arange(ny + 1)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    return pts[airspace.is_free(pts)]


def _ring_points(ring, spacing_m: float) -> np.ndarray:
    """Vertices of a ring plus points every ``spacing_m`` along each edge."""
    c = np.asarray(ring.coords)[:, :2]
    out = []
    for a, b in zip(c[:-1], c[1:]):
        n = max(1, int(np.ceil(np.hypot(*(b - a)) / spacing_m)))
        t = np.arange(n)[:, None] / n
        out.append(a + t * (b - a))
    return np.concatenate(out) if out else np.zeros((0, 2))


def contour_positions(airspace: Airspace, offset_m: float, spacing_m: float) -> np.ndarray:
    """Points (m) on every zone contour inflated by margin + ``offset_m``, free points only."""
    d = airspace.margin_m + offset_m
    pts = []
    for z in airspace.polygons:
        grown = z.polygon.buffer(d, join_style="mitre", mitre_limit=2.0)
        for poly in getattr(grown, "geoms", [grown]):
            for ring in [poly.exterior, *poly.interiors]:
                pts.append(_ring_points(ring, spacing_m))
    for c in airspace.circles:
        r = c.radius_m + d
        n = max(8, int(np.ceil(2 * np.pi * r / spacing_m)))
        a = 2 * np.pi * np.arange(n) / n
        pts.append(np.column_stack([c.east_m + r * np.cos(a), c.north_m + r * np.sin(a)]))
    if not pts:
        return np.zeros((0, 2))
    pts = np.concatenate(pts)
    return pts[airspace.is_free(pts)]


def merge_close(points: np.ndarray, min_separation_m: float) -> np.ndarray:
    """Drop points closer than ``min_separation_m`` to an earlier kept point."""
    if min_separation_m <= 0 or len(points) < 2:
        return points
    tree = cKDTree(points)
    pairs = tree.query_pairs(min_separation_m, output_type="ndarray")
    keep = np.ones(len(points), bool)
    # Greedy in input order: earlier rules (explicit, contour) win over the grid.
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    for i, j in pairs[order]:
        if keep[i]:
            keep[j] = False
    return points[keep]


def node_positions(airspace: Airspace, rules: NodeRules) -> np.ndarray:
    """All positions (P, 2) m from the rules, explicit first, then contour, then grid."""
    parts = []
    if rules.explicit:
        e = np.asarray(rules.explicit, float).reshape(-1, 2)
        parts.append(e[airspace.is_free(e)])
    if rules.contour_offset_m is not None and rules.contour_spacing_m:
        parts.append(contour_positions(airspace, rules.contour_offset_m, rules.contour_spacing_m))
    if rules.grid_spacing_m:
        parts.append(grid_positions(airspace, rules.grid_spacing_m))
    pts = np.concatenate(parts) if parts else np.zeros((0, 2))
    return merge_close(pts, rules.min_separation_m)


def direction_set(k: int) -> np.ndarray:
    """K equally spaced directions ψ (rad from east, CCW), starting at east."""
    return wrap_angle(2 * np.pi * np.arange(k) / k)


def segment_clear(airspace: Airspace, xy: np.ndarray, psi: np.ndarray, length_m: float,
                  pieces: int = 8) -> np.ndarray:
    """Certified: the segments xy → xy + length·(cos ψ, sin ψ) lie in Δ → (n,) bool."""
    if length_m <= 0:
        return airspace.is_free(xy)
    t = np.linspace(0, length_m, pieces + 1)
    pts = xy[:, None, :] + t[None, :, None] * np.stack([np.cos(psi), np.sin(psi)], -1)[:, None, :]
    c = airspace.clearance(pts.reshape(-1, 2)).reshape(len(xy), -1)
    step = length_m / pieces
    ok = (c[:, :-1] + c[:, 1:] > step).all(axis=1) & (c > 0).all(axis=1)
    return ok


def make_nodes(airspace: Airspace, rules: NodeRules, positions: np.ndarray | None = None) -> Nodes:
    """Positions × directions, keeping the Δ-compatible pairs (Definition 2)."""
    positions = node_positions(airspace, rules) if positions is None else positions
    dirs = direction_set(rules.directions)
    pos = np.repeat(np.arange(len(positions)), len(dirs))
    psi = np.tile(dirs, len(positions))
    ok = segment_clear(airspace, positions[pos], psi, rules.compat_distance_m) if len(pos) else np.zeros(0, bool)
    return Nodes(positions=positions, pos=pos[ok].astype(np.int32), psi=psi[ok])


