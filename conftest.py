"""Test distribution over CPU cores (README's test command: ``pytest -n auto --dist loadgroup``).

Each test module is one group, so its module fixtures (a city graph, the wind grid's flights flown up
front) are made once, on one worker. The modules that start a real autopilot (SITL, PX4 SIH) share one
group: one autopilot at a time, as their fixed ports and this machine's two cores want. Without xdist
(``pytest`` alone, ``-n 0``) the marks change nothing."""

import pytest

SITL_MODULES = {"test_ardupilot_sitl.py", "test_ardupilot_wind.py", "test_px4_sih.py"}


def pytest_collection_modifyitems(items):
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group("sitl" if name in SITL_MODULES else str(item.path)))
