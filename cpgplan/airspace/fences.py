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
  :attr:`GeoZones.fence <cpgplan.airspace.geojson.GeoZones.fence>`); they change no
  geometry.

An inclusion **circle** cannot be the domain exactly (a domain is a polygon):
it becomes the inscribed regular polygon whose edges lie at most
``circle_tolerance_m`` (default :data:`CIRCLE_TOLERANCE_M` = 0.5 m) inside the
circle, never outside it, so the domain stays within the fence.

:func:`parse_fence_items` is the one place for these semantics. It takes
mission-protocol fence items (:class:`FenceItem`: ``MAV_CMD_NAV_FENCE_*``
5000–5004, their params, latitude and longitude in degrees), whether they
were read from a file or downloaded from an autopilot (``MISSION_ITEM_INT``
with ``mission_type`` = fence: :meth:`FenceItem.from_int`). The file readers
only turn their format into items:

* :func:`read_qgc_plan`: QGroundControl ``.plan`` (JSON, ``version`` 1,
  ``geoFence.version`` 2; ``geoFence.polygons[i]`` with ``polygon`` =
  ``[[lat, lon], ...]`` and ``inclusion``, ``geoFence.circles[i]`` with
  ``circle.center`` = ``[lat, lon]``, ``circle.radius`` (m) and
  ``inclusion``, optional ``geoFence.breachReturn``, ``rallyPoints.points``);
* :func:`read_wpl_fence`: Mission Planner / MAVProxy fence exports in the
  ``QGC WPL 110`` text form (tab-separated rows ``index current frame
  command param1 param2 param3 param4 lat lon alt autocontinue``; a first
  row with command 16 is the home position);
* :func:`read_legacy_fence`: the older ArduPilot fence lists, one ``lat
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

from cpgplan.airspace.planar import CircleZone, PolygonZone
from cpgplan.errors import ConfigError
from cpgplan.geodesy import GeoOrigin
from cpgplan.airspace.geojson import GeoZones, _Reader, _show, load_json
from cpgplan.airspace.shapecheck import polygon_problem, ring_problem
from cpgplan.textfile import read_text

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
#: Largest gap (m) between an inclusion circle and the inscribed polygon that replaces it.
CIRCLE_TOLERANCE_M = 0.5
_CIRCLE_MIN_VERTICES = 16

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


@dataclass(frozen=True, slots=True)
class FencePoint:
    """A point kept with a fence: WGS84 degrees, altitude (m, as the file gave it; None if it gave none)
    and the local ENU position (m about the config origin, at the origin's altitude)."""

    lat_deg: float
    lon_deg: float
    alt_m: float | None
    east_m: float
    north_m: float
    label: str = ""


@dataclass(frozen=True, slots=True)
class FenceInfo:
    """What a fence held besides its geometry, and how it was read.

    ``format`` is one of :data:`FORMATS`. ``n_inclusions`` inclusion zones
    were intersected into the domain (0: the fence gives no domain);
    ``circle_tolerance_m`` is set when an inclusion circle was replaced by its
    inscribed polygon. ``skipped`` names the rows of a file that are not fence
    items (mission waypoints in a Mission Planner export) and were left out.
    """

    format: str
    return_point: FencePoint | None = None
    rally_points: tuple[FencePoint, ...] = ()
    home: FencePoint | None = None
    n_inclusions: int = 0
    circle_tolerance_m: float | None = None
    skipped: tuple[str, ...] = ()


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


def inscribed_polygon(east_m: float, north_m: float, radius_m: float,
                      tolerance_m: float = CIRCLE_TOLERANCE_M) -> Polygon:
    """The regular polygon inscribed in a circle (ENU m) whose edges are at most ``tolerance_m`` inside it.

    Its vertices lie on the circle; the gap r·(1 − cos(π/N)) at mid-edge is
    ≤ ``tolerance_m``, with at least 16 vertices.
    """
    c = 1.0 - tolerance_m / radius_m
    n = _CIRCLE_MIN_VERTICES if c <= -1.0 else max(_CIRCLE_MIN_VERTICES, math.ceil(math.pi / math.acos(c)))
    a = np.arange(n) * (2.0 * math.pi / n)
    return Polygon(np.column_stack([east_m + radius_m * np.cos(a), north_m + radius_m * np.sin(a)]))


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


