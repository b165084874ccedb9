"""Geofence files → mission-protocol fence items → zones (:func:`cpgplan.airspace.fences.parse_fence_items`).

The file readers only turn their format into :class:`~cpgplan.airspace.fences.FenceItem` s; the
semantics (inclusion, exclusion, the domain) are :mod:`cpgplan.airspace.fences`' alone:

* :func:`read_qgc_plan`: QGroundControl ``.plan`` (JSON);
* :func:`read_wpl_fence`: Mission Planner / MAVProxy exports in the ``QGC WPL 110`` text form;
* :func:`read_legacy_fence`: the older ArduPilot ``lat lon`` fence lists;
* :func:`sniff_text`: which of the two text forms a file is.

The formats are described in :mod:`cpgplan.airspace.fences`. Split from it (issue 17) so that
each module stays under ~400 lines: the semantics there, the file formats here.
"""

from __future__ import annotations

import math

from cpgplan.geodesy import GeoOrigin
from cpgplan.airspace.fences import (CIRCLE_EXCLUSION, CIRCLE_INCLUSION, FENCE_COMMANDS, FENCE_MAX_RANGE_M, NAV_WAYPOINT,
                                    POLYGON_EXCLUSION, POLYGON_INCLUSION, RALLY_POINT, RETURN_POINT, FenceItem, _fail,
                                    _point, _with_info, command_name, parse_fence_items)
from cpgplan.airspace.geojson import _Reader
from cpgplan.airspace.zonefile import FencePoint, GeoZones, _show, load_json
from cpgplan.textfile import read_text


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
