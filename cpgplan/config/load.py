"""Planner configuration: one TOML file → a validated :class:`PlannerConfig`.

The schema is data: :data:`SECTIONS` maps each top-level table to a
:class:`Table` of typed :class:`Key` s, so a new section (or key) is added by
declaring it, and the one validator walks it. Unknown keys are rejected at
every level; every missing or mistyped value raises
:class:`~cpgplan.errors.ConfigError` naming the file and the dotted field,
with 0-based indices for arrays::

    configs/x.toml: airspace.circle[1].radius_m: must be a number > 0, got -5

Geometry (rings, polygons, the domain) and the example queries are checked
before the :class:`~cpgplan.airspace.planar.Airspace` is built, so that the error
names the field rather than the zone's rank.

Units: positions are local ENU metres about ``[origin]``; query headings are
compass degrees (from north, clockwise), converted by
:meth:`Pose2D.from_compass`.
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
from shapely.geometry import Point, Polygon

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone
from cpgplan.airspace.volumes import Airspace3D
from cpgplan.arcs.cubic import ArcSettings
from cpgplan.graph.cost import CostSettings, SoftZone, circle_zone
from cpgplan.errors import ConfigError, CpgError
from cpgplan.geodesy import GeoOrigin
from cpgplan.airspace.readers import read_zones
from cpgplan.airspace.zonefile import GeoZones
from cpgplan.graph.nodes import NodeRules
from cpgplan.poses import Pose2D, Pose3D
from cpgplan.airspace.shapecheck import polygon_problem, ring_problem
from cpgplan.graph.sigma import Sigma
from cpgplan.textfile import read_text
from cpgplan.arcs.vertical import PROFILES, VerticalSettings

# -- the result ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class NamedQuery:
    """An example planning request from the ``[[query]]`` tables."""

    name: str
    start: Pose2D | Pose3D
    goal: Pose2D | Pose3D
    via: tuple = ()  # intermediate Pose3D waypoints (3-D configs only)

    @property
    def poses(self) -> tuple:
        return (self.start, *self.via, self.goal)


@dataclass(frozen=True)
class PlannerConfig:
    """Everything a build or a query needs, validated."""

    path: Path
    airspace: Airspace
    nodes: NodeRules
    sigma: Sigma
    arcs: ArcSettings
    queries: tuple[NamedQuery, ...] = ()
    companion: dict = field(default_factory=dict)  # [companion], passed through unvalidated
    vertical: VerticalSettings | None = None  # [vertical]: a 3-D graph
    bands: tuple = ()  # (floor_m, ceiling_m) or None per zone, aligned with polygons + circles
    cost: CostSettings = field(default_factory=CostSettings)  # [cost]: the weights besides length

    @property
    def origin(self) -> GeoOrigin:
        return self.airspace.origin

    @property
    def dims(self) -> int:
        return 3 if self.vertical is not None else 2

    @property
    def airspace3d(self) -> Airspace3D:
        """The 3-D airspace (zone bands, the [vertical] altitude limits); 3-D configs only."""
        if self.vertical is None:
            raise CpgError(f"{self.path}: no [vertical] section: this is a 2-D configuration")
        return Airspace3D(self.airspace, self.bands, self.vertical.floor_m, self.vertical.ceiling_m)


# -- the schema language ------------------------------------------------------------------

_MISSING = object()


class _Ctx:
    """Where errors go: the file being validated."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, field: str, problem: str) -> NoReturn:
        raise ConfigError(self.source, field or "(top level)", problem)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _show(v, limit: int = 60) -> str:
    """A value as it would look in TOML (strings double-quoted), shortened."""
    if isinstance(v, bool):
        s = "true" if v else "false"
    elif isinstance(v, str):
        s = '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    elif isinstance(v, dict):
        s = "a table {" + ", ".join(map(str, v)) + "}"
    elif isinstance(v, list):
        s = "[" + ", ".join(_show(x, limit) for x in v[:8]) + (", ..." if len(v) > 8 else "") + "]"
    else:
        s = repr(v)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class Spec:
    """A value type: ``what`` reads after "must be", ``check`` returns the converted value."""

    what = "a value"

    def check(self, v, path: str, ctx: _Ctx):
        raise NotImplementedError


