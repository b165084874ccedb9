"""When a zone applies: its UTC periods and daily schedules, and the instants or intervals it is active.

A zone read from an ED-318 file (:mod:`cpgplan.airspace.ed318`) may apply only at times
(``limitedApplicability``: date-time periods, each with an optional schedule of daily windows on
given weekdays); every other zone is :data:`PERMANENT`. This module is the data model and its two
questions, with no file format in it:

* :meth:`Applicability.active_at` ``(t_utc_s)``: is the zone active at these instants (scalar or array);
* :meth:`Applicability.active_intervals` ``(t0, t1)``: the intervals in which it is active within a
  window (a flight's next hours), sorted, disjoint and merged.

Times are **UTC seconds since the Unix epoch** (POSIX time: no leap seconds, as ``datetime`` and
SYSTEM_TIME's ``time_unix_usec``), float64. Every interval is half-open, ``[start, end)``. A daily
window is given in the local time of its own UTC offset (ED-318 times carry their offset, ``Z`` for
UTC) and its weekdays are those of that local day; one that ends at or before its start runs past
midnight into the next day.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timezone

import numpy as np

from cpgplan.errors import CpgError

DAY_S = 86_400.0
WEEKDAYS = ("MON", "TUE", "WED", "THU", "FRI", "SAT", "SUN")  # index: datetime.weekday()
_EPOCH_WEEKDAY = 3  # 1970-01-01 was a Thursday


@dataclass(frozen=True, slots=True)
class DailyWindow:
    """Active on ``weekdays`` (0 = Monday ... 6 = Sunday, of the local day) from ``start_s`` to
    ``end_s`` seconds after local midnight, local time = UTC + ``utc_offset_s``.

    ``0 <= start_s < DAY_S`` and ``start_s < end_s <= start_s + DAY_S``: an ``end_s`` past ``DAY_S``
    is the next morning (a window across midnight belongs to the day it starts on).
    """

    weekdays: frozenset[int]
    start_s: float = 0.0
    end_s: float = DAY_S
    utc_offset_s: float = 0.0

    def __post_init__(self):
        if not self.weekdays or not set(self.weekdays) <= set(range(7)):
            raise CpgError(f"DailyWindow: weekdays must be a non-empty set of 0..6, got {sorted(self.weekdays)}")
        if not (0.0 <= self.start_s < DAY_S and self.start_s < self.end_s <= self.start_s + DAY_S):
            raise CpgError(f"DailyWindow: need 0 <= start_s < {DAY_S:g} and start_s < end_s <= start_s + {DAY_S:g}, "
                           f"got start_s = {self.start_s:g}, end_s = {self.end_s:g}")
        if not abs(self.utc_offset_s) < DAY_S:
            raise CpgError(f"DailyWindow: utc_offset_s must be within a day, got {self.utc_offset_s:g}")

    def _day_mask(self) -> np.ndarray:
        return np.array([d in self.weekdays for d in range(7)])

    def active_at(self, t: np.ndarray) -> np.ndarray:
        """(n,) bool: inside this window at UTC instants ``t`` (n,) s (finite)."""
        local = t + self.utc_offset_s
        day = np.floor(local / DAY_S)
        tod = local - day * DAY_S
        wd = (day.astype(np.int64) + _EPOCH_WEEKDAY) % 7
        mask = self._day_mask()
        today = mask[wd] & (tod >= self.start_s) & (tod < self.end_s)
        from_yesterday = mask[(wd - 1) % 7] & (tod + DAY_S >= self.start_s) & (tod + DAY_S < self.end_s)
        return today | from_yesterday

    def intervals(self, lo: float, hi: float) -> np.ndarray:
        """(n, 2) UTC s: this window's occurrences that meet [lo, hi), clipped to it (finite lo < hi)."""
        off = self.utc_offset_s
        days = np.arange(math.floor((lo + off) / DAY_S) - 1, math.floor((hi + off) / DAY_S) + 1, dtype=np.int64)
        days = days[self._day_mask()[(days + _EPOCH_WEEKDAY) % 7]]
        s = np.maximum(days * DAY_S + self.start_s - off, lo)
        e = np.minimum(days * DAY_S + self.end_s - off, hi)
        keep = e > s
        return np.column_stack([s[keep], e[keep]])


@dataclass(frozen=True, slots=True)
class Period:
    """Active within [``start_utc_s``, ``end_utc_s``) (±inf: open-ended), during ``daily``'s windows
    only when it has any (empty: all through the period)."""

    start_utc_s: float = -math.inf
    end_utc_s: float = math.inf
    daily: tuple[DailyWindow, ...] = ()

    def __post_init__(self):
        if not self.start_utc_s < self.end_utc_s:
            raise CpgError(f"Period: start ({format_utc(self.start_utc_s)}) must be before its end "
                           f"({format_utc(self.end_utc_s)})")

    def active_at(self, t: np.ndarray) -> np.ndarray:
        """(n,) bool at UTC instants ``t`` (n,) s (finite)."""
        inside = (t >= self.start_utc_s) & (t < self.end_utc_s)
        if not self.daily:
            return inside
        windows = np.zeros(t.shape, bool)
        for w in self.daily:
            windows |= w.active_at(t)
        return inside & windows

    def intervals(self, t0: float, t1: float) -> np.ndarray:
        """(n, 2) UTC s, unmerged: where this period is active within [t0, t1) (finite t0 < t1)."""
        lo, hi = max(t0, self.start_utc_s), min(t1, self.end_utc_s)
        if not lo < hi:
            return np.empty((0, 2))
        if not self.daily:
            return np.array([[lo, hi]])
        return np.concatenate([w.intervals(lo, hi) for w in self.daily])


