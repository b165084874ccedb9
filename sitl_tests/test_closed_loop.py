"""Closed loop: the companion and the simulator over real UDP on 127.0.0.1 (lock step).

The paper's Fig. 9 set-up: urban layout, 10 m/s, a replan every 50 m, and the
disturbance of -0.1 m per metre on east and north that the tracker does not
compensate along the path (moving_pos_gain = 0).
"""

import numpy as np
import pytest

from companion.core.base import State
from companion.settings import CompanionSettings
from companion.sim.vehicles import CopterParams
from companion.sim.wind import WindConfig

from harness import fly, in_zone, statustexts

PAPER = dict(wind=WindConfig.paper(), copter=CopterParams(moving_pos_gain=0.0))


def test_fig9_feedback_flight_reaches_the_target_and_never_enters_a_zone(urban):
    cfg, graph = urban
    f = fly(cfg, graph, **PAPER, duration_s=300)
    goal = cfg.queries[0].goal
    assert f.companion.state is State.ARRIVED
    assert np.hypot(*(f.track[-1, 1:] - goal.xy)) <= CompanionSettings().target_tolerance_m + 1.0
    assert in_zone(cfg.path, f.track[:, 1:]) == 0
    # replans triggered by distance come every 50 m (one 10 Hz tick of flight late at most)
    flown = [e.data["flown_m"] for e in f.events("replan") if e.data["trigger"] == "distance"]
    assert len(flown) >= 6  # the others were margin rejoins, which restart the 50 m count
    assert min(flown) >= 50.0 and max(flown) <= 50.0 + 10.0 * 0.1 * 1.5
    assert "CPG: target reached, holding" in statustexts(f)


def test_without_replanning_the_disturbance_drives_the_vehicle_off(urban):
    cfg, graph = urban
    f = fly(cfg, graph, **PAPER, replanning=False, duration_s=200)
    goal = cfg.queries[0].goal
    miss = np.hypot(*(f.track[-1, 1:] - goal.xy))
    margin_entries = int((graph.airspace.clearance(f.track[:, 1:]) <= 0).sum())
    assert f.companion.replans == 1
    # the drift takes it into a zone margin (never into a zone), where, replanning off, it holds
    assert margin_entries > 0 and in_zone(cfg.path, f.track[:, 1:]) == 0
    assert f.companion.state is State.HOLD and miss > 50.0
    # the gate sees the drift first (the way to the setpoint crosses the margin: a reachable point is
    # sent), then the hold; each said once per episode, nothing else said
    # (the first: the simulator's ArduCopter has no drag fusion, its EKF estimates no wind)
    texts = statustexts(f)
    assert texts[:2] == ["CPG: wind unknown, limit not checked", "CPG: way blocked, flying a safe point"]
    assert texts.count("CPG: in a zone margin, replanning off: holding out") == 1  # (50 characters)
    assert set(texts) == {"CPG: wind unknown, limit not checked", "CPG: way blocked, flying a safe point",
                          "CPG: in a zone margin, replanning off: holding out"}


def test_stale_telemetry_leads_to_a_hold_then_the_flight_resumes(urban):
    cfg, graph = urban
    f = fly(cfg, graph, setup=lambda sim: sim.telemetry_pause(20.0, 4.0), duration_s=200)
    assert "CPG: telemetry stale, holding" in statustexts(f)
    states = [e.data.get("to") for e in f.events("state")]
    assert "hold" in states
    hold_t = next(e.t_ns for e in f.events("state") if "stale" in e.text) * 1e-9
    assert 21.0 <= hold_t <= 21.5  # 1 s after the last sample, within one tick
    # the vehicle stopped advancing: it moved little during the pause
    seg = f.track[(f.track[:, 0] > hold_t + 2.5) & (f.track[:, 0] < 24.0), 1:]
    assert np.hypot(*(seg[-1] - seg[0])) < 3.0
    assert f.companion.state is State.ARRIVED


