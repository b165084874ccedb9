"""The default configs that ship with the package: the one place a default config name becomes a file.

They are the repository's top-level ``configs/`` folder, installed as the package data
``cpgplan.configs`` (setup.py), so the commands' defaults (``companion demo``, its ``--scenario NAME``,
``cpgplan demo``) work from any folder after ``pip install``. Run from a checkout (``PYTHONPATH`` or an
editable install), the checkout's own ``configs/`` is used. A path the user gives is the user's file
and never comes here.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

from cpgplan.errors import CpgError

PACKAGE = "cpgplan.configs"
_CHECKOUT = Path(__file__).resolve().parents[2]  # the repository, when cpgplan is run from one


def _folder():
    if (_CHECKOUT / "pyproject.toml").is_file() and (_CHECKOUT / "configs").is_dir():
        return _CHECKOUT / "configs"
    return importlib.resources.files(PACKAGE)


def default_config_names() -> list[str]:
    """The shipped configs' names ('paper_2d', 'paper_3d', 'urban'), sorted."""
    return sorted(p.name[:-5] for p in _folder().iterdir() if p.name.endswith(".toml"))


def default_config(name: str) -> Path:
    """The shipped config ``name`` ('urban' or 'urban.toml'); CpgError naming the shipped ones otherwise."""
    stem = name[:-5] if name.endswith(".toml") else name
    path = _folder().joinpath(f"{stem}.toml")
    if "/" in stem or "\\" in stem or not path.is_file():
        raise CpgError(f"no shipped config {name!r}; the shipped configs are {', '.join(default_config_names())}")
    return Path(str(path))
