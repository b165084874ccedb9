"""Online route improvement (cpgplan.query.improve, issue 14): never longer, C1, out of the zones, and
strictly shorter somewhere; a mutant that accepts inadmissible arcs is caught; bench_peers' lower
bound is below every planner's length.

The checks are the test's own: joints from the polynomial coefficients, and zones parsed here from
the TOML text (not from cpgplan's airspace), inflated by its margin with shapely."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
import shapely
from shapely.geometry import Point, Polygon

import cpgplan.query.improve as improve_mod
from cpgplan.graph.build import build_graph
from cpgplan.config import load_config
from cpgplan.query.improve import improve
from cpgplan.query.planner import Planner
from scenarios import SMALL_RULES_TOML

QUERIES = (("sw-ne", (50.0, 60.0, 45.0), (950.0, 740.0, 0.0)), ("nw-se", (80.0, 700.0, 120.0), (930.0, 80.0, 150.0)),
           ("w-e", (40.0, 450.0, 90.0), (950.0, 450.0, 90.0)), ("se-nw", (900.0, 80.0, 300.0), (60.0, 740.0, 330.0)),
           ("s-n", (450.0, 40.0, 0.0), (480.0, 760.0, 0.0)))  # east_m, north_m, compass heading deg
# the small airspace of tests/scenarios.small_airspace as a config
CONFIG = """
[origin]
lat_deg = 47.3977
lon_deg = 8.5456

[airspace]
margin_m = 10.0
domain = [[0.0, 0.0], [1000.0, 0.0], [1000.0, 800.0], [0.0, 800.0]]

[[airspace.circle]]
name = "C"
center = [300.0, 450.0]
radius_m = 120.0