def test_stale_telemetry_can_stop_streaming_instead(urban):
    """stale_action = stop: from 1 s (stale_telemetry_s) after the last position to its return, not
    one setpoint is sent; announced once; once positions come again the setpoints resume."""
    cfg, graph = urban
    s = CompanionSettings(stale_action="stop")
    f = fly(cfg, graph, settings=s, setup=lambda sim: sim.telemetry_pause(20.0, 3.0), duration_s=40)
    assert statustexts(f).count("CPG: telemetry stale, setpoints stopped") == 1
    t = f.setpoint_times()
    stop_t = next(e.t_ns for e in f.events("state") if e.data.get("to") == "stopped") * 1e-9
    assert 21.0 <= stop_t <= 21.2  # 1 s after the last position, within one 10 Hz tick
    assert ((t > stop_t - 0.5) & (t < stop_t)).sum() >= 4  # streaming until then ...
    assert not ((t >= stop_t) & (t < 23.0)).any()  # ... then none while the positions are missing
    assert ((t >= 23.0) & (t < 26.0)).sum() >= 20  # and streaming again once they are back
    assert f.companion.state is State.FLYING


def test_a_gust_into_a_margin_leads_to_a_rejoin_and_recovery(urban):
    cfg, graph = urban
    # 15 s in, push the copter sideways to a point 3 m deep in the nearest zone margin
    pushed = {}

    def gust(sim, t):
        if t >= 15.0 and not pushed:
            p = np.array([sim.state.east_m, sim.state.north_m])
            ang = np.linspace(0, 2 * np.pi, 72, endpoint=False)
            for r in np.arange(1.0, 40.0, 0.5):
                q = p + r * np.stack([np.cos(ang), np.sin(ang)], -1)
                c = graph.airspace.clearance(q)
                hit = np.flatnonzero((c < -2.5) & (c > -3.5))
                if len(hit):
                    d = q[hit[0]] - p
                    sim.push(float(d[0]), float(d[1]))
                    pushed["by"] = d
                    return

    f = fly(cfg, graph, during=gust, duration_s=250)
    assert "by" in pushed
    after = f.track[f.track[:, 0] > 15.05]
    assert (graph.airspace.clearance(after[:20, 1:]) <= 0).any(), "the push must land in a margin"
    # a shallow margin: a rejoin from the nearest free point, no hold (nothing announced but the arrival)
    texts = [e.text for e in f.companion.events]
    assert "inside a zone margin: replanning from the nearest free point" in texts
    assert not any(e.data.get("to") == "hold" for e in f.events("state"))
    assert statustexts(f) == ["CPG: wind unknown, limit not checked", "CPG: target reached, holding"]  # (no wind estimate)
    assert in_zone(cfg.path, f.track[:, 1:]) == 0
    assert f.companion.state is State.ARRIVED


def test_a_graph_for_another_airspace_is_refused(urban, tmp_path, capsys):
    from companion.cli import main

    cfg, graph = urban
    g = tmp_path / "g.npz"
    from cpgplan.airspace.planar import Airspace
    from cpgplan.graph.storage import CoreGraph

    other = Airspace(graph.airspace.origin, graph.airspace.domain, graph.airspace.polygons[1:],
                     graph.airspace.circles, graph.airspace.margin_m)
    CoreGraph(other, graph.nodes, graph.dst, graph.length, graph.grid, graph.settings, graph.cost, src=graph.src,
              coef=graph.coef).save(g)
    argv = ["run", "--config", str(cfg.path), "--target", "600,400,45", "--duration", "0.1", "--no-record",
            "--connect", "udpin:127.0.0.1:0"]
    assert main(argv[:1] + ["--graph", str(g)] + argv[1:]) == 2
    err = capsys.readouterr().err
    assert err.startswith("companion: error: refusing to fly:") and "airspace" in err, err
    # the graph of this very airspace is taken: the refusal above was about the airspace
    good = tmp_path / "good.npz"
    graph.save(good)
    assert main(argv[:1] + ["--graph", str(good)] + argv[1:]) == 0


