"""Flights beside real autopilots: graphs built as a user builds them, the companion as a
user runs it, and the figures of a flight from the autopilot's own track."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import shapely

import autopilots as A

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "out" / "sitl"


def graph_for(config: Path, name: str, *build_flags: str) -> Path:
    """A graph built with ``cpgplan build`` (as a user would), kept in out/sitl between runs."""
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{name}.cpg.npz"
    stamp = OUT / f"{name}.cpg.args"
    from cpgplan.graph.container import FORMAT_VERSION

    want = json.dumps([config.read_text(), list(build_flags), FORMAT_VERSION])
    if not path.exists() or not stamp.exists() or stamp.read_text() != want:
        subprocess.run([sys.executable, "-m", "cpgplan.cli", "build", str(config), "-o", str(path), "--no-progress",
                        *build_flags], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        stamp.write_text(want)
    return path


def run_companion(args: list[str], workdir: Path, log_name: str) -> A.Process:
    return A.Process([sys.executable, "-m", "companion.cli", "-v", "run", *args], ROOT, workdir / log_name)


def wait_exit(proc: A.Process, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while proc.alive() and time.monotonic() < deadline:
        time.sleep(0.5)


def replan_latencies_ms(log: str) -> np.ndarray:
    return np.array([float(m) for m in re.findall(r"replan #\d+ from .*?, ([\d.]+) ms", log)])


def figures(name: str, zones, track: list[A.Sample], goal_xy, log: str, **extra) -> dict:
    xy = zones.enu([s.lat_deg for s in track], [s.lon_deg for s in track])
    dist = zones.distance(xy)
    lat = replan_latencies_ms(log)
    pts = shapely.points(xy)
    outside = shapely.distance(zones.domain.exterior, pts) * ~shapely.contains(zones.domain, pts)
    out = {"test": name, "samples": len(track),
           "time_flown_s": round(track[-1].t_s - track[0].t_s, 1),
           "distance_flown_m": round(float(np.hypot(*np.diff(xy, axis=0).T).sum()), 1),
           "closest_to_target_m": round(float(np.hypot(*(xy - goal_xy).T).min()), 2),
           "final_to_target_m": round(float(np.hypot(*(xy[-1] - goal_xy))), 2),
           "samples_in_zone_or_outside_domain": int(zones.inside(xy).sum()),
           "max_outside_domain_m": round(float(outside.max()), 2),
           "min_distance_to_zones_m": round(float(dist.min()), 2),
           "min_clearance_to_margins_m": round(float(dist.min() - zones.margin_m), 2),
           "samples_in_margins": int((dist < zones.margin_m).sum()),
           "replans": int(len(lat)),
           "replan_ms_p50": round(float(np.median(lat)), 1) if len(lat) else None,
           "replan_ms_p99": round(float(np.percentile(lat, 99)), 1) if len(lat) else None, **extra}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{name}.json").write_text(json.dumps(out, indent=2))
    np.savetxt(OUT / f"{name}_track.csv", np.column_stack([[s.t_s for s in track], xy]), delimiter=",",
               header="t_s,east_m,north_m", fmt="%.3f")
    print(json.dumps(out, indent=2))
    return out


BLOCK_GOAL = (190.0, 65.0, 25.0, 90.0)  # the Bucaramanga block's east end at 25 m, heading east (E, N, U m, deg)


def block_figures(name: str, config: Path, origin, track: list[A.Sample], log: str, **extra) -> dict:
    """The figures of a flight across the 3-D block (tests/scenarios.block_config) from the autopilot's own
    track, judged by tests/checks.Zones3D (the zones read from the files): arrival, samples in a zone or
    a margin, over the 11.1 m building (lowest altitude) and under the approach volume (highest), the
    steepest climb between samples > 0.5 m apart, replan latencies. Printed and written to out/sitl/NAME.json."""
    import pymap3d

    sys.path.insert(0, str(ROOT / "tests"))
    from checks import Zones3D
    from scenarios import CEILING_ZONE

    zones = Zones3D(config)
    e, n, u = pymap3d.geodetic2enu(np.array([s.lat_deg for s in track]), np.array([s.lon_deg for s in track]),
                                   np.array([s.alt_m for s in track]), *origin)
    xyz = np.column_stack([e, n, u])
    foot = zones.shapes[int(np.argmin(np.abs(zones.bands[:, 1] - 11.1)))]
    pts = shapely.points(xyz[:, :2])
    over, under = shapely.contains(foot, pts), shapely.contains(shapely.Polygon(CEILING_ZONE), pts)
    dh = np.hypot(np.diff(e), np.diff(n))
    climb = np.degrees(np.arctan2(np.abs(np.diff(u)), dh))[dh > 0.5]
    lat_ms = replan_latencies_ms(log)

    def r(v, fn):
        return round(float(fn(v)), 2) if len(v) else None

    f = {"test": name, "samples": len(track), "time_flown_s": round(track[-1].t_s - track[0].t_s, 1),
         "final_to_target_m": round(float(np.linalg.norm(xyz[-1] - BLOCK_GOAL[:3])), 2),
         "samples_in_zone": int(zones.inside(xyz).sum()), "samples_in_margin": int(zones.in_margin(xyz, tol=0.01).sum()),
         "samples_over_building": int(over.sum()), "min_alt_over_building_m": r(u[over], np.min),
         "samples_under_ceiling": int(under.sum()), "max_alt_under_ceiling_m": r(u[under], np.max),
         "max_climb_deg": r(climb, np.max), "replans": len(lat_ms), "replan_ms_p50": r(lat_ms, np.median),
         "replan_ms_p99": r(lat_ms, lambda v: np.percentile(v, 99)), "margin_m": zones.margin, **extra}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{name}.json").write_text(json.dumps(f, indent=2))
    print(json.dumps(f, indent=2))
    return f
