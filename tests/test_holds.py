"""Hold <-> fly hysteresis (issue 29): ArduCopter SITL in wind switched between "blown deep into a zone
margin: holding outside it" and "path found: flying" every 0.5 s for 6 s. A hold entered in a margin now
ends only once the vehicle is out of every margin, and not before HOLD_MIN_DWELL_S; each change is said
once. The vehicle is the test's own (test_safety's autopilot), the zones its own shapes."""

from __future__ import annotations

import numpy as np

from companion import messages as M
from companion.core.base import HOLD_MIN_DWELL_S, State

from test_safety import MARGIN, ZONES, start

import shapely


def _states(comp):
    return [(e.t_ns * 1e-9, e.data["to"]) for e in comp.events if e.kind == "state"]


def test_a_vehicle_held_deep_in_a_margin_stays_in_hold_until_it_is_out(graph):
    comp, ap = start(graph, replanning=True)
    for _ in range(20):
        ap.step()
    # a gust puts it 7 m deep into circle C's margin (centre (300, 450), radius 120, margin 10) and the
    # wind holds it there for 6 s, whatever it is told
    ap.e, ap.n = 300.0 - 120.0 - MARGIN + 7.0, 450.0
    assert shapely.distance(ZONES, shapely.Point(ap.e, ap.n)) < MARGIN / 2
    n_before, t0 = len(ap.sent), ap.t_ms
    for _ in range(60):
        ap.step(follow=False)
    texts = [m.text for m in ap.sent[n_before:] if isinstance(m, M.StatusText)]
    assert texts == ["CPG: blown deep into a zone margin: holding outside it"[:50]]  # STATUSTEXT: 50 characters
    assert comp.state is State.HOLD
    assert [s for t, s in _states(comp) if t * 1e3 > t0] == ["hold"]  # no flying in between
    # out of the margin again (at the hold point, 2 m outside it): flying again, after the dwell
    held = [e for e in comp.events if e.kind == "state" and e.data["to"] == "hold"][-1].t_ns * 1e-9
    for _ in range(40):
        ap.step()
        if comp.state is State.FLYING:
            break
    assert comp.state is State.FLYING
    resumed = _states(comp)[-1][0]
    assert resumed - held >= HOLD_MIN_DWELL_S
    assert shapely.distance(ZONES, shapely.Point(ap.e, ap.n)) > MARGIN


def test_a_hold_lasts_the_dwell_even_when_a_path_is_found_at_once(graph):
    """A hold for a reason outside the margins (the autopilot left GUIDED and came back) also lasts
    HOLD_MIN_DWELL_S before the flight resumes: no fly/hold flicker on a mode that flickers."""
    comp, ap = start(graph, replanning=True)
    for _ in range(10):
        ap.step()
    t_hold = ap.t_ms * 1e-3
    comp._enter_hold(ap.t_ms * 1_000_000, "no admissible path (test): holding")
    times = []
    for _ in range(40):
        ap.step()
        times.append((ap.t_ms * 1e-3, comp.state))
    first_fly = next(t for t, s in times if s is State.FLYING)
    assert HOLD_MIN_DWELL_S <= first_fly - t_hold <= HOLD_MIN_DWELL_S + 0.6
    assert np.isfinite(first_fly)
