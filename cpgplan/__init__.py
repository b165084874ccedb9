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
"""

from cpgplan.errors import CpgError

__all__ = ["CpgError"]
__version__ = "0.1.0"