[[airspace.polygon]]
name = "L"
exterior = [[550.0, 150.0], [800.0, 150.0], [800.0, 300.0], [650.0, 300.0], [650.0, 600.0], [550.0, 600.0]]
""" + SMALL_RULES_TOML + "".join(f'\n[[query]]\nname = "{n}"\nfrom = {list(a)}\nto = {list(b)}\n' for n, a, b in QUERIES)


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    path = tmp_path_factory.mktemp("improve") / "small.toml"
    path.write_text(CONFIG)
    cfg = load_config(path)
    g, _ = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, cfg.arcs, workers=1)
    planner = Planner(g)
    plans = []
    for q in cfg.queries:
        r0 = planner.plan(q.start, q.goal, improve=False)
        assert r0, (q.name, r0.reason)
        plans.append((q, r0, improve(planner, r0, q.start, q.goal, budget_ms=None)))  # every round: deterministic
    return planner, plans


def forbidden():
    """The zones and the outside of the domain, from the TOML text, inflated by the margin."""
    a = tomllib.loads(CONFIG)["airspace"]
    m = a["margin_m"]
    zones = [Point(*c["center"]).buffer(c["radius_m"] + m, quad_segs=256) for c in a["circle"]]
    zones += [Polygon(p["exterior"]).buffer(m) for p in a["polygon"]]
    inner = Polygon(a["domain"]).buffer(-m)
    return shapely.union_all(zones), inner


def arc_points(t, n: int = 400) -> np.ndarray:
    """World points (k·n, 2) of every arc, from its chord-frame power coefficients."""
    u = np.linspace(0.0, 1.0, n)
    y = (t.coef[:, :, None] * u[None, None, :] ** np.arange(t.coef.shape[1])[None, :, None]).sum(axis=1)
    xl = t.chord[:, None] * u
    c, s = np.cos(t.theta)[:, None], np.sin(t.theta)[:, None]
    return np.stack([t.x0[:, None] + c * xl - s * y, t.y0[:, None] + s * xl + c * y], -1).reshape(-1, 2)


def ends(t, u: float):
    """Positions (k, 2) and headings (k,) rad of every arc at abscissa ``u``, by hand."""
    k = np.arange(t.coef.shape[1])
    y = (t.coef * u ** k).sum(axis=1)
    dy = (t.coef[:, 1:] * k[1:] * u ** (k[1:] - 1)).sum(axis=1)
    c, s = np.cos(t.theta), np.sin(t.theta)
    xl = t.chord * u
    pos = np.column_stack([t.x0 + c * xl - s * y, t.y0 + s * xl + c * y])
    return pos, np.arctan2(s * t.chord + c * dy, c * t.chord - s * dy)


def zone_violations(traj) -> int:
    zones, inner = forbidden()
    p = arc_points(traj)
    bad = shapely.contains_xy(zones, p[:, 0], p[:, 1]) | ~shapely.contains_xy(inner, p[:, 0], p[:, 1])
    return int(bad.sum())


def test_improved_route_is_never_longer_and_strictly_shorter_on_some_query(case):
    _, plans = case
    gains = []
    for q, r0, r1 in plans:
        assert r1 and r1.length_m <= r0.length_m, q.name
        gains.append(r0.length_m - r1.length_m)
    assert max(gains) > 0.5, gains  # metres: an improver returning its input fails here


def test_improved_route_is_c1_at_every_joint_and_keeps_the_end_poses(case):
    _, plans = case
    for q, _, r1 in plans:
        t = r1.trajectory
        p0, h0 = ends(t, 0.0)
        p1, h1 = ends(t, 1.0)
        np.testing.assert_allclose(p1[:-1], p0[1:], atol=1e-9, rtol=0)
        dh = np.angle(np.exp(1j * (h1[:-1] - h0[1:])))
        np.testing.assert_allclose(dh, 0.0, atol=1e-9)
        np.testing.assert_allclose(p0[0], q.start.xy, atol=1e-9, rtol=0)
        np.testing.assert_allclose(p1[-1], q.goal.xy, atol=1e-9, rtol=0)
        assert abs(np.angle(np.exp(1j * (h0[0] - q.start.psi)))) < 1e-9
        assert abs(np.angle(np.exp(1j * (h1[-1] - q.goal.psi)))) < 1e-9


def test_improved_route_stays_out_of_the_inflated_zones_and_in_the_domain(case):
    _, plans = case
    for q, _, r1 in plans:
        assert zone_violations(r1.trajectory) == 0, q.name


def test_plan_improves_by_default_and_not_when_asked(case):
    planner, plans = case
    q, r0, r1 = max(plans, key=lambda p: p[1].length_m - p[2].length_m)
    assert planner.plan(q.start, q.goal).length_m < r0.length_m - 1e-6  # (within the default time budget)
    assert planner.plan(q.start, q.goal, improve=False).length_m == pytest.approx(r0.length_m, abs=1e-9)


def test_a_mutant_that_accepts_inadmissible_arcs_is_caught(case, monkeypatch):
    """Replace the certified pipeline by the bare arc solver (every solved arc accepted): the
    shortcuts then cut through zones, and the zone check above sees it."""
    from cpgplan.arcs.cubic import solve_arcs
    from cpgplan.arcs.connect import ArcStats, Connected
    from cpgplan.arcs.polynomials import arc_length

    def accept_all(airspace, grid, zones, settings, x0, y0, theta, chord, m0, m1):
        b = solve_arcs(settings, chord, m0, m1)
        return Connected(b.ok, b.coef[b.ok], arc_length(chord[b.ok], b.coef[b.ok]), ArcStats())

    planner, plans = case
    pl = Planner(planner.graph, fans=False)  # (the routes through the graph's nodes, whose shortcuts cut corners)
    routes = [(q, pl.plan(q.start, q.goal, improve=False)) for q, _, _ in plans]
    monkeypatch.setattr(improve_mod, "connect", accept_all)
    caught = [zone_violations(improve(pl, r0, q.start, q.goal, budget_ms=None).trajectory) for q, r0 in routes]
    assert max(caught) > 0, caught


def test_certification_catches_what_a_blind_screen_lets_through(case, monkeypatch):
    """With a screen that passes arcs through zones (clearance threshold -1 km), the descent and the
    shortcuts propose inadmissible arcs; the final certification must still return clear routes."""
    planner, plans = case
    monkeypatch.setattr(improve_mod, "SCREEN_PAD", -100.0)  # x the 10 m margin: -1000 m
    for q, r0, _ in plans:
        r = improve(planner, r0, q.start, q.goal, budget_ms=None)
        assert r.length_m <= r0.length_m and zone_violations(r.trajectory) == 0, q.name


def test_bench_peers_lower_bound_is_below_every_planners_length(case):
    pytest.importorskip("ompl")
    from benchmarks.bench_peers import OmplProblem, cpg_runs, lower_bound, run_ompl

    planner, plans = case
    q = plans[0][0]
    air = planner.graph.airspace
    b = lower_bound(air, q.start, q.goal)["bound_m"]
    assert b >= np.hypot(*(q.goal.xy - q.start.xy)) - 1e-6
    runs = cpg_runs(planner.graph, [q], repeats=1)
    ompl_runs, _ = run_ompl(OmplProblem(air), [q], budgets=[0.3], repeats=1, prm_build_s=0.2)
    runs.update(ompl_runs)
    solved = {name: r[0][0]["length_m"] for name, r in runs.items() if r[0][0]["exact"]}
    assert len(solved) >= 3, solved
    assert all(v >= b for v in solved.values()), (b, solved)
