"""`cpgplan zones` and `cpgplan plan --at`: which zones of an ED-318 file are active when (a report only).

The expected lines are stated here from the sample (tests/data/ed318_sample.json, see test_ed318.py):
TLS0001 permanent; TLS0002 weekdays 08:00-18:00Z and Saturdays 22:00-02:00 at UTC+02:00 from
2025-06-01 to 2025-10-01; TLS0003 on 2025-07-14 from 19:00Z to 23:30Z; TLS0004 NO_RESTRICTION, left out.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cpgplan.cli import build_parser, main
from scenarios import CLI_CONFIG

SAMPLE = Path(__file__).parent / "data" / "ed318_sample.json"


def test_zones_reports_each_zone_now_and_its_next_change(capsys):
    rc = main(["zones", str(SAMPLE), "--origin", "43.6,1.44", "--at", "2025-06-02T10:00:00Z"])
    out = capsys.readouterr().out.splitlines()
    assert rc == 0
    assert [w for w in out if w.startswith("warning: ")] == [
        f"warning: {SAMPLE}: metadata.validFrom: the data set's validity is not applied: its zones are read as "
        "given at every time (check the file is current)",
        f"warning: {SAMPLE}: zone TLS0002: features[1].properties.extendedProperties.colour: extension, not read",
        f"warning: {SAMPLE}: zone TLS0004: features[3].properties.type: NO_RESTRICTION: not a restricted zone, left out"]
    assert out[3:] == [
        "3 zones at 2025-06-02T10:00:00Z (UTC):",
        "  TLS0001 Hospital helipad (PROHIBITED): active, permanent",
        "  TLS0002 Stadium (REQ_AUTHORIZATION): active, closes 2025-06-02T18:00:00Z",
        "  TLS0003 Fireworks (PROHIBITED): inactive, no change before 2025-06-03T10:00:00Z"]


def test_zones_until_lists_the_active_intervals(capsys):
    rc = main(["zones", str(SAMPLE), "--origin", "43.6,1.44", "--at", "2025-07-14T18:00:00+02:00",
               "--until", "2025-07-15T12:00:00Z"])
    lines = capsys.readouterr().out.splitlines()[-3:]
    assert rc == 0
    assert lines == [  # 2025-07-14 is a Monday
        "  TLS0001 Hospital helipad (PROHIBITED): active, permanent",
        "  TLS0002 Stadium (REQ_AUTHORIZATION): active, closes 2025-07-14T18:00:00Z; "
        "active 2025-07-14T16:00:00Z..2025-07-14T18:00:00Z, 2025-07-15T08:00:00Z..2025-07-15T12:00:00Z",
        "  TLS0003 Fireworks (PROHIBITED): inactive, opens 2025-07-14T19:00:00Z; "
        "active 2025-07-14T19:00:00Z..2025-07-14T23:30:00Z"]


@pytest.mark.parametrize("argv, words", [
    (["--at", "2025-06-02T10:00:00"], ["--at", "no UTC offset"]),
    (["--at", "tomorrow"], ["--at", "ISO 8601"]),
    (["--at", "2025-06-02T10:00:00Z", "--until", "2025-06-01T10:00:00Z"], ["--until", "must be after"]),
])
def test_zones_bad_times_give_one_line_and_exit_2(argv, words, capsys):
    assert main(["zones", str(SAMPLE), "--origin", "43.6,1.44", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and all(w in err for w in words), err


@pytest.fixture(scope="module")
def ed318_graph(tmp_path_factory):
    d = tmp_path_factory.mktemp("ed318")
    cfg = d / "toulouse.toml"
    cfg.write_text(CLI_CONFIG.format(lat=43.6, lon=1.44))
    g = d / "g.npz"
    assert main(["build", str(cfg), "--zones", str(SAMPLE), "-o", str(g), "--no-progress"]) == 0
    return cfg, g


def test_build_says_the_warnings_and_plan_at_reports_the_zones_then_plans(ed318_graph, capsys):
    cfg, g = ed318_graph
    pose = ["--from", "-15000,0,90", "--to", "15000,2000,90"]
    capsys.readouterr()
    rc = main(["plan", str(g), *pose, "--config", str(cfg), "--zones", str(SAMPLE), "--at", "2025-06-07T19:00:00Z"])
    out = capsys.readouterr().out.splitlines()
    assert rc == 0
    assert sum(line.startswith("warning: ") for line in out) == 3
    k = out.index("zones at 2025-06-07T19:00:00Z (reported only: the path below avoids every zone at all times):")
    assert out[k + 1:k + 4] == [
        "  TLS0001 Hospital helipad (PROHIBITED): active, permanent",
        "  TLS0002 Stadium (REQ_AUTHORIZATION): inactive, opens 2025-06-07T20:00:00Z",
        "  TLS0003 Fireworks (PROHIBITED): inactive, no change before 2025-06-08T19:00:00Z"]
    assert out[k + 4] == "status: ok"
    rc = main(["plan", str(g), *pose, "--config", str(cfg), "--zones", str(SAMPLE), "--at", "2025-06-07T21:00:00Z",
               "--json"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["status"] == "ok"
    assert [(z["identifier"], z["active"], z["next_change"]) for z in res["zones_at"]] == [
        ("TLS0001", True, None), ("TLS0002", True, "2025-06-08T00:00:00Z"), ("TLS0003", False, None)]


def test_plan_at_needs_the_config_and_says_it_is_a_report(ed318_graph, capsys):
    _, g = ed318_graph
    assert main(["plan", str(g), "--from", "-15000,0,90", "--to", "15000,2000,90", "--at", "2025-06-07T19:00:00Z"]) == 2
    assert "--at needs --config" in capsys.readouterr().err
    plan = next(a for a in build_parser()._subparsers._group_actions[0].choices["plan"]._actions if "--at" in a.option_strings)
    assert "report only" in plan.help and "not done yet" in plan.help
