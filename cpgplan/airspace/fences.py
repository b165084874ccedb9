"""Geofences → the operational domain and no-fly zones, in the local ENU frame.

What an autopilot enforces as its fence becomes what the planner plans in:

* **inclusion** polygons and circles (the vehicle must stay inside) make the
  operational *domain*: with several, their **intersection** (the vehicle must
  be inside all of them: ArduPilot's default rule, and always inside PX4's
  rule, which is inside *any* of them, so the domain is inside the fence for
  both); an intersection that is empty, or in separate pieces, is an error;
* **exclusion** polygons and circles (the vehicle must stay outside) are
  no-fly zones: polygons as :class:`PolygonZone`, circles as exact
  :class:`CircleZone`;
* the return point, the rally points and (in Mission Planner exports) the
  home position are kept as metadata (:class:`FenceInfo` on
  :attr:`GeoZones.fence <cpgplan.airspace.zonefile.GeoZones.fence>`); they change no
  geometry.

An inclusion **circle** cannot be the domain exactly (a domain is a polygon):
it becomes the inscribed regular polygon whose edges lie at most
``circle_tolerance_m`` (default :data:`~cpgplan.airspace.circles.CIRCLE_TOLERANCE_M` = 0.5 m) inside the
circle, never outside it, so the domain stays within the fence.

:func:`parse_fence_items` is the one place for these semantics. It takes
mission-protocol fence items (:class:`FenceItem`: ``MAV_CMD_NAV_FENCE_*``
5000–5004, their params, latitude and longitude in degrees), whether they
were read from a file or downloaded from an autopilot (``MISSION_ITEM_INT``
with ``mission_type`` = fence: :meth:`FenceItem.from_int`). The file readers
only turn their format into items:

* :func:`~cpgplan.airspace.fencefiles.read_qgc_plan`: QGroundControl ``.plan`` (JSON, ``version`` 1,
  ``geoFence.version`` 2; ``geoFence.polygons[i]`` with ``polygon`` =
  ``[[lat, lon], ...]`` and ``inclusion``, ``geoFence.circles[i]`` with
  ``circle.center`` = ``[lat, lon]``, ``circle.radius`` (m) and
  ``inclusion``, optional ``geoFence.breachReturn``, ``rallyPoints.points``);
* :func:`~cpgplan.airspace.fencefiles.read_wpl_fence`: Mission Planner / MAVProxy fence exports in the
  ``QGC WPL 110`` text form (tab-separated rows ``index current frame
  command param1 param2 param3 param4 lat lon alt autocontinue``; a first
  row with command 16 is the home position);
* :func:`~cpgplan.airspace.fencefiles.read_legacy_fence`: the older ArduPilot fence lists, one ``lat
  lon`` per line: the return point, then the polygon, closed (its last
  vertex repeats its first); the polygon is an inclusion fence.

All positions are WGS84 **latitude first** (unlike GeoJSON) and go through
:meth:`GeoOrigin.to_enu` at the origin's altitude, like every other zone
file. Points farther than :data:`FENCE_MAX_RANGE_M` (100 km) from the origin
are refused: a fence is local, and a far one means a wrong origin (or
swapped coordinates). Every fault raises one :class:`ConfigError` naming the
file, the item, row, line or JSON path, and what to do.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import NoReturn, Sequence

import numpy as np
import shapely
from shapely.geometry import Polygon

from cpgplan.airspace.circles import CIRCLE_TOLERANCE_M, inscribed_polygon
from cpgplan.airspace.planar import CircleZone, PolygonZone
from cpgplan.errors import ConfigError
from cpgplan.geodesy import GeoOrigin
from cpgplan.airspace.zonefile import FenceInfo, FencePoint, GeoZones, _show
from cpgplan.airspace.shapecheck import polygon_problem, ring_problem

# -- the mission-protocol vocabulary (MAVLink common.xml) -------------------------------

RETURN_POINT = 5000  #: MAV_CMD_NAV_FENCE_RETURN_POINT
POLYGON_INCLUSION = 5001  #: MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: param1 vertex count, param2 group
POLYGON_EXCLUSION = 5002  #: MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: param1 vertex count
CIRCLE_INCLUSION = 5003  #: MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: param1 radius m, param2 group
CIRCLE_EXCLUSION = 5004  #: MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: param1 radius m
NAV_WAYPOINT = 16  #: MAV_CMD_NAV_WAYPOINT (the home row of Mission Planner exports)
RALLY_POINT = 5100  #: MAV_CMD_NAV_RALLY_POINT

FENCE_COMMANDS = {
    RETURN_POINT: "FENCE_RETURN_POINT",
    POLYGON_INCLUSION: "FENCE_POLYGON_VERTEX_INCLUSION",
    POLYGON_EXCLUSION: "FENCE_POLYGON_VERTEX_EXCLUSION",
    CIRCLE_INCLUSION: "FENCE_CIRCLE_INCLUSION",
    CIRCLE_EXCLUSION: "FENCE_CIRCLE_EXCLUSION",
}
_OTHER_COMMANDS = {NAV_WAYPOINT: "NAV_WAYPOINT", 22: "NAV_TAKEOFF", 21: "NAV_LAND", 20: "NAV_RETURN_TO_LAUNCH",
                   RALLY_POINT: "NAV_RALLY_POINT"}

#: MAV_FRAME values whose x, y are latitude and longitude (the only ones a fence item may use).
GLOBAL_FRAMES = {0: "GLOBAL", 3: "GLOBAL_RELATIVE_ALT", 5: "GLOBAL_INT", 6: "GLOBAL_RELATIVE_ALT_INT",
                 10: "GLOBAL_TERRAIN_ALT", 11: "GLOBAL_TERRAIN_ALT_INT"}

#: Fence points farther than this (m, from the config origin) are refused: a wrong origin.
FENCE_MAX_RANGE_M = 100_000.0
FORMATS = ("mavlink-items", "qgc-plan", "qgc-wpl-110", "ardupilot-legacy")


def command_name(command) -> str:
    """``5001 (FENCE_POLYGON_VERTEX_INCLUSION)``: a command id with its MAVLink name when known."""
    name = FENCE_COMMANDS.get(command) or _OTHER_COMMANDS.get(command)
    return f"{command} ({name})" if name else f"{command}"


@dataclass(frozen=True, slots=True)
class FenceItem:
    """One mission-protocol fence item, as uploaded to or downloaded from an autopilot.

    ``command`` is a MAV_CMD id (5000–5004); ``param1`` … ``param4`` as in
    MAVLink (vertex count and inclusion group for polygon vertices, radius in
    metres and group for circles); ``lat_deg`` / ``lon_deg`` WGS84 degrees.
    ``frame`` is the MAV_FRAME if known (it must then be a global one, see
    :data:`GLOBAL_FRAMES`). ``label`` is how errors name the item
    (``"item 3"``, ``"line 4"``, ``"geoFence.polygons[1].polygon[2]"``);
    empty: ``"item <index in the list>"``.
    """

    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    lat_deg: float
    lon_deg: float
    frame: int | None = None
    label: str = ""

    @classmethod
    def from_int(cls, seq: int, command: int, param1: float, param2: float, param3: float, param4: float,
                 x: int, y: int, frame: int | None = None) -> FenceItem:
        """An item from the fields of a ``MISSION_ITEM_INT`` (``x``, ``y``: latitude, longitude in degE7)."""
        return cls(int(command), float(param1), float(param2), float(param3), float(param4),
                   int(x) / 1e7, int(y) / 1e7, frame, f"item {seq}")


# -- the semantics -------------------------------------------------------------------------


def _fail(source: str, field: str, problem: str) -> NoReturn:
    raise ConfigError(source, field or "(fence)", problem)


def _finite(v) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError, OverflowError):
        return False


_NUMBERED = re.compile(r"^(item|line|row) (\d+)$")
_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")


def _span(labels: Sequence[str]) -> str:
    """``items 1-4`` / ``lines 2-6`` / ``geoFence.polygons[1].polygon``: a run of item labels."""
    a, b = labels[0], labels[-1]
    if a == b:
        return a
    ma, mb = _NUMBERED.match(a), _NUMBERED.match(b)
    if ma and mb and ma.group(1) == mb.group(1):
        return f"{ma.group(1)}s {ma.group(2)}-{mb.group(2)}"
    ma, mb = _INDEXED.match(a), _INDEXED.match(b)
    if ma and mb and ma.group(1) == mb.group(1):
        return ma.group(1)
    return f"{a} to {b}"


def to_local(origin: GeoOrigin, lat_deg, lon_deg) -> np.ndarray:
    """ENU metres (n, 2) of WGS84 points (deg) about ``origin``, at its altitude (the one conversion)."""
    e, n, _ = origin.to_enu(np.asarray(lat_deg, float), np.asarray(lon_deg, float))
    return np.column_stack([np.atleast_1d(e), np.atleast_1d(n)])


def _check_range(source: str, origin: GeoOrigin, labels, lat, lon, xy) -> None:
    d = np.hypot(xy[:, 0], xy[:, 1])
    far = np.flatnonzero(~(d <= FENCE_MAX_RANGE_M))
    if far.size:
        j = int(far[0])
        _fail(source, labels[j], f"fence point ({lat[j]:.7g}, {lon[j]:.7g}) is {d[j] / 1000:.0f} km from the "
                                 f"origin ({origin.lat_deg:g}, {origin.lon_deg:g}); fence points must lie within "
                                 f"{FENCE_MAX_RANGE_M / 1000:.0f} km of it: is [origin] in the configuration the "
                                 "place of this fence? (fence files give latitude first, then longitude)")


def parse_fence_items(items: Sequence[FenceItem], origin: GeoOrigin, source: str = "<fence items>",
                      fmt: str = "mavlink-items", circle_tolerance_m: float = CIRCLE_TOLERANCE_M) -> GeoZones:
    """Domain and zones (ENU m about ``origin``) of a list of fence items.

    * ``5001`` / ``5002`` vertices come in runs: a polygon is ``param1``
      consecutive items of the same command, each with the same ``param1``
      (and, for inclusions, the same group ``param2``); a run shorter than it
      declares, a vertex count that is not a whole number ≥ 3, or a polygon
      that is not a simple ring is an error naming the run's first item;
    * ``5003`` / ``5004``: circles about (lat, lon) of radius ``param1`` m;
    * ``5000``: the return point (at most one), kept in :class:`FenceInfo`;
    * inclusions (polygons, and circles as inscribed polygons within
      ``circle_tolerance_m``) → the domain: their intersection, which must be
      one polygon of positive area; all must be in one inclusion group;
    * exclusions → zones named after their items (``exclusion polygon
      (items 6-9)``).

    Any other command, a non-global ``frame``, a latitude/longitude out of
    range or farther than :data:`FENCE_MAX_RANGE_M` from the origin, or no
    polygon or circle at all is an error. The result carries
    ``fence = FenceInfo(fmt, return point, n_inclusions=...)``.
    """
    items = list(items)
    labels = [it.label or f"item {i}" for i, it in enumerate(items)]
    if not items:
        _fail(source, "(fence)", "holds no fence items; a fence needs at least one polygon (commands 5001/5002, "
                                 "param1 = vertex count) or circle (5003/5004)")
    lat = np.empty(len(items))
    lon = np.empty(len(items))
    for i, (it, lab) in enumerate(zip(items, labels)):
        if isinstance(it.command, bool) or not isinstance(it.command, (int, np.integer)) \
                or int(it.command) not in FENCE_COMMANDS:
            _fail(source, lab, f"command {command_name(it.command)} is not a fence item; a fence holds only "
                               "MAV_CMD_NAV_FENCE_* items: 5000 return point, 5001/5002 inclusion/exclusion "
                               "polygon vertices, 5003/5004 inclusion/exclusion circles")
        if it.frame is not None and it.frame not in GLOBAL_FRAMES:
            _fail(source, lab, f"frame {_show(it.frame)} is not a global frame: a fence item's x, y must be "
                               f"latitude and longitude (frames {', '.join(map(str, GLOBAL_FRAMES))})")
        for name in ("param1", "param2"):
            if not _finite(getattr(it, name)):
                _fail(source, lab, f"{name} must be a finite number, got {_show(getattr(it, name))}")
        if not (_finite(it.lat_deg) and -90.0 <= float(it.lat_deg) <= 90.0):
            _fail(source, lab, f"latitude {_show(it.lat_deg)} is not a number in [-90, 90] "
                               "(fence files give latitude first; are the two swapped?)")
        if not (_finite(it.lon_deg) and -180.0 <= float(it.lon_deg) <= 180.0):
            _fail(source, lab, f"longitude {_show(it.lon_deg)} is not a number in [-180, 180]")
        lat[i], lon[i] = float(it.lat_deg), float(it.lon_deg)

    # Pass 1, what the items say whatever the origin: runs, counts, radii, groups.
    pieces: list[tuple[int, int, int]] = []  # (command, first item, number of items)
    groups: dict[float, str] = {}
    first_return = None
    i = 0
    while i < len(items):
        it, lab = items[i], labels[i]
        cmd = int(it.command)
        if cmd in (POLYGON_INCLUSION, POLYGON_EXCLUSION):
            n = _run_length(source, items, labels, i)
            pieces.append((cmd, i, n))
            if cmd == POLYGON_INCLUSION:
                groups.setdefault(float(it.param2), _span(labels[i:i + n]))
            i += n
            continue
        if cmd in (CIRCLE_INCLUSION, CIRCLE_EXCLUSION):
            if not 0.0 < float(it.param1) <= FENCE_MAX_RANGE_M:
                _fail(source, lab, f"circle radius (param1) must be a number of metres in (0, "
                                   f"{FENCE_MAX_RANGE_M:g}], got {_show(it.param1)}")
            if cmd == CIRCLE_INCLUSION:
                groups.setdefault(float(it.param2), lab)
        elif first_return is not None:  # RETURN_POINT
            _fail(source, lab, f"a second return point (command 5000; the first is {first_return}); "
                               "a fence has at most one: remove one of them")
        else:
            first_return = lab
        pieces.append((cmd, i, 1))
        i += 1
    if all(cmd == RETURN_POINT for cmd, _, _ in pieces):
        _fail(source, "(fence)", "holds no fence polygon or circle (only a return point): there is no airspace "
                                 "in it; add an inclusion polygon (the area to fly in) or give the airspace another way")
    if len(groups) > 1:
        (g0, at0), (g1, at1) = list(groups.items())[:2]
        _fail(source, at1, f"is in inclusion group {g1:g} (param2) but {at0} is in group {g0:g}; several "
                           "inclusion groups (inside all zones of one group, or of another) are not supported: "
                           "put every inclusion zone in group 0, so that the domain is their intersection")

    # Pass 2, geometry in the local frame.
    xy = to_local(origin, lat, lon)
    _check_range(source, origin, labels, lat, lon, xy)
    inclusions: list[tuple[str, Polygon]] = []
    zones: list[PolygonZone] = []
    circles: list[CircleZone] = []
    return_point: FencePoint | None = None
    used_tolerance = None
    for cmd, i, n in pieces:
        lab = labels[i]
        if cmd in (POLYGON_INCLUSION, POLYGON_EXCLUSION):
            run = slice(i, i + n)
            span = _span(labels[run])
            kind = "inclusion" if cmd == POLYGON_INCLUSION else "exclusion"
            problem = ring_problem(xy[run])
            if problem:
                _fail(source, span, f"{kind} polygon of {n} vertices {problem} (in local ENU metres)")
            poly = Polygon(xy[run])
            if cmd == POLYGON_INCLUSION:
                inclusions.append((span, poly))
            else:
                zones.append(PolygonZone(poly, f"exclusion polygon ({span})"))
        elif cmd == CIRCLE_INCLUSION:
            inclusions.append((lab, inscribed_polygon(xy[i, 0], xy[i, 1], float(items[i].param1),
                                                      circle_tolerance_m)))
            used_tolerance = circle_tolerance_m
        elif cmd == CIRCLE_EXCLUSION:
            circles.append(CircleZone(float(xy[i, 0]), float(xy[i, 1]), float(items[i].param1),
                                      f"exclusion circle ({lab})"))
        else:
            return_point = FencePoint(float(lat[i]), float(lon[i]), None, float(xy[i, 0]), float(xy[i, 1]), lab)
    domain = _intersection(source, inclusions) if inclusions else None
    info = FenceInfo(fmt, return_point, n_inclusions=len(inclusions), circle_tolerance_m=used_tolerance)
    return GeoZones(domain, tuple(zones), tuple(circles), (None,) * len(zones), (None,) * len(circles), info)


def _run_length(source: str, items: Sequence[FenceItem], labels: list[str], i: int) -> int:
    """The number of vertices of the polygon starting at item ``i``, once its run is checked whole."""
    it, lab = items[i], labels[i]
    cmd = int(it.command)
    n = _vertex_count(source, it, lab)
    for j in range(1, n):
        k = i + j
        why = None
        if k >= len(items):
            why = f"the fence ends after {labels[k - 1]}"
        elif items[k].command != cmd:
            why = f"{labels[k]} is command {command_name(items[k].command)}"
        elif float(items[k].param1) != float(it.param1):
            why = f"{labels[k]} declares {float(items[k].param1):g} vertices, so it starts another polygon"
        elif cmd == POLYGON_INCLUSION and float(items[k].param2) != float(it.param2):
            _fail(source, labels[k], f"inclusion group (param2) {float(items[k].param2):g} differs from that of "
                                     f"the polygon starting at {lab} ({float(it.param2):g}); every vertex of a "
                                     "polygon carries the same group")
        if why:
            _fail(source, lab, f"polygon starting at {lab} declares {float(n):g} vertices (param1) but holds {j} "
                               f"({_span(labels[i:k])}; {why}); add the missing vertex or set param1 to {j} on "
                               "each of its vertices, or export the fence again from the ground station")
    return n


def _vertex_count(source: str, it: FenceItem, lab: str) -> int:
    p = float(it.param1)
    if not (p.is_integer() and p >= 3):
        _fail(source, lab, f"polygon vertex count (param1) must be a whole number >= 3, got {_show(it.param1)}")
    return int(p)


def _intersection(source: str, inclusions: list[tuple[str, Polygon]]) -> Polygon:
    """The domain: the one inclusion polygon, or the intersection of all of them (one polygon or an error)."""
    if len(inclusions) == 1:
        return inclusions[0][1]
    names = ", ".join(lab for lab, _ in inclusions)
    geom = shapely.intersection_all([p for _, p in inclusions])
    # pieces below 1e-9 of the smallest inclusion are rounding slivers (fences that only touch)
    noise = 1e-9 * min(p.area for _, p in inclusions)
    parts = [g for g in shapely.get_parts(geom) if isinstance(g, Polygon) and g.area > noise]
    if not parts:
        _fail(source, "(fence)", f"the {len(inclusions)} inclusion zones ({names}) have no area in common: the "
                                 "vehicle must be inside all of them, so nowhere may be flown; check that these "
                                 "fences belong together, or remove the ones that do not")
    if len(parts) > 1:
        _fail(source, "(fence)", f"the {len(inclusions)} inclusion zones ({names}) overlap in {len(parts)} separate "
                                 "pieces; the domain must be one polygon: reshape the inclusion fences so that "
                                 "they overlap in one area")
    problem = polygon_problem(parts[0])
    if problem:
        _fail(source, "(fence)", f"the intersection of the inclusion zones ({names}): {problem}")
    return parts[0]


def _with_info(gz: GeoZones, **kw) -> GeoZones:
    return dataclasses.replace(gz, fence=dataclasses.replace(gz.fence, **kw))


def _point(origin: GeoOrigin, lat: float, lon: float, alt, label: str) -> FencePoint:
    e, n = to_local(origin, [lat], [lon])[0]
    return FencePoint(float(lat), float(lon), None if alt is None else float(alt), float(e), float(n), label)


