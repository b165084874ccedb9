"""EUROCAE ED-318 (2024) UAS geographical zones (GeoJSON) → zones in the local ENU frame, with when they apply.

ED-318's encoding (the public JSON schemas, UASGeoZones/ED-318) is a GeoJSON FeatureCollection, one
Feature per zone, in WGS84 ``[lon, lat]``; every position goes through :meth:`GeoOrigin.to_enu` as in
:mod:`~cpgplan.airspace.geojson`. Read:

* geometry: ``Polygon``, ``MultiPolygon`` (each part a zone), a ``Point`` with
  ``"extent": {"subType": "Circle", "radius": R}`` (an exact circle; R in **metres** whatever the
  layer's ``uom``: ED-318 4.2.3.1 gives it as a distance in metres along the ellipsoid, kept as metres
  in the local plane), and a ``GeometryCollection`` of those (one zone per member, the same zone's
  volumes);
* ``layer`` (on each geometry): ``lower`` / ``upper`` in ``uom`` (``m``, the default, or ``ft``)
  with ``lowerReference`` / ``upperReference`` (``AGL``, ``AMSL`` or ``WGS84``) → an
  :class:`AltitudeBand` in metres whose ``floor_ref`` / ``ceiling_ref`` keep the reference: an AGL
  limit stays marked AGL for whoever resolves it against the terrain;
* properties: ``identifier`` (required) and ``name`` (the first text) name the zone; ``type`` (the
  restriction: ``PROHIBITED``, ``REQ_AUTHORIZATION``, ``CONDITIONAL``, ``USPACE`` are read as no-fly,
  conservatively; ``NO_RESTRICTION`` zones are left out, one line each); ``limitedApplicability``
  (date-time periods, each with an optional ``schedule`` of daily windows on weekdays, times with
  their UTC offset) → :class:`~cpgplan.airspace.schedule.Applicability`, permanent without it.

Fields cpgplan knows but does not apply (``restrictionConditions``, daylight events, the data set's
validity, ``extendedProperties``), and fields it does not know, give **one line each** in
:attr:`GeoZones.warnings` (file, zone identifier, JSON path, what was done): never a silent default.
A malformed value (a wrong type, a bad date, a missing reference) is a :class:`ConfigError` naming the
file, the zone and the JSON path. A geometry with no area (LineString, MultiPoint, a Point without a
circle extent) is refused: it cannot be avoided as a zone.
"""

from __future__ import annotations

from datetime import time

from cpgplan.airspace.geojson import _Reader
from cpgplan.airspace.planar import CircleZone, PolygonZone
from cpgplan.airspace.schedule import DAY_S, WEEKDAYS, Applicability, DailyWindow, Period, parse_utc
from cpgplan.airspace.zonefile import AltitudeBand, GeoZones, ZoneInfo, _join, _show, load_json
from cpgplan.errors import ConfigError, CpgError
from cpgplan.geodesy import GeoOrigin

RESTRICTIONS = ("PROHIBITED", "REQ_AUTHORIZATION", "CONDITIONAL", "USPACE", "NO_RESTRICTION")
NO_FLY = RESTRICTIONS[:4]  # read as no-fly zones (an authorisation or condition cpgplan cannot check)
REFERENCES = ("AGL", "AMSL", "WGS84")
_UOM_M = {"m": 1.0, "ft": 0.3048}
_EVENTS = {"BMCT": "the beginning of morning civil twilight", "SR": "sunrise", "SS": "sunset",
           "EECT": "the end of evening civil twilight"}
_VARIANTS = ("COMMON", "CUSTOMIZED")
_REASONS = ("AIR_TRAFFIC", "SENSITIVE", "PRIVACY", "POPULATION", "NATURE", "NOISE", "EMERGENCY", "DAR", "OTHER")