def test_plane_profile_flies_the_paper_2d_mission_with_a_carrot(paper2d_r300):
    cfg, graph = paper2d_r300  # order-6 arcs with R >= 300 m: within a 20 m/s, 30° bank plane's turns
    # the default carrot_lookahead_m (150 m) is inside ArduPlane's L1 capture/circle switch (159 m
    # for the simulated plane): the carrot distance must come from the L1 parameters, not the setting
    s = CompanionSettings(profile="plane", cruise_speed_mps=20.0, target_tolerance_m=150.0, lat_accel_max_mps2=4.0)
    f = fly(cfg, graph, vehicle="plane", settings=s, duration_s=600, dt_s=0.05)
    goal = cfg.queries[0].goal
    d = np.hypot(*(f.track[:, 1:] - goal.xy).T)
    assert d.min() <= 150.0
    assert in_zone(cfg.path, f.track[:, 1:]) == 0
    from companion import messages as M

    reps = [m for m in f.sent if isinstance(m, M.CommandInt) and m.command == M.MAV_CMD_DO_REPOSITION]
    assert len(reps) > 20
    assert not any(type(m).__name__.startswith("SetPositionTarget") for m in f.sent)


@pytest.mark.parametrize("ned_model", ["auto", "wgs84"])
def test_setpoints_about_a_distant_ekf_origin_land_where_planned(urban, ned_model):
    """EKF origin 3 km from the graph origin: ArduPilot reads LOCAL_NED with its own spherical
    model, so 'auto' (which picks that model for ArduPilot) lands on the planned point, while the
    exact tangent plane would be metres off."""
    import pymap3d

    from companion import ap_location as AL
    from companion import messages as M
    from cpgplan.geodesy import GeoOrigin

    cfg, graph = urban
    o = graph.airspace.origin
    lat, lon, _ = o.to_geodetic(-2500.0, -1800.0, 0.0)
    ekf = GeoOrigin(float(lat), float(lon), o.alt_m)
    f = fly(cfg, graph, settings=CompanionSettings(ned_model=ned_model), duration_s=20, ekf_origin=ekf)
    sent = [m for m in f.sent if isinstance(m, M.SetPositionTargetLocalNed)]
    assert len(sent) > 50, "with GPS_GLOBAL_ORIGIN known, setpoints are LOCAL_NED"
    last = sent[-1]
    # as ArduPilot reads it: its Location arithmetic (the simulator's, not the companion's frames.py)
    lat_e7, lon_e7 = AL.offset((round(ekf.lat_deg * 1e7), round(ekf.lon_deg * 1e7)), last.x, last.y)
    la, lo = lat_e7 * 1e-7, lon_e7 * 1e-7
    e, n, _ = o.to_enu(la, lo, o.alt_m)
    if ned_model == "auto":  # it lands on the companion's own setpoint, and the flight is safe
        planned = f.companion.streamer.last
        assert planned is not None, f.companion.state
        assert float(np.hypot(float(e) - planned.east_m, float(n) - planned.north_m)) < 0.05
        assert in_zone(cfg.path, f.track[:, 1:]) == 0
    else:  # meant in the exact tangent plane, read by ArduPilot's model: metres off at 3 km
        la2, lo2, _ = pymap3d.ned2geodetic(last.x, last.y, last.z, ekf.lat_deg, ekf.lon_deg, ekf.alt_m)
        e2, n2, _ = o.to_enu(la2, lo2, o.alt_m)
        assert float(np.hypot(float(e - e2), float(n - n2))) > 1.0


def test_a_pilot_taking_the_vehicle_out_of_guided_is_not_fought_and_the_flight_resumes(urban):
    cfg, graph = urban

    def pilot(sim, t):
        if 15.0 <= t < 15.02:
            sim.set_mode("LOITER")
        if 25.0 <= t < 25.02:
            sim.set_mode("GUIDED")

    f = fly(cfg, graph, during=pilot, duration_s=250)
    assert "CPG: autopilot left GUIDED (now LOITER): holding" in statustexts(f)
    held = f.track[(f.track[:, 0] > 20.0) & (f.track[:, 0] < 25.0), 1:]
    assert np.hypot(*(held[-1] - held[0])) < 1.0  # LOITER braked and held it; no replan moved it
    replans = [e.t_ns * 1e-9 for e in f.events("replan")]
    assert not any(15.1 < t < 25.0 for t in replans)
    assert f.companion.state is State.ARRIVED
    assert in_zone(cfg.path, f.track[:, 1:]) == 0
