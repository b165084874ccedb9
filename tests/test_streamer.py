"""The speed profile and the setpoint streamer, against their own definitions.

Curvature and arc length are computed here from the polynomial (numpy.polynomial,
trapezoidal arc length on a fine grid), not through cpgplan.query.trajectory.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from companion.profile import SpeedLimits, speed_profile
from companion.streamer import MAX_LEAD_M, Streamer
from cpgplan.query.trajectory import Trajectory

from checks import poly, world

LIMITS = SpeedLimits(cruise_mps=12.0, accel_max_mps2=2.0, lat_accel_max_mps2=3.0)


def s_curve(chord_m: float = 60.0, bend: float = 1.0) -> Trajectory:
    """One cubic arc y = bend·(40u − 120u² + 80u³) m on a ``chord_m`` chord: an S, tightest at its ends."""
    c = bend * np.array([[0.0, 40.0, -120.0, 80.0]])
    return Trajectory(np.zeros(1), np.zeros(1), np.zeros(1), np.array([chord_m]), c)


def reference(traj: Trajectory, n: int = 200_001):
    """(s (n,), |κ| (n,)) of a one-arc trajectory, from its polynomial: arc length by trapezoids."""
    u = np.linspace(0, 1, n)
    L = traj.chord[0]
    d1, d2 = poly(traj.coef, u, 1)[0] / L, poly(traj.coef, u, 2)[0] / L**2
    speed = L * np.sqrt(1 + d1**2)
    s = np.concatenate([[0.0], np.cumsum((speed[1:] + speed[:-1]) / 2 * np.diff(u))])
    return s, np.abs(d2) / (1 + d1**2) ** 1.5


def test_profile_keeps_cruise_turn_and_acceleration_limits():
    traj = s_curve()
    pr = speed_profile(traj, LIMITS, v_start=6.0, v_end=0.0)
    s_ref, k_ref = reference(traj)
    kappa = np.interp(pr.s, s_ref, k_ref)
    assert abs(pr.s[-1] - s_ref[-1]) < 1e-3  # the profile spans the whole arc
    assert pr.v[0] == pytest.approx(6.0) and pr.v[-1] == pytest.approx(0.0, abs=1e-9)
    assert pr.v.max() <= LIMITS.cruise_mps + 1e-9
    assert (pr.v**2 * kappa).max() <= LIMITS.lat_accel_max_mps2 * 1.01  # v²κ ≤ a_lat (the grid is 1 m)
    assert (pr.v**2 * kappa).max() >= LIMITS.lat_accel_max_mps2 * 0.95  # and the turn limit is what binds
    dv2 = np.diff(pr.v**2) / (2 * np.diff(pr.s))  # = dv/dt between grid points, exactly for constant a
    assert np.abs(dv2).max() <= LIMITS.accel_max_mps2 * (1 + 1e-9)
    # time: the trapezoid of 1/v, and the profile reaches the end in it
    assert pr.duration_s == pytest.approx(np.sum(np.diff(pr.s) / np.maximum((pr.v[1:] + pr.v[:-1]) / 2, 1e-3)))


def test_profile_without_turns_reaches_cruise_and_brakes_to_the_end():
    traj = Trajectory(np.zeros(1), np.zeros(1), np.zeros(1), np.array([400.0]), np.zeros((1, 4)))
    pr = speed_profile(traj, LIMITS, v_start=0.0)
    assert pr.v.max() == pytest.approx(LIMITS.cruise_mps)
    # accelerating from rest at 2 m/s² takes v²/2a = 36 m to reach 12 m/s, braking the same at the end
    assert pr.s[np.argmax(pr.v >= LIMITS.cruise_mps - 1e-9)] == pytest.approx(36.0, abs=1.0)
    assert pr.s[len(pr.v) - 1 - np.argmax(pr.v[::-1] >= LIMITS.cruise_mps - 1e-9)] == pytest.approx(364.0, abs=1.0)


@settings(max_examples=40, deadline=None)
@given(chord=st.floats(30.0, 400.0), bend=st.floats(-2.0, 2.0), v0=st.floats(0.0, 15.0),
       lat=st.floats(0.5, 6.0), acc=st.floats(0.3, 4.0))
@example(chord=30.0, bend=1.0, v0=1e-06, lat=1.0, acc=4.0)  # (found on a fresh CI machine: rounding lifted v0 by 1 %)
def test_profile_limits_hold_for_any_arc(chord, bend, v0, lat, acc):
    lim = SpeedLimits(cruise_mps=12.0, accel_max_mps2=acc, lat_accel_max_mps2=lat)
    traj = s_curve(chord, bend)
    pr = speed_profile(traj, lim, v_start=v0, v_end=0.0)
    s_ref, k_ref = reference(traj, 20_001)
    kappa = np.interp(pr.s, s_ref, k_ref)
    floor = lim.min_speed_mps  # below this the profile never plans to stop: the limit yields there
    over = (pr.v**2 * kappa > lat * 1.02) & (pr.v > floor + 1e-9)
    assert not over.any()
    assert np.abs(np.diff(pr.v**2) / (2 * np.diff(pr.s))).max() <= acc * (1 + 1e-9)
    assert pr.v[0] <= min(v0, lim.cruise_mps) + 1e-9


def follow(streamer: Streamer, t0_ns: int, seconds: float, lag_m: float = 0.0, dt: float = 0.1):
    """Sample at 1/dt Hz with a vehicle ``lag_m`` behind each setpoint along the path; the setpoints."""
    out, xy = [], None
    for k in range(int(round(seconds / dt))):
        t = t0_ns + int(round((k + 1) * dt * 1e9))
        if streamer.last is not None:
            s_v = max(0.0, streamer.last.s_m - lag_m)
            xy = streamer.traj.position([s_v])[0]
        out.append(streamer.sample(t, 30.0, xy))
    return out


def test_setpoints_advance_at_the_profile_speed_and_never_jump():
    traj = s_curve(200.0, 1.5)
    st_ = Streamer(LIMITS)
    st_.set_trajectory(traj, 0, v_start=5.0)
    sps = follow(st_, 0, 30.0)
    xy = np.array([[p.east_m, p.north_m] for p in sps])
    steps = np.hypot(*np.diff(xy, axis=0).T)
    v = np.array([p.speed_mps for p in sps])
    assert steps.max() <= LIMITS.cruise_mps * 0.1 * 1.01
    # each step matches the speed reported with it; the profile's 1 m grid rounds this in the last
    # metres of braking (a trapezoid time step there), hence the 10 % and 0.1 m
    assert np.all(steps <= np.maximum(v[1:], v[:-1]) * 0.1 * 1.1 + 0.1)
    fast = v[1:] > 3.0
    assert np.all(steps[fast] <= (v[1:] + v[:-1])[fast] / 2 * 0.1 * 1.06)
    assert np.all(steps[fast] >= (v[1:] + v[:-1])[fast] / 2 * 0.1 * 0.94)
    # velocity and acceleration feed-forward: along the tangent at the profile speed, a = a_t + v²κ n
    for p in sps[::10]:
        t = np.array([np.cos(p.psi), np.sin(p.psi)])
        np.testing.assert_allclose([p.v_east_mps, p.v_north_mps], p.speed_mps * t, atol=1e-9)
        a_lat = abs(-t[1] * p.a_east_mps2 + t[0] * p.a_north_mps2)
        assert a_lat <= LIMITS.lat_accel_max_mps2 * 1.02
    # positions are on the polynomial itself
    u = np.linspace(0, 1, 100_001)
    dense = world(traj.x0, traj.y0, traj.theta, traj.chord, traj.coef, u)[0]
    gaps = [np.hypot(*(dense - q).T).min() for q in xy[::25]]
    assert max(gaps) < 0.01


def test_a_lagging_vehicle_holds_the_setpoint_within_the_lead_limit():
    traj = Trajectory(np.zeros(1), np.zeros(1), np.zeros(1), np.array([500.0]), np.zeros((1, 4)))
    st_ = Streamer(LIMITS)
    st_.set_trajectory(traj, 0, v_start=10.0)
    vehicle = np.array([0.0, 3.0])  # stuck at the start, 3 m off the path
    for k in range(100):
        sp = st_.sample(int((k + 1) * 1e8), 30.0, vehicle)
    assert sp.east_m == pytest.approx(MAX_LEAD_M, abs=0.05)  # 10 s at 10 m/s would be 100 m
    assert MAX_LEAD_M == 10.0


def test_a_new_trajectory_is_taken_over_without_a_jump():
    first = s_curve(200.0, 1.0)
    st_ = Streamer(LIMITS)
    st_.set_trajectory(first, 0, v_start=8.0)
    sps = follow(st_, 0, 5.0, lag_m=4.0)
    last = sps[-1]
    vehicle = first.position([last.s_m - 4.0])[0]
    # the replan: a new path from the vehicle, 1 m to the side of the old one and heading 10° off
    side = np.array([-np.sin(last.psi), np.cos(last.psi)])
    start = vehicle + 1.0 * side
    new = Trajectory(np.array([start[0]]), np.array([start[1]]), np.array([last.psi + np.radians(10)]),
                     np.array([150.0]), np.zeros((1, 4)))
    s0 = st_.set_trajectory(new, int(5e9), vehicle)
    assert s0 == pytest.approx(4.0, abs=0.2)  # the lead over the vehicle is kept
    nxt = st_.sample(int(5.1e9), 30.0, vehicle)
    jump = np.hypot(nxt.east_m - last.east_m, nxt.north_m - last.north_m)
    assert jump <= 1.0 + 4.0 * np.radians(10) + last.speed_mps * 0.1 + 0.2  # offset + turn + one step
    assert nxt.speed_mps == pytest.approx(last.speed_mps, abs=LIMITS.accel_max_mps2 * 0.1 + 0.2)


def test_a_trajectory_taken_over_a_tick_late_keeps_the_lead_the_setpoint_would_have_now():
    """A replan's result taken at the tick after it was asked (the planner's worker): the vehicle flew on
    meanwhile and the last setpoint is one tick old. The new setpoint keeps the lead that setpoint would
    have now (advanced on its profile), not the one it had over where the vehicle is now (one tick's
    advance less: at every replan, the setpoint fell back onto the vehicle)."""
    traj = s_curve(400.0, 0.2)
    st_ = Streamer(LIMITS)
    st_.set_trajectory(traj, 0, v_start=10.0)
    last = follow(st_, 0, 5.0, lag_m=4.0)[-1]  # (at 5.0 s: 4 m ahead of the vehicle)
    assert last.speed_mps > 8.0
    t_take = last.t_ns + int(0.1e9)
    s_vehicle = last.s_m - 4.0 + last.speed_mps * 0.1  # the vehicle, 0.1 s on
    vehicle = traj.position([s_vehicle])[0]
    # the replan started 0.5 m behind where the vehicle is when it is taken (re-anchored there), on the old path
    s_start = s_vehicle - 0.5
    p, tan, _ = traj.evaluate([s_start])
    psi = float(np.arctan2(tan[0][1], tan[0][0]))
    new = Trajectory(np.array([p[0][0]]), np.array([p[0][1]]), np.array([psi]), np.array([150.0]), np.zeros((1, 4)))
    s0 = st_.set_trajectory(new, t_take, vehicle, s_vehicle=0.5)
    assert s0 - 0.5 == pytest.approx(4.0, abs=0.1)  # the lead kept (2.8 m: one tick's advance lost)
    nxt = st_.sample(t_take, 30.0, vehicle)
    assert nxt.s_m == pytest.approx(s0, abs=1e-9)
    assert np.hypot(nxt.east_m - last.east_m, nxt.north_m - last.north_m) == pytest.approx(last.speed_mps * 0.1, abs=0.1)