# known keys that carry nothing the planner uses (kept out of the warnings: they are read, checked, dropped)
_COLLECTION_KEYS = {"type", "name", "bbox", "metadata", "features"}
_METADATA_KEYS = {"validFrom", "validTo", "issued", "provider", "description", "otherGeoid",
                  "technicalLimitations", "technicalLimitation"}
_FEATURE_KEYS = {"type", "id", "properties", "geometry", "bbox"}
_GEOMETRY_KEYS = {"type", "coordinates", "bbox", "layer", "extent", "geometries"}
_LAYER_KEYS = {"upper", "upperReference", "lower", "lowerReference", "uom"}
_PROPERTY_KEYS = {"identifier", "country", "name", "type", "variant", "restrictionConditions", "region", "reason",
                  "otherReasonInfo", "regulationExemption", "message", "zoneAuthority", "limitedApplicability",
                  "dataSource", "extendedProperties"}
_PERIOD_KEYS = {"startDateTime", "endDateTime", "schedule"}
_DAILY_KEYS = {"day", "startTime", "startEvent", "endTime", "endEvent"}


def read_ed318(path, origin: GeoOrigin) -> GeoZones:
    """Read an ED-318 GeoJSON file into zones (ENU metres about ``origin``) with bands and applicability."""
    return parse_ed318(load_json(path, "an ED-318 GeoJSON FeatureCollection of UAS geographical zones"),
                       origin, str(path))


def parse_ed318(obj, origin: GeoOrigin, source: str = "<ed-318>") -> GeoZones:
    """Zones from an already-parsed ED-318 value; errors and warnings name ``source``."""
    return _ED318(source, origin).read(obj)


