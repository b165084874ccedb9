"""The compiled functions made ready before the first query: numba's cache filled ahead of time.

The search (:mod:`cpgplan.query.search`) and the Taylor bound (:func:`cpgplan.arcs.polynomials.abs_bound`)
are compiled by numba with ``cache=True``: the first process to call them compiles them (about
6 s on 2 cores) and writes the machine code to the cache (``__pycache__`` beside the sources, or
``NUMBA_CACHE_DIR``); every later process loads it. :func:`warm` pays that first compilation on a
graph of a few hundred arcs, with the argument types a real query passes (arrays read from a
graph file are read-only, which numba types apart from writable ones), so that the cache holds
exactly what a query loads.

``cpgplan build``, ``cpgplan demo``, ``companion demo`` and ``companion run --build-if-needed``
run it in a child process beside the graph build (:func:`warming`), so the first query after an
install and a build pays no compilation; ``cpgplan warm`` runs it alone (e.g. after ``pip install``
on a machine that is handed ready-made graph files). It is safe to run it any number of times: with
the cache filled it loads and returns in about a second.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

WARM_TIMEOUT_S = 120.0  # a build waits at most this long for its warm-up child at the end


def compiled_functions() -> dict:
    """name → numba dispatcher of every compiled function a query can call."""
    from cpgplan.arcs import polynomials
    from cpgplan.query import search

    return {"search._push": search._push, "search._pop": search._pop, "search._seeded": search._seeded,
            "search.astar": search.astar, "search._transpose": search._transpose,
            "polynomials._abs_bound_rows": polynomials._abs_bound_rows}


def cache_misses() -> dict:
    """name → how many signatures this process compiled (not found in the cache) so far."""
    return {n: sum(f.stats.cache_misses.values()) for n, f in compiled_functions().items()}


def _tiny_config():
    """A 600 m square with one building (ENU m): a few hundred cubic arcs, built in well under a second."""
    from shapely.geometry import box

    from cpgplan.airspace.planar import Airspace, PolygonZone
    from cpgplan.arcs.cubic import ArcSettings
    from cpgplan.geodesy import GeoOrigin
    from cpgplan.graph.nodes import NodeRules
    from cpgplan.graph.sigma import Sigma

    air = Airspace(GeoOrigin(0.0, 0.0, 0.0), box(0, 0, 600, 600), (PolygonZone(box(250, 250, 350, 350), "b"),), (),
                   10.0)
    return air, NodeRules(directions=8, grid_spacing_m=120.0), Sigma(max_chord_m=260.0), ArcSettings()


def warm() -> dict:
    """Compile (or load) every function a query calls, through real queries on a tiny stored graph:
    a full query (A*), a replan to its cached goal (the transposed table), a pop-up zone and the
    Taylor bound. Returns {name: signatures compiled here} (all 0 when the cache was full)."""
    from shapely.geometry import box

    from cpgplan.arcs.polynomials import abs_bound
    from cpgplan.graph.build import build_graph
    from cpgplan.graph.storage3d import load_graph
    from cpgplan.poses import Pose2D
    from cpgplan.query.planner import Planner

    air, rules, sigma, arcs = _tiny_config()
    graph, _ = build_graph(air, rules, sigma, arcs, workers=1)
    with tempfile.TemporaryDirectory() as d:
        graph = load_graph(graph.save(Path(d) / "warm.cpg.npz"))  # read-only arrays, as a query sees them
        pl = Planner(graph)
        start, goal = Pose2D(60.0, 60.0, 0.8), Pose2D(540.0, 540.0, 0.8)
        pl.plan(start, goal, improve=False)
        pl.set_goal(goal)
        pl.replan(Pose2D(80.0, 70.0, 0.8))
        pl.restrict("warm", box(420.0, 100.0, 480.0, 160.0))
        pl.replan(Pose2D(80.0, 70.0, 0.8), search_if_stale=True)
        abs_bound(np.ones((2, 7)), np.zeros(2), np.ones(2))
        del pl, graph
    return cache_misses()


@contextlib.contextmanager
def warming(log=print):
    """Run :func:`warm` in a child process while the body runs (a graph build), and wait for it at
    the end (at most ``WARM_TIMEOUT_S``). It never fails the body: a child that fails or is late
    only costs the first query its compilation, and says so through ``log``. Set the environment
    variable ``CPGPLAN_NO_WARM=1`` to leave it out."""
    if os.environ.get("CPGPLAN_NO_WARM"):
        yield
        return
    child = subprocess.Popen([sys.executable, "-m", "cpgplan.query.warm", "--quiet"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
    try:
        yield
    finally:
        t = time.perf_counter()
        try:
            _, err = child.communicate(timeout=WARM_TIMEOUT_S)
            if child.returncode != 0 and log is not None:
                last = (err or b"").decode(errors="replace").strip().splitlines()[-1:] or ["no output"]
                log(f"warning: compiling the search ahead failed ({last[0]}); the first query compiles it")
        except subprocess.TimeoutExpired:
            child.kill()
            child.communicate()
            if log is not None:
                log(f"warning: compiling the search ahead took over {WARM_TIMEOUT_S:.0f} s; the first query "
                    "compiles it")
        waited = time.perf_counter() - t
        if waited > 1.0 and log is not None:
            log(f"waited {waited:.1f} s for the search to compile")


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m cpgplan.query.warm", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quiet", action="store_true", help="print nothing")
    a = ap.parse_args(argv)
    t = time.perf_counter()
    compiled = warm()
    if not a.quiet:
        n = sum(compiled.values())
        print(f"compiled functions ready in {time.perf_counter() - t:.1f} s: "
              + (f"{n} signatures compiled" if n else "all loaded from the cache")
              + f" ({compiled_functions()['search.astar'].stats.cache_path})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
