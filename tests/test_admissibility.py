"""Certified admissibility: clear arcs pass, colliding ones fail, corner cuts between samples fail."""

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon, box

from cpgplan.arcs.admissibility import admissible
from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.geodesy import GeoOrigin
from cpgplan.arcs.polynomials import cubic_coef

from checks import poly, violations, world

O = GeoOrigin(0.0, 0.0, 0.0)


def straight(x0, y0, x1, y1):
    L = np.hypot(x1 - x0, y1 - y0)
    th = np.arctan2(y1 - y0, x1 - x0)
    return (np.array([x0], float), np.array([y0], float), np.array([th]), np.array([L]),
            cubic_coef(np.array([L]), np.zeros(1), np.zeros(1)))


def check(air, arc, **kw):
    return bool(admissible(air, ClearanceGrid.build(air, **kw), *arc)[0])


def test_clear_arc_passes_and_colliding_arc_fails():
    air = Airspace(O, box(0, 0, 1000, 1000), circles=(CircleZone(500, 500, 100),), margin_m=5)
    assert check(air, straight(100, 100, 900, 300))
    assert not check(air, straight(100, 500, 900, 500))
    assert not check(air, straight(100, 100, 1100, 100))  # leaves the domain


def test_corner_cut_between_samples_is_caught():
    # A thin spike: its tip pokes 0.3 m into the straight path between any coarse samples,
    # far below the grid cell; the arc must still be refused.
    spike = Polygon([(495, 0), (505, 0), (500.3, 400.3), (499.7, 400.3)])
    air = Airspace(O, box(-10, -10, 1010, 1010), polygons=(PolygonZone(spike),), margin_m=0.0)
    arc = straight(0, 400, 1000, 400)
    assert violations(air, world(*arc, np.linspace(0, 1, 200_001))[0])["in_zone"] > 0
    assert not check(air, arc, cell_m=25.0)
    # just above the tip it is clear
    assert check(air, straight(0, 400.6, 1000, 400.6), cell_m=25.0)


def test_margin_is_respected_to_the_centimetre():
    air = Airspace(O, box(0, 0, 1000, 1000), circles=(CircleZone(500, 500, 100),), margin_m=20)
    assert not check(air, straight(21, 619.9, 979, 619.9))
    assert check(air, straight(21, 620.1, 979, 620.1))
    # the margin keeps arcs off the domain's edge as well
    assert not check(air, straight(21, 19.9, 979, 19.9))
    assert check(air, straight(21, 20.1, 979, 20.1))


def test_curved_arc_that_bulges_into_a_zone_is_refused():
    # Endpoints far from the zone; the cubic bulges 100+ m sideways into it.
    air = Airspace(O, box(-500, -500, 1500, 1500), circles=(CircleZone(500, 180, 60),))
    L = np.array([1000.0])
    c = cubic_coef(L, np.array([0.8]), np.array([-0.8]))  # bulge to +y ≈ 0.2·L = 200 m
    arc = (np.zeros(1), np.zeros(1), np.zeros(1), L, c)
    pts = world(*arc, np.linspace(0, 1, 100_001))[0]
    assert violations(air, pts)["in_zone"] > 0
    assert not check(air, arc)


@pytest.mark.parametrize("seed", range(5))
def test_certified_result_agrees_with_dense_sampling_on_random_arcs(seed):
    rng = np.random.default_rng(seed)
    poly = Polygon([(300, 300), (700, 320), (650, 500), (500, 420), (320, 650)])
    air = Airspace(O, box(0, 0, 1000, 1000), polygons=(PolygonZone(poly),),
                   circles=(CircleZone(800, 800, 80),), margin_m=15)
    n = 400
    p0 = rng.uniform(0, 1000, (n, 2))
    p1 = rng.uniform(0, 1000, (n, 2))
    d = p1 - p0
    L, th = np.hypot(*d.T), np.arctan2(d[:, 1], d[:, 0])
    c = cubic_coef(L, rng.uniform(-2, 2, n), rng.uniform(-2, 2, n))
    ok = admissible(air, ClearanceGrid.build(air, max_nodes=40_000), p0[:, 0], p0[:, 1], th, L, c)
    pts = world(p0[:, 0], p0[:, 1], th, L, c, np.linspace(0, 1, 4001))
    for k in range(n):
        bad = sum(violations(air, pts[k]).values()) > 0
        if ok[k]:
            assert not bad, f"arc {k} accepted but dense sampling finds it inside a zone"
        # refusing a clear arc is allowed only when it passes within 1 cm of a zone
        elif not bad:
            assert air.clearance(pts[k]).min() < 0.05


