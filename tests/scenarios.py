"""Small scenarios shared by the tests (importable: conftest modules are not)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import pymap3d
from shapely.geometry import Polygon, box

from companion import ap_location as AL
from companion import messages as M
from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone
from cpgplan.geodesy import GeoOrigin
from cpgplan.graph.nodes import NodeRules
from cpgplan.graph.sigma import Sigma

ROOT = Path(__file__).resolve().parents[1]
# the workplace's real-world files (../shared/data beside the repository; CPG_SHARED_DATA elsewhere)
SHARED_DATA = Path(os.environ.get("CPG_SHARED_DATA", ROOT.parent / "shared" / "data"))


def small_airspace(margin_m: float = 10.0) -> Airspace:
    """1000 m x 800 m domain, a circle and a non-convex (L-shaped) building with a courtyard."""
    ell = Polygon([(550, 150), (800, 150), (800, 300), (650, 300), (650, 600), (550, 600)])
    return Airspace(
        origin=GeoOrigin(47.3977, 8.5456, 408.0),
        domain=box(0, 0, 1000, 800),
        polygons=(PolygonZone(ell, "L"),),
        circles=(CircleZone(300.0, 450.0, 120.0, "C"),),
        margin_m=margin_m,
    )


# a config for command-line tests: a 40 km square around one 500 m circle, {lat} {lon} to fill in
CLI_CONFIG = """
[origin]
lat_deg = {lat}
lon_deg = {lon}

[airspace]
margin_m = 100.0
domain = [[-20000, -20000], [20000, -20000], [20000, 20000], [-20000, 20000]]

[[airspace.circle]]
center = [0, 0]
radius_m = 500

[nodes]
directions = 12
grid_spacing_m = 4000
contour_offset_m = 500
contour_spacing_m = 3000
min_separation_m = 1000
compat_distance_m = 100

[sigma]
max_chord_m = 9000
"""


# SMALL_RULES and SMALL_SIGMA below as a config's [nodes] and [sigma] tables
SMALL_RULES_TOML = """
[nodes]
directions = 16
grid_spacing_m = 120.0
contour_offset_m = 30.0
contour_spacing_m = 120.0
min_separation_m = 50.0
compat_distance_m = 10.0

