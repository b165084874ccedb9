"""Safety rules of the loop, on the state machine itself (no simulator between).

The test plays the autopilot: it writes HEARTBEAT and GLOBAL_POSITION_INT with
its own geodetic conversion (pymap3d about the airspace origin), moves the
vehicle onto each setpoint it is sent, and reads the setpoints back with that
same conversion. Zones are the shapely shapes of ``small_airspace`` rebuilt
here, inflated by the margin: nothing of cpgplan's clearance or companion's
frames is used to judge the companion.
"""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest
import shapely
from shapely.geometry import Point, Polygon, box

from companion import messages as M
from companion.core.base import State
from companion.core.loop import Companion
from companion.settings import CompanionSettings
from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner
from cpgplan.query.trajectory import Trajectory

from scenarios import small_airspace

LAT0, LON0, ALT0 = 47.3977, 8.5456, 408.0  # small_airspace's origin, written out again
MARGIN = 10.0
ZONES = shapely.union_all([Polygon([(550, 150), (800, 150), (800, 300), (650, 300), (650, 600), (550, 600)]),
                           Point(300, 450).buffer(120.0, 256)])
DOMAIN = box(0, 0, 1000, 800)
SYS, COMP = 1, 1
ARDUCOPTER_GUIDED = 4


class Autopilot:
    """The test's own autopilot: a point vehicle that goes where it is told."""

    mav_type, custom_mode = M.MAV_TYPE_QUADROTOR, ARDUCOPTER_GUIDED

    def __init__(self, companion: Companion, east: float, north: float, up: float = 30.0):
        self.c = companion
        self.e, self.n, self.u = east, north, up
        self.v = (0.0, 0.0)
        self.t_ms = 0
        self.sent: list = []

    def envelope(self, msg) -> M.Envelope:
        return M.Envelope(msg, SYS, COMP, self.t_ms * 1_000_000)

    def position(self) -> M.GlobalPositionInt:
        lat, lon, alt = pymap3d.enu2geodetic(self.e, self.n, self.u, LAT0, LON0, ALT0)
        ve, vn = self.v
        hdg = int(round(math.degrees(math.atan2(ve, vn)) % 360 * 100)) if math.hypot(ve, vn) > 0.1 else 0
        return M.GlobalPositionInt(self.t_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                   int(round(self.u * 1000)), int(round(vn * 100)), int(round(ve * 100)), 0, hdg)

    def step(self, dt_s: float = 0.1, *, telemetry: bool = True, follow: bool = True) -> list:
        """Advance ``dt_s``, send heartbeat (+ position), tick the companion, move onto its setpoint."""
        self.t_ms += int(round(dt_s * 1000))
        self.c.on_message(self.envelope(M.Heartbeat(self.mav_type, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                    M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED,
                                                    self.custom_mode)))
        if telemetry:
            self.c.on_message(self.envelope(self.position()))
        out = self.c.tick(self.t_ms * 1_000_000)
        out += self.c.after_tick(self.t_ms * 1_000_000)
        self.sent += out
        if follow:
            self.move(out, dt_s)
        return out

    def move(self, out: list, dt_s: float) -> None:
        """Go onto the last position target sent."""
        targets = [m for m in out if isinstance(m, M.SetPositionTargetGlobalInt)]
        if targets:
            e, n = setpoint_enu(targets[-1])
            self.v = ((e - self.e) / dt_s, (n - self.n) / dt_s)
            self.e, self.n = e, n


def setpoint_enu(m: M.SetPositionTargetGlobalInt) -> tuple[float, float]:
    e, n, _ = pymap3d.geodetic2enu(m.lat_int * 1e-7, m.lon_int * 1e-7, m.alt, LAT0, LON0, ALT0)
    return float(e), float(n)


def not_free(points) -> np.ndarray:
    """Inside a zone's margin or outside the domain, judged with the test's own shapes."""
    pts = shapely.points(np.asarray(points, float))
    return (shapely.distance(ZONES, pts) <= MARGIN) | ~shapely.contains(DOMAIN, pts)


def setpoints(sent) -> np.ndarray:
    return np.array([setpoint_enu(m) for m in sent if isinstance(m, M.SetPositionTargetGlobalInt)])


