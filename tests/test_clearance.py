"""The exact clearance kernel and the module's shapely path equal an independent reference, and
the grid bounds bracket the exact clearance.

The reference (:func:`reference_clearance`) is built here from the raw coordinates: its own shapely
shapes of the domain and every zone, the signed distance (m, + inside the domain) to the domain's
boundary, the distance to each zone (0 inside), to each circle (centre distance - radius), the least
of them, minus the margin (which applies at the domain's edge as at the zones')."""

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import MultiLineString, Polygon, box

import cpgplan.airspace._segments as segments
from cpgplan.airspace._segments import SegmentBuckets, rings_segments
from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.geodesy import GeoOrigin

O = GeoOrigin(0.0, 0.0, 0.0)
SETTINGS = dict(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
DOMAIN = ([(0, 0), (1000, 0), (1000, 800), (600, 800), (500, 650), (400, 800), (0, 800)],
          [[(450, 300), (550, 300), (500, 380)]])  # (shell, holes), ENU m


def star(rng, cx, cy, r, n, rmin=0.35):
    """A non-convex star-shaped ring around (cx, cy)."""
    a = 2 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n
    rr = r * rng.uniform(rmin, 1.0, n)
    return np.column_stack([cx + rr * np.cos(a), cy + rr * np.sin(a)])


def reference_clearance(pts, domain, rings, circles, margin):
    """Signed clearance (m) of ``pts`` (n, 2) ENU m, from raw coordinates: ``domain`` and each of
    ``rings`` a (shell, holes) pair of vertex lists, ``circles`` (cx, cy, r) m, ``margin`` m."""
    x, y = pts[:, 0], pts[:, 1]
    p = shapely.points(x, y)
    dom = Polygon(*domain)
    d = shapely.distance(shapely.LinearRing(domain[0]), p)
    for h in domain[1]:
        d = np.minimum(d, shapely.distance(shapely.LinearRing(h), p))
    d = np.where(shapely.contains_xy(dom, x, y), d, -d)
    for shell, holes in rings:
        d = np.minimum(d, shapely.distance(Polygon(shell, holes), p))
    for cx, cy, r in circles:
        d = np.minimum(d, np.hypot(x - cx, y - cy) - r)
    return d - margin


def random_airspace(seed: int, n_zones: int, margin: float, holes: bool, circles: int):
    """(the airspace, its raw coordinates as :func:`reference_clearance` takes them after ``pts``)."""
    rng = np.random.default_rng(seed)
    rings = []
    for _ in range(n_zones):
        cx, cy, r = rng.uniform(100, 900), rng.uniform(100, 700), rng.uniform(20, 200)
        outer = star(rng, cx, cy, r, int(rng.integers(5, 14)))
        inner = [star(rng, cx, cy, 0.25 * r, int(rng.integers(3, 8)), 0.6)] if holes else []
        if not Polygon(outer, inner).is_valid:  # hole not inside: drop it
            inner = []
        if Polygon(outer, inner).is_valid:
            rings.append((outer.tolist(), [h.tolist() for h in inner]))
    circ = [tuple(rng.uniform([0, 0, 5], [1000, 800, 80])) for _ in range(circles)]
    air = Airspace(O, Polygon(*DOMAIN), polygons=tuple(PolygonZone(Polygon(*r)) for r in rings),
                   circles=tuple(CircleZone(*c) for c in circ), margin_m=margin)
    return air, (DOMAIN, rings, circ, margin)


def sample_points(air: Airspace, rng, n: int = 3000) -> np.ndarray:
    """Uniform points, plus points on and near every edge and vertex."""
    segs = np.concatenate([rings_segments(air.domain)] + [rings_segments(z.polygon) for z in air.polygons])
    k = rng.integers(0, len(segs), n)
    t = rng.uniform(0, 1, (n, 1))
    on = segs[k, :2] + t * (segs[k, 2:] - segs[k, :2])
    near = on + rng.normal(0, 1, (n, 2)) * rng.choice([1e-6, 0.01, 1.0, air.margin_m + 0.5, 20.0], (n, 1))
    verts = np.concatenate([segs[:, :2], segs[:, :2] + rng.normal(0, 0.3, (len(segs), 2))])
    uni = rng.uniform([-100, -100], [1100, 900], (n, 2))
    return np.concatenate([uni, on, near, verts])


@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31), n_zones=st.integers(0, 6), margin=st.sampled_from([0.0, 0.5, 3.0, 25.0]),
       holes=st.booleans(), circles=st.integers(0, 3))