class Num(Spec):
    """A finite real number within optional bounds; returns float."""

    def __init__(self, lo=None, hi=None, lo_open=False, hi_open=False):
        self.lo, self.hi, self.lo_open, self.hi_open = lo, hi, lo_open, hi_open
        if lo is not None and hi is not None:
            self.what = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        elif lo is not None:
            self.what = f"a number {'>' if lo_open else '>='} {lo:g}"
        elif hi is not None:
            self.what = f"a number {'<' if hi_open else '<='} {hi:g}"
        else:
            self.what = "a finite number"

    def ok(self, f: float) -> bool:
        if not math.isfinite(f):
            return False
        if self.lo is not None and not (f > self.lo if self.lo_open else f >= self.lo):
            return False
        return self.hi is None or (f < self.hi if self.hi_open else f <= self.hi)

    def check(self, v, path, ctx):
        if not _is_number(v) or not self.ok(float(v)):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return float(v)


class Int(Spec):
    """An integer (not a float, not a boolean) >= ``lo`` (and <= ``hi``)."""

    def __init__(self, lo=None, hi=None):
        self.lo, self.hi = lo, hi
        if lo is not None and hi is not None:
            self.what = f"an integer >= {lo} and <= {hi}"
        else:
            self.what = "an integer" + (f" >= {lo}" if lo is not None else "")

    def check(self, v, path, ctx):
        if (not isinstance(v, int) or isinstance(v, bool) or (self.lo is not None and v < self.lo)
                or (self.hi is not None and v > self.hi)):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return v


class Str(Spec):
    what = "a string"

    def check(self, v, path, ctx):
        if not isinstance(v, str):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return v


class Vec(Spec):
    """A fixed-length array of finite numbers, e.g. ``[east_m, north_m]``; returns a tuple of floats."""

    def __init__(self, *names: str):
        self.names = names
        self.what = f"[{', '.join(names)}] ({len(names)} finite numbers)"

    def check(self, v, path, ctx):
        if not isinstance(v, list) or len(v) != len(self.names) or not all(
                _is_number(x) and math.isfinite(x) for x in v):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return tuple(float(x) for x in v)


class ListOf(Spec):
    """An array whose items all match ``item``; returns a tuple."""

    def __init__(self, item: Spec, what: str, min_len: int = 0):
        self.item, self.what, self.min_len = item, what, min_len

    def check(self, v, path, ctx):
        if not isinstance(v, list):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        if len(v) < self.min_len:
            ctx.fail(path, f"must be {self.what}, got only {len(v)}")
        return tuple(self.item.check(x, f"{path}[{i}]", ctx) for i, x in enumerate(v))


class Ring(Spec):
    """A polygon ring in ENU metres, closed or not: >= 3 distinct vertices, simple, positive area."""

    what = "a list of at least 3 [east_m, north_m] points"
    _point = Vec("east_m", "north_m")

    def check(self, v, path, ctx):
        if not isinstance(v, list):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        pts = tuple(self._point.check(p, f"{path}[{i}]", ctx) for i, p in enumerate(v))
        problem = ring_problem(np.asarray(pts, float).reshape(-1, 2))
        if problem:
            ctx.fail(path, problem)
        return pts


class PoseVec(Spec):
    """[east_m, north_m, heading_deg] or, for 3-D configs, [east_m, north_m, up_m, heading_deg]."""

    what = "[east_m, north_m, heading_deg] or [east_m, north_m, up_m, heading_deg] (finite numbers)"

    def check(self, v, path, ctx):
        if not isinstance(v, list) or len(v) not in (3, 4) or not all(_is_number(x) and math.isfinite(x) for x in v):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return tuple(float(x) for x in v)


class OneOf(Spec):
    """One of a fixed set of strings."""

    def __init__(self, *choices: str):
        self.choices = choices
        self.what = "one of " + ", ".join(f'"{c}"' for c in choices)

    def check(self, v, path, ctx):
        if v not in self.choices:
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return v


@dataclass(frozen=True)
class Key:
    """One key of a table: its type, whether it is required, its default and a hint."""

    spec: Spec
    required: bool = False
    default: Any = None


