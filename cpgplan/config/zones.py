"""The configuration's airspace: domain, zones (inline and from zone files), altitude bands, the soft
zones of those files, and the named queries checked against it (:class:`NamedQuery`).

Geometry is checked before the :class:`~cpgplan.airspace.planar.Airspace` is built, so that an
error names the field rather than the zone's rank.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapely.geometry import Point, Polygon

from cpgplan.airspace.planar import Airspace, CircleZone, PolygonZone, zones_near_domain
from cpgplan.airspace.volumes import Airspace3D
from cpgplan.errors import ConfigError, CpgError
from cpgplan.geodesy import GeoOrigin
from cpgplan.airspace.readers import read_zones
from cpgplan.airspace.zonefile import GeoZones, SoftArea, ZoneInfo
from cpgplan.graph.cost import SoftZone, circle_zone
from cpgplan.poses import Pose2D, Pose3D
from cpgplan.airspace.shapecheck import polygon_problem
from cpgplan.config.spec import _Ctx, _show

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


def _band(z: dict, path: str, ctx: _Ctx):
    f, c = z["floor_m"], z["ceiling_m"]
    if f is None and c is None:
        return None
    if f is not None and c is not None and not f < c:
        ctx.fail(f"{path}.ceiling_m", f"must be greater than floor_m = {f:g}, got {c:g}")
    return (f, c)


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


def _soft_zone(s: SoftArea) -> SoftZone:
    """A zone file's soft zone as a [cost] soft zone (a circle as circle_zone's 256-gon)."""
    z = s.zone
    if isinstance(z, CircleZone):
        return circle_zone(z.east_m, z.north_m, z.radius_m, s.cost_per_m, z.name)
    return SoftZone(z.polygon, s.cost_per_m, z.name)


def _airspace(a: dict, origin: GeoOrigin, cfg: Path, zones_files: tuple, ctx: _Ctx):
    """(Airspace, bands aligned with polygons + circles, the zone files' soft zones as SoftZone s,
    how many zones were dropped as farther than the margin from the domain, a ZoneInfo per zone aligned
    with the bands, the zone files' warning lines)."""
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
    soft: list[SoftArea] = []  # features with cost_per_m: soft zones, for [cost]
    pinfo: list[ZoneInfo] = []  # identifier, restriction, applicability in time (permanent but for ED-318)
    cinfo: list[ZoneInfo] = []
    warnings: list[str] = []  # the zone files' fields read but not applied, one line each

    def take(gz: GeoZones) -> None:
        polygons.extend(gz.polygons)
        circles.extend(gz.circles)
        soft.extend(gz.soft)
        pbands.extend(_geo_band(b) for b in gz.polygon_bands)
        cbands.extend(_geo_band(b) for b in gz.circle_bands)
        infos = gz.infos
        pinfo.extend(infos[:len(gz.polygons)])
        cinfo.extend(infos[len(gz.polygons):])
        warnings.extend(gz.warnings)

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
            take(gz)
    else:
        for i, c in enumerate(a["circle"]):
            circles.append(CircleZone(c["center"][0], c["center"][1], c["radius_m"], c["name"]))
            cinfo.append(ZoneInfo(c["name"], c["name"]))
            cbands.append(_band(c, f"airspace.circle[{i}]", ctx))
        for i, p in enumerate(a["polygon"]):
            polygons.append(PolygonZone(_polygon(p["exterior"], p["holes"], f"airspace.polygon[{i}]", ctx),
                                        p["name"]))
            pinfo.append(ZoneInfo(p["name"], p["name"]))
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
            take(gz)

    if domain is None:
        if a["domain"] is not None:
            domain = _polygon(a["domain"], (), "airspace.domain", ctx)
        elif domain_name is not None:
            at = f"airspace.{dkey}"
            gz = _zones_file(base, domain_name, at, ctx, origin)
            if gz.domain is None:
                ctx.fail(at, f"{domain_name} has no inclusion fence (polygon or circle) to be the domain"
                         if gz.fence is not None else f'{domain_name} has no feature with properties.role = "domain"')
            n_other = gz.n_zones + len(gz.soft)
            if n_other and not zones_files and (base / domain_name).resolve() not in zone_paths:
                what = f"{gz.n_zones} no-fly zone(s)" if not gz.soft else \
                    f"{gz.n_zones} no-fly zone(s) and {len(gz.soft)} soft zone(s)"
                ctx.fail(at, f"{domain_name} also holds {what}, which {dkey} "
                             f"does not read; list the file in airspace.{zname} too so that they are used")
            domain = gz.domain
        else:
            ctx.fail("airspace.domain", "missing; give airspace.domain = [[east_m, north_m], ...] "
                                        f"or airspace.{dname} = FILE (a GeoJSON role=domain feature, or a fence "
                                        "file with an inclusion fence), or a --zones file with a domain")
    # zones wholly outside the domain with their margin (a national file about a small site) change
    # nothing in it; kept, they would slow every clearance and frame the plots
    near_p, near_c = zones_near_domain(domain, polygons, circles, a["margin_m"])
    dropped = int((~near_p).sum() + (~near_c).sum())
    polygons, pbands = [z for z, k in zip(polygons, near_p) if k], [b for b, k in zip(pbands, near_p) if k]
    circles, cbands = [c for c, k in zip(circles, near_c) if k], [b for b, k in zip(cbands, near_c) if k]
    infos = [i for i, k in zip(pinfo, near_p) if k] + [i for i, k in zip(cinfo, near_c) if k]
    try:
        return (Airspace(origin=origin, domain=domain, polygons=tuple(polygons), circles=tuple(circles),
                         margin_m=a["margin_m"]), tuple(pbands + cbands), tuple(_soft_zone(z) for z in soft), dropped,
                tuple(infos), tuple(warnings))
    except CpgError as e:  # the checks above should have caught it; still name the section
        ctx.fail("airspace", str(e))


def _geo_band(b):
    return None if b is None else (b.floor_m, b.ceiling_m)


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