# -- sniffing --------------------------------------------------------------------------------


def _significant_lines(text: str):
    """(line number from 1, stripped text) of the non-blank, non-comment lines."""
    for k, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if s and not s.startswith("#"):
            yield k, s


def _two_floats(s: str) -> tuple[float, float] | None:
    parts = s.split()
    if len(parts) != 2:
        return None
    try:
        return float(parts[0]), float(parts[1])
    except ValueError:
        return None


def sniff_text(text: str) -> str | None:
    """``"wpl"`` (a ``QGC WPL`` header), ``"legacy"`` (the first line is two numbers), or None (JSON or else)."""
    for _, s in _significant_lines(text):
        if s.startswith("QGC WPL"):
            return "wpl"
        return "legacy" if _two_floats(s) is not None else None
    return None


# -- QGroundControl .plan ----------------------------------------------------------------------


def read_qgc_plan(path, origin: GeoOrigin) -> GeoZones:
    """The fence of a QGroundControl ``.plan`` file: domain and zones in ENU m about ``origin``."""
    return parse_qgc_plan(load_json(path, "a QGroundControl .plan (JSON)"), origin, str(path))


def parse_qgc_plan(obj, origin: GeoOrigin, source: str = "<plan>") -> GeoZones:
    """The fence of an already-parsed ``.plan`` value (see :func:`read_qgc_plan`); errors name JSON paths."""
    r = _Reader(source, origin)
    if not isinstance(obj, dict):
        r.fail("(root)", f"must be a JSON object (a QGroundControl .plan), got {_show(obj)}")
    if obj.get("fileType") != "Plan":
        r.fail("fileType", f'must be "Plan" (a QGroundControl plan), got {_show(obj.get("fileType"))}; export the '
                           "fence from QGroundControl as a .plan (Plan view, File, Save)")
    if obj.get("version") != 1 or isinstance(obj.get("version"), bool):
        r.fail("version", f"must be 1 (the QGroundControl .plan format cpgplan reads), got "
                          f"{_show(obj.get('version'))}; save the plan again with QGroundControl 3.2 or later")
    gf = obj.get("geoFence")
    no_fence = ("has no geofence (geoFence.polygons and geoFence.circles are empty): it holds a mission only; "
                "draw the fence in QGroundControl (Plan view, Fence) and save the plan, or give the airspace "
                "in another file")
    if gf is None:
        r.fail("geoFence", no_fence.replace("has no geofence (geoFence.polygons and geoFence.circles are empty)",
                                            "is missing"))
    if not isinstance(gf, dict):
        r.fail("geoFence", f"must be an object, got {_show(gf)}")
    v = gf.get("version")
    if v == 1 and not isinstance(v, bool):
        r.fail("geoFence.version", "is 1, the old QGroundControl fence format (one polygon, no inclusion or "
                                   "exclusion), which QGroundControl itself now ignores; open the plan in a current "
                                   "QGroundControl, draw the fence again and save it (geoFence.version 2)")
    if v != 2 or isinstance(v, bool):
        r.fail("geoFence.version", f"must be 2, got {_show(v)}; save the plan with QGroundControl 3.3 or later")
    polys, circs = (gf.get(k, []) for k in ("polygons", "circles"))
    for key, val in (("polygons", polys), ("circles", circs)):
        if not isinstance(val, list):
            r.fail(f"geoFence.{key}", f"must be an array, got {_show(val)}")
    if not polys and not circs:
        r.fail("geoFence", no_fence)

    items: list[FenceItem] = []
    for i, p in enumerate(polys):
        at = f"geoFence.polygons[{i}]"
        incl = _entry(r, p, at, "polygon")
        ring = p.get("polygon")
        if not isinstance(ring, list) or len(ring) < 3:
            r.fail(f"{at}.polygon", f"must be an array of at least 3 [lat, lon] vertices, got {_show(ring)}")
        cmd = POLYGON_INCLUSION if incl else POLYGON_EXCLUSION
        for k, q in enumerate(ring):
            qa = f"{at}.polygon[{k}]"
            la, lo = _latlon(r, q, qa)
            items.append(FenceItem(cmd, len(ring), 0.0, 0.0, 0.0, la, lo, None, qa))
    for i, c in enumerate(circs):
        at = f"geoFence.circles[{i}]"
        incl = _entry(r, c, at, "circle")
        circle = c.get("circle")
        if not isinstance(circle, dict):
            r.fail(f"{at}.circle", f"must be an object with center [lat, lon] and radius (m), got {_show(circle)}")
        la, lo = _latlon(r, circle.get("center"), f"{at}.circle.center")
        rad = r.number(circle.get("radius"), f"{at}.circle.radius")
        if not 0.0 < rad <= FENCE_MAX_RANGE_M:
            r.fail(f"{at}.circle.radius", f"must be a number of metres in (0, {FENCE_MAX_RANGE_M:g}], got {rad:g}")
        items.append(FenceItem(CIRCLE_INCLUSION if incl else CIRCLE_EXCLUSION, rad, 0.0, 0.0, 0.0, la, lo, None, at))
    if gf.get("breachReturn") is not None:
        la, lo = _latlon(r, gf["breachReturn"], "geoFence.breachReturn")
        items.append(FenceItem(RETURN_POINT, 0.0, 0.0, 0.0, 0.0, la, lo, None, "geoFence.breachReturn"))
    gz = parse_fence_items(items, origin, source, "qgc-plan")
    return _with_info(gz, rally_points=_rally_points(r, obj.get("rallyPoints"), origin))


