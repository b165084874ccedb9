"""What every zone-file reader returns, and the JSON helpers they share.

:class:`GeoZones` (zones, domain, altitude bands and, for a geofence, :class:`FenceInfo`) is the
result of :func:`cpgplan.airspace.readers.read_zones` and of each format's reader
(:mod:`~cpgplan.airspace.geojson`, :mod:`~cpgplan.airspace.ed269`, :mod:`~cpgplan.airspace.fences`
and :mod:`~cpgplan.airspace.fencefiles`). It lives here, below all of them, so that no reader
imports another reader's module for it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from shapely.geometry import Polygon

from cpgplan.airspace.planar import CircleZone, PolygonZone
from cpgplan.airspace.schedule import PERMANENT, Applicability
from cpgplan.errors import ConfigError
from cpgplan.textfile import read_text


@dataclass(frozen=True, slots=True)
class AltitudeBand:
    """Vertical extent of a zone, metres; None = unbounded. ``*_ref`` is the datum if the file gave one."""

    floor_m: float | None = None
    ceiling_m: float | None = None
    floor_ref: str = ""
    ceiling_ref: str = ""


@dataclass(frozen=True, slots=True)
class SoftArea:
    """A soft zone read from a file: ``zone`` (ENU m) may be flown through at ``cost_per_m`` (cost units
    per metre inside, :mod:`cpgplan.graph.cost`); it forbids nothing."""

    zone: PolygonZone | CircleZone
    cost_per_m: float


@dataclass(frozen=True, slots=True)
class ZoneInfo:
    """What a zone file says of one zone besides its shape and band (an ED-318 zone's properties).

    ``identifier``: the file's identifier of the zone (one zone may have several volumes, each a
    polygon or circle with the same info); ``restriction``: its type as the file gave it (ED-318
    ``PROHIBITED``, ``REQ_AUTHORIZATION``, ...; "" when the format has none); ``applicability``: when it
    is active (UTC, :mod:`cpgplan.airspace.schedule`).
    """

    identifier: str = ""
    name: str = ""
    restriction: str = ""
    applicability: Applicability = PERMANENT


@dataclass(frozen=True, slots=True)
class GeoZones:
    """Zones (and optionally the domain) read from one file, in local ENU metres.

    ``polygon_bands[i]`` belongs to ``polygons[i]`` and ``circle_bands[j]`` to
    ``circles[j]`` (None when the file gave no altitude band). ``fence`` is
    set when the file was a geofence (:mod:`cpgplan.airspace.fences`): its format,
    return point, rally points; the domain is then its inclusion zone(s). ``soft``: the
    file's soft zones (GeoJSON features with ``cost_per_m``), which are not no-fly zones.
    ``polygon_info[i]`` / ``circle_info[j]``: the zone's identifier, restriction and applicability in
    time, from the readers that have them (ED-318); empty for the others, whose zones are permanent
    (:attr:`infos` fills them in). ``warnings``: one line per field the reader knew but did not apply
    or did not know (``file: zone ID: json.path: what was done``), for the caller to print.
    """

    domain: Polygon | None = None
    polygons: tuple[PolygonZone, ...] = ()
    circles: tuple[CircleZone, ...] = ()
    polygon_bands: tuple[AltitudeBand | None, ...] = ()
    circle_bands: tuple[AltitudeBand | None, ...] = ()
    fence: FenceInfo | None = None
    soft: tuple[SoftArea, ...] = ()
    polygon_info: tuple[ZoneInfo, ...] = ()
    circle_info: tuple[ZoneInfo, ...] = ()
    warnings: tuple[str, ...] = ()

    @property
    def infos(self) -> tuple[ZoneInfo, ...]:
        """A :class:`ZoneInfo` per zone, aligned with ``polygons + circles`` (polygons first); a reader
        that gave none gives permanent zones identified by their names."""
        pi = self.polygon_info or tuple(ZoneInfo(z.name, z.name) for z in self.polygons)
        ci = self.circle_info or tuple(ZoneInfo(c.name, c.name) for c in self.circles)
        return pi + ci

    @property
    def bands(self) -> tuple[AltitudeBand | None, ...]:
        """Bands aligned with ``polygons + circles`` (polygons first)."""
        return self.polygon_bands + self.circle_bands

    @property
    def n_zones(self) -> int:
        """No-fly zones (the soft ones not counted)."""
        return len(self.polygons) + len(self.circles)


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


# -- JSON ---------------------------------------------------------------------------------
_GEOJSON_FILE = "a GeoJSON FeatureCollection, Feature or geometry"
_ZONES_FILE = ("an airspace file (GeoJSON, ED-269, ED-318, a QGroundControl .plan, a 'QGC WPL 110' fence export or a "
               "legacy fence list)")


def load_json(path, what: str = _GEOJSON_FILE):
    """The JSON value in ``path``; ConfigError (with line/column) if it is not JSON. ``what``: the expected content."""
    return parse_json_text(read_text(path), str(path), what)


def parse_json_text(text: str, src: str, what: str = _GEOJSON_FILE):
    """The JSON value of ``text`` (the content of file ``src``); ConfigError with line/column if it is not JSON."""
    if not text.strip():
        raise ConfigError(src, "file", f"is empty; expected {what}")
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(src, f"line {e.lineno}, column {e.colno}", f"invalid JSON: {e.msg}") from None
    except RecursionError:
        raise ConfigError(src, "file", "JSON is nested too deeply") from None


def looks_like_ed318(obj) -> bool:
    """True for a FeatureCollection whose first feature has ED-318's zone properties (``identifier``
    and ``zoneAuthority`` or ``variant``, required by its schema and foreign to plain GeoJSON zones)."""
    if not isinstance(obj, dict) or obj.get("type") != "FeatureCollection":
        return False
    feats = obj.get("features")
    first = feats[0] if isinstance(feats, list) and feats else None
    props = first.get("properties") if isinstance(first, dict) else None
    return isinstance(props, dict) and "identifier" in props and ("zoneAuthority" in props or "variant" in props)


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _show(v, limit: int = 60) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    try:
        s = json.dumps(v, allow_nan=True)
    except (TypeError, ValueError, RecursionError):
        s = repr(v)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _json_type(v) -> str:
    return {dict: "object", list: "array", str: "string", bool: "boolean", type(None): "null"}.get(
        type(v), "number")
