"""The configuration's schema: each top-level TOML table as data (:data:`SECTIONS`, :data:`SCHEMA`).

A new section or key is added by declaring it here; :mod:`cpgplan.config.spec` is the language.
"""

from __future__ import annotations



from cpgplan.arcs.vertical import PROFILES
from cpgplan.config.spec import AnyTable, Int, Key, ListOf, Num, OneOf, PoseVec, Ring, Str, Table, TableArray, Vec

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
