"""Zones in time (cpgplan.airspace.schedule) against an oracle with its own time arithmetic.

The oracle never calls the module: it lays each daily window out as ``datetime`` objects, one per
local calendar date around the instant (``date.weekday()``, ``datetime.combine``, ``timedelta``), and
asks whether the instant falls in one of them. The module does the same with floor/modulo on epoch
seconds; the two must agree everywhere.
"""

from __future__ import annotations

from datetime import date, datetime, time, timedelta, timezone

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpgplan.airspace.schedule import (
    PERMANENT, Applicability, DailyWindow, Period, format_utc, parse_utc)
from cpgplan.errors import CpgError

UTC = timezone.utc
T2025 = datetime(2025, 1, 1, tzinfo=UTC).timestamp()


# -- the oracle ---------------------------------------------------------------------------

def _oracle_window(w: DailyWindow, t: float) -> bool:
    tz = timezone(timedelta(seconds=w.utc_offset_s))
    at = datetime.fromtimestamp(t, tz=UTC)
    local_date = at.astimezone(tz).date()
    for k in (-2, -1, 0, 1):
        d = local_date + timedelta(days=k)
        if d.weekday() not in w.weekdays:
            continue
        midnight = datetime.combine(d, time(0), tzinfo=tz)
        if midnight + timedelta(seconds=w.start_s) <= at < midnight + timedelta(seconds=w.end_s):
            return True
    return False


def _oracle(a: Applicability, t: float) -> bool:
    if not a.periods:
        return True
    for p in a.periods:
        at = datetime.fromtimestamp(t, tz=UTC)
        lo = None if p.start_utc_s == -np.inf else datetime.fromtimestamp(p.start_utc_s, tz=UTC)
        hi = None if p.end_utc_s == np.inf else datetime.fromtimestamp(p.end_utc_s, tz=UTC)
        if (lo is not None and at < lo) or (hi is not None and at >= hi):
            continue
        if not p.daily or any(_oracle_window(w, t) for w in p.daily):
            return True
    return False


# -- strategies ---------------------------------------------------------------------------

_minutes = st.integers(0, 24 * 60 - 1)


@st.composite
def windows(draw) -> DailyWindow:
    days = frozenset(draw(st.sets(st.integers(0, 6), min_size=1)))
    start = draw(_minutes) * 60.0
    length = draw(st.integers(1, 24 * 60)) * 60.0  # up to a whole day; past midnight is allowed
    offset = draw(st.sampled_from([0, 3600, 7200, -18000, 19800, 45 * 60, -12 * 3600, 14 * 3600]))
    return DailyWindow(days, start, start + length, float(offset))


@st.composite
def periods(draw) -> Period:
    start = draw(st.one_of(st.none(), st.integers(0, 60 * 86400)))
    length = draw(st.integers(60, 40 * 86400))
    end = draw(st.one_of(st.none(), st.just(length)))
    s = -np.inf if start is None else T2025 + start
    e = np.inf if end is None else (T2025 + (start or 0) + end)
    return Period(s, e, tuple(draw(st.lists(windows(), max_size=3))))


applicabilities = st.builds(lambda ps: Applicability(tuple(ps)), st.lists(periods(), max_size=3))
instants = st.integers(-5 * 86400, 110 * 86400).map(lambda k: T2025 + k)


@settings(max_examples=300, deadline=None)
@given(applicabilities, st.lists(instants, min_size=1, max_size=20))
def test_active_at_matches_the_datetime_oracle(a, ts):
    got = a.active_at(np.array(ts))
    assert got.dtype == bool and got.shape == (len(ts),)
    assert got.tolist() == [_oracle(a, t) for t in ts]
    assert a.active_at(ts[0]) is _oracle(a, ts[0])  # a scalar gives a bool


@settings(max_examples=200, deadline=None)
@given(applicabilities, instants, st.integers(60, 10 * 86400))
def test_active_intervals_are_where_the_oracle_says_active(a, t0, span):
    t1 = t0 + span
    iv = a.active_intervals(t0, t1)
    assert iv.shape[1] == 2 and iv.dtype == np.float64
    assert (iv[:, 0] < iv[:, 1]).all() and (iv[:, 0] >= t0).all() and (iv[:, 1] <= t1).all()
    assert (iv[1:, 0] > iv[:-1, 1]).all()  # sorted, disjoint, touching ones merged
    # every minute (the strategies' grain) of the window: inside an interval iff the oracle says active
    probe = np.arange(t0, t1, 60.0) + 30.0
    probe = probe[probe < t1]
    inside = ((probe[:, None] >= iv[None, :, 0]) & (probe[:, None] < iv[None, :, 1])).any(axis=1)
    assert inside.tolist() == [_oracle(a, t) for t in probe]
    # each interior edge is a real change: active just after a start, inactive just after an end
    for s, e in iv:
        assert _oracle(a, s)
        if e < t1:
            assert not _oracle(a, e)