def test_kernel_equals_shapely_distance(seed, n_zones, margin, holes, circles):
    air, raw = random_airspace(seed, n_zones, margin, holes, circles)
    pts = sample_points(air, np.random.default_rng(seed + 1))
    ref = reference_clearance(pts, *raw)
    np.testing.assert_allclose(air.clearance(pts), ref, rtol=1e-9, atol=1e-9)  # the kernel (many points)
    np.testing.assert_allclose(air._clearance_shapely(pts), ref, rtol=1e-9, atol=1e-9)  # the module's shapely path
    # small calls take the shapely path directly and agree too
    np.testing.assert_allclose(air.clearance(pts[:5]), ref[:5], rtol=1e-9, atol=1e-9)


@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31), reach=st.sampled_from([0.5, 5.0, 60.0]), bucket=st.sampled_from([0.3, 4.0, 50.0]))
def test_segment_buckets_exact_within_reach(seed, reach, bucket):
    rng = np.random.default_rng(seed)
    p = Polygon(star(rng, 0, 0, 100, int(rng.integers(5, 30))), [star(rng, 0, 0, 20, 5, 0.6)])
    assume(p.is_valid)
    segs = rings_segments(p)
    sb = SegmentBuckets(segs, reach, bucket)
    pts = np.concatenate([rng.uniform(-150, 150, (3000, 2)), segs[:, :2] + rng.normal(0, reach, (len(segs), 2))])
    d, known, unindexed = sb.distance(pts[:, 0], pts[:, 1])
    ref = shapely.distance(MultiLineString([s.reshape(2, 2) for s in segs]), shapely.points(pts))
    ok = known & ~unindexed
    np.testing.assert_allclose(d[ok], ref[ok], rtol=1e-9, atol=1e-9)
    assert (ref[~known & ~unindexed] > reach).all()  # unknown means farther than the reach
    assert known[(ref <= reach) & ~unindexed].all()  # and within the reach it is known


@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31), status=st.sampled_from([0.2, 3.0, 40.0]))
def test_segment_buckets_contains_equals_shapely(seed, status):
    rng = np.random.default_rng(seed)
    p = Polygon(star(rng, 0, 0, 100, int(rng.integers(5, 30))), [star(rng, 0, 0, 20, 5, 0.6)])
    assume(p.is_valid)
    shapely.prepare(p)
    segs = rings_segments(p)
    sb = SegmentBuckets(segs, 10.0, 5.0, status)
    k = rng.integers(0, len(segs), 2000)
    on = segs[k, :2] + rng.uniform(0, 1, (2000, 1)) * (segs[k, 2:] - segs[k, :2])
    pts = np.concatenate([rng.uniform(-300, 300, (3000, 2)), on, on + rng.normal(0, 1e-3, on.shape),
                          segs[:, :2], on + rng.normal(0, status, on.shape)])
    for _ in range(2):  # cold, then from the learnt cells
        np.testing.assert_array_equal(sb.contains(p, pts[:, 0], pts[:, 1]), shapely.contains_xy(p, pts[:, 0], pts[:, 1]))


def test_overfull_buckets_fall_back(monkeypatch):
    # A zone with many short edges in one bucket: the bucket is not indexed and its
    # points are evaluated by shapely; the result is the same.
    monkeypatch.setattr(segments, "MAX_PER_BUCKET", 3)
    ring = shapely.Point(500, 400).buffer(50, quad_segs=64)
    air = Airspace(O, box(0, 0, 1000, 800), polygons=(PolygonZone(ring),), margin_m=2.0)
    pts = np.random.default_rng(0).uniform([400, 300], [600, 500], (5000, 2))
    assert air._kernel()[1].full.any()
    ref = reference_clearance(pts, ([(0, 0), (1000, 0), (1000, 800), (0, 800)], []),
                              [(shapely.get_coordinates(ring.exterior).tolist(), [])], [], 2.0)
    np.testing.assert_allclose(air.clearance(pts), ref, rtol=1e-9, atol=1e-9)


