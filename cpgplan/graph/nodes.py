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
import shapely
from scipy.spatial import cKDTree

from cpgplan.airspace.planar import _KERNEL_MIN_POINTS, Airspace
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


def _edge_points(coords: np.ndarray, ring_id: np.ndarray, spacing_m: float) -> np.ndarray:
    """Vertices of rings plus points every ``spacing_m`` along each edge, all rings at once.

    ``coords`` (m, 2) m are closed rings one after the other, ``ring_id`` (m,) says which ring a
    vertex belongs to; an edge joins consecutive vertices of one ring. Each edge a → b of length
    ℓ gives a + (k/n)·(b − a), k = 0 … n−1, n = max(1, ⌈ℓ/spacing⌉), in ring and edge order.
    """
    same = ring_id[1:] == ring_id[:-1]
    a, b = coords[:-1][same], coords[1:][same]
    d = b - a
    n = np.maximum(1, np.ceil(np.hypot(d[:, 0], d[:, 1]) / spacing_m).astype(np.int64))
    edge = np.repeat(np.arange(len(a)), n)
    k = np.arange(len(edge)) - np.repeat(np.cumsum(n) - n, n)
    t = k / n[edge]
    return a[edge] + t[:, None] * d[edge]


def contour_positions(airspace: Airspace, offset_m: float, spacing_m: float) -> np.ndarray:
    """Points (m) on every zone contour inflated by margin + ``offset_m``, free points only."""
    d = airspace.margin_m + offset_m
    pts = []
    if airspace.polygons:
        grown = shapely.buffer(np.array([z.polygon for z in airspace.polygons], dtype=object), d,
                               join_style="mitre", mitre_limit=2.0)
        # every part's exterior, then its holes, zone by zone
        coords, ring_id = shapely.get_coordinates(shapely.get_rings(shapely.get_parts(grown)), return_index=True)
        pts.append(_edge_points(coords, ring_id, spacing_m))
    if airspace.circles:  # n = max(8, ⌈2πr/spacing⌉) points at angles 2πk/n on each grown circle of radius r
        cx, cy, r = np.array([[c.east_m, c.north_m, c.radius_m + d] for c in airspace.circles]).T
        n = np.maximum(8, np.ceil(2 * np.pi * r / spacing_m).astype(np.int64))
        circle = np.repeat(np.arange(len(n)), n)
        a = 2 * np.pi * (np.arange(len(circle)) - np.repeat(np.cumsum(n) - n, n)) / n[circle]
        pts.append(np.column_stack([cx[circle] + r[circle] * np.cos(a), cy[circle] + r[circle] * np.sin(a)]))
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
                  pieces: int = 8, grid=None) -> np.ndarray:
    """Certified: the segments xy → xy + length·(cos ψ, sin ψ) lie in Δ → (n,) bool.

    A segment is clear when its ``pieces + 1`` samples have exact clearances c > 0 with
    c_i + c_{i+1} > length/pieces (the clearance is 1-Lipschitz). Most segments are decided by
    the exact clearance c0 of their start alone (:func:`_start_verdicts`); only the rest have their
    samples evaluated, and the verdicts are those of evaluating every sample. ``grid`` (a
    :class:`~cpgplan.airspace.clearance.ClearanceGrid` of ``airspace``), for a few segments (a
    query's pose): the test runs first on its certified lower bounds, which are below the exact
    clearances, so a segment they prove clear is clear by the exact test too; the others take it.
    """
    if length_m <= 0:
        return airspace.is_free(xy)
    xy, psi = np.asarray(xy, float).reshape(-1, 2), np.asarray(psi, float)
    if len(xy) * (pieces + 1) < _KERNEL_MIN_POINTS:  # a few samples (a query's pose): all at once, in shapely
        if grid is not None:
            ok = _samples_clear(lambda pts: grid.bounds(pts)[0], xy, psi, length_m, pieces)
            if not ok.all():
                ok[~ok] = _samples_clear(airspace.clearance, xy[~ok], psi[~ok], length_m, pieces)
            return ok
        return _samples_clear(airspace.clearance, xy, psi, length_m, pieces)
    ok, todo = _start_verdicts(airspace, xy, length_m)
    if len(todo):
        ok[todo] = _samples_clear(lambda pts: _clearance(airspace, pts), xy[todo], psi[todo], length_m, pieces)
    return ok


def _start_verdicts(airspace: Airspace, xy: np.ndarray, length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Verdicts (n,) bool of segments of length ``length_m`` (m) from ``xy`` decided by their start's
    clearance c0, and the indices of the undecided ones (0 < c0 <= length + guard).

    c0 <= 0: not clear (the start is the first sample). c0 > length + guard: clear, whatever the
    direction: a sample at t <= length has c >= c0 − t > 0 and consecutive samples c_i + c_{i+1} >=
    2·c0 − 2·length + step > step; the guard, 1e-9·(|x| + |y| + length) m, dwarfs the float error
    of the exact clearances (~1e-16 of the coordinates). Starts are evaluated once per run of
    equal rows (make_nodes gives each position's K directions one after the other).
    """
    new = np.ones(len(xy), bool)
    new[1:] = (xy[1:] != xy[:-1]).any(axis=1)
    first = np.flatnonzero(new)
    c0 = _clearance(airspace, xy[first])[np.cumsum(new) - 1]
    guard = 1e-9 * (np.abs(xy[:, 0]) + np.abs(xy[:, 1]) + length_m)
    ok = c0 > length_m + guard
    return ok, np.flatnonzero((c0 > 0) & ~ok)


def _samples_clear(clearance, xy: np.ndarray, psi: np.ndarray, length_m: float, pieces: int) -> np.ndarray:
    """The sampled test of :func:`segment_clear` on every sample of every segment (``clearance``:
    points (m, 2) → exact clearances (m,), m)."""
    t = np.linspace(0, length_m, pieces + 1)
    pts = xy[:, None, :] + t[None, :, None] * np.stack([np.cos(psi), np.sin(psi)], -1)[:, None, :]
    c = clearance(pts.reshape(-1, 2)).reshape(len(xy), -1)
    step = length_m / pieces
    return (c[:, :-1] + c[:, 1:] > step).all(axis=1) & (c > 0).all(axis=1)


def _clearance(airspace: Airspace, pts: np.ndarray) -> np.ndarray:
    """``airspace.clearance(pts)`` (m), as one call on at least ``_KERNEL_MIN_POINTS`` points gives it.

    A point's clearance does not depend on the other points of a call, only on the call taking the
    edge kernel or (below that many points) shapely; this keeps a subset's values those of the
    whole, bit for bit.
    """
    if 0 < len(pts) < _KERNEL_MIN_POINTS:
        return airspace.clearance(np.resize(pts, (_KERNEL_MIN_POINTS, 2)))[:len(pts)]
    return airspace.clearance(pts)


def make_nodes(airspace: Airspace, rules: NodeRules, positions: np.ndarray | None = None) -> Nodes:
    """Positions × directions, keeping the Δ-compatible pairs (Definition 2)."""
    positions = node_positions(airspace, rules) if positions is None else positions
    dirs = direction_set(rules.directions)
    pos = np.repeat(np.arange(len(positions)), len(dirs))
    psi = np.tile(dirs, len(positions))
    ok = segment_clear(airspace, positions[pos], psi, rules.compat_distance_m) if len(pos) else np.zeros(0, bool)
    return Nodes(positions=positions, pos=pos[ok].astype(np.int32), psi=psi[ok])


