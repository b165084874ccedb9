"""`cpgplan build --dask`: the arc stage as Dask tasks gives the local build's graph, bit for bit.

A LocalCluster of 2 single-threaded worker processes makes the arcs of a small config in many
chunks (so they complete out of order); every array of the two CoreGraph objects, and their
settings, must be equal.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from cpgplan.graph.build import build_graph
from cpgplan.cli import main
from cpgplan.graph.cost import CostSettings, circle_zone
from cpgplan.errors import CpgError
from cpgplan.graph.storage import CoreGraph
from scenarios import CLI_CONFIG, SMALL_RULES, SMALL_SIGMA, small_airspace

CHUNK = 600  # candidates per task: the small graph's ~10^4 candidates in a few dozen tasks
COST = CostSettings(soft_zones=(circle_zone(500.0, 730.0, 40.0, 3.0, "crowd"),))  # the workers weigh the arcs too


@pytest.fixture
def quick_timeout(monkeypatch):
    import cpgplan.graph.jobs

    monkeypatch.setattr(cpgplan.graph.jobs, "DASK_CONNECT_S", 1)


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        yield c


def arrays_of(g) -> dict:
    """Every array of a graph (its arcs, nodes and clearance grid), by name."""
    out = {k: getattr(g, k) for k in ("src", "dst", "theta", "chord", "length", "coef", "cost")
           if getattr(g, k) is not None}
    out.update({"nodes.positions": g.nodes.positions, "nodes.pos": g.nodes.pos, "nodes.psi": g.nodes.psi,
                "grid.values": g.grid.values})
    return out


def assert_same_graph(g1: CoreGraph, g2: CoreGraph, costed: bool = False):
    a1, a2 = arrays_of(g1), arrays_of(g2)
    assert a1.keys() == a2.keys() and {"src", "coef", "nodes.psi", "grid.values"} <= a1.keys()
    assert ("cost" in a1) == costed
    for k in a1:
        assert a1[k].dtype == a2[k].dtype and np.array_equal(a1[k], a2[k]), k
    s1, s2 = ({k: v for k, v in g.settings.items() if k != "path"} for g in (g1, g2))  # a loaded graph's file
    assert s1 == s2 and "arcs" in s1
    assert g1.airspace.fingerprint() == g2.airspace.fingerprint()


class Bar:
    """Records what the build's progress bar is told."""

    def __init__(self):
        self.updates, self.closed, self.total = [], False, None

    def __call__(self, total, enabled):  # stands in for cpgplan.graph.build._progress: the total is fixed at start
        self.total = total
        return self if enabled else None

    def update(self, n):
        self.updates.append(n)

    def close(self):
        self.closed = True


@pytest.fixture(scope="module")
def local_build():
    return build_graph(small_airspace(), SMALL_RULES, SMALL_SIGMA, workers=1, chunk_arcs=CHUNK, cost=COST)


def test_dask_build_is_the_local_build_bit_for_bit(cluster, local_build, monkeypatch):
    import cpgplan.graph.build

    bar = Bar()
    monkeypatch.setattr(cpgplan.graph.build, "_progress", bar)
    g1, r1 = local_build
    g2, r2 = build_graph(small_airspace(), SMALL_RULES, SMALL_SIGMA, chunk_arcs=CHUNK, cost=COST, progress=True,
                         dask=cluster.scheduler_address)
    assert r1.n_candidates > 20 * CHUNK and g1.n_arcs > 1000 and r2.workers == 2
    assert_same_graph(g1, g2, costed=True)
    assert r1.arcs.status == r2.arcs.status and r1.arcs.inadmissible == r2.arcs.inadmissible
    # the bar advanced chunk by chunk, as the futures completed, to every candidate, and was closed
    assert len(bar.updates) > 20 and sum(bar.updates) == r2.n_candidates == bar.total and bar.closed


def test_results_are_put_in_chunk_order_whatever_the_order_of_completion(cluster, local_build, monkeypatch):
    distributed = pytest.importorskip("distributed")

    def last_first(futures):
        distributed.wait(futures)
        return list(reversed(futures))

    monkeypatch.setattr(distributed, "as_completed", last_first)
    g2, _ = build_graph(small_airspace(), SMALL_RULES, SMALL_SIGMA, chunk_arcs=CHUNK, cost=COST,
                        dask=cluster.scheduler_address)
    assert_same_graph(local_build[0], g2, costed=True)


def test_dask_local_cluster_from_the_command_line(tmp_path):
    pytest.importorskip("distributed")
    cfg = tmp_path / "c.toml"
    cfg.write_text(CLI_CONFIG.format(lat=47.4, lon=8.5))
    outs = []
    for extra in (["--workers", "1"], ["--dask", "local", "--workers", "2"]):
        out = tmp_path / f"g{len(outs)}.npz"
        assert main(["build", str(cfg), "-o", str(out), "--no-progress", *extra]) == 0
        outs.append(CoreGraph.load(out))
    assert outs[0].n_arcs > 100
    assert_same_graph(*outs)


def test_unreachable_scheduler_is_a_clear_error(quick_timeout):
    pytest.importorskip("distributed")
    with pytest.raises(CpgError, match="cannot reach a Dask scheduler at 'tcp://127.0.0.1:9'.*dask scheduler"):
        build_graph(small_airspace(), SMALL_RULES, SMALL_SIGMA, dask="tcp://127.0.0.1:9")


def test_unreachable_scheduler_on_the_command_line(tmp_path, capsys, quick_timeout):
    pytest.importorskip("distributed")
    cfg = tmp_path / "c.toml"
    cfg.write_text(CLI_CONFIG.format(lat=47.4, lon=8.5))
    rc = main(["build", str(cfg), "-o", str(tmp_path / "g.npz"), "--no-progress", "--dask", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("cpgplan: error: cannot reach a Dask scheduler") and "Traceback" not in err
    assert not (tmp_path / "g.npz").exists()


def test_scheduler_without_workers_is_a_clear_error(monkeypatch):
    distributed = pytest.importorskip("distributed")
    import cpgplan.graph.jobs

    monkeypatch.setattr(cpgplan.graph.jobs, "DASK_WORKERS_S", 1)
    with distributed.LocalCluster(n_workers=0, dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"}) as c:
        with pytest.raises(CpgError, match="has had no worker for 1 s; start some with `dask worker tcp://"):
            build_graph(small_airspace(), SMALL_RULES, SMALL_SIGMA, dask=c.scheduler_address)


def test_missing_distributed_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` raises ImportError
    with pytest.raises(CpgError, match=r"pip install -e '\.\[dask\]'"):
        build_graph(small_airspace(), SMALL_RULES, SMALL_SIGMA, dask="local")
