"""A generator of city-block airspaces for the scale benchmark (and its tests).

``n × n`` blocks (a 260 m pitch) between ``street_m`` streets, each block cut by
alleys into ``lots × lots`` lots; each lot holds one building, drawn from a
seeded mix of the shapes of ``configs/urban.toml`` (plain, L, U, courtyard).
The node, Σ and arc rules are urban.toml's, so the graph grows with the area
like a real city's would. Local ENU metres; the origin is urban.toml's.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from shapely.geometry import Polygon, box

from cpgplan.airspace.planar import Airspace, PolygonZone
from cpgplan.config import load_config

URBAN = "configs/urban.toml"
PITCH_M = 260.0  # block + street: 5 × 5 blocks make the 1.3 km × 1.3 km city of the issue


def building(x0: float, y0: float, w: float, h: float, kind: int) -> Polygon:
    """One building filling the lot [x0, x0+w] × [y0, y0+h] (m) with a 6 m setback."""
    a, b, c, d = x0 + 6, y0 + 6, x0 + w - 6, y0 + h - 6
    if kind == 0:
        return box(a, b, c, d)
    mx, my = (a + c) / 2, (b + d) / 2
    if kind == 1:  # L
        return Polygon([(a, b), (c, b), (c, my), (mx, my), (mx, d), (a, d)])
    if kind == 2:  # U, open to the north
        t = (c - a) / 3
        return Polygon([(a, b), (c, b), (c, d), (c - t, d), (c - t, my), (a + t, my), (a + t, d), (a, d)])
    hole = [(a + 12, b + 12), (c - 12, b + 12), (c - 12, d - 12), (a + 12, d - 12)]  # courtyard
    return Polygon([(a, b), (c, b), (c, d), (a, d)], [hole])


def city(n: int, lots: int = 2, street_m: float = 40.0, alley_m: float = 20.0, seed: int = 0):
    """(airspace, config) of an n × n city; the config carries urban.toml's node, Σ and arc rules
    with the explicit nodes at the street intersections."""
    cfg = load_config(URBAN)
    rng = np.random.default_rng(seed)
    block = PITCH_M - street_m
    lot = (block - (lots - 1) * alley_m) / lots
    zones = []
    for i in range(n):
        for j in range(n):
            bx, by = street_m + i * PITCH_M, street_m + j * PITCH_M
            for li in range(lots):
                for lj in range(lots):
                    p = building(bx + li * (lot + alley_m), by + lj * (lot + alley_m), lot, lot, int(rng.integers(4)))
                    zones.append(PolygonZone(p, f"b{i}{j}{li}{lj}"))
    side = n * PITCH_M + street_m
    domain = box(-20.0, -20.0, side + 20.0, side + 20.0)
    air = Airspace(cfg.airspace.origin, domain, tuple(zones), (), cfg.airspace.margin_m)
    cross = street_m / 2 + PITCH_M * np.arange(n + 1)
    explicit = np.array([(x, y) for x in cross for y in cross])
    rules = dataclasses.replace(cfg.nodes, explicit=tuple(map(tuple, explicit)))
    return air, dataclasses.replace(cfg, airspace=air, nodes=rules)
