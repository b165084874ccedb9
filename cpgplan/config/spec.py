"""The schema language of the configuration: typed keys and tables, one validator walking them.

Every fault raises :class:`~cpgplan.errors.ConfigError` naming the file and the dotted field
(:class:`_Ctx` carries the file). Split from the loading (issue 17): the language knows nothing
of the planner.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, NoReturn

import numpy as np

from cpgplan.errors import ConfigError
from cpgplan.airspace.shapecheck import ring_problem

# -- the schema language ------------------------------------------------------------------

_MISSING = object()


class _Ctx:
    """Where errors go: the file being validated."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, field: str, problem: str) -> NoReturn:
        raise ConfigError(self.source, field or "(top level)", problem)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _show(v, limit: int = 60) -> str:
    """A value as it would look in TOML (strings double-quoted), shortened."""
    if isinstance(v, bool):
        s = "true" if v else "false"
    elif isinstance(v, str):
        s = '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    elif isinstance(v, dict):
        s = "a table {" + ", ".join(map(str, v)) + "}"
    elif isinstance(v, list):
        s = "[" + ", ".join(_show(x, limit) for x in v[:8]) + (", ..." if len(v) > 8 else "") + "]"
    else:
        s = repr(v)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class Spec:
    """A value type: ``what`` reads after "must be", ``check`` returns the converted value."""

    what = "a value"

    def check(self, v, path: str, ctx: _Ctx):
        raise NotImplementedError


class Num(Spec):
    """A finite real number within optional bounds; returns float."""

    def __init__(self, lo=None, hi=None, lo_open=False, hi_open=False):
        self.lo, self.hi, self.lo_open, self.hi_open = lo, hi, lo_open, hi_open
        if lo is not None and hi is not None:
            self.what = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        elif lo is not None:
            self.what = f"a number {'>' if lo_open else '>='} {lo:g}"
        elif hi is not None:
            self.what = f"a number {'<' if hi_open else '<='} {hi:g}"
        else:
            self.what = "a finite number"

    def ok(self, f: float) -> bool:
        if not math.isfinite(f):
            return False
        if self.lo is not None and not (f > self.lo if self.lo_open else f >= self.lo):
            return False
        return self.hi is None or (f < self.hi if self.hi_open else f <= self.hi)

    def check(self, v, path, ctx):
        if not _is_number(v) or not self.ok(float(v)):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return float(v)


class Int(Spec):
    """An integer (not a float, not a boolean) >= ``lo`` (and <= ``hi``)."""

    def __init__(self, lo=None, hi=None):
        self.lo, self.hi = lo, hi
        if lo is not None and hi is not None:
            self.what = f"an integer >= {lo} and <= {hi}"
        else:
            self.what = "an integer" + (f" >= {lo}" if lo is not None else "")

    def check(self, v, path, ctx):
        if (not isinstance(v, int) or isinstance(v, bool) or (self.lo is not None and v < self.lo)
                or (self.hi is not None and v > self.hi)):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return v


class Str(Spec):
    what = "a string"

    def check(self, v, path, ctx):
        if not isinstance(v, str):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return v


class Vec(Spec):
    """A fixed-length array of finite numbers, e.g. ``[east_m, north_m]``; returns a tuple of floats."""

    def __init__(self, *names: str):
        self.names = names
        self.what = f"[{', '.join(names)}] ({len(names)} finite numbers)"

    def check(self, v, path, ctx):
        if not isinstance(v, list) or len(v) != len(self.names) or not all(
                _is_number(x) and math.isfinite(x) for x in v):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return tuple(float(x) for x in v)


class ListOf(Spec):
    """An array whose items all match ``item``; returns a tuple."""

    def __init__(self, item: Spec, what: str, min_len: int = 0):
        self.item, self.what, self.min_len = item, what, min_len

    def check(self, v, path, ctx):
        if not isinstance(v, list):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        if len(v) < self.min_len:
            ctx.fail(path, f"must be {self.what}, got only {len(v)}")
        return tuple(self.item.check(x, f"{path}[{i}]", ctx) for i, x in enumerate(v))


class Ring(Spec):
    """A polygon ring in ENU metres, closed or not: >= 3 distinct vertices, simple, positive area."""

    what = "a list of at least 3 [east_m, north_m] points"
    _point = Vec("east_m", "north_m")

    def check(self, v, path, ctx):
        if not isinstance(v, list):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        pts = tuple(self._point.check(p, f"{path}[{i}]", ctx) for i, p in enumerate(v))
        problem = ring_problem(np.asarray(pts, float).reshape(-1, 2))
        if problem:
            ctx.fail(path, problem)
        return pts


class PoseVec(Spec):
    """[east_m, north_m, heading_deg] or, for 3-D configs, [east_m, north_m, up_m, heading_deg]."""

    what = "[east_m, north_m, heading_deg] or [east_m, north_m, up_m, heading_deg] (finite numbers)"

    def check(self, v, path, ctx):
        if not isinstance(v, list) or len(v) not in (3, 4) or not all(_is_number(x) and math.isfinite(x) for x in v):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return tuple(float(x) for x in v)


class OneOf(Spec):
    """One of a fixed set of strings."""

    def __init__(self, *choices: str):
        self.choices = choices
        self.what = "one of " + ", ".join(f'"{c}"' for c in choices)

    def check(self, v, path, ctx):
        if v not in self.choices:
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return v


@dataclass(frozen=True)
class Key:
    """One key of a table: its type, whether it is required, its default and a hint."""

    spec: Spec
    required: bool = False
    default: Any = None


class Table(Spec):
    """A TOML table with declared keys; unknown keys are an error; returns a dict with defaults filled."""

    def __init__(self, keys: dict[str, Key], what: str = "a table"):
        self.keys, self.what = keys, what

    def check(self, v, path, ctx):
        if not isinstance(v, dict):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        for k in v:
            if k not in self.keys:
                ctx.fail(_join(path, k), f"unknown key; allowed {'in ' + path if path else 'at the top level'}: "
                                         + ", ".join(self.keys))
        out = {}
        for k, key in self.keys.items():
            p = _join(path, k)
            if k in v:
                out[k] = key.spec.check(v[k], p, ctx)
            elif key.required:
                ctx.fail(p, f"missing; must be {key.spec.what}")
            else:
                out[k] = copy.deepcopy(key.default)
        return out


class TableArray(Spec):
    """An array of tables (``[[name]]`` in TOML); returns a tuple of dicts."""

    def __init__(self, table: Table, header: str):
        self.table, self.header = table, header
        self.what = f"an array of tables ([[{header}]])"

    def check(self, v, path, ctx):
        if not isinstance(v, list):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return tuple(self.table.check(t, f"{path}[{i}]", ctx) for i, t in enumerate(v))


class AnyTable(Spec):
    """A table whose content another component validates; returned as a plain (deep-copied) dict."""

    what = "a table"

    def check(self, v, path, ctx):
        if not isinstance(v, dict):
            ctx.fail(path, f"must be {self.what}, got {_show(v)}")
        return copy.deepcopy(v)