[sigma]
max_chord_m = 400.0
max_turn_deg = 70.0
tangent_margin_deg = 10.0
"""

SMALL_RULES = NodeRules(directions=16, grid_spacing_m=120.0, contour_offset_m=30.0, contour_spacing_m=120.0,
                        min_separation_m=50.0, compat_distance_m=10.0)
SMALL_SIGMA = Sigma(max_chord_m=400.0, max_turn_deg=70.0, tangent_margin_deg=10.0)


# -- a recorded lock-step flight (recorder / replay tests) ------------------------------

FLIGHT_S = 25.0  # simulated seconds: enough for several replans, ~1 s of CPU


def fly_lockstep(graph, airspace, *, observer=None, duration_s: float = FLIGHT_S, settings=None, target=None,
                 companion_kw=None, on_step=None, until_arrived=True, sim_kw=None, setup=None):
    """A copter simulator and a Companion in lock step over loopback UDP; returns (companion, stats).

    ``companion_kw``: more Companion arguments (waypoints, ...); ``on_step(sim, link, t_s)`` runs after
    every step (a ground station's moves); ``sim_kw``: SimConfig fields; ``setup(companion)`` runs
    once the companion exists, before the flight."""
    from companion import link as L
    from companion import sim as S
    from companion.core.loop import Companion
    from companion.runner import run_lockstep
    from companion.settings import CompanionSettings
    from cpgplan.poses import Pose2D
    from cpgplan.query.planner3d import planner_for

    settings = settings or CompanionSettings(cruise_speed_mps=15.0)
    target = target or Pose2D.from_compass(900.0, 700.0, 45.0)
    cfg = S.SimConfig(**{**dict(origin=airspace.origin, start_east_m=100.0, start_north_m=100.0,
                                start_heading_deg=45.0, start_alt_m=30.0, position_rate_hz=20.0), **(sim_kw or {})})
    clock = {"t": 0}
    link = L.open_link("udpin:127.0.0.1:0", clock=lambda: clock["t"])
    sim = S.Simulator.open(f"udpout:127.0.0.1:{link.local_address[1]}", cfg)
    step = sim.step

    def stepped(dt):  # envelopes are stamped with the simulated time of the step that sent them
        step(dt)
        clock["t"] = int(round(sim.t_s * 1e9))

    sim.step = stepped
    try:
        companion = Companion(planner_for(graph), target, settings, **(companion_kw or {}))
        if setup is not None:
            setup(companion)
        hook = (lambda t: on_step(sim, link, t)) if on_step is not None else None
        stats = run_lockstep(companion, link, sim, dt_s=0.02, duration_s=duration_s, observer=observer,
                             on_step=hook, until_arrived=until_arrived)
    finally:
        sim.close()
        link.close()
    return companion, stats


class Wire:
    """An observer: every position setpoint the companion sent, as ENU (E, N, U) m about ``origin``
    (lat, lon, alt), read as ArduCopter reads it (LOCAL_NED about the EKF origin, assumed at ``origin``,
    in its Location arithmetic: :mod:`companion.ap_location`, which the companion's frames do not use),
    with the loop time it was sent at (``times``, ns) and its velocity (``velocities``, ENU m/s; NaN for
    a plane's carrot); and the STATUSTEXTs."""

    def __init__(self, lat0: float, lon0: float, alt0: float):
        self.o = (lat0, lon0, alt0)
        self.setpoints: list[tuple[float, float, float]] = []
        self.times: list[int] = []
        self.velocities: list[tuple[float, float, float]] = []
        self.texts: list[str] = []

    def on_received(self, env) -> None:
        pass

    def on_event(self, ev) -> None:
        pass

    def on_sent(self, msg, raw: bytes, t_ns: int) -> None:
        n = len(self.setpoints)
        self._read(msg)
        if len(self.setpoints) > n:
            self.times.append(t_ns)
            # MAVLink's NED velocities (vx north, vy east, vz down) as ENU
            v = (msg.vy, msg.vx, -msg.vz) if isinstance(msg, (M.SetPositionTargetLocalNed, M.SetPositionTargetGlobalInt)) \
                else (math.nan,) * 3
            self.velocities.append(tuple(map(float, v)))

    def _read(self, msg) -> None:
        lat0, lon0, alt0 = self.o
        if isinstance(msg, M.SetPositionTargetLocalNed):  # x north, y east of the EKF origin (= the origin here)
            lat_e7, lon_e7 = AL.offset((round(lat0 * 1e7), round(lon0 * 1e7)), float(msg.x), float(msg.y))
            e, n, u = pymap3d.geodetic2enu(lat_e7 * 1e-7, lon_e7 * 1e-7, alt0 - float(msg.z), lat0, lon0, alt0)
            self.setpoints.append((float(e), float(n), float(u)))
        elif isinstance(msg, M.SetPositionTargetGlobalInt):
            e, n, u = pymap3d.geodetic2enu(msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt, lat0, lon0, alt0)
            self.setpoints.append((float(e), float(n), float(u)))
        elif isinstance(msg, M.CommandInt) and msg.command == M.MAV_CMD_DO_REPOSITION:  # a plane's carrot
            assert msg.frame == M.MAV_FRAME_GLOBAL_INT  # altitude above sea level
            e, n, u = pymap3d.geodetic2enu(msg.x * 1e-7, msg.y * 1e-7, msg.z, lat0, lon0, alt0)
            self.setpoints.append((float(e), float(n), float(u)))
        elif isinstance(msg, M.StatusText):
            self.texts.append(msg.text)


# -- a 3-D city block from real footprints with heights (issue 12) ----------------------

BUILDINGS = SHARED_DATA / "geojson" / "osm_buildings_bucaramanga_heights.geojson"
BLOCK_ORIGIN = (7.1192932, -73.1226577, 960.0)  # lat, lon deg, alt m: the south-west corner of a block in Bucaramanga
BLOCK_SIZE = (200.0, 140.0)  # domain east x north, m: an 11 m building (with 8 m wings) in the middle
# an airspace volume whose floor is 40 m (say, a heliport's approach) east of the building, E x N m
CEILING_ZONE = ((125.0, 30.0), (165.0, 30.0), (165.0, 105.0), (125.0, 105.0))
CEILING_FLOOR_M = 40.0

BLOCK_CONFIG = """
[origin]
lat_deg = {lat}
lon_deg = {lon}
alt_m = {alt}

[airspace]
margin_m = 5.0
domain = [[0.0, 0.0], [{w}, 0.0], [{w}, {h}], [0.0, {h}]]
zones_files = ["{zones}"]

[vertical]
layers_m = [15.0, 25.0, 35.0, 45.0]
min_alt_m = 5.0
max_alt_m = 60.0
max_climb_deg = 12.0

[nodes]
directions = 12
grid_spacing_m = 30.0
contour_offset_m = 6.0
contour_spacing_m = 30.0
min_separation_m = 12.0
compat_distance_m = 3.0

[sigma]
max_chord_m = 110.0
max_turn_deg = 70.0
tangent_margin_deg = 10.0

[companion]
cruise_speed_mps = 6.0
target_tolerance_m = 3.0
"""


def block_features() -> list[dict]:
    """The OSM buildings (as in the file: ``height`` in m, WGS84) whose footprint meets the block."""
    import json

    import shapely

    from cpgplan.geodesy import GeoOrigin

    lat, lon, alt = BLOCK_ORIGIN
    o = GeoOrigin(lat, lon, alt)
    area = box(0.0, 0.0, *BLOCK_SIZE)
    out = []
    for f in json.loads(BUILDINGS.read_text())["features"]:
        if f["geometry"]["type"] != "Polygon":
            continue
        ring = f["geometry"]["coordinates"][0]
        e, n, _ = o.to_enu([p[1] for p in ring], [p[0] for p in ring], alt)
        if shapely.Polygon(list(zip(e, n))).intersects(area):
            out.append(f)
    return out


def block_config(folder: Path, ceiling_zone: bool = True, origin: tuple | None = None) -> Path:
    """A 3-D config of the block: its buildings (band 0..height) and, optionally, the ceiling zone
    (band from CEILING_FLOOR_M up). Files are written to ``folder``. ``origin`` (lat, lon, alt) moves
    the whole block there, local metres unchanged (a SITL whose home cannot be chosen)."""
    import json

    from cpgplan.geodesy import GeoOrigin
    from cpgplan.airspace.geojson import local_to_lonlat

    lat, lon, alt = origin or BLOCK_ORIGIN
    feats = block_features()
    if origin is not None:  # each vertex: its ENU about the block's own origin, as lon/lat about the new one
        src = GeoOrigin(*BLOCK_ORIGIN)
        for f in feats:
            ring = f["geometry"]["coordinates"][0]
            e, n, _ = src.to_enu([p[1] for p in ring], [p[0] for p in ring], BLOCK_ORIGIN[2])
            f["geometry"] = {"type": "Polygon", "coordinates": [local_to_lonlat(GeoOrigin(lat, lon, alt), e, n).tolist()]}
    if ceiling_zone:
        ll = local_to_lonlat(GeoOrigin(lat, lon, alt), *zip(*CEILING_ZONE)).tolist()
        feats.append({"type": "Feature", "properties": {"name": "approach volume", "floor_m": CEILING_FLOOR_M,
                                                        "ceiling_m": 300.0},
                      "geometry": {"type": "Polygon", "coordinates": [ll + ll[:1]]}})
    zones = folder / "block_zones.geojson"
    zones.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    cfg = folder / "block.toml"
    cfg.write_text(BLOCK_CONFIG.format(lat=lat, lon=lon, alt=alt, w=BLOCK_SIZE[0], h=BLOCK_SIZE[1], zones=zones.name))
    return cfg


# -- airspaces for the node and clearance-grid stages (issue 13) -------------------------------

def city_airspace(window_m: float = 700.0) -> Airspace:
    """The OSM buildings of BUILDINGS (valid footprints) meeting a ``window_m`` square (m) about the
    median vertex, margin 5 m: a few hundred real footprints for the node and clearance stages."""
    import json

    import numpy as np

    feats = [f for f in json.loads(BUILDINGS.read_text())["features"] if f["geometry"]["type"] == "Polygon"]
    ll = np.concatenate([np.asarray(f["geometry"]["coordinates"][0])[:, :2] for f in feats])
    origin = GeoOrigin(float(np.median(ll[:, 1])), float(np.median(ll[:, 0])), 960.0)
    polys = []
    for f in feats:
        rings = []
        for r in f["geometry"]["coordinates"]:
            e, n, _ = origin.to_enu(np.asarray(r)[:, 1], np.asarray(r)[:, 0], 960.0)
            rings.append(np.column_stack([e, n]))
        p = Polygon(rings[0], rings[1:])
        if p.is_valid and p.area > 0:  # the file has a few self-intersecting rings
            polys.append(p)
    domain = box(-window_m / 2, -window_m / 2, window_m / 2, window_m / 2)
    zones = tuple(PolygonZone(p, str(k)) for k, p in enumerate(polys) if p.intersects(domain))
    return Airspace(origin=origin, domain=domain, polygons=zones, margin_m=5.0)


def generated_airspace(seed: int = 3) -> Airspace:
    """Random rotated blocks (some overlapping), a courtyard building and circles in 800 m x 600 m."""
    import numpy as np
    import shapely.affinity

    rng = np.random.default_rng(seed)
    polys = []
    for _ in range(60):
        w, h = rng.uniform(8, 45, 2)
        b = shapely.affinity.rotate(box(-w / 2, -h / 2, w / 2, h / 2), rng.uniform(0, 180))
        polys.append(shapely.affinity.translate(b, *rng.uniform([20, 20], [780, 580])))
    polys.append(Polygon([(300, 250), (420, 250), (420, 350), (300, 350)], [[(330, 280), (390, 280), (390, 320), (330, 320)]]))
    circles = tuple(CircleZone(*rng.uniform([50, 50], [750, 550]), rng.uniform(10, 40), f"c{k}") for k in range(4))
    return Airspace(origin=GeoOrigin(47.4, 8.5, 400.0), domain=box(0, 0, 800, 600),
                    polygons=tuple(PolygonZone(p, f"b{k}") for k, p in enumerate(polys)), circles=circles, margin_m=3.0)