def _entry(r: _Reader, e, at: str, what: str) -> bool:
    """Check one geoFence polygon/circle entry's object form and version; its ``inclusion``."""
    if not isinstance(e, dict):
        r.fail(at, f"must be an object with inclusion, version and {what}, got {_show(e)}")
    if e.get("version") != 1 or isinstance(e.get("version"), bool):
        extra = (" (a newer QGroundControl circle, e.g. one centred on the vehicle's home, whose centre is not "
                 "in the file)") if what == "circle" and e.get("version") is not None else ""
        r.fail(f"{at}.version", f"must be 1, got {_show(e.get('version'))}{extra}; only fixed {what}s of "
                                "QGroundControl's version-1 fence entries are read")
    if e.get("homeCentered"):
        r.fail(f"{at}.homeCentered", "a circle centred on the vehicle's home cannot be placed before flight; "
                                     "draw it as a fixed circle")
    incl = e.get("inclusion")
    if not isinstance(incl, bool):
        r.fail(f"{at}.inclusion", f"must be true (stay inside) or false (stay outside), got {_show(incl)}")
    return incl


def _latlon(r: _Reader, p, at: str) -> tuple[float, float]:
    if not isinstance(p, list) or len(p) not in (2, 3):
        r.fail(at, f"must be a position [lat, lon] (or [lat, lon, alt]), got {_show(p)}")
    la, lo = (r.number(v, f"{at}[{k}]") for k, v in enumerate(p[:2]))
    if len(p) == 3 and p[2] is not None:
        r.number(p[2], f"{at}[2]")
    if not -90.0 <= la <= 90.0:
        r.fail(at, f"latitude {la:g} is outside [-90, 90] (QGroundControl positions are [lat, lon]; are they swapped?)")
    if not -180.0 <= lo <= 180.0:
        r.fail(at, f"longitude {lo:g} is outside [-180, 180]")
    return la, lo


