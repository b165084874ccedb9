"""The vectorized node stage gives the plain one's positions and nodes, bit for bit.

The references below are the straightforward forms the stage had before it was vectorized: one
clearance call on every sample of every segment (:func:`cpgplan.graph.nodes.segment_clear` now decides
most segments from their start's clearance), a Python loop per zone, ring and edge for the
contour points. They are compared with ``array_equal`` on real footprints (OpenStreetMap
buildings in Bucaramanga) and on a generated airspace.
"""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import box

from cpgplan.airspace.planar import Airspace, CircleZone
from cpgplan.geodesy import GeoOrigin
from cpgplan.graph.nodes import (NodeRules, _clearance, _start_verdicts, contour_positions, direction_set, make_nodes,
                           node_positions, segment_clear)

RULES = NodeRules(directions=12, grid_spacing_m=40.0, contour_offset_m=4.0, contour_spacing_m=24.0,
                  min_separation_m=11.0, compat_distance_m=3.0)


# -- the references --------------------------------------------------------------------------------
def ref_segment_clear(airspace, xy, psi, length_m, pieces=8):
    """Every sample of every segment in one clearance call."""
    if length_m <= 0:
        return airspace.is_free(xy)
    t = np.linspace(0, length_m, pieces + 1)
    pts = xy[:, None, :] + t[None, :, None] * np.stack([np.cos(psi), np.sin(psi)], -1)[:, None, :]
    c = airspace.clearance(pts.reshape(-1, 2)).reshape(len(xy), -1)
    step = length_m / pieces
    return (c[:, :-1] + c[:, 1:] > step).all(axis=1) & (c > 0).all(axis=1)


def ref_ring_points(ring, spacing_m):
    c = np.asarray(ring.coords)[:, :2]
    out = []
    for a, b in zip(c[:-1], c[1:]):
        n = max(1, int(np.ceil(np.hypot(*(b - a)) / spacing_m)))
        t = np.arange(n)[:, None] / n
        out.append(a + t * (b - a))
    return np.concatenate(out) if out else np.zeros((0, 2))


def ref_contour_positions(airspace, offset_m, spacing_m):
    """A loop per zone, part, ring and edge."""
    d = airspace.margin_m + offset_m
    pts = []
    for z in airspace.polygons:
        grown = z.polygon.buffer(d, join_style="mitre", mitre_limit=2.0)
        for poly in getattr(grown, "geoms", [grown]):
            for ring in [poly.exterior, *poly.interiors]:
                pts.append(ref_ring_points(ring, spacing_m))
    for c in airspace.circles:
        r = c.radius_m + d
        n = max(8, int(np.ceil(2 * np.pi * r / spacing_m)))
        a = 2 * np.pi * np.arange(n) / n
        pts.append(np.column_stack([c.east_m + r * np.cos(a), c.north_m + r * np.sin(a)]))
    if not pts:
        return np.zeros((0, 2))
    pts = np.concatenate(pts)
    return pts[airspace.is_free(pts)]


@pytest.fixture
def air(stage_airspace):  # conftest: real footprints and a generated city
    return stage_airspace


# -- the stage --------------------------------------------------------------------------------
def test_contour_positions_are_the_loops(air):
    for offset, spacing in ((4.0, 24.0), (0.0, 7.0), (15.0, 50.0)):  # 0: on the margin, free or not by a hair
        new, ref = contour_positions(air, offset, spacing), ref_contour_positions(air, offset, spacing)
        assert len(ref) > 50 and new.dtype == ref.dtype and np.array_equal(new, ref)


def ref_nodes(air, rules):
    """(pos, psi) of the Δ-compatible pairs of the rules' positions, every sample evaluated."""
    positions = node_positions(air, rules)
    K = rules.directions
    xy, psi = np.repeat(positions, K, axis=0), np.tile(direction_set(K), len(positions))
    ok = ref_segment_clear(air, xy, psi, rules.compat_distance_m)
    return positions, np.nonzero(ok)[0] // K, psi[ok], ok


def assert_nodes_are_the_reference(air, rules):
    nodes = make_nodes(air, rules)
    positions, pos, psi, ok = ref_nodes(air, rules)
    assert np.array_equal(nodes.positions, positions)
    assert np.array_equal(nodes.pos, pos) and nodes.pos.dtype == np.int32 and np.array_equal(nodes.psi, psi)
    return ok


def test_nodes_are_the_fully_sampled_ones(air):
    ok = assert_nodes_are_the_reference(air, RULES)
    assert 0 < ok.sum() < len(ok)


@pytest.mark.parametrize("length_m", [0.0, 3.0, 25.0])
def test_segment_clear_on_any_points_is_the_sampled_test(air, length_m):
    """Points anywhere (in zones, near and on their margins, outside the domain), in runs of one
    point (each start's K directions) and alone, and sets too small for the edge kernel."""
    rng = np.random.default_rng(7)
    x0, y0, x1, y1 = air.bounds
    anywhere = rng.uniform([x0 - 20, y0 - 20], [x1 + 20, y1 + 20], (400, 2))
    near = contour_positions(air, -1.0, 5.0)[::3] + rng.normal(0, 1.5, (1, 2))  # c0 ~ length: the sampled branch
    starts = np.concatenate([anywhere, near])
    K = 16
    xy = np.repeat(starts, K, axis=0)
    psi = np.tile(np.linspace(-np.pi, np.pi, K, endpoint=False), len(starts))
    ok, todo = _start_verdicts(air, xy, max(length_m, 1.0))
    assert len(todo) > 0 and ok.any() and (~ok).sum() > len(todo)  # every branch is taken
    assert np.array_equal(segment_clear(air, xy, psi, length_m), ref_segment_clear(air, xy, psi, length_m))
    shuffled = rng.permutation(len(xy))  # no runs
    assert np.array_equal(segment_clear(air, xy[shuffled], psi[shuffled], length_m),
                          ref_segment_clear(air, xy[shuffled], psi[shuffled], length_m))
    for n in (1, 7, 8, 40):  # below and above the kernel's 64 samples
        assert np.array_equal(segment_clear(air, xy[todo[:n]], psi[todo[:n]], length_m),
                              ref_segment_clear(air, xy[todo[:n]], psi[todo[:n]], length_m))


def test_a_few_points_get_the_clearances_of_a_big_call(air):
    """The sampled branch evaluates a subset: its values must be those of the one big call (the edge
    kernel's), not shapely's (what a call on fewer than 64 points takes), which differ in the last bits."""
    pts = contour_positions(air, 0.3, 4.0)[:300]
    whole = air.clearance(pts)
    for n in (1, 5, 63, 64, 100):
        assert np.array_equal(_clearance(air, pts[:n]), whole[:n])


def test_circles_only_and_zone_free_airspaces():
    """No polygon zones: the same contour points and nodes."""
    for circles in ((), (CircleZone(400.0, 300.0, 60.0),)):
        air = Airspace(GeoOrigin(47.4, 8.5, 400.0), box(0, 0, 800, 600), circles=circles, margin_m=3.0)
        assert np.array_equal(contour_positions(air, 4.0, 24.0), ref_contour_positions(air, 4.0, 24.0))
        assert_nodes_are_the_reference(air, RULES)