def test_a_weekday_schedule_by_hand():
    # Sundays 10:00-12:00Z and every day 16:00-17:00Z, within 2025-06-01 (a Sunday) .. 2025-06-30
    a = Applicability((Period(parse_utc("2025-06-01T00:00:00Z"), parse_utc("2025-06-30T00:00:00Z"), (
        DailyWindow(frozenset({6}), 10 * 3600.0, 12 * 3600.0),
        DailyWindow(frozenset(range(7)), 16 * 3600.0, 17 * 3600.0))),))
    assert a.active_at(parse_utc("2025-06-01T11:00:00Z")) is True
    assert a.active_at(parse_utc("2025-06-02T11:00:00Z")) is False  # Monday
    assert a.active_at(parse_utc("2025-06-02T16:59:59Z")) is True
    assert a.active_at(parse_utc("2025-06-02T17:00:00Z")) is False  # half-open
    assert a.active_at(parse_utc("2025-06-30T16:30:00Z")) is False  # after the period
    iv = a.active_intervals(parse_utc("2025-06-01T00:00:00Z"), parse_utc("2025-06-02T00:00:00Z"))
    assert [[format_utc(s), format_utc(e)] for s, e in iv] == [
        ["2025-06-01T10:00:00Z", "2025-06-01T12:00:00Z"], ["2025-06-01T16:00:00Z", "2025-06-01T17:00:00Z"]]
    t = parse_utc("2025-06-01T11:00:00Z")
    assert a.next_change(t, 86400) == parse_utc("2025-06-01T12:00:00Z")
    assert a.next_change(parse_utc("2025-06-01T12:00:00Z"), 3600) is None


def test_overnight_window_and_offset():
    # Fridays 22:00 to 06:00 local at UTC+02:00: Friday 20:00Z to Saturday 04:00Z
    w = DailyWindow(frozenset({4}), 22 * 3600.0, 30 * 3600.0, 7200.0)
    a = Applicability((Period(daily=(w,)),))
    fri = datetime(2025, 6, 6, tzinfo=UTC).timestamp()  # a Friday
    assert date(2025, 6, 6).weekday() == 4
    assert not a.active_at(fri + 19.99 * 3600)
    assert a.active_at(fri + 20 * 3600) and a.active_at(fri + 27.9 * 3600)
    assert not a.active_at(fri + 28 * 3600)
    iv = a.active_intervals(fri, fri + 7 * 86400)
    assert iv.tolist() == [[fri + 20 * 3600, fri + 28 * 3600]]


def test_permanent_and_whole_days_merge():
    assert PERMANENT.permanent and PERMANENT.active_at(0.0) is True
    assert PERMANENT.active_intervals(10.0, 20.0).tolist() == [[10.0, 20.0]]
    assert PERMANENT.next_change(10.0, 1e6) is None
    every_day = Applicability((Period(daily=(DailyWindow(frozenset(range(7))),)),))
    assert every_day.active_intervals(T2025 + 5, T2025 + 3 * 86400).tolist() == [[T2025 + 5, T2025 + 3 * 86400]]
    assert every_day.active_at(np.full((2, 3), T2025)).shape == (2, 3)


def test_bad_values_are_refused():
    with pytest.raises(CpgError, match="weekdays"):
        DailyWindow(frozenset({7}))
    with pytest.raises(CpgError, match="end_s"):
        DailyWindow(frozenset({1}), 3600.0, 3600.0)
    with pytest.raises(CpgError, match="before its end"):
        Period(10.0, 10.0)
    with pytest.raises(CpgError, match="finite"):
        PERMANENT.active_at(np.nan)
    with pytest.raises(ValueError, match="no UTC offset"):
        parse_utc("2025-06-01T12:00:00")
    with pytest.raises(ValueError, match="ISO 8601"):
        parse_utc("June 1st")
    assert parse_utc("2025-06-01T14:30:00+02:00") == parse_utc("2025-06-01T12:30:00Z")
