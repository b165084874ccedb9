"""How a copter follows GUIDED targets in wind: the manoeuvres flown on ArduCopter SITL and on the
internal simulator alike, and the figures compared (``test_ardupilot_wind.py``; tests/test_sim.py
pins the simulator's figures to those SITL gave).

A manoeuvre is a GUIDED position + velocity target as a function of time, in metres north / east of
where the copter hovered when it began (NED, m and m/s): ``trail`` moves at 10 m/s along a compass
course from t = 0 (a velocity step, as a setpoint stream starting at cruise speed); ``jump`` puts a
hovering copter's target 20 m away along a course at t = 0; ``shift`` moves at 10 m/s north and, at
t = 15 s, moves the target line 20 m sideways (a replan onto a parallel trajectory). The copter's
position comes back as samples (t s, north m, east m) about the same point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SPEED_MPS = 10.0
JUMP_M = 20.0
SHIFT_AT_S = 15.0


@dataclass(frozen=True)
class Manoeuvre:
    kind: str  # 'trail' | 'jump' | 'shift'
    course_deg: float  # compass: trail's course, jump's direction, shift's side (the line moves this way)
    seconds: float

    @property
    def name(self) -> str:
        return f"{self.kind}_{self.course_deg:03.0f}"

    def target(self, t_s: float) -> tuple[float, float, float, float]:
        """(north m, east m, v north m/s, v east m/s) of the target at ``t_s`` (< 0: hold at the start)."""
        c, s = math.cos(math.radians(self.course_deg)), math.sin(math.radians(self.course_deg))
        if t_s < 0.0:
            return 0.0, 0.0, 0.0, 0.0
        if self.kind == "trail":
            return SPEED_MPS * t_s * c, SPEED_MPS * t_s * s, SPEED_MPS * c, SPEED_MPS * s
        if self.kind == "jump":
            return JUMP_M * c, JUMP_M * s, 0.0, 0.0
        off = JUMP_M if t_s >= SHIFT_AT_S else 0.0
        return SPEED_MPS * t_s + off * c, off * s, SPEED_MPS, 0.0


# the figures compared between SITL and the simulator: the others (shift's time to 1 m and overshoot
# happen near the end of its 15 s, or not, from run to run of SITL's turbulence) are printed only
COMPARED = {"trail": ("max_lag_m", "lag_m", "cross_track_m", "ground_speed_mps"),
            "jump": ("time_to_1m_s", "overshoot_m", "peak_speed_mps", "off_line_m"),
            "shift": ("side_after_10s_m", "max_lag_m")}


def manoeuvres(wind_from_deg: float) -> list[Manoeuvre]:
    """Into, with and across the wind (from ``wind_from_deg``, compass)."""
    up, across = wind_from_deg, wind_from_deg + 90.0
    return [Manoeuvre("trail", up % 360, 30.0), Manoeuvre("trail", (up + 180) % 360, 30.0),
            Manoeuvre("trail", across % 360, 30.0), Manoeuvre("trail", (across + 180) % 360, 30.0),
            Manoeuvre("jump", up % 360, 15.0), Manoeuvre("jump", (up + 180) % 360, 15.0),
            Manoeuvre("jump", across % 360, 15.0), Manoeuvre("shift", 90.0, 30.0), Manoeuvre("shift", 270.0, 30.0)]


def figures(m: Manoeuvre, samples: np.ndarray) -> dict:
    """The response's figures, m and s. ``samples`` (n, 3): t s, north m, east m.

    trail: the lag behind the target along its course (largest; mean over the last 10 s), the
    cross-track offset (mean over the last 10 s, + right of the course) and the ground speed
    (mean over the last 10 s). jump: the time to within 1 m of the target, the overshoot past it along
    the jump, the largest ground speed and the largest distance from the straight line. shift: the time
    from the shift to within 1 m of the new line, the overshoot past it and the largest lag along it."""
    t, n, e = samples[:, 0], samples[:, 1], samples[:, 2]
    tgt = np.array([m.target(x) for x in t])
    c, s = math.cos(math.radians(m.course_deg)), math.sin(math.radians(m.course_deg))
    speed = np.hypot(np.gradient(n, t), np.gradient(e, t))
    if m.kind == "trail":
        d_n, d_e = tgt[:, 0] - n, tgt[:, 1] - e
        lag = d_n * c + d_e * s
        right = -n * s + e * c
        last = t >= t[-1] - 10.0
        return {"max_lag_m": round(float(lag.max()), 2), "lag_m": round(float(lag[last].mean()), 2),
                "cross_track_m": round(float(right[last].mean()), 2), "ground_speed_mps": round(float(speed[last].mean()), 2)}
    if m.kind == "jump":
        along = n * c + e * s
        side = -n * s + e * c
        within = np.flatnonzero(np.hypot(tgt[:, 0] - n, tgt[:, 1] - e) < 1.0)
        return {"time_to_1m_s": round(float(t[within[0]]), 2) if within.size else None,
                "overshoot_m": round(float(max(0.0, along.max() - JUMP_M)), 2),
                "peak_speed_mps": round(float(speed.max()), 2), "off_line_m": round(float(np.abs(side).max()), 2)}
    after = t >= SHIFT_AT_S
    side = (e * s + (n - SPEED_MPS * t) * c)[after]  # towards the new line, m
    within = np.flatnonzero(np.abs(side - JUMP_M) < 1.0)
    return {"time_to_1m_s": round(float(t[after][within[0]] - SHIFT_AT_S), 2) if within.size else None,
            "overshoot_m": round(float(max(0.0, side.max() - JUMP_M)), 2),
            "side_after_10s_m": round(float(np.interp(SHIFT_AT_S + 10.0, t[after], side)), 2),
            "max_lag_m": round(float((SPEED_MPS * t - n)[after].max()), 2)}


def sim_samples(m: Manoeuvre, wind=None, copter=None, origin=None, hover_s: float = 10.0,
                rate_hz: float = 20.0) -> np.ndarray:
    """Fly ``m`` on the internal simulator (a copter hovering at 30 m above ``origin``, a GeoOrigin: its
    height sets the air's density, so the drag; then the manoeuvre's target sent at ``rate_hz`` as
    SET_POSITION_TARGET_LOCAL_NED, pos + vel) in ``wind`` (a WindConfig); the samples."""
    from companion import link as L
    from companion import messages as M
    from companion.sim.simulator import SimConfig, Simulator
    from companion.sim.vehicles import CopterParams
    from companion.sim.wind import WindConfig

    comp = L.open_link("udpin:127.0.0.1:0")
    extra = {} if origin is None else {"origin": origin}
    sim = Simulator.open(f"udpout:127.0.0.1:{comp.local_address[1]}", SimConfig(
        start_alt_m=30.0, streams="always", wind=wind or WindConfig(), copter=copter or CopterParams(), **extra))
    mask = M.TYPEMASK_ACC_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    dt = 1.0 / rate_hz
    out = []
    try:
        sim.step(0.0)
        comp.drain()
        t = -hover_s
        while t < m.seconds:
            n, e, vn, ve = m.target(t)
            comp.send(M.SetPositionTargetLocalNed(0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, n, e, -30.0, vn, ve, 0.0))
            sim.step(dt)
            comp.drain()
            t += dt
            if t >= 0.0:
                out.append((t, sim.state.north_m, sim.state.east_m))
    finally:
        sim.close()
        comp.close()
    return np.array(out)
