"""EUROCAE ED-269 UAS geographical zones (JSON) → zones in the local ENU frame.

A small reader for the JSON encoding of ED-269 (``{"UASZoneList": [...]}``),
as published for example by Swiss FOCA. Each ``UASZoneList[i].geometry[j]``
with a ``Polygon`` ``horizontalProjection`` becomes a polygonal no-fly zone
named by the zone's ``name`` (else ``identifier``); ``lowerLimit`` /
``upperLimit`` (in ``uomDimensions``: ``M`` or ``FT``) become its
:class:`~cpgplan.airspace.zonefile.AltitudeBand`, with the vertical references kept.

Every zone is treated as no-fly whatever its ``restriction`` (conservative).
``Circle`` projections are refused with a clear error until their radius unit
is confirmed against the standard.
"""

from __future__ import annotations

from cpgplan.airspace.planar import PolygonZone
from cpgplan.geodesy import GeoOrigin
from cpgplan.airspace.geojson import _Reader
from cpgplan.airspace.zonefile import AltitudeBand, GeoZones, _show, load_json

_UOM_M = {"M": 1.0, "FT": 0.3048}


def read_ed269(path, origin: GeoOrigin) -> GeoZones:
    """Read an ED-269 JSON file into polygon zones (ENU metres about ``origin``) with bands."""
    return parse_ed269(load_json(path), origin, str(path))


def parse_ed269(obj, origin: GeoOrigin, source: str = "<ed-269>") -> GeoZones:
    """Zones from an already-parsed ED-269 value; errors name ``source`` and the JSON path."""
    r = _Reader(source, origin)
    zones = obj.get("UASZoneList") if isinstance(obj, dict) else None
    if not isinstance(zones, list):
        r.fail("UASZoneList", f"missing or not an array: not an ED-269 zone file, got {_show(zones)}")
    for i, z in enumerate(zones):
        at = f"UASZoneList[{i}]"
        if not isinstance(z, dict):
            r.fail(at, f"must be a UASZone object, got {_show(z)}")
        name = z.get("name") or z.get("identifier") or ""
        if not isinstance(name, str):
            r.fail(f"{at}.name", f"must be a string, got {_show(name)}")
        geoms = z.get("geometry")
        if not isinstance(geoms, list) or not geoms:
            r.fail(f"{at}.geometry", f"must be a non-empty array of volumes, got {_show(geoms)}")
        for j, g in enumerate(geoms):
            gat = f"{at}.geometry[{j}]"
            if not isinstance(g, dict):
                r.fail(gat, f"must be an object, got {_show(g)}")
            band = _band(r, g, gat)
            hp = g.get("horizontalProjection")
            hat = f"{gat}.horizontalProjection"
            t = hp.get("type") if isinstance(hp, dict) else None
            if t == "Polygon":
                poly = r.polygon(hp.get("coordinates"), f"{hat}.coordinates")
                r.polygons.append(PolygonZone(poly, name))
                r.polygon_bands.append(band)
            elif t == "Circle":
                r.fail(hat, "Circle projections are not supported yet; convert the zone to a Polygon")
            else:
                r.fail(hat, f'must be an object with "type": "Polygon", got {_show(hp)}')
    return GeoZones(None, tuple(r.polygons), (), tuple(r.polygon_bands), ())


def _band(r: _Reader, g: dict, gat: str) -> AltitudeBand:
    uom = g.get("uomDimensions")
    if uom not in _UOM_M:
        r.fail(f"{gat}.uomDimensions", f'must be "M" or "FT", got {_show(uom)}')
    lims = []
    for key in ("lowerLimit", "upperLimit"):
        v = g.get(key)
        if v is None:
            lims.append(None)
            continue
        if isinstance(v, str):
            try:
                v = float(v)
            except ValueError:
                r.fail(f"{gat}.{key}", f"must be a number (or a numeric string, or null), got {_show(v)}")
        f = r.number(v, f"{gat}.{key}")
        lims.append(f * _UOM_M[uom])
    lo, hi = lims
    if lo is not None and hi is not None and not lo < hi:
        r.fail(f"{gat}.upperLimit", f"must be above lowerLimit ({lo:g} m), got {hi:g} m")
    refs = []
    for key in ("lowerVerticalReference", "upperVerticalReference"):
        v = g.get(key) or ""
        if not isinstance(v, str):
            r.fail(f"{gat}.{key}", f"must be a string, got {_show(v)}")
        refs.append(v)
    return AltitudeBand(lo, hi, refs[0], refs[1])
