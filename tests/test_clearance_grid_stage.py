"""The clearance grid's exact values, computed faster, are the plain evaluation's, bit for bit.

The grid stores :meth:`cpgplan.airspace.planar.Airspace.clearance` at every node, and the admissibility
proof uses those values as exact: they must not change. Two parts of the evaluation were sped up,
each compared here with the straightforward form it had: the edge-bucket kernel looks only at
the slots its bucket fills (``ref_bucket_distance``: every slot, padding included), and the
shapely fallback measures a point against the zone polygons near it
(``ref_zones_distance``: shapely's distance to the whole union). Real footprints (OpenStreetMap
buildings in Bucaramanga) and a generated airspace.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import box

from cpgplan.airspace._segments import SegmentBuckets
from cpgplan.airspace.planar import Airspace, CircleZone
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.geodesy import GeoOrigin
from cpgplan.graph.nodes import contour_positions


# -- the references --------------------------------------------------------------------------------
def ref_bucket_distance(sb: SegmentBuckets, x, y):
    """Every slot of every bucket, padding included."""
    n = len(x)
    fx = np.floor((x - sb.ox) / sb.bucket_m)
    fy = np.floor((y - sb.oy) / sb.bucket_m)
    inside = (fx >= 0) & (fx < sb.nbx) & (fy >= 0) & (fy < sb.nby)
    b = np.where(inside, fy * sb.nbx + fx, sb.nbx * sb.nby).astype(np.intp)
    t = sb._tab.reshape(-1, sb.K * 5)[b].reshape(n, sb.K, 5)
    wx = x[:, None] - t[..., 0]
    wy = y[:, None] - t[..., 1]
    dx, dy = t[..., 2], t[..., 3]
    r = np.clip((wx * dx + wy * dy) * t[..., 4], 0.0, 1.0)
    wx = wx - r * dx
    wy = wy - r * dy
    d = np.sqrt((wx * wx + wy * wy).min(axis=1))
    return d, d <= sb.reach_m, sb._full[b]


def ref_zones_distance(self, x, y, pts):
    return shapely.distance(self._zones_union, pts)


@pytest.fixture
def air(stage_airspace):  # conftest: real footprints and a generated city
    return stage_airspace


# -- the stage --------------------------------------------------------------------------------
def test_bucket_distances_are_those_of_every_slot(air):
    rng = np.random.default_rng(11)
    x0, y0, x1, y1 = air.bounds
    pts = rng.uniform([x0 - 600, y0 - 600], [x1 + 600, y1 + 600], (60_000, 2))
    near = contour_positions(air, 0.0, 3.0)
    x, y = np.concatenate([pts[:, 0], near[:, 0]]), np.concatenate([pts[:, 1], near[:, 1]])
    for level in range(3):
        for sb in air._kernel(level):
            d, known, unindexed = sb.distance(x, y)
            rd, rknown, runindexed = ref_bucket_distance(sb, x, y)
            assert np.array_equal(known, rknown) and np.array_equal(unindexed, runindexed)
            assert np.array_equal(d[known], rd[known])
            assert (d[~known] > sb.reach_m).all()


def test_zone_distances_are_shapely_on_the_union(air):
    rng = np.random.default_rng(5)
    x0, y0, x1, y1 = air.bounds
    xy = np.concatenate([rng.uniform([x0 - 300, y0 - 300], [x1 + 300, y1 + 300], (50_000, 2)),
                         shapely.get_coordinates(air._zones_union)])  # on the boundary: 0
    pts = shapely.points(xy)
    d = air._zones_distance(xy[:, 0], xy[:, 1], pts)
    ref = shapely.distance(air._zones_union, pts)
    assert np.array_equal(d, ref) and (ref == 0).sum() > 1000 and (ref > 50).any()
    assert len(air._zones_distance(np.zeros(0), np.zeros(0), shapely.points(np.zeros((0, 2))))) == 0


def test_grid_values_are_the_plain_evaluation(air, monkeypatch):
    grid = ClearanceGrid.build(air)
    fresh = Airspace(origin=air.origin, domain=air.domain, polygons=air.polygons, circles=air.circles,
                     margin_m=air.margin_m)  # no caches shared with the vectorized build
    monkeypatch.setattr(SegmentBuckets, "distance", ref_bucket_distance)
    monkeypatch.setattr(Airspace, "_zones_distance", ref_zones_distance)
    ref = ClearanceGrid.build(fresh)
    assert (grid.x0, grid.y0, grid.cell_m) == (ref.x0, ref.y0, ref.cell_m)
    assert np.array_equal(grid.values, ref.values) and (ref.values <= 0).any() and (ref.values > 20).any()


def test_zone_free_and_circles_only_grids():
    """No polygon zones: no union, no tree; the grid is the clearance at its nodes."""
    for circles in ((), (CircleZone(400.0, 300.0, 60.0),)):
        air = Airspace(GeoOrigin(47.4, 8.5, 400.0), box(0, 0, 800, 600), circles=circles, margin_m=3.0)
        grid = ClearanceGrid.build(air, max_nodes=20_000)
        gx, gy = np.meshgrid(grid.x0 + grid.cell_m * np.arange(grid.values.shape[1]),
                             grid.y0 + grid.cell_m * np.arange(grid.values.shape[0]))
        assert np.array_equal(grid.values.ravel(), air.clearance(np.column_stack([gx.ravel(), gy.ravel()])))