class Table(Spec):
    """A TOML table with declared keys; unknown keys are an error; returns a dict with defaults filled."""

    def __init__(self, keys: dict[str, Key], what: str = "a table"):
        self.keys, self.what = keys, what

    def check(self, v, path, ctx):
        if not isinstance(v, dict):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        for k in v:
            if k not in self.keys:
                ctx.fail(_join(path, k), f"unknown key; allowed {'in ' + path if path else 'at the top level'}: "
                                         + ", ".join(self.keys))
        out = {}
        for k, key in self.keys.items():
            p = _join(path, k)
            if k in v:
                out[k] = key.spec.check(v[k], p, ctx)
            elif key.required:
                ctx.fail(p, f"missing; must be {key.spec.what}")
            else:
                out[k] = copy.deepcopy(key.default)
        return out


class TableArray(Spec):
    """An array of tables (``[[name]]`` in TOML); returns a tuple of dicts."""

    def __init__(self, table: Table, header: str):
        self.table, self.header = table, header
        self.what = f"an array of tables ([[{header}]])"

    def check(self, v, path, ctx):
        if not isinstance(v, list):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return tuple(self.table.check(t, f"{path}[{i}]", ctx) for i, t in enumerate(v))


class AnyTable(Spec):
    """A table whose content another component validates; returned as a plain (deep-copied) dict."""

    what = "a table"

    def check(self, v, path, ctx):
        if not isinstance(v, dict):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return copy.deepcopy(v)


# -- the schema ---------------------------------------------------------------------------

_XY = Vec("east_m", "north_m")
_POSE = PoseVec()
_BAND = {"floor_m": Key(Num()), "ceiling_m": Key(Num())}  # altitude band, m above the origin's altitude
_FILES = ListOf(Str(), "a list of file names (relative to this file)")

SECTIONS: dict[str, Key] = {
    "origin": Key(Table({
        "lat_deg": Key(Num(-90, 90), required=True),
        "lon_deg": Key(Num(-180, 180), required=True),
        "alt_m": Key(Num(), default=0.0),
    }, "a table with lat_deg, lon_deg and optionally alt_m"), required=True),
    "airspace": Key(Table({
        "margin_m": Key(Num(0), default=0.0),
        "domain": Key(Ring()),
        # Airspace files (GeoJSON, ED-269, QGroundControl .plan, QGC WPL 110 or legacy fences; see
        # cpgplan.airspace.readers.read_zones): domain_geojson / zones_geojson are the older names of the same keys.
        "domain_file": Key(Str()),
        "domain_geojson": Key(Str()),
        "zones_files": Key(_FILES),
        "zones_geojson": Key(_FILES),
        "circle": Key(TableArray(Table({
            "name": Key(Str(), default=""),
            "center": Key(_XY, required=True),
            "radius_m": Key(Num(0, lo_open=True), required=True),
            **_BAND,
        }), "airspace.circle"), default=()),
        "polygon": Key(TableArray(Table({
            "name": Key(Str(), default=""),
            "exterior": Key(Ring(), required=True),
            "holes": Key(ListOf(Ring(), "a list of rings"), default=()),
            **_BAND,
        }), "airspace.polygon"), default=()),
    })),  # optional: a --zones fence file can give the whole airspace
    "nodes": Key(Table({
        "directions": Key(Int(1), required=True),
        "grid_spacing_m": Key(Num(0, lo_open=True)),
        "contour_offset_m": Key(Num(0)),
        "contour_spacing_m": Key(Num(0, lo_open=True)),
        "explicit": Key(ListOf(_XY, "a list of [east_m, north_m] points"), default=()),
        "min_separation_m": Key(Num(0), default=0.0),
        "compat_distance_m": Key(Num(0), default=0.0),
    }), required=True),
    "sigma": Key(Table({
        "max_chord_m": Key(Num(0, lo_open=True), required=True),
        "max_turn_deg": Key(Num(0, 180, lo_open=True), default=70.0),
        "tangent_margin_deg": Key(Num(0, 90, hi_open=True), default=10.0),
    }), required=True),
    "arcs": Key(Table({  # see cpgplan.arcs.cubic.ArcSettings (units in the names)
        "order": Key(Int(3, 10), default=3),
        "min_radius_m": Key(Num(0), default=0.0),
        "curvature_samples": Key(Int(2)),  # default: 3 * order
        "obstacle_samples": Key(Int(1), default=16),
        "length_segments": Key(Int(4), default=32),
        "curvature_margin": Key(Num(0, 1, hi_open=True), default=0.02),
        "side_pad_m": Key(Num(0), default=10.0),
        "side_zones": Key(Int(0, 4), default=2),
        "qp_eps": Key(Num(0, 1, lo_open=True, hi_open=True), default=1e-4),
        "qp_max_iter": Key(Int(1), default=4000),
    }), default={}),
    "query": Key(TableArray(Table({
        "name": Key(Str()),
        "from": Key(_POSE, required=True),
        "to": Key(_POSE, required=True),
        "via": Key(ListOf(_POSE, "a list of [east_m, north_m, up_m, heading_deg] waypoints"), default=()),
    }), "query"), default=()),
    # A 3-D graph (Sec. V.C): altitude layers, climb/descent limit, vertical profile.
    "vertical": Key(Table({
        "layers_m": Key(ListOf(Num(), "a list of altitudes (m above the origin's altitude)", min_len=1)),
        "floor_m": Key(Num()),
        "ceiling_m": Key(Num()),
        "count": Key(Int(1)),
        "spacing_m": Key(Num(0, lo_open=True)),
        "max_climb_deg": Key(Num(0, 90, lo_open=True, hi_open=True), default=4.0),
        "profile": Key(OneOf(*PROFILES), default="cubic"),
        "min_alt_m": Key(Num()),
        "max_alt_m": Key(Num()),
    })),
    # The paper's general cost (eq. 5), cpgplan.graph.cost: the weights besides length (all optional).
    "cost": Key(Table({
        "length_per_m": Key(Num(0, lo_open=True), default=1.0),
        "proximity_m": Key(Num(0), default=0.0),  # penalty where the clearance to hard zones is below this
        "proximity_per_m": Key(Num(0), default=0.0),  # ... reaching this per metre at zero clearance
        "climb_per_m": Key(Num(0), default=0.0),  # 3-D: per metre of ascent
        "preferred_band_m": Key(ListOf(Num(), "[lo, hi]: m above the origin's altitude", min_len=2)),  # 3-D
        "outside_band_per_m": Key(Num(0), default=0.0),  # 3-D: per metre flown outside preferred_band_m
        "zones_files": Key(_FILES, default=()),  # GeoJSON soft zones: features with a cost_per_m property
        "circle": Key(TableArray(Table({
            "name": Key(Str(), default=""),
            "center": Key(_XY, required=True),
            "radius_m": Key(Num(0, lo_open=True), required=True),
            "cost_per_m": Key(Num(0), required=True),
        }), "cost.circle"), default=()),
        "polygon": Key(TableArray(Table({
            "name": Key(Str(), default=""),
            "exterior": Key(Ring(), required=True),
            "holes": Key(ListOf(Ring(), "a list of rings"), default=()),
            "cost_per_m": Key(Num(0), required=True),
        }), "cost.polygon"), default=()),
    })),
    # Defined by the companion package; only its being a table is checked here.
    "companion": Key(AnyTable(), default={}),
}

