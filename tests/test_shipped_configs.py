"""The default configs ship with the package (cpgplan.config.shipped): the demos' defaults work from any
folder, a path the user gives is the user's file. (The wheel itself, `pip install .` then `companion demo`
from an empty folder, is tried by hand: see setup.py.)"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from companion.cli import build_parser
from companion.cli_demo import _demo_config
from companion.errors import CompanionError
from cpgplan.config.shipped import default_config, default_config_names
from cpgplan.errors import CpgError

ROOT = Path(__file__).resolve().parents[1]


def test_every_shipped_config_is_found_by_its_name():
    names = default_config_names()
    assert names == sorted(p.stem for p in (ROOT / "configs").glob("*.toml"))
    for name in names:
        assert default_config(name).read_bytes() == (ROOT / "configs" / f"{name}.toml").read_bytes()
        assert default_config(f"{name}.toml") == default_config(name)


@pytest.mark.parametrize("name", ["nope", "../pyproject", ""])
def test_an_unknown_name_is_refused_with_the_shipped_names(name):
    with pytest.raises(CpgError, match="paper_2d, paper_3d, urban"):
        default_config(name)


def test_the_companion_demo_finds_its_configs_from_an_empty_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    parse = build_parser().parse_args
    assert _demo_config(parse(["demo"])) == default_config("urban")
    assert _demo_config(parse(["demo", "--scenario", "paper_3d"])) == default_config("paper_3d")
    with pytest.raises(CompanionError, match="no scenario 'nope'.*paper_2d, paper_3d, urban"):
        _demo_config(parse(["demo", "--scenario", "nope"]))
    # a path the user gives is the user's file, here or not, even when a shipped config has its name
    assert _demo_config(parse(["demo", "--config", "urban.toml"])) == Path("urban.toml")
    assert _demo_config(parse(["demo", "--config", "configs/urban.toml"])) == Path("configs/urban.toml")


def test_cpgplan_demo_runs_from_an_empty_folder_and_writes_there(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, "-m", "cpgplan.cli", "demo"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert "wrote out/paper_2d.png" in p.stdout
    assert sorted(f.name for f in (tmp_path / "out").iterdir()) == ["paper_2d.cpg.npz", "paper_2d.png"]
