"""One entry for every zone file cpgplan reads: the format is told by the content (:func:`read_zones`).

The only module that knows all the readers (GeoJSON, ED-269, ED-318, the geofence files); they know
none of each other.
"""

from __future__ import annotations

from cpgplan.airspace import ed269, ed318, fencefiles, geojson
from cpgplan.airspace.zonefile import _ZONES_FILE, GeoZones, _show, looks_like_ed318, parse_json_text
from cpgplan.errors import ConfigError
from cpgplan.geodesy import GeoOrigin
from cpgplan.textfile import read_text


def read_zones(path, origin: GeoOrigin) -> GeoZones:
    """Zones (and the domain, if the file has one) from any airspace file cpgplan reads.

    The format is told by the content, not the file name:

    * text whose first line is ``QGC WPL ...``: a fence export (Mission
      Planner, MAVProxy), :func:`cpgplan.airspace.fencefiles.read_wpl_fence`;
    * lines of two numbers ``lat lon``: a legacy ArduPilot fence list,
      :func:`cpgplan.airspace.fencefiles.read_legacy_fence`;
    * JSON with ``"fileType": "Plan"``: a QGroundControl plan, whose geofence
      is read by :func:`cpgplan.airspace.fencefiles.read_qgc_plan`;
    * JSON with ``UASZoneList``: EUROCAE ED-269 (:mod:`cpgplan.airspace.ed269`);
    * a FeatureCollection whose first feature has ED-318's zone properties (``identifier`` with
      ``zoneAuthority`` or ``variant``): EUROCAE ED-318 (:mod:`cpgplan.airspace.ed318`), whose zones carry
      their applicability in time and whose warnings (fields read but not applied) are in
      :attr:`GeoZones.warnings`;
    * other JSON: GeoJSON.
    """
    src = str(path)
    text = read_text(path)
    if text.strip() and not text.lstrip().startswith(("{", "[")):
        kind = fencefiles.sniff_text(text)
        if kind == "wpl":
            return fencefiles.parse_wpl_fence(text, origin, src)
        if kind == "legacy":
            return fencefiles.parse_legacy_fence(text, origin, src)
        k, line = next((k, s.strip()) for k, s in enumerate(text.splitlines(), 1) if s.strip())
        raise ConfigError(src, f"line {k}", f"starts with {_show(line[:40])}: not an airspace file cpgplan reads "
                                            "(GeoJSON, ED-269, ED-318 or QGroundControl .plan JSON; a 'QGC WPL 110' fence "
                                            "export; or a legacy fence list of 'lat lon' lines)")
    obj = parse_json_text(text, src, _ZONES_FILE)
    if isinstance(obj, dict) and "fileType" in obj and "type" not in obj:
        return fencefiles.parse_qgc_plan(obj, origin, src)
    if isinstance(obj, dict) and "UASZoneList" in obj and "type" not in obj:
        return ed269.parse_ed269(obj, origin, src)
    if looks_like_ed318(obj):
        return ed318.parse_ed318(obj, origin, src)
    return geojson.parse_geojson(obj, origin, src)