def _rally_points(r: _Reader, rp, origin: GeoOrigin) -> tuple[FencePoint, ...]:
    if rp is None:
        return ()
    if not isinstance(rp, dict) or not isinstance(rp.get("points", []), list):
        r.fail("rallyPoints", f"must be an object with points = [[lat, lon, alt], ...], got {_show(rp)}")
    out = []
    for k, p in enumerate(rp.get("points", [])):
        at = f"rallyPoints.points[{k}]"
        la, lo = _latlon(r, p, at)
        alt = p[2] if len(p) == 3 else None
        out.append(_point(origin, la, lo, alt, at))
    return tuple(out)


# -- QGC WPL 110 (Mission Planner, MAVProxy) ----------------------------------------------------

_WPL_COLUMNS = ("index", "current", "frame", "command", "param1", "param2", "param3", "param4",
                "latitude", "longitude", "altitude", "autocontinue")


def wpl_rows(text: str, source: str = "<wpl>") -> list[tuple[int, list]]:
    """The rows of a ``QGC WPL 110`` text: ``(line number, [index, current, frame, command,
    param1..4, latitude, longitude, altitude, autocontinue])`` (whole numbers as int), in file
    order; ConfigError naming the line for a bad header, column count or number. Missions and
    fences use the same form (:func:`parse_wpl_fence`, ``companion.preflight``)."""
    lines = list(_significant_lines(text))
    if not lines or not lines[0][1].startswith("QGC WPL"):
        _fail(source, "line 1", "must be the header 'QGC WPL 110' (a Mission Planner / MAVProxy waypoint file)")
    k0, header = lines[0]
    if header.split() != ["QGC", "WPL", "110"]:
        _fail(source, f"line {k0}", f"header {header!r}: only 'QGC WPL 110' files are read")
    rows = []
    for k, s in lines[1:]:
        cols = s.split("\t") if s.count("\t") == len(_WPL_COLUMNS) - 1 else s.split()
        if len(cols) != len(_WPL_COLUMNS):
            _fail(source, f"line {k}", f"has {len(cols)} columns, expected {len(_WPL_COLUMNS)} tab-separated "
                                       f"({' '.join(_WPL_COLUMNS)})")
        vals = []
        for name, c in zip(_WPL_COLUMNS, cols):
            try:
                vals.append(int(c) if name in ("index", "current", "frame", "command", "autocontinue") else float(c))
            except ValueError:
                kind = "a whole number" if name in ("index", "current", "frame", "command", "autocontinue") \
                    else "a number"
                _fail(source, f"line {k}", f"column {name} must be {kind}, got {c!r}")
        rows.append((k, vals))
    return rows


def read_wpl_fence(path, origin: GeoOrigin) -> GeoZones:
    """A fence saved as ``QGC WPL 110`` text (Mission Planner, MAVProxy): domain and zones in ENU m."""
    return parse_wpl_fence(read_text(path), origin, str(path))


