"""The mutation check's bookkeeping (tools/mutants.py), without running it: docs/testing.md's table is
MUTANTS', every named test exists, and every mutant still applies to the code.

Test ids are found by parsing the test files with ast (what pytest would collect: a module-level
``test_*`` function, or one in a ``Test*`` class), not by importing them."""

from __future__ import annotations

import ast
import importlib.util
import sys
from dataclasses import replace
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("mutants_tool", ROOT / "tools" / "mutants.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # (its dataclasses look their module up)
    spec.loader.exec_module(mod)
    return mod


T = _load()


def defined_tests(path: Path) -> set[str]:
    """The node ids (without parameters) of the tests defined in the file ``path``."""
    rel = path.relative_to(ROOT).as_posix()
    out = set()
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name.startswith("test"):
            out.add(f"{rel}::{node.name}")
        elif isinstance(node, ast.ClassDef) and node.name.startswith("Test"):
            out |= {f"{rel}::{node.name}::{f.name}" for f in node.body
                    if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)) and f.name.startswith("test")}
    return out


def test_the_docs_table_is_the_one_mutants_makes():
    """Rules, names, faults and named tests, row for row; the outcome column is the last run's."""
    _, _, block = T.table_block(T.DOCS.read_text(encoding="utf-8"))
    got = [row[:3] for row in T.table_rows(block)]
    want = [row[:3] for row in T.table_rows(T.table_lines(T.MUTANTS, {}, ""))]
    assert [r[1] for r in got] == [r[1] for r in want], "mutants missing, extra or out of order: run --table"
    for g, w in zip(got, want):
        assert g == w, f"the docs' row differs from MUTANTS: run `python tools/mutants.py --table`\n{g}\n{w}"
    assert [T.named_cell(r[2]) for r in got] == [list(m.tests) for m in T.MUTANTS]


def test_the_comparison_sees_a_dropped_test_a_reworded_rule_and_keeps_escaped_bars():
    """The comparison above can fail: rows made from a changed mutant differ where it changed."""
    m = next(m for m in T.MUTANTS if len(m.tests) > 1 and "|" in m.fault)
    row = T.table_rows(T.table_lines((m,), {}, ""))[0]
    assert T.named_cell(row[2]) == list(m.tests)
    assert row[1] == f"`{m.name}`: {m.fault}"  # the '|' of |y''| escaped in the cell and read back whole
    fewer = T.table_rows(T.table_lines((replace(m, tests=m.tests[:-1]),), {}, ""))[0]
    assert T.named_cell(fewer[2]) != list(m.tests)
    assert T.table_rows(T.table_lines((replace(m, rule="another rule"),), {}, ""))[0][0] != row[0]


@pytest.mark.parametrize("m", T.MUTANTS, ids=lambda m: m.name)
def test_every_mutant_says_its_rule_and_names_tests_that_exist(m):
    assert m.tests, "a mutant names the tests that must kill it"
    assert m.rule, f"{m.name}: say which safety rule it breaks (rule=...): the docs table's first column"
    for t in (*m.tests, *m.also):
        path, _, _ = t.partition("::")
        assert (ROOT / path).is_file(), f"{m.name}: no test file {path}"
        if "::" in t:
            base = t.split("[", 1)[0]
            assert base in defined_tests(ROOT / path), f"{m.name}: {path} defines no test {base.split('::', 1)[1]}"
    assert all("::" in t for t in m.tests), f"{m.name}: named tests are node ids (file::test), not files"


@pytest.mark.parametrize("m", T.MUTANTS, ids=lambda m: m.name)
def test_every_mutant_still_applies_to_the_code(m):
    """Each edit's text is in its file as often as the mutant says, and changes it: otherwise the
    full run would report the mutant stale, 15 minutes later."""
    for e in m.edits:
        text = (ROOT / e.path).read_text(encoding="utf-8")
        assert text.count(e.old) == e.count, f"{m.name}: {e.path} no longer holds {e.old!r} {e.count} time(s)"
        assert e.new != e.old


def test_mutant_names_are_unique():
    names = [m.name for m in T.MUTANTS]
    assert len(set(names)) == len(names)


def test_the_runner_counts_only_named_tests_as_kills():
    """judge(): a failing test that is not named is reported, not a kill; a named case failing is one;
    a named test that failed on the baseline too is not judged here (the run reports it first)."""
    m = T.Mutant("x", "fault", (), ("tests/test_a.py::test_named",), rule="rule")
    run = lambda tests: T.Run(1, 1.0, "", tests, ())  # noqa: E731
    other = T.judge(m, run({"tests/test_a.py::test_named": "passed", "tests/test_a.py::test_other": "failed"}), {})
    assert other["outcome"] == "survived" and other["also_failed"] == ["tests/test_a.py::test_other"]
    case = T.judge(m, run({"tests/test_a.py::test_named[1]": "passed", "tests/test_a.py::test_named[2]": "failed"}), {})
    assert case["outcome"] == "killed" and case["killed_by"] == ["tests/test_a.py::test_named[2]"]
    prefix = T.judge(m, run({"tests/test_a.py::test_named_too": "failed"}), {})
    assert prefix["outcome"].startswith("error") and prefix["also_failed"] == ["tests/test_a.py::test_named_too"]
    skipped = T.judge(m, run({"tests/test_a.py::test_named": "skipped"}), {})
    assert skipped["outcome"].startswith("error")
    timeout = T.judge(m, T.Run(-1, 900.0, "", {}, ()), {})
    assert timeout["outcome"] == "error: timed out"
