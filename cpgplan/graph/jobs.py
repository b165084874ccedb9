"""The build's work units and where they run: in this process, a local process pool or a Dask cluster.

A work unit is a chunk of candidate arcs (:func:`_run_chunk`): the same code serially and in every
worker, each worker rebuilding the airspace, grid and side zones once per build (:func:`_context`),
so every runner returns the same arcs bit for bit. Split from :mod:`cpgplan.graph.build` (issue 17):
the build there decides *what* to solve, this module *where* it runs; the 3-D build uses both.
"""


from __future__ import annotations

import multiprocessing as mp
import os
import threading
from concurrent.futures import ProcessPoolExecutor


from cpgplan.airspace.planar import Airspace
from cpgplan.arcs.cubic import ArcSettings
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.arcs.connect import connect
from cpgplan.graph.cost import CostSettings, arc_costs
from cpgplan.errors import CpgError
from cpgplan.arcs.sides import SideZones

# -- running the work units: in this process, a local process pool or a Dask cluster ------
_BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
DASK_CONNECT_S = 10  # waiting for a scheduler to answer, s
DASK_WORKERS_S = 60  # waiting for a scheduler's first worker, s


class JobRunner:
    """:func:`run_jobs` for several batches of jobs on one executor (process pool, Dask client),
    made on first use and closed on exit."""

    def __init__(self, workers: int, dask: str | None = None):
        self.workers, self.dask, self._runner = workers, dask, None

    def __enter__(self) -> "JobRunner":
        return self

    def __exit__(self, *exc) -> None:
        if self._runner is not None:
            self._runner.close()
            self._runner = None

    def run(self, ctx: tuple, jobs: list, bar=None) -> list:
        if not jobs:
            return []
        if self.dask:
            if self._runner is None:
                self._runner = _DaskRunner(self.dask, self.workers)
            out, self.workers = self._runner.run(ctx, jobs, bar)
            return out
        if self.workers <= 1 or len(jobs) <= 1:  # a pool only pays for its interpreters with several chunks
            return [_advance(bar, _run_chunk(ctx, job)) for job in jobs]
        if self._runner is None:
            self._runner = _PoolRunner(self.workers)
        return self._runner.run(ctx, jobs, bar)


class _PoolRunner:
    """A spawn process pool, its workers without BLAS threads (they are the parallelism)."""

    def __init__(self, workers: int):
        self._saved = {k: os.environ.get(k) for k in _BLAS_THREAD_VARS}
        os.environ.update(dict.fromkeys(_BLAS_THREAD_VARS, "1"))
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))

    def run(self, ctx, jobs, bar):
        return [_advance(bar, r) for r in self._pool.map(_run_chunk, [ctx] * len(jobs), jobs)]

    def close(self):
        self._pool.shutdown(cancel_futures=True)
        for k, v in self._saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_jobs(ctx: tuple, jobs: list, workers: int, dask: str | None = None, bar=None) -> tuple[list, int]:
    """``[_run_chunk(ctx, job) for job in jobs]``, in job order whatever the order of completion,
    advancing ``bar`` by each chunk's candidates as it completes → (results, workers used).

    Without ``dask``: in this process, or a spawn process pool of ``workers`` when there are
    several chunks. With ``dask``: the chunks are Dask tasks on the scheduler at that address, or
    on a ``LocalCluster`` of ``workers`` single-threaded processes for ``"local"``.
    """
    with JobRunner(workers, dask) as runner:
        return runner.run(ctx, jobs, bar), runner.workers


def _advance(bar, result):
    if bar is not None:
        bar.update(len(result[0]))
    return result


