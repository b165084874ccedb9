"""cpgplan: smooth trajectory planning through a Core Paths Graph (CPG).

Implements the method of "Smooth Flight Trajectory Planning in the Presence of
No-Fly Zones and Obstacles": an offline graph of minimum-length polynomial arcs
between position-direction nodes, and an online enlargement plus Dijkstra
search that joins any measured pose to any target pose.

Frames and units used throughout the package:

* positions are local **ENU** metres (x = east, y = north) about a geodetic
  origin (lat, lon, alt) that belongs to the airspace;
* ``psi`` is the paper's direction angle: radians, from the x (east) axis,
  counter-clockwise;
* user-facing headings are **compass degrees** (from north, clockwise); the
  conversion lives in :mod:`cpgplan.poses` and nowhere else.

The package is layered (``tests/test_layers.py`` checks it): the base modules (errors,
geodesy, poses, textfile, cliargs) ← :mod:`cpgplan.airspace` ← :mod:`cpgplan.arcs` ←
:mod:`cpgplan.graph` ← :mod:`cpgplan.query` ← :mod:`cpgplan.config`, :mod:`cpgplan.plotting`,
:mod:`cpgplan.cli`. The public names below are re-exported here (``from cpgplan import
Planner``), loaded on first use, so ``import cpgplan.poses`` does not load the planner.
"""

from __future__ import annotations

import importlib

# public name -> the module that defines it
_EXPORTS = {
    "CpgError": "errors", "ConfigError": "errors", "GraphFileError": "errors", "AirspaceMismatchError": "errors",
    "PoseError": "errors",
    "GeoOrigin": "geodesy",
    "Pose2D": "poses", "Pose3D": "poses", "parse_pose": "poses", "parse_pose_nd": "poses",
    "Airspace": "airspace.planar", "CircleZone": "airspace.planar", "PolygonZone": "airspace.planar",
    "Airspace3D": "airspace.volumes", "ClearanceGrid": "airspace.clearance",
    "GeoZones": "airspace.zonefile", "read_zones": "airspace.readers",
    "ArcSettings": "arcs.cubic", "VerticalSettings": "arcs.vertical",
    "NodeRules": "graph.nodes", "Sigma": "graph.sigma", "CostSettings": "graph.cost",
    "build_graph": "graph.build", "cached_graph": "graph.build", "build_graph3d": "graph.build3d",
    "CoreGraph": "graph.storage", "CoreGraph3D": "graph.storage3d", "load_graph": "graph.storage3d",
    "Planner": "query.planner", "QueryResult": "query.results", "QueryStatus": "query.results",
    "Planner3D": "query.planner3d", "planner_for": "query.planner3d",
    "Trajectory": "query.trajectory", "Trajectory3D": "query.trajectory",
    "load_config": "config", "PlannerConfig": "config", "NamedQuery": "config",
}

__all__ = sorted(_EXPORTS)
__version__ = "0.1.0"


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'cpgplan' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"cpgplan.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