def _random_arcs(rng, n, order):
    p0 = rng.uniform(0, 1000, (n, 2))
    p1 = rng.uniform(0, 1000, (n, 2))
    d = p1 - p0
    L, th = np.hypot(*d.T), np.arctan2(d[:, 1], d[:, 0])
    c = np.zeros((n, order + 1))
    c[:, :4] = cubic_coef(L, rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n))
    q = np.array([0.0, 0.0, 1.0, -2.0, 1.0])  # u²(1-u)²: keeps y(0) = y(1) = 0 and the end slopes
    for j in range(order - 3):
        c[:, j:j + 5] += rng.uniform(-2, 2, (n, 1)) * L[:, None] * q
    return p0[:, 0], p0[:, 1], th, L, c


def _zone_airspace():
    poly = Polygon([(300, 300), (700, 320), (650, 500), (500, 420), (320, 650)], [[(400, 380), (450, 390), (420, 440)]])
    return Airspace(O, box(0, 0, 1000, 1000), polygons=(PolygonZone(poly),),
                    circles=(CircleZone(800, 800, 80),), margin_m=15)


@pytest.mark.parametrize("order", [5, 7])
def test_higher_order_arcs_agree_with_dense_sampling(order):
    # Orders > 3 take the general Taylor bound of |y''| (QP arcs).
    air = _zone_airspace()
    arcs = _random_arcs(np.random.default_rng(order), 400, order)
    ok = admissible(air, ClearanceGrid.build(air, max_nodes=40_000), *arcs)
    pts = world(*arcs, np.linspace(0, 1, 4001))
    assert 0 < ok.sum() < len(ok)
    for k in range(len(ok)):
        bad = sum(violations(air, pts[k]).values()) > 0
        if ok[k]:
            assert not bad, f"arc {k} accepted but dense sampling finds it inside a zone"
        elif not bad:
            assert air.clearance(pts[k]).min() < 0.05


def test_padded_cubic_takes_the_general_path_with_the_same_answer():
    air = _zone_airspace()
    grid = ClearanceGrid.build(air, max_nodes=40_000)
    x0, y0, th, L, c = _random_arcs(np.random.default_rng(1), 600, 3)
    cubic = admissible(air, grid, x0, y0, th, L, c)
    padded = admissible(air, grid, x0, y0, th, L, np.pad(c, ((0, 0), (0, 2))))
    differ = np.flatnonzero(cubic != padded)
    pts = world(x0[differ], y0[differ], th[differ], L[differ], c[differ], np.linspace(0, 1, 4001))
    for k in range(len(differ)):  # only arcs within a centimetre of a margin may differ
        assert air.clearance(pts[k]).min() < 0.05


@pytest.mark.parametrize("ncoef", [1, 2, 3])
def test_low_order_chords(ncoef):
    # Straight (and parabolic) chord-frame polynomials with fewer coefficients.
    air = _zone_airspace()
    grid = ClearanceGrid.build(air, max_nodes=40_000)
    rng = np.random.default_rng(ncoef)
    x0, y0, th, L, c = _random_arcs(rng, 300, 3)
    c = np.zeros((300, ncoef))
    if ncoef == 3:
        c[:, 1] = rng.uniform(-100, 100, 300)
        c[:, 2] = -c[:, 1]  # y = a·u(1 - u)
    ok = admissible(air, grid, x0, y0, th, L, c)
    ref = admissible(air, grid, x0, y0, th, L, np.pad(c, ((0, 0), (0, 4 - ncoef))))
    pts = world(x0, y0, th, L, c, np.linspace(0, 1, 2001))
    for k in np.flatnonzero(ok != ref):
        assert air.clearance(pts[k]).min() < 0.05
    for k in np.flatnonzero(ok):
        assert sum(violations(air, pts[k]).values()) == 0