class _DaskRunner:
    """:func:`run_jobs` on Dask: the context is scattered to every worker once, each chunk is a task.

    The tasks are the build's source-node chunks (:func:`source_chunks`), not spatial tiles: every
    arc is a pure function of its own data, so tiles would buy no locality; the chunks already
    balance the work (about ``chunk_arcs`` candidates each, whatever the layout of the zones); and
    their results concatenate in (src, dst) order with no re-sorting, so the graph is bit for bit
    the local build's. A worker rebuilds the airspace and its solver set-ups
    once (the per-process ``_context`` cache); its threads run chunks one at a time (the cache and
    the OSQP set-ups are not thread-safe), so start workers with ``--nthreads 1``.
    """

    def __init__(self, address: str, workers: int):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise CpgError("--dask needs dask.distributed: install it with pip install -e '.[dask]' "
                           "(or pip install 'dask[distributed]')") from None
        self.cluster = self.client = None
        self._shared = None
        try:
            if address == "local":
                # No dashboard; the scheduler's HTTP server on a free port (two builds do not fight over 8787).
                self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                            dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"})
                self.client = Client(self.cluster)
            else:
                try:
                    self.client = Client(address, timeout=f"{DASK_CONNECT_S}s")
                except Exception as e:  # refused, timed out, a malformed address, something else answering
                    raise CpgError(f"cannot reach a Dask scheduler at {address!r} ({type(e).__name__}: {e}); start "
                                   "one with `dask scheduler` and workers with `dask worker ADDRESS --nthreads 1`, "
                                   "give its tcp://HOST:PORT address, or use --dask local") from None
                try:
                    self.client.wait_for_workers(1, timeout=DASK_WORKERS_S)
                except TimeoutError:
                    raise CpgError(f"the Dask scheduler at {address!r} has had no worker for {DASK_WORKERS_S} s; "
                                   f"start some with `dask worker {address} --nthreads 1`") from None
        except BaseException:
            self.close()
            raise

    def run(self, ctx: tuple, jobs: list, bar) -> tuple[list, int]:
        from distributed import as_completed

        if self._shared is None or self._shared[0] is not ctx:
            [shared] = self.client.scatter([ctx], broadcast=True)
            self._shared = (ctx, shared)
        futures = [self.client.submit(_run_chunk_locked, self._shared[1], job, pure=False) for job in jobs]
        order = {f.key: i for i, f in enumerate(futures)}
        results = [None] * len(jobs)
        for f in as_completed(futures):
            results[order[f.key]] = _advance(bar, f.result())
        return results, len(self.client.nthreads())

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self.client = self.cluster = None


_CHUNK_LOCK = threading.Lock()


def _run_chunk_locked(ctx: tuple, job: tuple):
    """:func:`_run_chunk`, one at a time per process (a Dask worker may run tasks in threads)."""
    with _CHUNK_LOCK:
        return _run_chunk(ctx, job)


# -- work units: the same code serially and in every worker ------------------------------
_CTX: dict = {}


def _context_key(airspace: Airspace, grid: ClearanceGrid, arc_settings: ArcSettings) -> tuple:
    return (airspace.fingerprint(), grid.x0, grid.y0, grid.cell_m, grid.values.shape, arc_settings)


def _context(ctx: tuple) -> dict:
    """Per process and build: the airspace (prepared geometries), the grid and the side zones, once."""
    key, (airspace_dict, grid_args, arc_settings, *cost) = ctx
    if _CTX.get("key") != key:
        airspace = Airspace.from_dict(airspace_dict)
        _CTX.clear()
        _CTX.update(key=key, airspace=airspace, grid=ClearanceGrid(*grid_args), settings=arc_settings,
                    zones=SideZones.from_airspace(airspace, arc_settings.side_pad_m),
                    cost=CostSettings.from_dict(cost[0]) if cost and cost[0] else None)
    return _CTX


def _run_chunk(ctx: tuple, job: tuple):
    x0, y0, theta, chord, m0, m1 = job
    c = _context(ctx)
    r = connect(c["airspace"], c["grid"], c["zones"], c["settings"], x0, y0, theta, chord, m0, m1)
    weights = None
    if c["cost"] is not None:  # the arcs' eq. (5) costs, here in the worker (the build's costliest extra)
        k = r.ok
        weights = arc_costs(c["cost"], c["grid"], x0[k], y0[k], theta[k], chord[k], r.coef, r.length)
    return r.ok, r.coef, r.length, r.stats, weights
