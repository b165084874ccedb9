"""Order-l QP arcs (issue 5): closed form, OSQP, Σ1 verification, obstacle sides, parallel build."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import osqp
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon, box

from cpgplan.arcs import qp as qp_arcs
from cpgplan.arcs import qp_matrices
from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone
from cpgplan.arcs.admissibility import admissible
from cpgplan.arcs.cubic import ArcSettings, ArcStatus, solve_arcs
from cpgplan.graph.build import build_graph
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.arcs.connect import connect, length_lower_bound
from cpgplan.geodesy import GeoOrigin
from cpgplan.graph.storage import settings_hash
from cpgplan.graph.nodes import NodeRules
from cpgplan.arcs.polynomials import (arc_length, bernstein_matrix, bernstein_to_power, cubic_coef, curvature,
                                 curvature_within, polyder, polyval)
from cpgplan.arcs.sides import SideZones, side_bounds
from cpgplan.graph.sigma import Sigma

DATA = Path(__file__).parent / "data"
U = np.linspace(0.0, 1.0, 4001)  # dense evaluation grid
REL = 1e-9  # floating-point slack on exact identities (relative)


def batch(n, seed=0, lmin=300.0, lmax=5000.0, amax=1.2):
    rng = np.random.default_rng(seed)
    return (rng.uniform(lmin, lmax, n), np.tan(rng.uniform(-amax, amax, n)), np.tan(rng.uniform(-amax, amax, n)))


# -- closed form ------------------------------------------------------------------------------
def test_order3_reproduces_the_closed_form_cubic():
    L, m0, m1 = batch(500)
    b = solve_arcs(ArcSettings(order=3), L, m0, m1)
    assert np.array_equal(b.coef, cubic_coef(L, m0, m1)) and b.ok.all()
    # ... and the general KKT route, at l = 3, is the same cubic
    G = qp_matrices.kkt_closed_form(3, 32) @ bernstein_to_power(3)
    kkt = L[:, None] * (m0[:, None] * G[0] + m1[:, None] * G[1])
    np.testing.assert_allclose(kkt, cubic_coef(L, m0, m1), rtol=0, atol=1e-9 * L.max())


@pytest.mark.parametrize("order", [4, 6, 8, 10])
def test_kkt_closed_form_is_the_constrained_minimum(order):
    """b* satisfies (14) and no feasible direction lowers the surrogate (17)-(19)."""
    prob = qp_matrices.qp_problem(order, 3 * order, 16, 32)
    Q = qp_matrices.objective_matrix(order, 32)
    AE = qp_matrices.equality_matrix(order)
    m = np.array([0.4, -0.7])
    b = m @ prob.G
    np.testing.assert_allclose(AE @ b, [0, 0, *m], atol=1e-13)
    # the gradient 2Qb lies in the row space of A_E (KKT stationarity)
    lam, *_ = np.linalg.lstsq(AE.T, 2 * Q @ b, rcond=None)
    np.testing.assert_allclose(AE.T @ lam, 2 * Q @ b, atol=1e-10)


def test_case3_closed_form_is_vectorized_and_shorter_than_the_cubic():
    L, m0, m1 = batch(20000, seed=3)
    b = solve_arcs(ArcSettings(order=6), L, m0, m1)
    assert b.ok.all() and (b.iters == 0).all()  # no OSQP at all
    assert (arc_length(L, b.coef) <= arc_length(L, cubic_coef(L, m0, m1)) * (1 + REL)).all()


# -- boundary conditions and the curvature bound -----------------------------------------------
@settings(max_examples=25, deadline=None)
@given(order=st.integers(4, 10), R=st.sampled_from([0.0, 150.0, 300.0, 1000.0]), seed=st.integers(0, 10**6))
def test_random_arcs_meet_boundary_conditions_and_curvature_everywhere(order, R, seed):
    L, m0, m1 = batch(40, seed=seed)
    s = ArcSettings(order=order, min_radius_m=R)
    b = solve_arcs(s, L, m0, m1)
    ok = b.ok
    if R == 0:
        assert ok.all()  # without a curvature bound every minimum-length arc exists
    assume(ok.any())  # otherwise the checks below would pass on nothing
    c, Lk = b.coef[ok], L[ok]
    # (14), exact by construction (to rounding)
    y = polyval(c, np.array([0.0, 1.0]))
    dy = polyval(polyder(c), np.array([0.0, 1.0])) / Lk[:, None]
    assert np.abs(y).max(initial=0) <= REL * L.max()
    np.testing.assert_allclose(dy, np.column_stack([m0[ok], m1[ok]]), rtol=1e-9, atol=1e-9)
    assert (b.coef[~ok] == 0).all()
    if R > 0:
        # (15) at the N2 sample points (OSQP tolerance is inside the 2 % margin) ...
        d2 = polyval(polyder(c, 2), qp_matrices.curvature_nodes(s.n_curvature)) / Lk[:, None] ** 2
        assert np.abs(d2).max(initial=0) <= 1 / R
        # ... and the true curvature between them, densely
        assert np.abs(curvature(Lk, c, U)).max(initial=0) <= (1 + REL) / R


def test_curvature_check_is_certified_against_dense_evaluation():
    L, m0, m1 = batch(3000, seed=5, lmin=200, lmax=1500)
    coef = solve_arcs(ArcSettings(order=8), L, m0, m1).coef  # case 3: strong end curvature
    kmax = 1 / 300
    ok = curvature_within(L, coef, kmax)
    dense = np.abs(curvature(L, coef, U)).max(axis=1)
    assert (dense[ok] <= kmax * (1 + REL)).all()  # certified means true
    assert not ok[dense > kmax * (1 + 1e-6)].any()  # a visible violation is never certified
    assert ok.any() and (~ok).any()


def test_arcs_failing_the_dense_check_are_rejected_not_returned():
    # few curvature samples at order 10: the sampled bound lets η'' bulge between samples
    s = ArcSettings(order=10, min_radius_m=300, curvature_samples=9)
    L, m0, m1 = batch(2000, seed=11)
    b = solve_arcs(s, L, m0, m1)
    rej = b.status == ArcStatus.CURVATURE
    assert rej.any() and not b.ok[rej].any() and (b.coef[rej] == 0).all()
    ok = b.ok
    assert np.abs(curvature(L[ok], b.coef[ok], U)).max() <= (1 + REL) / 300


# -- infeasible and non-converged problems ---------------------------------------------------------
def test_infeasible_problems_are_reported_not_returned():
    L = np.full(3, 900.0)
    m0, m1 = np.array([0.8, 0.0, 0.3]), np.array([0.6, 0.0, -0.3])
    # an S-bend over 900 m with R = 300 m: outside the curvature polygon
    b = solve_arcs(ArcSettings(order=6, min_radius_m=300), L[:1], m0[:1], m1[:1])
    assert b.status[0] == ArcStatus.INFEASIBLE_SCREEN and not b.ok[0] and (b.coef[0] == 0).all()
    # order 4 has one free coefficient: y' >= 10 % of L at mid-chord but <= 0.1 % at u ≈ 0.3
    s = ArcSettings(order=4)
    uo = qp_matrices.obstacle_nodes(s.obstacle_samples)
    lo = np.full((1, len(uo)), -np.inf)
    hi = np.full((1, len(uo)), np.inf)
    lo[0, np.argmin(abs(uo - 0.5))] = 0.10 * 900
    hi[0, np.argmin(abs(uo - 0.3))] = 0.001 * 900
    b = solve_arcs(s, L[1:2], m0[1:2], m1[1:2], lo, hi)
    assert b.status[0] == ArcStatus.INFEASIBLE and b.iters[0] > 0 and not b.ok[0]
    # contradictory bounds never reach OSQP
    b = solve_arcs(s, L[1:2], m0[1:2], m1[1:2], np.full((1, len(uo)), 50.0), np.full((1, len(uo)), 40.0))
    assert b.status[0] == ArcStatus.INFEASIBLE_SCREEN and b.iters[0] == 0
    # one iteration is not enough: not converged, no arc
    b = solve_arcs(ArcSettings(order=6, min_radius_m=300, qp_max_iter=1), L[2:], m0[2:], m1[2:])
    assert b.status[0] == ArcStatus.NOT_CONVERGED and not b.ok[0]


def test_cheap_certificates_never_reject_a_problem_osqp_solves(monkeypatch):
    L, m0, m1 = batch(1500, seed=2, lmin=200, lmax=2000)
    s = ArcSettings(order=6, min_radius_m=300)
    uo = qp_matrices.obstacle_nodes(s.obstacle_samples)
    rng = np.random.default_rng(4)
    lo = np.where(rng.random((len(L), len(uo))) < 0.3, rng.uniform(-0.3, 0.3, (len(L), 1)) * L[:, None], -np.inf)
    hi = np.full_like(lo, np.inf)
    screened = solve_arcs(s, L, m0, m1, lo, hi).status == ArcStatus.INFEASIBLE_SCREEN
    assert screened.sum() > 100
    # with every certificate disabled, OSQP solves none of the screened problems
    monkeypatch.setattr(qp_arcs, "curvature_polygon",
                        lambda *a: (np.zeros((1, 2)), np.full(1, np.inf)))
    def no_corridor(order, n_curv, c, m0, m1, u):
        return np.full((len(c), len(u)), -np.inf), np.full((len(c), len(u)), np.inf)

    monkeypatch.setattr(qp_arcs, "curvature_corridor", no_corridor)
    raw = solve_arcs(s, L[screened], m0[screened], m1[screened], lo[screened], hi[screened])
    assert not raw.ok.any()


# -- OSQP usage ------------------------------------------------------------------------------------
def test_osqp_is_set_up_once_per_template(monkeypatch):
    calls = []
    real = osqp.OSQP.setup
    monkeypatch.setattr(osqp.OSQP, "setup", lambda self, *a, **k: (calls.append(1), real(self, *a, **k))[1])
    monkeypatch.setattr(qp_arcs, "_TEMPLATES", {})
    s = ArcSettings(order=7, min_radius_m=250)
    for seed in range(3):
        b = solve_arcs(s, *batch(300, seed=seed))
        assert (b.iters > 0).sum() > 50
    assert len(calls) == 1


def test_fast_osqp_path_equals_the_public_api(monkeypatch):
    s = ArcSettings(order=6, min_radius_m=300)
    args = batch(400, seed=9)
    fast = solve_arcs(s, *args)
    monkeypatch.setattr(qp_arcs, "_TEMPLATES", {})
    real_init = qp_arcs._Template.__init__

    def public_only(self, *a, **k):
        real_init(self, *a, **k)
        self._ext = None

    monkeypatch.setattr(qp_arcs._Template, "__init__", public_only)
    slow = solve_arcs(s, *args)
    assert np.array_equal(fast.status, slow.status) and np.array_equal(fast.coef, slow.coef)


def test_solutions_do_not_depend_on_solve_order():
    s = ArcSettings(order=6, min_radius_m=300)
    L, m0, m1 = batch(300, seed=21)
    a = solve_arcs(s, L, m0, m1)
    r = np.arange(len(L))[::-1]
    b = solve_arcs(s, L[r], m0[r], m1[r])
    assert np.array_equal(a.coef, b.coef[r]) and np.array_equal(a.status, b.status[r])


def test_golden_solutions():
    """OSQP against SLSQP references posed independently (power-basis matrices, Legendre variables)."""
    z = np.load(DATA / "qp_golden.npz")
    n2, no, m = (int(v) for v in z["sampling"])
    us = np.linspace(0, 1, m + 1)
    for i, order in enumerate(z["order"]):
        order, L = int(order), z["chord"][i:i + 1]
        s = ArcSettings(order=order, min_radius_m=float(z["min_radius_m"][i]), curvature_samples=n2,
                        obstacle_samples=no, length_segments=m, curvature_margin=float(z["margin"]))
        side = np.isfinite(z["y_lo"][i]).any() or np.isfinite(z["y_hi"][i]).any()
        lo, hi = (z["y_lo"][i:i + 1], z["y_hi"][i:i + 1]) if side else (None, None)
        b = solve_arcs(s, L, z["m0"][i:i + 1], z["m1"][i:i + 1], lo, hi)
        gold = z["coef"][i:i + 1, :order + 1]
        assert b.ok[0], (i, b.status)
        assert np.abs(polyval(b.coef, U) - polyval(gold, U)).max() <= 1e-4 * L[0], i
        obj = [np.sum(np.diff(polyval(c, us)[0]) ** 2) for c in (b.coef, gold)]
        assert abs(obj[0] / obj[1] - 1) <= 1e-3, i
        assert abs(arc_length(L, b.coef)[0] - arc_length(L, gold)[0]) <= 0.05, i


def test_bernstein_basis_conversion():
    rng = np.random.default_rng(0)
    for d in (3, 6, 10):
        b = rng.normal(size=(5, d + 1))
        np.testing.assert_allclose(polyval(b @ bernstein_to_power(d), U), b @ bernstein_matrix(d, U).T,
                                   atol=1e-11)


# -- obstacle sides ------------------------------------------------------------------------------
def _space(circles=(), polygons=(), domain=box(-500, -2000, 4500, 2000)):
    return Airspace(GeoOrigin(44, 11, 0), domain, polygons=tuple(polygons), circles=tuple(circles), margin_m=50)


def _connect(air, s, x0, y0, theta, chord, m0, m1):
    grid = ClearanceGrid.build(air, max_nodes=40_000)
    arr = lambda v: np.atleast_1d(np.asarray(v, float))  # noqa: E731
    c = connect(air, grid, SideZones.from_airspace(air, s.side_pad_m), s,
                *(arr(v) for v in (x0, y0, theta, chord, m0, m1)))
    cubic = admissible(air, grid, arr(x0), arr(y0), arr(theta), arr(chord), cubic_coef(arr(chord), arr(m0), arr(m1)))
    return c, cubic, grid


@pytest.mark.parametrize("zone", [
    "circle", "polygon_u", "past_the_end",
])
def test_chord_through_a_zone_gets_an_admissible_arc_from_its_side_constraints(zone):
    if zone == "circle":
        air = _space(circles=[CircleZone(2000, 80, 400)])
    elif zone == "polygon_u":  # non-convex: a U open towards +y, straddling the chord
        air = _space(polygons=[PolygonZone(Polygon([(1600, -300), (2400, -300), (2400, 500), (2200, 500),
                                                    (2200, 0), (1800, 0), (1800, 500), (1600, 500)]), "U")])
    else:  # a block over the goal node, reaching past the chord end: only "below" is possible
        air = _space(polygons=[PolygonZone(Polygon([(3500, 80), (4500, 80), (4500, 1500), (3500, 1500)]), "W")])
    s = ArcSettings(order=6)
    m0, m1 = (0.2, -0.3) if zone == "past_the_end" else (0.05, -0.05)
    c, cubic_ok, grid = _connect(air, s, 0.0, 0.0, 0.0, 4000.0, m0, m1)
    assert not cubic_ok[0]  # the cubic (case 1) crosses the zone
    st_ = c.stats
    assert c.ok[0] and st_.side_rescued == 1  # the sides, not the first pass, made it admissible
    assert admissible(air, grid, np.zeros(1), np.zeros(1), np.zeros(1), np.full(1, 4000.0), c.coef)[0]
    assert c.length[0] == pytest.approx(arc_length(np.full(1, 4000.0), c.coef)[0])


def test_both_sides_are_tried_and_the_shorter_kept():
    s = ArcSettings(order=6)
    zones_at = {"centred": 0.0, "above": 150.0}
    for name, yc in zones_at.items():
        air = _space(circles=[CircleZone(2000, yc, 400)])
        c, _, _ = _connect(air, s, 0.0, 0.0, 0.0, 4000.0, 0.0, 0.0)
        assert c.ok[0]
        # each side on its own, by hand
        z = SideZones.from_airspace(air, s.side_pad_m)
        one = lambda v: np.full(1, v)  # noqa: E731
        lo, hi = z.envelopes(np.zeros(1, int), one(0.0), one(0.0), one(0.0), one(4000.0), s.obstacle_samples)
        lengths, bounds = [], []
        for above in (True, False):
            y_lo, y_hi = side_bounds(lo[:, None], hi[:, None], np.array([[above]]))
            b = solve_arcs(s, one(4000.0), one(0.0), one(0.0), y_lo, y_hi)
            lengths.append(arc_length(one(4000.0), b.coef)[0])
            bounds.append(length_lower_bound(one(4000.0), y_lo, y_hi)[0])
        assert all(lb <= ln for lb, ln in zip(bounds, lengths))  # the bound is a bound
        assert c.length[0] == pytest.approx(min(lengths), abs=0.1)  # the shorter side (domain bounds aside)
        if name == "centred":
            assert c.stats.side_problems == 2  # equal bounds: both sides solved
        else:
            assert polyval(c.coef, np.array([0.5]))[0, 0] < 0  # passes below, the shorter way
            assert c.stats.side_problems == 1  # "above" cannot beat it: never posed


def test_side_is_forced_where_a_zone_reaches_past_the_chord_start():
    air = _space(circles=[CircleZone(100, 700, 600)])  # over the start node, x' from -500 to 700 m
    zones = SideZones.from_airspace(air, 10.0)
    up, dn = zones.end_sides(np.zeros(1, int), np.zeros(1), np.zeros(1), np.zeros(1), np.full(1, 3000.0))
    assert not up[0] and dn[0]  # the node lies below the zone: only "below" is possible


def test_case2_side_arcs_respect_the_curvature_limit():
    air = _space(circles=[CircleZone(2000, 80, 400)])
    s = ArcSettings(order=6, min_radius_m=300)
    c, _, _ = _connect(air, s, 0.0, 0.0, 0.0, 4000.0, 0.05, -0.05)
    assert c.ok[0]
    assert np.abs(curvature(np.full(1, 4000.0), c.coef, U)).max() <= (1 + REL) / 300


# -- build: parallel, settings in the file -----------------------------------------------------------
def _tiny():
    ell = Polygon([(550, 150), (800, 150), (800, 300), (650, 300), (650, 600), (550, 600)])
    air = Airspace(GeoOrigin(47.4, 8.5, 400), box(0, 0, 1000, 800), polygons=(PolygonZone(ell, "L"),),
                   circles=(CircleZone(300, 450, 120, "C"),), margin_m=10)
    rules = NodeRules(directions=8, grid_spacing_m=200, contour_offset_m=30, contour_spacing_m=200,
                      min_separation_m=60, compat_distance_m=10)
    return air, rules, Sigma(400, 70, 10)


def test_parallel_build_is_identical_to_serial():
    air, rules, sigma = _tiny()
    s = ArcSettings(order=6, min_radius_m=60)
    g1, r1 = build_graph(air, rules, sigma, s, workers=1, chunk_arcs=400)
    g2, r2 = build_graph(air, rules, sigma, s, workers=2, chunk_arcs=400)
    assert r1.n_candidates > 2000 and r2.workers == 2
    for k in ("src", "dst", "theta", "chord", "length", "coef"):
        assert np.array_equal(getattr(g1, k), getattr(g2, k)), k
    assert r1.arcs.status == r2.arcs.status and r1.n_infeasible > 0


def test_arc_settings_are_recorded_in_the_graph_and_its_hash(tmp_path):
    air, rules, sigma = _tiny()
    g, rep = build_graph(air, rules, sigma, ArcSettings(order=5, min_radius_m=80), workers=1)
    assert g.order == 5 and g.settings["arcs"]["min_radius_m"] == 80 and g.settings["arcs"]["curvature_samples"] == 15
    assert np.allclose(g.length, arc_length(g.chord, g.coef))  # weights are true lengths
    h = settings_hash(g.settings)
    assert h != settings_hash({**g.settings, "arcs": ArcSettings(order=5, min_radius_m=81).as_dict()})
    assert ArcSettings(**g.settings["arcs"]).as_dict() == g.settings["arcs"]
    from cpgplan.graph.storage import CoreGraph
    assert CoreGraph.load(g.save(tmp_path / "g.npz")).settings["arcs"] == g.settings["arcs"]
    assert rep.n_candidates == rep.n_solved + rep.n_infeasible + rep.n_not_converged + rep.n_curvature_rejected


def test_cli_build_overrides_order_and_radius(tmp_path, capsys):
    from cpgplan.cli import main
    from cpgplan.graph.storage import CoreGraph

    cfg = tmp_path / "c.toml"
    cfg.write_text("""