@dataclass(frozen=True, slots=True)
class Applicability:
    """When a zone is active: the union of ``periods``; none at all means permanent (:data:`PERMANENT`)."""

    periods: tuple[Period, ...] = ()

    @property
    def permanent(self) -> bool:
        return not self.periods

    def active_at(self, t_utc_s):
        """Active at ``t_utc_s`` (UTC s; a scalar gives a bool, an array of shape S a bool array of shape S)."""
        t = np.asarray(t_utc_s, dtype=float)
        if not np.isfinite(t).all():
            raise CpgError("active_at: the instants must be finite UTC seconds")
        flat = t.reshape(-1)
        out = np.ones(flat.shape, bool) if self.permanent else np.zeros(flat.shape, bool)
        for p in self.periods:
            out |= p.active_at(flat)
        return bool(out[0]) if t.ndim == 0 else out.reshape(t.shape)

    def active_intervals(self, t0_utc_s: float, t1_utc_s: float) -> np.ndarray:
        """(n, 2) float64 UTC s: the intervals [start, end) in which the zone is active within the
        window [t0, t1), clipped to it, sorted, disjoint and merged (touching ones joined)."""
        t0, t1 = float(t0_utc_s), float(t1_utc_s)
        if not (math.isfinite(t0) and math.isfinite(t1)):
            raise CpgError("active_intervals: the window must be finite UTC seconds")
        if not t0 < t1:
            return np.empty((0, 2))
        if self.permanent:
            return np.array([[t0, t1]])
        return _merge(np.concatenate([p.intervals(t0, t1) for p in self.periods]))

    def next_change(self, t_utc_s: float, horizon_s: float) -> float | None:
        """The first instant after ``t_utc_s`` at which the zone opens or closes, within ``horizon_s``
        seconds of it; None when it does not change in that time."""
        t1 = float(t_utc_s) + horizon_s
        iv = self.active_intervals(t_utc_s, t1)
        edges = iv.reshape(-1)
        later = edges[(edges > t_utc_s) & (edges < t1)]
        return float(later[0]) if later.size else None


PERMANENT = Applicability()


def _merge(iv: np.ndarray) -> np.ndarray:
    """(n, 2) intervals → their union as sorted disjoint intervals (touching ones joined)."""
    if not len(iv):
        return np.empty((0, 2))
    iv = iv[np.argsort(iv[:, 0], kind="stable")]
    reach = np.maximum.accumulate(iv[:, 1])
    first = np.flatnonzero(np.r_[True, iv[1:, 0] > reach[:-1]])
    return np.column_stack([iv[first, 0], np.maximum.reduceat(iv[:, 1], first)])


# -- text ---------------------------------------------------------------------------------


def parse_utc(text: str) -> float:
    """UTC seconds of an ISO 8601 / RFC 3339 date-time that gives its offset (``Z`` or ``±hh:mm``).

    ValueError (with what to write) for a malformed one or one without an offset: a time without its
    zone could be any of 26 hours, and the wrong one makes a closed zone look open.
    """
    if not isinstance(text, str):
        raise ValueError(f"must be a date-time string like 2025-06-01T14:30:00Z, got {text!r}")
    s = text.strip()
    iso = s[:-1] + "+00:00" if s[-1:] in "zZ" and s else s  # Python 3.10's fromisoformat has no Z
    try:
        dt = datetime.fromisoformat(iso)
    except ValueError:
        raise ValueError(f"is not an ISO 8601 date-time like 2025-06-01T14:30:00Z: {text!r}") from None
    if dt.tzinfo is None or dt.utcoffset() is None:
        raise ValueError(f"has no UTC offset: {text!r}; write it with Z (UTC) or ±hh:mm, e.g. 2025-06-01T14:30:00Z")
    return dt.timestamp()


def format_utc(t_utc_s: float) -> str:
    """``2025-06-01T14:30:00Z`` (whole seconds; ±inf as ``-inf`` / ``inf``)."""
    if not math.isfinite(t_utc_s):
        return "inf" if t_utc_s > 0 else "-inf"
    dt = datetime.fromtimestamp(round(t_utc_s), tz=timezone.utc)
    return dt.strftime("%Y-%m-%dT%H:%M:%SZ")


def state_text(a: Applicability, t_utc_s: float, until_utc_s: float) -> str:
    """One phrase on ``a`` at ``t_utc_s``: active or not and its next change before ``until_utc_s``."""
    if a.permanent:
        return "active, permanent"
    now = "active" if a.active_at(t_utc_s) else "inactive"
    nxt = a.next_change(t_utc_s, until_utc_s - t_utc_s) if until_utc_s > t_utc_s else None
    if nxt is None:
        return f"{now}, no change before {format_utc(until_utc_s)}"
    return f"{now}, {'closes' if now == 'active' else 'opens'} {format_utc(nxt)}"


def intervals_text(a: Applicability, t0_utc_s: float, t1_utc_s: float, limit: int = 6) -> str:
    """The active intervals within [t0, t1) as ``start..end`` (UTC), at most ``limit`` and how many more."""
    iv = a.active_intervals(t0_utc_s, t1_utc_s)
    if not len(iv):
        return "never active in the window"
    parts = [f"{format_utc(s)}..{format_utc(e)}" for s, e in iv[:limit]]
    more = f" (+{len(iv) - limit} more)" if len(iv) > limit else ""
    return "active " + ", ".join(parts) + more