@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31), max_nodes=st.sampled_from([500, 5000, 40000]))
def test_grid_bounds_bracket_the_exact_clearance(seed, max_nodes):
    air, _ = random_airspace(seed, 4, 5.0, True, 2)
    grid = ClearanceGrid.build(air, max_nodes=max_nodes)
    rng = np.random.default_rng(seed)
    pts = np.concatenate([rng.uniform([-300, -300], [1300, 1100], (4000, 2)), sample_points(air, rng, 500)])
    c = air.clearance(pts)
    lo, hi = grid.bounds(pts)
    assert (lo <= c).all() and (c <= hi).all()
    # the (..., 2) layout is kept
    m = len(pts) // 4 * 4
    lo2, hi2 = grid.bounds(pts[:m].reshape(-1, 4, 2))
    assert lo2.shape == (m // 4, 4)
    np.testing.assert_array_equal(lo2.ravel(), lo[:m])
    # the cheap refusal used by admissibility only refuses points that are not free
    surely = grid._surely_blocked(pts[:, 0], pts[:, 1])
    assert (c[surely] <= 0).all()
    assert (surely >= (hi <= -grid.cell_m * 0.7072 * (1 + 1e-9) * 2)).all()  # and does refuse deep points


@pytest.mark.parametrize("cell", [0.37, 25.0])
def test_grid_bounds_on_nodes_and_off_grid(cell):
    air = Airspace(O, box(-20, -10, 300, 200), circles=(CircleZone(100, 100, 30),), margin_m=1.0)
    grid = ClearanceGrid.build(air, cell_m=cell)
    ny, nx = grid.values.shape
    iy, ix = np.meshgrid(np.arange(0, ny, 7), np.arange(0, nx, 5), indexing="ij")
    nodes = np.column_stack([(grid.x0 + cell * ix).ravel(), (grid.y0 + cell * iy).ravel()])
    lo, hi = grid.bounds(nodes)
    np.testing.assert_allclose(lo, grid.values[iy, ix].ravel(), atol=1e-6)
    far = np.array([[-1e4, 0.0], [1e4, 50.0], [100.0, -1e4], [5e3, 5e3]])
    lo, hi = grid.bounds(far)
    c = air.clearance(far)
    assert (lo <= c).all() and (c <= hi).all()
    assert grid._surely_blocked(far[:, 0], far[:, 1]).all()


@pytest.mark.parametrize("width", [100.0, 200.0, 300.0])
def test_a_zone_500_km_away_does_not_open_the_zones_inside_the_domain(width):
    """Zones 500 km apart made the containment cells wider than the kernel's reach, and a cell whose
    centre missed a small zone was taken as wholly outside it: points inside a 200 m no-fly zone had
    a clearance of +88 m. The kernel now equals the reference there (issue 27, found with item 7.4)."""
    far = box(500_000.0, 300_000.0, 500_500.0, 300_500.0)
    domain = ([(0, 0), (1000, 0), (1000, 800), (0, 800)], [])
    for x0 in np.arange(100.0, 700.0, 75.0):
        zone = box(x0, 200.0, x0 + width, 200.0 + width)
        air = Airspace(O, Polygon(*domain), (PolygonZone(zone, "in"), PolygonZone(far, "far")), (), 10.0)
        g = np.stack(np.meshgrid(np.linspace(5, 995, 60), np.linspace(5, 795, 50)), -1).reshape(-1, 2)
        ref = reference_clearance(g, domain, [(list(zone.exterior.coords), []), (list(far.exterior.coords), [])], [],
                                  10.0)
        np.testing.assert_allclose(air.clearance(g), ref, atol=1e-6)
        assert not (air.is_free(g) & shapely.contains_xy(zone, g[:, 0], g[:, 1])).any()