[origin]
lat_deg = 47.4
lon_deg = 8.5
[airspace]
margin_m = 10.0
domain = [[0.0, 0.0], [1000.0, 0.0], [1000.0, 800.0], [0.0, 800.0]]
[[airspace.circle]]
center = [300.0, 450.0]
radius_m = 120.0
[nodes]
directions = 8
grid_spacing_m = 200.0
[sigma]
max_chord_m = 400.0
[arcs]
order = 3
""")
    out = tmp_path / "g.npz"
    assert main(["build", str(cfg), "-o", str(out), "--order", "6", "--min-radius", "300", "--obstacle-samples",
                 "12", "--no-progress", "--workers", "1"]) == 0
    a = CoreGraph.load(out).settings["arcs"]
    assert (a["order"], a["min_radius_m"], a["obstacle_samples"], a["curvature_samples"]) == (6, 300.0, 12, 18)
    assert "infeasible:" in capsys.readouterr().out
    assert main(["build", str(cfg), "-o", str(out), "--order", "11", "--no-progress"]) == 2


def test_a_qp_graph_file_carries_the_curvature_screen_so_a_new_process_solves_no_lp(tmp_path):
    """The curvature screen's support values and Λ (161 LPs for l = 6) are stored in a QP graph's
    header: a fresh process's first query reads them and never imports the LP solver. They equal
    values solved afresh here, and a header whose constants were altered is not taken."""
    import subprocess
    import sys

    from shapely.geometry import box

    from cpgplan.airspace.planar import Airspace, CircleZone
    from cpgplan.arcs import qp
    from cpgplan.geodesy import GeoOrigin
    from cpgplan.graph.build import build_graph
    from cpgplan.graph.container import read_header
    from cpgplan.graph.nodes import NodeRules
    from cpgplan.graph.sigma import Sigma

    air = Airspace(GeoOrigin(47.4, 8.5, 400), box(0, 0, 1000, 800), circles=(CircleZone(500, 400, 120, "C"),),
                   margin_m=10)
    rules = NodeRules(directions=8, grid_spacing_m=250, contour_offset_m=30, contour_spacing_m=250)
    s = ArcSettings(order=6, min_radius_m=60)
    g, _ = build_graph(air, rules, Sigma(400, 70, 10), s, workers=1)
    path = g.save(tmp_path / "qp.cpg.npz")
    head = read_header(path)[0]
    dirs, support = qp._curvature_polygon(6, s.n_curvature)
    assert head["curvature"]["support"] == support.tolist()
    assert head["curvature"]["lebesgue"] == qp._curvature_lebesgue(6, s.n_curvature)
    query = ("import sys; from cpgplan.graph.storage import CoreGraph; from cpgplan.query.planner import Planner; "
             "from cpgplan.poses import Pose2D; "
             "r = Planner(CoreGraph.load(sys.argv[1])).plan(Pose2D(60, 60, 0.5), Pose2D(940, 740, 0.5)); "
             "print(bool(r), 'scipy.optimize' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", query, str(path)], capture_output=True, text=True, timeout=300)
    assert out.stdout.split() == ["True", "False"], out.stderr
    assert not qp.seed_curvature_constants({**head["curvature"], "support": [1.0] * 3})  # wrong shape: refused
    assert not qp.seed_curvature_constants({**head["curvature"], "lebesgue": float("nan")})
