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
    from cpgplan.graph import FORMAT_VERSION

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
