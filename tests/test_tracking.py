"""Tracking error as a measured quantity and the speed that follows from it (companion.core.tracking,
issue 29). Geometry is the test's own: straight trajectories in free space, offsets written here."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import messages as M
from companion.core.tracking import TRACKING_MIN_SPEED_SHARE
from companion.core.wind import wind_from_message
from companion.profile import SpeedLimits, speed_profile
from cpgplan.query.trajectory import Trajectory

from test_safety import MARGIN, setpoints, start, straight


@pytest.mark.parametrize("msg, enu", [
    (M.Wind(90.0, 5.0, 0.0), (-5.0, 0.0)),  # from the east: the air moves west
    (M.Wind(0.0, 2.0, 0.0), (0.0, -2.0)),  # from the north: it moves south
    (M.Wind(225.0, math.sqrt(2.0), 0.0), (1.0, 1.0)),  # from the south-west: towards the north-east
    (M.WindCov(0, 3.0, -4.0, 0.0), (-4.0, 3.0)),  # NED velocity: 3 north, 4 west
])
def test_wind_messages_become_the_airs_velocity_in_enu(msg, enu):
    assert wind_from_message(msg) == pytest.approx(enu, abs=1e-9)


def test_bad_wind_is_dropped():
    assert wind_from_message(M.Wind(float("nan"), 5.0, 0.0)) is None
    assert wind_from_message(M.WindCov(0, float("inf"), 0.0, 0.0)) is None


def test_cross_and_along_track_errors_are_measured_against_the_path(graph):
    """A vehicle held 4 m left of a straight eastbound trajectory (north of it): +4 m across; the
    setpoint runs ahead of its projection; the peak remembers it after the vehicle is back."""
    comp, ap = start(graph, replanning=False, east=100.0, north=100.0)
    comp.streamer.set_trajectory(straight(100.0, 100.0, 0.0, 400.0), ap.t_ms * 1_000_000, np.array([100.0, 100.0]),
                                 v_start=5.0)
    ap.e, ap.n = 100.0, 104.0
    for _ in range(10):
        out = ap.step(follow=False)
    tr = comp.tracking
    assert tr.cross_m == pytest.approx(4.0, abs=0.05)
    sp = setpoints(out)[-1]
    assert tr.along_m == pytest.approx(sp[0] - 100.0, abs=0.05)  # the setpoint's lead over the vehicle, m
    ap.n = 99.5  # 0.5 m right of the path: negative, and the peak stays near 4 m
    out = ap.step(follow=False)
    assert comp.tracking.cross_m == pytest.approx(-0.5, abs=0.05)
    assert comp.tracking.cross_rate_mps == pytest.approx(-4.5 / 0.1, rel=0.02)
    assert 3.9 < comp.tracking.peak_m <= 4.0
    ap.n = 130.0  # a position 30 m away in one tick (a re-anchor, a reboot): not a tracking error
    out = ap.step(follow=False)
    assert comp.tracking.cross_m == pytest.approx(30.0, abs=0.05)
    assert comp.tracking.peak_m < 4.0


def test_an_extra_cap_slows_the_profile_before_the_capped_stretch():
    tr = Trajectory(np.array([0.0]), np.array([0.0]), np.array([0.0]), np.array([300.0]), np.zeros((1, 4)))
    lim = SpeedLimits(cruise_mps=10.0, accel_max_mps2=1.0)
    cap = lambda s: np.where((s > 149.5) & (s < 200.5), 4.0, 10.0)  # noqa: E731
    pr = speed_profile(tr, lim, 10.0, None, extra_cap=cap)
    assert pr.speed(175.0) == pytest.approx(4.0)
    # slowed before it at 1 m/s²: v² = 16 + 2·1·(150 - s)
    s = np.array([110.0, 130.0, 149.0])
    assert pr.speed(s) == pytest.approx(np.sqrt(16.0 + 2.0 * (150.0 - s)), rel=0.02)
    assert pr.speed(100.0) == pytest.approx(10.0)


def test_a_large_tracking_error_slows_the_vehicle_along_margins_only(graph):
    """With a measured peak error of a whole margin (twice the allowed half), the next trajectory is
    flown at half speed where it runs along a margin and at full speed in the open."""
    comp, ap = start(graph, replanning=True)
    from companion.core.tracking import TrackingError

    comp.tracking = TrackingError(ap.t_ms * 1_000_000, MARGIN, 0.0, 0.0, MARGIN)
    cap = comp._near_margin_cap(comp.streamer.traj, 10.0)
    assert cap is not None
    tr = comp.streamer.traj
    s = np.linspace(0.0, tr.length_m, 400)
    xyz = np.column_stack([tr.position(s), np.full(len(s), 30.0)])
    # clearance from the test's own shapes: distance to the inflated zones
    import shapely
    from test_safety import ZONES
    c = shapely.distance(ZONES, shapely.points(xyz[:, :2])) - MARGIN
    v = cap(s)
    near, open_ = c < MARGIN / 2, c > MARGIN
    assert near.any() and open_.any()  # the route passes near a margin and through the open
    want = np.clip((np.maximum(c, 0) + MARGIN / 2) / MARGIN, TRACKING_MIN_SPEED_SHARE, 1) * 10.0
    assert v == pytest.approx(want, abs=1.5)  # (the cap is sampled every 2 m, where c changes up to 1 m per m)
    assert (v[open_] == 10.0).all() and v.min() < 0.7 * 10.0  # full speed in the open, slowed along the margin
    comp.tracking = TrackingError(ap.t_ms * 1_000_000, 1.0, 0.0, 0.0, 1.0)  # within half the margin: no cap
    assert comp._near_margin_cap(tr, 10.0) is None