SCHEMA = Table(SECTIONS)


# -- loading ------------------------------------------------------------------------------

_TOML_POS = re.compile(r"\s*\(at line (\d+), column (\d+)\)\s*$")
_TOML_END = re.compile(r"\s*\(at end of document\)\s*$")


def read_toml(path) -> dict:
    """The TOML document in ``path``; a syntax error becomes ConfigError on ``line L, column C``."""
    text = read_text(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = str(e)
        m = _TOML_POS.search(msg)
        if m:
            where, msg = f"line {m.group(1)}, column {m.group(2)}", msg[: m.start()]
        elif _TOML_END.search(msg):
            where, msg = "end of file", msg[: _TOML_END.search(msg).start()]
        else:
            where = "file"
        raise ConfigError(str(path), where, f"TOML syntax error: {msg}") from None


def load_config(path, zones_files=()) -> PlannerConfig:
    """Read and validate a planner TOML file.

    ``zones_files`` (the CLI's repeatable ``--zones FILE``, relative to the
    working directory) replace the configuration's zones (``circle``,
    ``polygon`` and ``airspace.zones_files``) with those of the given files,
    and its domain too when one of them has one (a ``role = "domain"``
    feature, or a geofence's inclusion zones): then the configuration needs no
    ``[airspace]`` domain, nor any ``[airspace]`` table.
    """
    path = Path(path)
    ctx = _Ctx(str(path))
    d = SCHEMA.check(read_toml(path), "", ctx)
    origin = GeoOrigin(d["origin"]["lat_deg"], d["origin"]["lon_deg"], d["origin"]["alt_m"])
    a = d["airspace"] if d["airspace"] is not None else SECTIONS["airspace"].spec.check({}, "airspace", ctx)
    airspace, bands = _airspace(a, origin, path, tuple(zones_files), ctx)
    vertical = _vertical(d["vertical"], ctx) if d["vertical"] is not None else None
    a3 = None
    if vertical is not None:
        try:
            a3 = Airspace3D(airspace, bands, vertical.floor_m, vertical.ceiling_m)
        except CpgError as e:
            ctx.fail("vertical", str(e))
    return PlannerConfig(
        path=path,
        airspace=airspace,
        nodes=_node_rules(d["nodes"], ctx),
        sigma=Sigma(**d["sigma"]),
        arcs=_arc_settings(d["arcs"], ctx),
        queries=_queries(d["query"], airspace, ctx, a3),
        companion=d["companion"],
        vertical=vertical,
        bands=bands,
        cost=_cost(d["cost"], origin, path, ctx) if d["cost"] is not None else CostSettings(),
    )


def _cost(c: dict, origin: GeoOrigin, cfg: Path, ctx: _Ctx) -> CostSettings:
    """The [cost] table: its soft zones from the config and from GeoJSON files (cpgplan.graph.cost)."""
    zones = [SoftZone(Polygon(p["exterior"], p["holes"]), p["cost_per_m"], p["name"]) for p in c["polygon"]]
    zones += [circle_zone(*ci["center"], ci["radius_m"], ci["cost_per_m"], ci["name"]) for ci in c["circle"]]
    for i, name in enumerate(c["zones_files"]):
        zones += soft_zones_file(cfg.parent / name, origin, f"cost.zones_files[{i}]", ctx)
    for i, z in enumerate(zones):
        problem = polygon_problem(z.polygon)
        if problem:
            ctx.fail(f"cost soft zone {z.name or i}", problem)
    if (c["proximity_m"] > 0) != (c["proximity_per_m"] > 0) and c["proximity_per_m"] > 0:
        ctx.fail("cost.proximity_m", "must be > 0 when cost.proximity_per_m is: the clearance (m) below which it applies")
    band = c["preferred_band_m"]
    if band is not None and (len(band) != 2 or not band[0] < band[1]):
        ctx.fail("cost.preferred_band_m", f"must be [lo, hi] with lo < hi (m above the origin's altitude), got {band}")
    if c["outside_band_per_m"] > 0 and band is None:
        ctx.fail("cost.preferred_band_m", "missing: cost.outside_band_per_m needs the band, [lo, hi] m")
    return CostSettings(c["length_per_m"], tuple(zones), c["proximity_m"], c["proximity_per_m"], c["climb_per_m"],
                        None if band is None else (float(band[0]), float(band[1])), c["outside_band_per_m"])


def soft_zones_file(path: Path, origin: GeoOrigin, at: str, ctx: _Ctx) -> list:
    """Soft zones of a GeoJSON file: Polygon / MultiPolygon features (a Point with radius_m: a circle)
    with a numeric ``cost_per_m`` >= 0 in their properties; a feature with a ``role`` is refused
    (a soft zone is neither a domain nor a no-fly zone)."""
    from cpgplan.airspace.zonefile import load_json

    if not path.is_file():
        ctx.fail(at, f"no such file {path}")
    doc = load_json(path)
    feats = doc.get("features") if isinstance(doc, dict) and doc.get("type") == "FeatureCollection" else \
        [doc] if isinstance(doc, dict) and doc.get("type") == "Feature" else None
    if feats is None:
        ctx.fail(at, f"{path}: expected a GeoJSON Feature or FeatureCollection")
    out = []
    for k, f in enumerate(feats):
        fp = f"{path}: features[{k}]"
        props = f.get("properties") or {} if isinstance(f, dict) else {}
        geom = f.get("geometry") if isinstance(f, dict) else None
        if "role" in props:
            ctx.fail(f"{fp}.properties.role", "a soft zone has a cost_per_m and no role (roles are for no-fly zones "
                                               "and the domain, in [airspace] files)")
        cost = props.get("cost_per_m")
        if not _is_number(cost) or not math.isfinite(float(cost)) or float(cost) < 0:
            ctx.fail(f"{fp}.properties.cost_per_m", f"must be a number >= 0, got {_show(cost)}")
        if not isinstance(geom, dict):
            ctx.fail(f"{fp}.geometry", "missing")
        name = str(props.get("name", ""))
        kind, coords = geom.get("type"), geom.get("coordinates")

        def ring(r, where):
            try:
                a = np.asarray(r, float)[:, :2]
            except (TypeError, ValueError):
                ctx.fail(where, "must be a list of [lon, lat] positions")
            e, n, _ = origin.to_enu(a[:, 1], a[:, 0])
            return np.column_stack([e, n])

        if kind == "Polygon":
            out.append(SoftZone(Polygon(ring(coords[0], f"{fp}.geometry"), [ring(h, f"{fp}.geometry") for h in coords[1:]]),
                                float(cost), name))
        elif kind == "MultiPolygon":
            out += [SoftZone(Polygon(ring(p[0], f"{fp}.geometry"), [ring(h, f"{fp}.geometry") for h in p[1:]]),
                             float(cost), name) for p in coords]
        elif kind == "Point" and _is_number(props.get("radius_m")) and float(props["radius_m"]) > 0:
            e, n = ring([coords], f"{fp}.geometry")[0]
            out.append(circle_zone(float(e), float(n), float(props["radius_m"]), float(cost), name))
        else:
            ctx.fail(f"{fp}.geometry.type", f"a soft zone is a Polygon, a MultiPolygon or a Point with radius_m, "
                                            f"got {_show(kind)}")
    return out


def _vertical(v: dict, ctx: _Ctx) -> VerticalSettings:
    kw = {"max_climb_deg": v["max_climb_deg"], "profile": v["profile"], "min_alt_m": v["min_alt_m"],
          "max_alt_m": v["max_alt_m"]}
    try:
        if v["layers_m"] is not None:
            for k in ("floor_m", "ceiling_m", "count", "spacing_m"):
                if v[k] is not None:
                    ctx.fail(f"vertical.{k}", "give either vertical.layers_m or floor_m/ceiling_m with count or "
                                              "spacing_m, not both")
            return VerticalSettings(tuple(v["layers_m"]), **kw)
        if v["floor_m"] is None or v["ceiling_m"] is None:
            ctx.fail("vertical.layers_m", "missing; give layers_m = [...] or floor_m, ceiling_m and count "
                                          "(or spacing_m)")
        if not v["floor_m"] < v["ceiling_m"] and (v["count"] or 0) != 1:
            ctx.fail("vertical.ceiling_m", f"must be above vertical.floor_m = {v['floor_m']:g}")
        if (v["count"] is None) == (v["spacing_m"] is None):
            ctx.fail("vertical.count", "give exactly one of vertical.count and vertical.spacing_m")
        return VerticalSettings.from_range(v["floor_m"], v["ceiling_m"], v["count"], v["spacing_m"], **kw)
    except CpgError as e:
        if isinstance(e, ConfigError):
            raise
        ctx.fail("vertical", str(e).removeprefix("vertical: "))


def _band(z: dict, path: str, ctx: _Ctx):
    f, c = z["floor_m"], z["ceiling_m"]
    if f is None and c is None:
        return None
    if f is not None and c is not None and not f < c:
        ctx.fail(f"{path}.ceiling_m", f"must be greater than floor_m = {f:g}, got {c:g}")
    return (f, c)


def _arc_settings(d: dict, ctx: _Ctx) -> ArcSettings:
    if not d:  # an absent [arcs] arrives as {}: fill the defaults
        d = SECTIONS["arcs"].spec.check({}, "arcs", ctx)
    if d["length_segments"] <= d["order"]:
        ctx.fail("arcs.length_segments", f"must be > arcs.order ({d['order']}), got {d['length_segments']}")
    try:
        return ArcSettings(**d)
    except CpgError as e:
        ctx.fail("arcs", str(e))


def _polygon(ext, holes, path: str, ctx: _Ctx) -> Polygon:
    poly = Polygon(ext, list(holes))
    problem = polygon_problem(poly)
    if problem:
        ctx.fail(path, problem)
    return poly


def _zones_file(base: Path, name: str, path: str, ctx: _Ctx, origin: GeoOrigin) -> GeoZones:
    f = base / name  # an absolute name stays absolute
    if not f.is_file():
        ctx.fail(path, f"no such file: {f} (relative paths are relative to the configuration file)")
    return read_zones(f, origin)


def _file_key(a: dict, new: str, old: str, ctx: _Ctx) -> str | None:
    """Which of two names of one key the configuration used (None: neither); both is an error."""
    if a[new] is not None and a[old] is not None:
        ctx.fail(f"airspace.{old}", f"give either airspace.{new} or airspace.{old} (its older name), not both")
    return new if a[new] is not None else old if a[old] is not None else None


def _domain_source(gz: GeoZones) -> str:
    """How a zones file gives a domain, for messages."""
    return "an inclusion fence (a domain)" if gz.fence is not None else "a role=domain feature"


def _airspace(a: dict, origin: GeoOrigin, cfg: Path, zones_files: tuple, ctx: _Ctx) -> Airspace:
    base = cfg.parent
    dkey = _file_key(a, "domain_file", "domain_geojson", ctx)
    zkey = _file_key(a, "zones_files", "zones_geojson", ctx)
    # messages name the keys in the family (old or new names) the configuration uses
    dname = dkey or ("domain_geojson" if zkey == "zones_geojson" else "domain_file")
    zname = zkey or ("zones_geojson" if dkey == "domain_geojson" else "zones_files")
    domain_name = a[dkey] if dkey else None
    zone_names = a[zkey] if zkey else ()
    if a["domain"] is not None and domain_name is not None:
        ctx.fail(f"airspace.{dkey}", f"give either airspace.domain or airspace.{dkey}, not both")

    polygons: list[PolygonZone] = []
    circles: list[CircleZone] = []
    pbands: list = []
    cbands: list = []
    domain: Polygon | None = None
    if zones_files:
        # --zones replaces every zone of the configuration, and its domain if a file has one.
        domain_from = None
        for zf in zones_files:
            gz = read_zones(zf, origin)
            if gz.domain is not None:
                if domain is not None:
                    raise ConfigError(str(zf), "(fence)" if gz.fence is not None else "features",
                                      f"has {_domain_source(gz)}, and so has {domain_from}; "
                                                          "give the domain in one --zones file only")
                domain, domain_from = gz.domain, zf
            polygons += gz.polygons
            circles += gz.circles
            pbands += [_geo_band(b) for b in gz.polygon_bands]
            cbands += [_geo_band(b) for b in gz.circle_bands]
    else:
        for i, c in enumerate(a["circle"]):
            circles.append(CircleZone(c["center"][0], c["center"][1], c["radius_m"], c["name"]))
            cbands.append(_band(c, f"airspace.circle[{i}]", ctx))
        for i, p in enumerate(a["polygon"]):
            polygons.append(PolygonZone(_polygon(p["exterior"], p["holes"], f"airspace.polygon[{i}]", ctx),
                                        p["name"]))
            pbands.append(_band(p, f"airspace.polygon[{i}]", ctx))
        domain_file = (base / domain_name).resolve() if domain_name is not None else None
        zone_paths = set()
        for i, name in enumerate(zone_names):
            at = f"airspace.{zkey}[{i}]"
            gz = _zones_file(base, name, at, ctx, origin)
            zone_paths.add((base / name).resolve())
            if gz.domain is not None and (base / name).resolve() != domain_file:
                ctx.fail(at, f"{name} has {_domain_source(gz)}; name it in airspace.{dname} too "
                             f"to use it as the domain ({zkey} only adds zones)")
            polygons += gz.polygons
            circles += gz.circles
            pbands += [_geo_band(b) for b in gz.polygon_bands]
            cbands += [_geo_band(b) for b in gz.circle_bands]

    if domain is None:
        if a["domain"] is not None:
            domain = _polygon(a["domain"], (), "airspace.domain", ctx)
        elif domain_name is not None:
            at = f"airspace.{dkey}"
            gz = _zones_file(base, domain_name, at, ctx, origin)
            if gz.domain is None:
                ctx.fail(at, f"{domain_name} has no inclusion fence (polygon or circle) to be the domain"
                         if gz.fence is not None else f'{domain_name} has no feature with properties.role = "domain"')
            if gz.n_zones and not zones_files and (base / domain_name).resolve() not in zone_paths:
                ctx.fail(at, f"{domain_name} also holds {gz.n_zones} no-fly zone(s), which {dkey} "
                             f"does not read; list the file in airspace.{zname} too so that they are used")
            domain = gz.domain
        else:
            ctx.fail("airspace.domain", "missing; give airspace.domain = [[east_m, north_m], ...] "
                                        f"or airspace.{dname} = FILE (a GeoJSON role=domain feature, or a fence "
                                        "file with an inclusion fence), or a --zones file with a domain")
    try:
        return (Airspace(origin=origin, domain=domain, polygons=tuple(polygons), circles=tuple(circles),
                         margin_m=a["margin_m"]), tuple(pbands + cbands))
    except CpgError as e:  # the checks above should have caught it; still name the section
        ctx.fail("airspace", str(e))


def _geo_band(b):
    return None if b is None else (b.floor_m, b.ceiling_m)


def _node_rules(n: dict, ctx: _Ctx) -> NodeRules:
    if (n["contour_offset_m"] is None) != (n["contour_spacing_m"] is None):
        given, other = (("contour_offset_m", "contour_spacing_m") if n["contour_offset_m"] is not None
                        else ("contour_spacing_m", "contour_offset_m"))
        ctx.fail(f"nodes.{other}", f"missing; nodes.{given} needs nodes.{other} too")
    if n["grid_spacing_m"] is None and n["contour_offset_m"] is None and not n["explicit"]:
        ctx.fail("nodes", "no node positions: give grid_spacing_m, contour_offset_m with contour_spacing_m, "
                          "or explicit")
    return NodeRules(**n)


def _why_blocked(airspace: Airspace, xy: np.ndarray) -> str:
    p = Point(*xy)
    if not airspace.domain.contains(p):
        return "outside the domain" if not airspace.domain.touches(p) else "on the domain boundary"
    m = airspace.margin_m
    within = f" (inflated by margin_m = {m:g} m)" if m > 0 else ""
    for z in airspace.polygons:
        if z.polygon.distance(p) <= m:
            return f"inside no-fly zone {z.name!r}{within}" if z.name else f"inside a no-fly polygon{within}"
    for c in airspace.circles:
        if math.hypot(xy[0] - c.east_m, xy[1] - c.north_m) <= c.radius_m + m:
            return f"inside no-fly zone {c.name!r}{within}" if c.name else f"inside a no-fly circle{within}"
    return "not in free airspace"


def _queries(qs: tuple, airspace: Airspace, ctx: _Ctx, a3: Airspace3D | None = None) -> tuple[NamedQuery, ...]:
    out, seen = [], {}
    n_pose = 3 if a3 is None else 4
    form = "[east_m, north_m, heading_deg]" if a3 is None else "[east_m, north_m, up_m, heading_deg]"
    for i, q in enumerate(qs):
        name = q["name"] if q["name"] is not None else f"query[{i}]"
        if name in seen:
            ctx.fail(f"query[{i}].name", f"duplicate name {_show(name)} (also query[{seen[name]}])")
        seen[name] = i
        if q["via"] and a3 is None:
            ctx.fail(f"query[{i}].via", "waypoints need a 3-D configuration (a [vertical] section)")
        poses = {}
        items = [("from", "start", q["from"]), ("to", "goal", q["to"])]
        items += [(f"via[{k}]", "waypoint", p) for k, p in enumerate(q["via"])]
        for key, what, p in items:
            if len(p) != n_pose:
                ctx.fail(f"query[{i}].{key}", f"must be {form} in a {n_pose - 1}-D configuration, got {_show(list(p))}")
            xy = np.array([p[0], p[1]])
            if a3 is None:
                e, n, hdg = p
                if not airspace.clearance(xy[None, :])[0] > 0.0:
                    ctx.fail(f"query[{i}].{key}", f"{what} ({e:g}, {n:g}) is {_why_blocked(airspace, xy)}")
                poses[key] = Pose2D.from_compass(e, n, hdg)
            else:
                e, n, up, hdg = p
                if not a3.clearance_3d(np.array([[e, n, up]]))[0] > 0.0:
                    ctx.fail(f"query[{i}].{key}", f"{what} ({e:g}, {n:g}, {up:g}) is outside the altitude limits, "
                                                  "in a zone at that altitude, or outside the domain")
                poses[key] = Pose3D.from_compass(e, n, up, hdg)
        via = tuple(poses[f"via[{k}]"] for k in range(len(q["via"])))
        out.append(NamedQuery(name, poses["from"], poses["to"], via))
    return tuple(out)
