"""`companion run --fence-from-autopilot --build-if-needed --mission-from-autopilot`, as a user runs it.

A ground station (pymavlink, sitl_tests/gcs.py) uploads a fence and a three-waypoint mission to
the internal simulator over UDP on 127.0.0.1; then the companion process downloads both,
builds a graph for the fence, and flies the mission. The track is judged against the fence
as the test itself wrote it (shapely on the test's ENU polygons).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pymap3d
import shapely
from shapely.geometry import Polygon

from companion import sim as S
from cpgplan.geodesy import GeoOrigin

import gcs
from harness import ROOT

ORIGIN = GeoOrigin(47.3977, 8.5456, 408.0)
DOMAIN = Polygon(gcs.SITE_DOMAIN)
EXCLUSIONS = [Polygon(z) for z in gcs.SITE_EXCLUSIONS]
WAYPOINTS = gcs.SITE_WAYPOINTS


def latlon(xy) -> list[tuple[float, float]]:
    out = []
    for e, n in xy:
        lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
        out.append((float(lat), float(lon)))
    return out


def test_fence_and_mission_from_the_autopilot_are_flown(tmp_path):
    cfg = tmp_path / "site.toml"
    cfg.write_text(gcs.SITE_CONFIG.format(lat=ORIGIN.lat_deg, lon=ORIGIN.lon_deg, alt=ORIGIN.alt_m))
    sim = S.Simulator.open("udpin:127.0.0.1:0", S.SimConfig(origin=ORIGIN, start_east_m=100.0, start_north_m=100.0,
                                                            start_heading_deg=45.0, start_alt_m=30.0))
    port = sim.link.local_address[1]
    track, done = [], threading.Event()
    runner = S.SimThread(sim, time_scale=10.0)

    def sample():
        while not done.is_set():
            track.append((sim.state.east_m, sim.state.north_m))
            time.sleep(0.01)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    try:
        m = gcs.connect(f"udpout:127.0.0.1:{port}", timeout_s=20)
        try:
            fence = gcs.fence_items(latlon(DOMAIN.exterior.coords[:-1]),
                                    [latlon(z.exterior.coords[:-1]) for z in EXCLUSIONS])
            assert gcs.upload(m, fence, gcs.FENCE) == 0
            mission = [gcs.Item(16, *latlon([(0.0, 0.0)])[0], 0.0)] + \
                [gcs.Item(16, la, lo, 30.0) for la, lo in latlon(WAYPOINTS)]
            assert gcs.upload(m, mission, gcs.MISSION) == 0
        finally:
            m.close()
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        run = subprocess.run(
            [sys.executable, "-m", "companion.cli", "-v", "run", "--config", str(cfg), "--connect",
             f"udpout:127.0.0.1:{port}", "--fence-from-autopilot", "--build-if-needed", "--graph-cache",
             str(tmp_path / "graphs"), "--mission-from-autopilot", "--clock", "autopilot", "--exit-on-arrival",
             "--duration", "600", "--no-record"],
            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    finally:
        done.set()
        runner.stop()
        sim.close()
    assert run.returncode == 0, run.stderr[-3000:]
    out = run.stdout
    assert "fence from the autopilot: 2 zones" in out, out
    assert "state arrived" in out, out[-2000:]
    assert len(list((tmp_path / "graphs").glob("fence-*.cpg.npz"))) == 1
    reached = [ln for ln in run.stderr.splitlines() if "waypoint" in ln and "reached" in ln]
    assert len(reached) == 2, reached
    pts = np.array(track)
    assert shapely.contains(DOMAIN, shapely.points(pts)).all()
    assert not shapely.intersects(shapely.union_all(EXCLUSIONS), shapely.points(pts)).any()
    near = [int(np.argmin(np.hypot(*(pts - np.array(w)).T))) for w in WAYPOINTS]
    assert near == sorted(near)
    assert all(np.hypot(*(pts[i] - np.array(w))) <= 6.0 for i, w in zip(near, WAYPOINTS))


def test_a_graph_for_another_fence_is_refused_and_says_which_zones_differ(tmp_path):
    """The graph is built for the site without its second exclusion; the autopilot's fence has it."""
    from cpgplan.cli import main as cpgplan_main

    cfg = tmp_path / "site.toml"
    cfg.write_text(gcs.SITE_CONFIG.format(lat=ORIGIN.lat_deg, lon=ORIGIN.lon_deg, alt=ORIGIN.alt_m))
    other = tmp_path / "other.plan"
    other.write_text(json.dumps({"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
                                 "mission": {"version": 2, "items": [], "plannedHomePosition": [0, 0, 0]},
                                 "rallyPoints": {"version": 2, "points": []},
                                 "geoFence": {"version": 2, "circles": [], "polygons": [
                                     {"version": 1, "inclusion": True, "polygon": [list(p) for p in latlon(gcs.SITE_DOMAIN)]},
                                     {"version": 1, "inclusion": False,
                                      "polygon": [list(p) for p in latlon(gcs.SITE_EXCLUSIONS[0])]}]}}))
    graph = tmp_path / "other.cpg.npz"
    assert cpgplan_main(["build", str(cfg), "--zones", str(other), "-o", str(graph), "--no-progress"]) == 0
    sim = S.Simulator.open("udpin:127.0.0.1:0", S.SimConfig(origin=ORIGIN, start_east_m=100.0, start_north_m=100.0))
    runner = S.SimThread(sim, time_scale=10.0)
    try:
        m = gcs.connect(f"udpout:127.0.0.1:{sim.link.local_address[1]}", timeout_s=20)
        try:
            fence = gcs.fence_items(latlon(gcs.SITE_DOMAIN), [latlon(z) for z in gcs.SITE_EXCLUSIONS])
            assert gcs.upload(m, fence, gcs.FENCE) == 0
        finally:
            m.close()
        run = subprocess.run(
            [sys.executable, "-m", "companion.cli", "run", "--config", str(cfg), "--graph", str(graph), "--connect",
             f"udpout:127.0.0.1:{sim.link.local_address[1]}", "--fence-from-autopilot", "--target", "900,700,0",
             "--no-record"], cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
            timeout=120)
    finally:
        runner.stop()
        sim.close()
    assert run.returncode == 2, run.stdout + run.stderr
    err = run.stderr.strip().splitlines()[-1]
    assert "refusing to fly" in err and "built for another fence" in err
    assert "a zone only in the fence at E 315 m, N 435 m" in err, err  # the second exclusion's centroid