class _ED318:
    """One pass over one ED-318 value: zones through the GeoJSON reader's geometry, plus the warnings."""

    def __init__(self, source: str, origin: GeoOrigin):
        self.r = _Reader(source, origin)
        self.source = source
        self.warnings: list[str] = []
        self.polygon_info: list[ZoneInfo] = []
        self.circle_info: list[ZoneInfo] = []
        self.zone = ""  # the identifier of the zone being read, for messages

    # -- messages ------------------------------------------------------------------
    def fail(self, at: str, problem: str):
        where = f"zone {self.zone}: {at}" if self.zone else at
        raise ConfigError(self.source, where, problem)

    def warn(self, at: str, what: str) -> None:
        zone = f"zone {self.zone}: " if self.zone else ""
        self.warnings.append(f"{self.source}: {zone}{at}: {what}")

    def unknown(self, obj: dict, known: set, at: str, kind: str) -> None:
        for k in obj:
            if k not in known:
                self.warn(_join(at, k), f"unknown {kind} field, not read")

    def geo(self, fn, *args):
        """A _Reader geometry call whose ConfigError gets the zone's identifier."""
        try:
            return fn(*args)
        except ConfigError as e:
            raise ConfigError(self.source, f"zone {self.zone}: {e.field}" if self.zone else e.field,
                              e.problem) from None

    def string(self, v, at: str) -> str:
        if not isinstance(v, str):
            self.fail(at, f"must be a string, got {_show(v)}")
        return v

    def array(self, v, at: str) -> list:
        if not isinstance(v, list):
            self.fail(at, f"must be an array, got {_show(v)}")
        return v

    def enum(self, v, allowed, at: str) -> str:
        if v not in allowed:
            self.fail(at, f"must be one of {', '.join(allowed)}, got {_show(v)}")
        return v

    # -- the collection ------------------------------------------------------------
    def read(self, obj) -> GeoZones:
        if not isinstance(obj, dict) or obj.get("type") != "FeatureCollection":
            self.fail("type", 'an ED-318 file must be a GeoJSON object with "type": "FeatureCollection", '
                              f"got {_show(obj.get('type') if isinstance(obj, dict) else obj)}")
        self.unknown(obj, _COLLECTION_KEYS, "", "collection")
        if "metadata" in obj:
            self.metadata(obj["metadata"])
        feats = self.array(obj.get("features"), "features")
        for i, f in enumerate(feats):
            self.zone = ""
            self.feature(f, f"features[{i}]")
        self.zone = ""
        r = self.r
        return GeoZones(None, tuple(r.polygons), tuple(r.circles), tuple(r.polygon_bands), tuple(r.circle_bands),
                        polygon_info=tuple(self.polygon_info), circle_info=tuple(self.circle_info),
                        warnings=tuple(self.warnings))

    def metadata(self, m) -> None:
        if not isinstance(m, dict):
            self.fail("metadata", f"must be an object, got {_show(m)}")
        self.unknown(m, _METADATA_KEYS, "metadata", "metadata")
        for k in ("validFrom", "validTo", "issued"):
            if k in m:
                self.datetime(m[k], f"metadata.{k}")
        if "validFrom" in m or "validTo" in m:
            at = "metadata.validFrom" if "validFrom" in m else "metadata.validTo"
            self.warn(at, "the data set's validity is not applied: its zones are read as given at every time "
                          "(check the file is current)")
        if "otherGeoid" in m:
            self.warn("metadata.otherGeoid", f"AMSL limits refer to geoid {_show(m['otherGeoid'])}, not EGM96; "
                                             "kept marked AMSL, the geoid is not applied")

    def feature(self, f, at: str) -> None:
        if not isinstance(f, dict) or f.get("type") != "Feature":
            self.fail(at, f'must be a GeoJSON Feature (an object with "type": "Feature"), got {_show(f)}')
        pat = f"{at}.properties"
        props = f.get("properties")
        if not isinstance(props, dict):
            self.fail(pat, f"must be an object with the zone's properties (identifier, type, ...), got {_show(props)}")
        ident = props.get("identifier")
        if not isinstance(ident, str) or not ident.strip():
            self.fail(f"{pat}.identifier", f"must be the zone's identifier (a non-empty string), got {_show(ident)}")
        self.zone = ident
        self.unknown(f, _FEATURE_KEYS, at, "feature")
        info = self.properties(props, pat)
        gat = f"{at}.geometry"
        g = f.get("geometry")
        if not isinstance(g, dict):
            self.fail(gat, f"must be a geometry object, got {_show(g)}")
        if info.restriction not in NO_FLY:
            self.warn(f"{pat}.type", f"{info.restriction}: not a restricted zone, left out")
            return
        if g.get("type") == "GeometryCollection":
            self.unknown(g, _GEOMETRY_KEYS, gat, "geometry")
            parts = self.array(g.get("geometries"), f"{gat}.geometries")
            if not parts:
                self.fail(f"{gat}.geometries", "must hold at least one geometry")
            outer = self.band(g["layer"], f"{gat}.layer") if "layer" in g else None  # read once for all members
            for k, part in enumerate(parts):
                pat_k = f"{gat}.geometries[{k}]"
                if not isinstance(part, dict):
                    self.fail(pat_k, f"must be a geometry object, got {_show(part)}")
                if part.get("type") == "GeometryCollection":
                    self.fail(f"{pat_k}.type", "a GeometryCollection inside a GeometryCollection is not supported")
                self.volume(part, pat_k, info, outer)
        else:
            self.volume(g, gat, info)

    # -- properties ----------------------------------------------------------------
    def properties(self, p: dict, pat: str) -> ZoneInfo:
        self.unknown(p, _PROPERTY_KEYS, pat, "zone")
        if "type" not in p:
            self.fail(f"{pat}.type", f"missing: the zone's restriction, one of {', '.join(RESTRICTIONS)}")
        restriction = self.enum(p["type"], RESTRICTIONS, f"{pat}.type")
        if "variant" in p:
            self.enum(p["variant"], _VARIANTS, f"{pat}.variant")
        if "country" in p:
            self.string(p["country"], f"{pat}.country")
        if "region" in p and (isinstance(p["region"], bool) or not isinstance(p["region"], int)):
            self.fail(f"{pat}.region", f"must be an integer, got {_show(p['region'])}")
        for k, r in enumerate(self.array(p.get("reason", []), f"{pat}.reason")):
            self.enum(r, _REASONS, f"{pat}.reason[{k}]")
        if "regulationExemption" in p:
            self.enum(p["regulationExemption"], ("YES", "NO"), f"{pat}.regulationExemption")
        for key in ("otherReasonInfo", "message", "zoneAuthority"):
            if key in p:
                for k, item in enumerate(self.array(p[key], f"{pat}.{key}")):
                    if not isinstance(item, dict):
                        self.fail(f"{pat}.{key}[{k}]", f"must be an object, got {_show(item)}")
        if "restrictionConditions" in p:
            self.string(p["restrictionConditions"], f"{pat}.restrictionConditions")
            self.warn(f"{pat}.restrictionConditions", "not evaluated: the zone is read as no-fly whatever it allows")
        ext = p.get("extendedProperties")
        if ext is not None:
            if not isinstance(ext, dict):
                self.fail(f"{pat}.extendedProperties", f"must be an object, got {_show(ext)}")
            for k in ext:
                self.warn(f"{pat}.extendedProperties.{k}", "extension, not read")
        name = self.name(p.get("name"), f"{pat}.name")
        times = self.applicability(p.get("limitedApplicability"), f"{pat}.limitedApplicability")
        return ZoneInfo(self.zone, name, restriction, times)

    def name(self, v, at: str) -> str:
        """The first text of ED-318's multilingual name (a plain string is taken as it is)."""
        if v is None or isinstance(v, str):
            return v or ""
        for k, t in enumerate(self.array(v, at)):
            if not isinstance(t, dict) or not isinstance(t.get("text", ""), str):
                self.fail(f"{at}[{k}]", f'must be an object {{"text": ..., "lang": ...}}, got {_show(t)}')
        return next((t["text"] for t in v if t.get("text")), "")

    # -- time ----------------------------------------------------------------------
    def datetime(self, v, at: str) -> float:
        try:
            return parse_utc(v)
        except ValueError as e:
            self.fail(at, str(e))

    def applicability(self, v, at: str) -> Applicability:
        if v is None:
            return Applicability()
        periods = []
        for i, tp in enumerate(self.array(v, at)):
            pat = f"{at}[{i}]"
            if not isinstance(tp, dict):
                self.fail(pat, f"must be a time period object, got {_show(tp)}")
            self.unknown(tp, _PERIOD_KEYS, pat, "time period")
            start = self.datetime(tp["startDateTime"], f"{pat}.startDateTime") if "startDateTime" in tp else -float("inf")
            end = self.datetime(tp["endDateTime"], f"{pat}.endDateTime") if "endDateTime" in tp else float("inf")
            if not start < end:
                self.fail(f"{pat}.endDateTime", f"must be after startDateTime ({tp['startDateTime']}), "
                                                f"got {tp['endDateTime']}")
            sched = tp.get("schedule")
            daily = () if sched is None else tuple(
                w for k, d in enumerate(self.array(sched, f"{pat}.schedule")) for w in self.daily(d, f"{pat}.schedule[{k}]"))
            if sched is not None and not daily:
                self.fail(f"{pat}.schedule", "is empty: give at least one daily period, or leave the schedule out "
                                             "(active all through the period)")
            periods.append(Period(start, end, daily))
        return Applicability(tuple(periods))

    def daily(self, d, at: str) -> tuple[DailyWindow, ...]:
        """The window(s) of one daily period: one, or two (its day and the next) when a daylight event,
        not computed here, is replaced by every time it could be."""
        if not isinstance(d, dict):
            self.fail(at, f"must be a daily period object, got {_show(d)}")
        self.unknown(d, _DAILY_KEYS, at, "daily period")
        days = d.get("day")
        days = [days] if isinstance(days, str) else days
        if not isinstance(days, list) or not days:
            self.fail(f"{at}.day", f"must be a non-empty array of {', '.join(WEEKDAYS)}, ANY; got {_show(d.get('day'))}")
        weekdays = set()
        for k, day in enumerate(days):
            self.enum(day, (*WEEKDAYS, "ANY"), f"{at}.day[{k}]")
            weekdays |= set(range(7)) if day == "ANY" else {WEEKDAYS.index(day)}
        clocks, events = {}, {}
        for side in ("start", "end"):
            tk, ek = f"{side}Time", f"{side}Event"
            if tk in d and ek in d:
                self.fail(f"{at}.{ek}", f"give {tk} or {ek}, not both")
            if ek in d:
                events[side] = self.enum(d[ek], tuple(_EVENTS), f"{at}.{ek}")
            elif tk in d:
                clocks[side] = self.clock(d[tk], f"{at}.{tk}", side)
        for side, ev in events.items():
            self.warn(f"{at}.{side}Event", f"{ev} ({_EVENTS[ev]}) is not computed: the window is widened to "
                                           "every time it could be (longer, conservative)")
        if not clocks and not events:
            self.warn(at, "no startTime nor endTime: the whole day, its weekday taken in UTC")
        off = next(iter(clocks.values()))[1] if clocks else 0.0
        s = clocks["start"][0] if "start" in clocks else 0.0
        e = clocks["end"][0] + off - clocks["end"][1] if "end" in clocks else DAY_S  # the end in the start's time
        next_day = frozenset((w + 1) % 7 for w in weekdays)
        if "start" in events and ("end" in events or "end" in clocks):
            # from an unknown time of the day to a time (or event) that may be on the next day
            spans = [(weekdays, 0.0, DAY_S), (next_day, 0.0, e if "end" in clocks else DAY_S)]
        elif "end" in events:
            spans = [(weekdays, s, s + DAY_S)]  # the event may fall any time up to the same time tomorrow
        else:
            spans = [(weekdays, s, e + DAY_S if e <= s else e)]  # ends at or before it starts: the next day
        try:
            return tuple(DailyWindow(frozenset(w), lo, hi, off) for w, lo, hi in spans if hi > lo)
        except CpgError as err:
            self.fail(at, str(err))

    def clock(self, v, at: str, side: str) -> tuple[float, float]:
        """(seconds after local midnight, UTC offset s) of an ED-318 time such as ``16:00:00Z``."""
        if not isinstance(v, str):
            self.fail(at, f"must be a time string like 16:00:00Z, got {_show(v)}")
        s = v.strip()
        s = s[:-1] + "+00:00" if s[-1:] in ("Z", "z") else s
        midnight_end = side == "end" and s.startswith(("24:00:00", "24:00+", "24:00-"))
        try:
            t = time.fromisoformat("00" + s[2:] if midnight_end else s)
        except ValueError:
            self.fail(at, f"is not a time like 16:00:00Z (hh:mm[:ss] and its UTC offset), got {_show(v)}")
        if t.tzinfo is None:
            self.fail(at, f"has no UTC offset: {_show(v)}; write it with Z (UTC) or ±hh:mm, e.g. 16:00:00Z")
        if midnight_end and (t.minute or t.second or t.microsecond):
            self.fail(at, f"24:00 is the only time past 23:59:59, got {_show(v)}")
        secs = DAY_S if midnight_end else t.hour * 3600.0 + t.minute * 60.0 + t.second + t.microsecond * 1e-6
        return secs, t.utcoffset().total_seconds()

    # -- geometry ------------------------------------------------------------------
    def volume(self, g: dict, gat: str, info: ZoneInfo, outer: AltitudeBand | None = None) -> None:
        """One Polygon, MultiPolygon or circle of a zone; ``outer``: the band of its GeometryCollection's
        layer, for a member without a layer of its own."""
        self.unknown(g, _GEOMETRY_KEYS - {"geometries"}, gat, "geometry")
        t = g.get("type")
        band = self.band(g.get("layer"), f"{gat}.layer") if "layer" in g or outer is None else outer
        cat = f"{gat}.coordinates"
        coords = g.get("coordinates")
        r = self.r
        if t == "Polygon":
            polys = [self.geo(r.polygon, coords, cat)]
        elif t == "MultiPolygon":
            if not isinstance(coords, list) or not coords:
                self.fail(cat, f"must be a non-empty array of polygons, got {_show(coords)}")
            polys = [self.geo(r.polygon, c, f"{cat}[{k}]") for k, c in enumerate(coords)]
        elif t == "Point":
            self.circle(g, gat, info, band)
            return
        elif t in ("LineString", "MultiLineString", "MultiPoint"):
            self.fail(f"{gat}.type", f"a {t} has no area, so it cannot be avoided as a zone; give the zone as a "
                                     "Polygon (or a Point with a Circle extent)")
        else:
            self.fail(f"{gat}.type", f"must be Polygon, MultiPolygon, Point (with a Circle extent) or "
                                     f"GeometryCollection, got {_show(t)}")
        if "extent" in g:
            self.warn(f"{gat}.extent", f"only a Point has an extent; ignored on a {t}")
        for p in polys:
            r.polygons.append(PolygonZone(p, info.name or info.identifier))
            r.polygon_bands.append(band)
            self.polygon_info.append(info)

    def circle(self, g: dict, gat: str, info: ZoneInfo, band: AltitudeBand | None) -> None:
        xat = f"{gat}.extent"
        ext = g.get("extent")
        if not isinstance(ext, dict):
            self.fail(xat, 'a Point zone needs "extent": {"subType": "Circle", "radius": R} (R in metres), '
                           f"got {_show(ext)}")
        if ext.get("subType") != "Circle":
            self.fail(f"{xat}.subType", f'must be "Circle", got {_show(ext.get("subType"))}')
        self.unknown(ext, {"subType", "radius"}, xat, "extent")
        radius = self.geo(self.r.number, ext.get("radius"), f"{xat}.radius")
        if not radius > 0:
            self.fail(f"{xat}.radius", f"must be > 0 (metres), got {_show(ext.get('radius'))}")
        cat = f"{gat}.coordinates"
        lon, lat = self.geo(self.r.position, g.get("coordinates"), cat)
        xy = self.geo(self.r.to_local, [lon], [lat], [cat])
        self.r.circles.append(CircleZone(float(xy[0, 0]), float(xy[0, 1]), radius, info.name or info.identifier))
        self.r.circle_bands.append(band)
        self.circle_info.append(info)

    def band(self, layer, at: str) -> AltitudeBand | None:
        if layer is None:
            self.warn(at, "missing: the zone is read at every altitude (no floor, no ceiling)")
            return None
        if not isinstance(layer, dict):
            self.fail(at, f"must be an object (upper, upperReference, lower, lowerReference, uom), got {_show(layer)}")
        self.unknown(layer, _LAYER_KEYS, at, "layer")
        uom = layer.get("uom", "m")
        if uom not in _UOM_M:
            self.fail(f"{at}.uom", f'must be "m" or "ft", got {_show(uom)}')
        lims, refs = [], []
        for key in ("lower", "upper"):
            v = layer.get(key)
            if v is None:
                self.warn(f"{at}.{key}", f"missing: read as {'no floor' if key == 'lower' else 'no ceiling'}")
                lims.append(None)
                refs.append("")
                continue
            lims.append(self.geo(self.r.number, v, f"{at}.{key}") * _UOM_M[uom])
            refs.append(self.enum(layer.get(f"{key}Reference"), REFERENCES, f"{at}.{key}Reference"))
        lo, hi = lims
        if lo is not None and hi is not None and refs[0] == refs[1] and not lo < hi:
            self.fail(f"{at}.upper", f"must be above lower ({lo:g} m {refs[0]}), got {hi:g} m {refs[1]}")
        return AltitudeBand(lo, hi, refs[0], refs[1])
