"""Shared fixtures: a small airspace and graph that build in well under a second."""

from __future__ import annotations

import pytest

from cpgplan.build import build_graph
from scenarios import SHARED_DATA, SMALL_RULES, SMALL_SIGMA, small_airspace


@pytest.fixture(scope="session")
def airspace() -> Airspace:
    return small_airspace()


@pytest.fixture(scope="session")
def graph(airspace):
    g, _ = build_graph(airspace, SMALL_RULES, SMALL_SIGMA)
    return g


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real-world data folder {SHARED_DATA} is not present")
    return SHARED_DATA