def parse_wpl_fence(text: str, origin: GeoOrigin, source: str = "<wpl>") -> GeoZones:
    """The fence in ``QGC WPL 110`` text (see :func:`read_wpl_fence`); errors name lines and items.

    Row 0 with command 16 (Mission Planner's home row) is kept as
    ``FenceInfo.home``; 5100 rows are rally points; other non-fence rows
    (mission commands) before or after the fence items are left out and listed
    in ``FenceInfo.skipped``; one between fence items is an error. Item
    indices must count up from the first row by one.
    """
    rows = wpl_rows(text, source)
    if not rows:
        _fail(source, "file", "holds no items after its header: no fence in it")
    for (k, v), (_, prev) in zip(rows[1:], rows[:-1]):
        if v[0] != prev[0] + 1:
            _fail(source, f"line {k}", f"item index {v[0]} follows {prev[0]}: a row is missing or out of order; "
                                       "export the fence again")

    home = None
    rally: list[FencePoint] = []
    skipped: list[tuple[int, str]] = []  # (position in rows, description)
    fence_rows: list[int] = []
    for pos, (k, v) in enumerate(rows):
        index, _, frame, cmd, p1, p2, p3, p4, la, lo, alt, _ = v
        label = f"item {index}"
        if pos == 0 and cmd == NAV_WAYPOINT:
            home = _wpl_point(source, origin, la, lo, alt, f"{label} (home)")
        elif cmd == RALLY_POINT:
            rally.append(_wpl_point(source, origin, la, lo, alt, label))
            skipped.append((pos, None))
        elif cmd in FENCE_COMMANDS:
            fence_rows.append(pos)
        else:
            skipped.append((pos, f"{label}: command {command_name(cmd)}"))
    if not fence_rows:
        _fail(source, "file", "holds no fence items (commands 5000-5004): it is a mission or rally file, not a "
                              "fence; save the fence itself (Mission Planner: Plan, FENCE in the drop-down, Save File)")
    for pos, _ in skipped:
        if fence_rows[0] < pos < fence_rows[-1]:
            k, v = rows[pos]
            _fail(source, f"item {v[0]}", f"command {command_name(v[3])} (line {k}) lies between fence items; a "
                                          "fence file holds only fence items (commands 5000-5004) after its home row: "
                                          "remove it or export the fence again")
    items = []
    for pos in fence_rows:
        _, v = rows[pos]
        index, _, frame, cmd, p1, p2, p3, p4, la, lo, _, _ = v
        items.append(FenceItem(cmd, p1, p2, p3, p4, la, lo, frame, f"item {index}"))
    gz = parse_fence_items(items, origin, source, "qgc-wpl-110")
    return _with_info(gz, home=home, rally_points=tuple(rally), skipped=tuple(d for _, d in skipped if d))


def _wpl_point(source, origin, la, lo, alt, label) -> FencePoint:
    if not (math.isfinite(la) and math.isfinite(lo) and -90 <= la <= 90 and -180 <= lo <= 180):
        _fail(source, label, f"position ({la:g}, {lo:g}) is not a latitude in [-90, 90] and a longitude in "
                             "[-180, 180]")
    return _point(origin, la, lo, alt, label)


# -- legacy ArduPilot lists --------------------------------------------------------------------


def read_legacy_fence(path, origin: GeoOrigin) -> GeoZones:
    """A legacy ArduPilot fence list (``lat lon`` lines: return point, then the closed polygon) → the domain."""
    return parse_legacy_fence(read_text(path), origin, str(path))


def parse_legacy_fence(text: str, origin: GeoOrigin, source: str = "<fence>") -> GeoZones:
    """The inclusion polygon of a legacy fence list (see :func:`read_legacy_fence`); errors name lines.

    Blank lines and ``#`` comments are skipped. The first point is the return
    point; the polygon's last point must repeat its first (the second line),
    which is how these files are written; an open list is refused (its first
    point might be a vertex, not a return point).
    """
    pts = []
    for k, s in _significant_lines(text):
        ll = _two_floats(s)
        if ll is None:
            _fail(source, f"line {k}", f"expected 'lat lon' (two numbers, latitude first), got {s[:60]!r}")
        pts.append((k, ll))
    if len(pts) < 5:
        _fail(source, "file", f"holds {len(pts)} point(s); a legacy fence list is the return point, then a polygon "
                              "of at least 3 vertices closed by repeating its first vertex (at least 5 lines)")
    (k_first, first), (k_last, last) = pts[1], pts[-1]
    if first != last:
        _fail(source, f"line {k_last}", f"the polygon is not closed: its last point {last[0]:g} {last[1]:g} must "
                                        f"repeat its first (line {k_first}: {first[0]:g} {first[1]:g}; line "
                                        f"{pts[0][0]} is the return point); add the closing point, and the return "
                                        "point first if the file has none")
    verts = pts[1:-1]
    items = [FenceItem(RETURN_POINT, 0.0, 0.0, 0.0, 0.0, pts[0][1][0], pts[0][1][1], None, f"line {pts[0][0]}")]
    items += [FenceItem(POLYGON_INCLUSION, len(verts), 0.0, 0.0, 0.0, la, lo, None, f"line {k}")
              for k, (la, lo) in verts]
    return parse_fence_items(items, origin, source, "ardupilot-legacy")
