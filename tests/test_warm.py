"""Cold start (issue 27): after `cpgplan build`, the first query of a new process compiles nothing.

Each process here gets an empty numba cache of its own (NUMBA_CACHE_DIR), as after a fresh
install. The oracle is numba's own count of the signatures a process compiled because the cache
did not hold them (``Dispatcher.stats.cache_misses``), read in the querying process.
"""

import json
import os
import subprocess
import sys

from scenarios import CLI_CONFIG

# A query process: open the graph, a full query, a replan to the cached goal (the transposed
# table), a pop-up zone, the Taylor bound; then numba's counts of compiled signatures
QUERY = """
import json, sys
import numpy as np
from shapely.geometry import box
from cpgplan.arcs.polynomials import abs_bound
from cpgplan.graph.storage3d import load_graph
from cpgplan.poses import Pose2D
from cpgplan.query.planner import Planner
from cpgplan.arcs import polynomials
from cpgplan.query import search

pl = Planner(load_graph(sys.argv[1]))
start, goal = Pose2D(-15000.0, 0.0, 0.0), Pose2D(15000.0, 2000.0, 0.0)
ok = [bool(pl.plan(start, goal, improve=False))]
pl.set_goal(goal)
ok.append(bool(pl.replan(Pose2D(-14000.0, 500.0, 0.0))))
pl.restrict("p", box(5000.0, -3000.0, 7000.0, 3000.0))
ok.append(bool(pl.replan(Pose2D(-14000.0, 500.0, 0.0), search_if_stale=True)))
abs_bound(np.ones((3, 5)), np.zeros(3), np.ones(3))
fs = [search._push, search._pop, search._seeded, search.astar, search._transpose, polynomials._abs_bound_rows]
print(json.dumps({"ok": ok, "misses": sum(sum(f.stats.cache_misses.values()) for f in fs),
                  "hits": sum(sum(f.stats.cache_hits.values()) for f in fs)}))
"""


def _env(cache_dir, warm: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "CPGPLAN_NO_WARM"}
    env["NUMBA_CACHE_DIR"] = str(cache_dir)
    if not warm:
        env["CPGPLAN_NO_WARM"] = "1"
    return env


def _build_then_query(tmp_path, warm: bool) -> dict:
    cfg = tmp_path / "c.toml"
    cfg.write_text(CLI_CONFIG.format(lat=54.34, lon=10.775))
    g = tmp_path / "g.cpg.npz"
    env = _env(tmp_path / "numba", warm)
    b = subprocess.run([sys.executable, "-m", "cpgplan.cli", "build", str(cfg), "-o", str(g), "--no-progress"],
                       capture_output=True, text=True, env=env, timeout=600)
    assert b.returncode == 0, b.stderr
    q = subprocess.run([sys.executable, "-c", QUERY, str(g)], capture_output=True, text=True, env=env, timeout=600)
    assert q.returncode == 0, q.stderr
    return json.loads(q.stdout.strip().splitlines()[-1])


def test_after_a_build_the_first_query_compiles_nothing(tmp_path):
    r = _build_then_query(tmp_path, warm=True)
    assert r["ok"] == [True, True, True]
    assert r["misses"] == 0, "the first query compiled signatures the warm-up did not leave in the cache"
    assert r["hits"] >= 3  # astar (its helpers inside it), the transpose, the Taylor bound


def test_without_the_warm_up_the_first_query_compiles(tmp_path):
    # the same run with the warm-up left out: the query pays the compilation (the oracle can tell)
    r = _build_then_query(tmp_path, warm=False)
    assert r["ok"] == [True, True, True]
    assert r["misses"] >= 6