def test_needle_tips_poking_centimetres_into_curved_arcs_are_caught():
    """A needle's tip a few cm inside a curved arc, between samples, on the side the arc bends
    away from its chords: the chord stretches miss it, only the h²/8·max|y''| term sees it.
    Judged by shapely on the needle itself against the arc as a dense polyline."""
    rng = np.random.default_rng(1)
    n, poking, admitted_clear = 150, 0, 0
    for _ in range(n):
        L = rng.uniform(300, 700)
        c = cubic_coef(np.array([L]), rng.uniform(0.6, 1.5, 1), rng.uniform(-1.5, -0.6, 1))  # bends one way
        u_tip = rng.uniform(0.05, 0.95)
        zero = np.zeros(1)
        p, d1 = world(zero, zero, zero, np.array([L]), c, [u_tip])[0, 0], poly(c, [u_tip], 1)[0, 0]
        tangent = np.array([L, d1]) / np.hypot(L, d1)
        up = np.array([-tangent[1], tangent[0]])  # the outside of the bend: +normal where y'' < 0
        if poly(c, [u_tip], 2)[0, 0] > 0:
            up = -up
        depth = rng.uniform(0.02, 0.08)  # m inside the arc
        tip = p - depth * up
        needle = Polygon([tip, tip + 150 * up + 0.5 * tangent, tip + 150 * up - 0.5 * tangent])
        air = Airspace(O, box(-100, -400, L + 100, 400), polygons=(PolygonZone(needle),))
        curve = LineString(world(zero, zero, zero, np.array([L]), c, np.linspace(0, 1, 200_001))[0])
        enters = curve.intersects(needle)
        ok = check(air, (zero, zero, zero, np.array([L]), c), cell_m=25.0)
        assert not (ok and enters), f"an arc entering a needle by {depth * 100:.1f} cm was admitted"
        poking += enters
        # the same needle pulled 0.5 m back from the arc: it is clear, and should mostly pass
        far = Polygon([tip + 0.5 * up + (q - tip) for q in needle.exterior.coords[:-1]])
        air_far = Airspace(O, box(-100, -400, L + 100, 400), polygons=(PolygonZone(far),))
        admitted_clear += (not curve.intersects(far)) and check(air_far, (zero, zero, zero, np.array([L]), c), cell_m=25.0)
    assert poking == n  # every constructed needle does enter its arc
    assert admitted_clear >= 0.9 * n  # and the proof is not simply refusing everything near a needle


def test_an_arc_the_proof_cannot_decide_is_refused():
    """A needle's tip 1 mm across a straight arc, its section there 0.2 µm wide: no sample of the
    proof (7.6 mm apart at the finest: pieces stop below MIN_PIECE_M, 1 cm) lands in it, and the
    stretch across it is never proven clear. Undecided is refused, not admitted (shapely: the arc
    enters the needle). The same needle 1 mm short of the arc is proven clear: the refusal is the poke's."""
    def needle(tip_north):
        return Polygon([(499.9937, 300.0), (500.0137, 300.0), (500.0037, tip_north)])

    def air(tip_north):
        return Airspace(O, box(-10, -10, 1010, 1010), polygons=(PolygonZone(needle(tip_north)),), margin_m=0.0)

    arc = straight(0, 400, 1000, 400)
    line = LineString([(0, 400), (1000, 400)])
    assert line.intersects(needle(400.001)) and not line.intersects(needle(399.999))
    samples = world(*arc, np.linspace(0, 1, 2**17 + 1))[0]  # the proof's finest samples, and more
    assert not shapely.contains_xy(needle(400.001), samples[:, 0], samples[:, 1]).any()
    assert not check(air(400.001), arc, cell_m=25.0)
    assert check(air(399.999), arc, cell_m=25.0)
