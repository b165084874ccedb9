"""Planner configuration: one TOML file → a validated :class:`PlannerConfig`.

The schema is data: :data:`~cpgplan.config.schema.SECTIONS` maps each top-level table to a
:class:`~cpgplan.config.spec.Table` of typed :class:`~cpgplan.config.spec.Key` s, so a new section (or key) is added by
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

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from shapely.geometry import Polygon

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from cpgplan.airspace.planar import Airspace
from cpgplan.airspace.volumes import Airspace3D
from cpgplan.arcs.cubic import ArcSettings
from cpgplan.graph.cost import CostSettings, SoftZone, circle_zone
from cpgplan.errors import ConfigError, CpgError
from cpgplan.geodesy import GeoOrigin
from cpgplan.graph.nodes import NodeRules
from cpgplan.airspace.shapecheck import polygon_problem
from cpgplan.graph.sigma import Sigma
from cpgplan.textfile import read_text
from cpgplan.arcs.vertical import VerticalSettings
from cpgplan.config.schema import SCHEMA, SECTIONS
from cpgplan.config.spec import _Ctx, _is_number, _show
from cpgplan.config.zones import NamedQuery, _airspace, _queries

# -- the result ---------------------------------------------------------------------------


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
    far_zones: int = 0  # zones dropped: farther than margin_m from the domain (they cannot touch Δ)
    zone_info: tuple = ()  # a ZoneInfo per zone (identifier, restriction, applicability in UTC), aligned with bands
    zone_warnings: tuple[str, ...] = ()  # the zone files' fields read but not applied, one line each

    @property
    def far_zones_note(self) -> str:
        """One line saying how many zones were dropped and why ("" when none were)."""
        if not self.far_zones:
            return ""
        return (f"dropped {self.far_zones} of {self.far_zones + self.airspace.n_zones} zones: wholly outside the "
                f"domain (farther than margin_m = {self.airspace.margin_m:g} m from it), they cannot touch a path")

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
    ``[airspace]`` domain, nor any ``[airspace]`` table. Features with a ``cost_per_m`` property in
    any zone file (these or ``airspace.zones_files``) are soft zones: they join the ``[cost]``
    table's soft zones instead of becoming no-fly zones. Zones farther than the margin from the domain
    are dropped (counted in ``far_zones``; :attr:`PlannerConfig.far_zones_note` says so).
    """
    path = Path(path)
    ctx = _Ctx(str(path))
    d = SCHEMA.check(read_toml(path), "", ctx)
    origin = GeoOrigin(d["origin"]["lat_deg"], d["origin"]["lon_deg"], d["origin"]["alt_m"])
    a = d["airspace"] if d["airspace"] is not None else SECTIONS["airspace"].spec.check({}, "airspace", ctx)
    airspace, bands, file_soft, far, zone_info, zone_warnings = _airspace(a, origin, path, tuple(zones_files), ctx)
    vertical = _vertical(d["vertical"], ctx) if d["vertical"] is not None else None
    cost = _cost(d["cost"], origin, path, ctx) if d["cost"] is not None else CostSettings()
    if file_soft:  # features with cost_per_m in the zone files: soft zones beside [cost]'s own
        cost = dataclasses.replace(cost, soft_zones=cost.soft_zones + file_soft)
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
        cost=cost,
        far_zones=far,
        zone_info=zone_info,
        zone_warnings=zone_warnings,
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


def _arc_settings(d: dict, ctx: _Ctx) -> ArcSettings:
    if not d:  # an absent [arcs] arrives as {}: fill the defaults
        d = SECTIONS["arcs"].spec.check({}, "arcs", ctx)
    if d["length_segments"] <= d["order"]:
        ctx.fail("arcs.length_segments", f"must be > arcs.order ({d['order']}), got {d['length_segments']}")
    try:
        return ArcSettings(**d)
    except CpgError as e:
        ctx.fail("arcs", str(e))


def _node_rules(n: dict, ctx: _Ctx) -> NodeRules:
    if (n["contour_offset_m"] is None) != (n["contour_spacing_m"] is None):
        given, other = (("contour_offset_m", "contour_spacing_m") if n["contour_offset_m"] is not None
                        else ("contour_spacing_m", "contour_offset_m"))
        ctx.fail(f"nodes.{other}", f"missing; nodes.{given} needs nodes.{other} too")
    if n["grid_spacing_m"] is None and n["contour_offset_m"] is None and not n["explicit"]:
        ctx.fail("nodes", "no node positions: give grid_spacing_m, contour_offset_m with contour_spacing_m, "
                          "or explicit")
    return NodeRules(**n)