def start(graph, replanning: bool, east: float = 100.0, north: float = 450.0):
    """A companion flying from (east, north) m towards (900, 700) m, and its autopilot."""
    assert graph.airspace.margin_m == MARGIN and small_airspace().fingerprint() == graph.airspace.fingerprint()
    comp = Companion(Planner(graph), Pose2D.from_compass(900.0, 700.0, 45.0), CompanionSettings(),
                     replanning=replanning)
    ap = Autopilot(comp, east, north)
    for _ in range(5):
        ap.step()
    assert comp.state is State.FLYING
    return comp, ap


def straight(x0, y0, heading_rad, length_m) -> Trajectory:
    return Trajectory(np.array([x0]), np.array([y0]), np.array([heading_rad]), np.array([length_m]), np.zeros((1, 4)))


def test_the_oracle_sees_the_zones_it_should():
    assert not_free([(300, 450), (300, 325), (600, 400), (-1, 5)]).all()
    assert not not_free([(300, 315), (100, 100), (900, 700)]).any()


@pytest.mark.parametrize("replanning", [False, True])
def test_a_trajectory_through_a_zone_never_reaches_the_vehicle(graph, replanning):
    comp, ap = start(graph, replanning, east=140.0)  # 30 m from circle C's margin, heading east
    # a fault upstream (a planner bug, a corrupt graph): the trajectory being flown crosses circle C
    comp.streamer.set_trajectory(straight(ap.e, ap.n, 0.0, 400.0), ap.t_ms * 1_000_000,
                                 np.array([ap.e, ap.n]), v_start=10.0)
    n_before = len(ap.sent)
    for _ in range(1200 if replanning else 300):
        ap.step()
        if comp.state is State.ARRIVED:
            break
    sps = setpoints(ap.sent[n_before:])
    assert len(sps) > 200
    assert not not_free(sps).any()
    assert not not_free([(ap.e, ap.n)]).any()
    blocked = sum(e.kind == "setpoint_blocked" for e in comp.events)
    texts = [m.text for m in ap.sent if isinstance(m, M.StatusText)]
    if comp.replanning:
        # the replan due as it nears the margin ("margin ahead") turns it onto an admissible path, or the
        # gate refuses the setpoint once and it holds and replans from there; either way it flies on
        assert blocked <= 1
        assert comp.state is State.ARRIVED
    else:
        assert blocked == 1  # refused once, then it held
        assert "CPG: trajectory leads into a zone margin: holding"[:50] in texts
        assert comp.state is State.HOLD


def test_stale_telemetry_holds_in_place_and_says_so(graph):
    comp, ap = start(graph, replanning=True)
    for _ in range(20):
        ap.step()
    moving = setpoints(ap.sent[-5:])
    assert np.hypot(*(moving[-1] - moving[0])) > 1.0  # it was flying
    n_before = len(ap.sent)
    for _ in range(40):  # 4 s without GLOBAL_POSITION_INT; the vehicle stops where it was told
        ap.step(telemetry=False, follow=False)
    out = ap.sent[n_before:]
    texts = [m.text for m in out if isinstance(m, M.StatusText)]
    assert texts == ["CPG: telemetry stale, holding"]  # announced once
    held = setpoints(out)
    # until 1 s (stale_telemetry_s) the stream goes on; after it, one fixed point at zero velocity
    late = [m for m in out[len(out) // 2:] if isinstance(m, M.SetPositionTargetGlobalInt)]
    assert len(late) >= 15
    assert np.ptp(setpoints(late), axis=0).max() < 0.05
    assert all(m.vx == m.vy == 0.0 for m in late)
    assert np.hypot(*(held[-1] - moving[-1])) < 15.0  # held near where the stream stopped
    assert comp.state is State.HOLD
    for _ in range(30):  # telemetry back: it flies on
        ap.step()
    assert comp.state is State.FLYING


def test_one_forged_position_at_the_target_is_not_an_arrival(graph):
    comp, ap = start(graph, replanning=True)
    for _ in range(10):
        ap.step()
    real = (ap.e, ap.n)
    ap.e, ap.n = 900.0, 700.0  # one GLOBAL_POSITION_INT claims the vehicle is at the target ...
    comp.on_message(ap.envelope(ap.position()))
    ap.sent += comp.tick(ap.t_ms * 1_000_000 + 100_000_000)  # and a tick comes before the next position
    assert comp.state is State.FLYING
    ap.e, ap.n = real  # ... the next ones say where it really is
    for _ in range(5):
        ap.step()
    assert comp.state is State.FLYING
    assert not any(isinstance(m, M.StatusText) and "target reached" in m.text for m in ap.sent)
