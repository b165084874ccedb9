"""Command-line helpers shared by the ``cpgplan`` and ``companion`` commands."""

from __future__ import annotations


def fix_negative_values(argv: list[str], flags) -> list[str]:
    """Let ``--from -2000,-1000,80`` through argparse, which takes it for an option:
    a value of one of ``flags`` that starts with '-' and has a comma is joined to its flag."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] in flags and i + 1 < len(argv) and argv[i + 1].startswith("-") and "," in argv[i + 1]:
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out
