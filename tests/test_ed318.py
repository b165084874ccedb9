"""The EUROCAE ED-318 reader (cpgplan.airspace.ed318): the sample's zones, limits and schedules, its
circle against shapely, one warning line per field it does not apply, errors that name the field.

``tests/data/ed318_sample.json`` was written for these tests from the public ED-318 JSON schemas
(UASGeoZones/ED-318: Schema_GeoZones, Schema_GeoZoneProperties, Schema_GeoZoneTimePeriod,
Schema_LayeredGeoJSON): four fictitious zones near Toulouse using every construct the reader reads
(a Polygon, a GeometryCollection of two layers, a Point with a Circle extent, a NO_RESTRICTION zone;
limits in m and ft against AGL, AMSL and WGS84; a weekday schedule and one across midnight at
UTC+02:00; a one-evening period). It is not real airspace. It validates against those schemas
(Draft 7) but for their ``time`` format check, which the schema repository's own examples
(``16:00:00Z``) fail alike. The values asserted below are stated here, read off the sample by hand.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import pymap3d
import pytest
from shapely.geometry import Point

from cpgplan.airspace.ed318 import parse_ed318, read_ed318
from cpgplan.airspace.geojson import parse_geojson
from cpgplan.airspace.readers import read_zones
from cpgplan.airspace.zonefile import AltitudeBand
from cpgplan.errors import ConfigError
from cpgplan.geodesy import GeoOrigin

SAMPLE = Path(__file__).parent / "data" / "ed318_sample.json"
ORIGIN = GeoOrigin(43.6, 1.44, 150.0)
FT = 0.3048


def _utc(text: str) -> float:
    from datetime import datetime
    return datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()


def _sample() -> dict:
    return json.loads(SAMPLE.read_text(encoding="utf-8"))


def test_the_sample_reads_with_its_zones_and_limits():
    for z in (read_ed318(SAMPLE, ORIGIN), read_zones(SAMPLE, ORIGIN)):
        assert [p.name for p in z.polygons] == ["Hospital helipad", "Stadium", "Stadium"]
        assert [c.name for c in z.circles] == ["Fireworks"]
        assert [(i.identifier, i.restriction) for i in z.infos] == [
            ("TLS0001", "PROHIBITED"), ("TLS0002", "REQ_AUTHORIZATION"), ("TLS0002", "REQ_AUTHORIZATION"),
            ("TLS0003", "PROHIBITED")]
        assert z.polygon_bands == (
            AltitudeBand(0.0, 120.0, "AGL", "AGL"),
            AltitudeBand(0.0, 150.0, "AGL", "AMSL"),
            AltitudeBand(pytest.approx(500 * FT), pytest.approx(1000 * FT), "AMSL", "WGS84"))
        assert z.circle_bands == (AltitudeBand(0.0, pytest.approx(200 * FT), "AGL", "AGL"),)
        assert z.domain is None and not z.soft


def test_the_sample_vertices_are_where_pymap3d_puts_them():
    z = read_ed318(SAMPLE, ORIGIN)
    e, n, _ = pymap3d.geodetic2enu(43.595, 1.430, ORIGIN.alt_m, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    x, y = z.polygons[0].polygon.exterior.coords[0]
    assert (x, y) == (pytest.approx(e, abs=1e-6), pytest.approx(n, abs=1e-6))


def test_the_sample_schedules():
    z = read_ed318(SAMPLE, ORIGIN)
    helipad, stadium, _, fireworks = (i.applicability for i in z.infos)
    assert helipad.permanent and helipad.active_at(_utc("1999-01-01T00:00:00Z"))
    # weekdays 08:00-18:00Z from 2025-06-01 to 2025-10-01; Saturdays 22:00-02:00 at UTC+02:00
    expect = {"2025-06-02T10:00:00Z": True,    # Monday
              "2025-06-02T18:00:00Z": False,   # Monday, the end is out
              "2025-05-30T10:00:00Z": False,   # a Friday before the period
              "2025-06-07T10:00:00Z": False,   # Saturday daytime
              "2025-06-07T19:59:59Z": False,   # Saturday 21:59:59 at +02:00
              "2025-06-07T20:00:00Z": True,    # Saturday 22:00 at +02:00
              "2025-06-07T23:59:59Z": True,    # Sunday 01:59:59 at +02:00
              "2025-06-08T00:00:00Z": False,   # Sunday 02:00 at +02:00
              "2025-10-01T10:00:00Z": False}   # a Wednesday after the period
    assert {t: stadium.active_at(_utc(t)) for t in expect} == expect
    assert fireworks.active_at(_utc("2025-07-14T20:00:00Z")) and not fireworks.active_at(_utc("2025-07-14T23:30:00Z"))
    iv = fireworks.active_intervals(_utc("2025-07-14T00:00:00Z"), _utc("2025-07-15T00:00:00Z"))
    assert iv.tolist() == [[_utc("2025-07-14T19:00:00Z"), _utc("2025-07-14T23:30:00Z")]]


def test_a_circle_zone_is_the_radius_in_metres_about_its_centre():
    z = read_ed318(SAMPLE, ORIGIN)
    c = z.circles[0]
    e, n, _ = pymap3d.geodetic2enu(43.590, 1.450, ORIGIN.alt_m, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    assert (c.east_m, c.north_m) == (pytest.approx(e, abs=1e-6), pytest.approx(n, abs=1e-6))
    disc = Point(c.east_m, c.north_m).buffer(c.radius_m, quad_segs=512)  # the layer is in ft; the radius is m
    assert disc.area == pytest.approx(math.pi * 500.0 ** 2, rel=1e-4)


def test_fields_not_applied_give_one_line_each():
    z = read_ed318(SAMPLE, ORIGIN)
    src = str(SAMPLE)
    assert z.warnings == (
        f"{src}: metadata.validFrom: the data set's validity is not applied: its zones are read as given at "
        "every time (check the file is current)",
        f"{src}: zone TLS0002: features[1].properties.extendedProperties.colour: extension, not read",
        f"{src}: zone TLS0004: features[3].properties.type: NO_RESTRICTION: not a restricted zone, left out")


def test_unknown_fields_give_exactly_one_line_each():
    obj = _sample()
    obj["title"] = "x"
    f = obj["features"][1]
    f["style"] = {}
    f["properties"]["colour"] = "red"
    f["geometry"]["geometries"][0]["layer"]["surface"] = "SFC"
    tp = f["properties"]["limitedApplicability"][0]
    tp["timeZone"] = "Europe/Paris"
    tp["schedule"][0]["holidays"] = True
    del tp["schedule"][1]["startTime"]
    tp["schedule"][1]["startEvent"] = "SS"
    f["properties"]["restrictionConditions"] = "MTOM < 250 g"
    z = parse_ed318(obj, ORIGIN, "f.json")
    new = [w for w in z.warnings if w not in set(read_ed318(SAMPLE, ORIGIN).warnings)
           and "extendedProperties" not in w and "validFrom" not in w and "NO_RESTRICTION" not in w]
    at = "features[1]"
    fields = ["title", f"{at}.style", f"{at}.properties.colour",
              f"{at}.properties.restrictionConditions",
              f"{at}.properties.limitedApplicability[0].timeZone",
              f"{at}.properties.limitedApplicability[0].schedule[0].holidays",
              f"{at}.properties.limitedApplicability[0].schedule[1].startEvent",
              f"{at}.geometry.geometries[0].layer.surface"]
    assert len(new) == len(fields), new
    for field in fields:
        lines = [w for w in new if f": {field}: " in w]
        assert len(lines) == 1, (field, new)
        assert lines[0].startswith("f.json: ") and ("zone TLS0002: " in lines[0]) == (field != "title")
    # a sunset start is not computed: the window starts at 00:00 of its day instead (longer)
    sat = z.infos[1].applicability
    assert sat.active_at(_utc("2025-06-07T01:00:00Z")) and sat.active_at(_utc("2025-06-07T23:00:00Z"))


def _set(obj, path, value):
    *head, last = path
    for k in head:
        obj = obj[k]
    if value is KeyError:
        del obj[last]
    else:
        obj[last] = value


P1 = ["features", 1, "properties"]
LA = [*P1, "limitedApplicability", 0]
G2 = ["features", 2, "geometry"]


@pytest.mark.parametrize("path, value, zone, field", [
    ([*LA, "startDateTime"], "2025-13-01T00:00:00Z", "TLS0002", "limitedApplicability[0].startDateTime"),
    ([*LA, "startDateTime"], "2025-06-01T00:00:00", "TLS0002", "limitedApplicability[0].startDateTime"),
    ([*LA, "endDateTime"], "2025-05-01T00:00:00Z", "TLS0002", "limitedApplicability[0].endDateTime"),
    ([*LA, "schedule", 0, "day", 0], "MONDAY", "TLS0002", "schedule[0].day[0]"),
    ([*LA, "schedule", 0, "startTime"], 8, "TLS0002", "schedule[0].startTime"),
    ([*LA, "schedule", 0, "startTime"], "25:00:00Z", "TLS0002", "schedule[0].startTime"),
    ([*LA, "schedule", 0, "endTime"], "18:00:00", "TLS0002", "schedule[0].endTime"),
    ([*LA, "schedule", 0, "startEvent"], "SR", "TLS0002", "schedule[0].startEvent"),
    ([*LA, "schedule"], [], "TLS0002", "limitedApplicability[0].schedule"),
    ([*P1, "limitedApplicability"], {"startDateTime": "2025-06-01T00:00:00Z"}, "TLS0002", "limitedApplicability"),
    ([*P1, "type"], "FORBIDDEN", "TLS0002", "properties.type"),
    ([*P1, "type"], KeyError, "TLS0002", "properties.type"),
    ([*P1, "identifier"], KeyError, "", "features[1].properties.identifier"),
    (["features", 1, "geometry", "geometries", 1, "layer", "upper"], "1000", "TLS0002", "geometries[1].layer.upper"),
    (["features", 1, "geometry", "geometries", 1, "layer", "upperReference"], "SFC", "TLS0002",
     "geometries[1].layer.upperReference"),
    (["features", 1, "geometry", "geometries", 1, "layer", "uom"], "km", "TLS0002", "geometries[1].layer.uom"),
    (["features", 0, "geometry", "layer", "upper"], -10, "TLS0001", "features[0].geometry.layer.upper"),
    ([*G2, "extent", "radius"], -5, "TLS0003", "features[2].geometry.extent.radius"),
    ([*G2, "extent", "subType"], "Ellipse", "TLS0003", "features[2].geometry.extent.subType"),
    ([*G2, "extent"], KeyError, "TLS0003", "features[2].geometry.extent"),
    ([*G2, "type"], "LineString", "TLS0003", "features[2].geometry.type"),
    (["features", 0, "geometry", "coordinates", 0, 1], [1.44, 95.0], "TLS0001", "geometry.coordinates[0][1]"),
    (["features", 0, "properties", "name"], [{"text": 5}], "TLS0001", "properties.name[0]"),
    (["type"], "Feature", "", "type"),
])
def test_bad_values_name_the_file_the_zone_and_the_field(path, value, zone, field):
    obj = copy.deepcopy(_sample())
    _set(obj, path, value)
    with pytest.raises(ConfigError) as e:
        parse_ed318(obj, ORIGIN, "bad.json")
    msg = str(e.value)
    assert msg.startswith("bad.json: "), msg
    assert (f"zone {zone}: " in msg) if zone else ("zone " not in msg.split(": ")[1]), msg
    assert field in e.value.field, msg


def test_both_a_time_and_an_event_is_an_error():
    obj = _sample()
    obj["features"][1]["properties"]["limitedApplicability"][0]["schedule"][0]["startEvent"] = "SR"
    with pytest.raises(ConfigError, match=r"schedule\[0\]\.startEvent: give startTime or startEvent, not both"):
        parse_ed318(obj, ORIGIN, "bad.json")


def test_geojson_reader_points_an_ed318_file_to_its_reader_and_other_readers_stay_permanent():
    with pytest.raises(ConfigError, match="ED-318"):
        parse_geojson(_sample(), ORIGIN, "s.json")
    g = parse_geojson({"type": "Feature", "properties": {"name": "A"}, "geometry": {
        "type": "Polygon", "coordinates": [[[1.43, 43.595], [1.44, 43.595], [1.44, 43.6], [1.43, 43.595]]]}}, ORIGIN)
    assert [(i.identifier, i.applicability.permanent) for i in g.infos] == [("A", True)]
    assert g.warnings == ()


def test_a_window_whose_ends_have_different_offsets():
    obj = _sample()
    obj["features"][1]["properties"]["limitedApplicability"][0]["schedule"][1]["endTime"] = "01:00:00Z"
    sat = parse_ed318(obj, ORIGIN).infos[1].applicability  # Saturday 22:00+02:00 (20:00Z) to 01:00Z
    assert sat.active_at(_utc("2025-06-08T00:59:59Z")) and not sat.active_at(_utc("2025-06-08T01:00:00Z"))
    assert sat.active_at(_utc("2025-06-07T20:00:00Z")) and not sat.active_at(_utc("2025-06-07T19:59:59Z"))
