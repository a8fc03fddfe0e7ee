"""Where many simulations run: local worker processes, or a Dask cluster.

Fits evaluate a design of simulations and sweeps run grids of them; both hand their work to
an executor with the :class:`concurrent.futures.Executor` interface, so that local processes
and a Dask cluster are interchangeable (``distributed.Client.get_executor()`` has it).

Workers are started single-threaded (``NUMBA_NUM_THREADS=1``, BLAS on one thread): each runs
one simulation at a time, and the machine's cores are shared by running one worker per core.
The numba cache is warmed in the parent before workers start (:func:`warm_kernels`), so that
workers load compiled kernels instead of each compiling them at once.  On a Dask cluster,
whose workers may not share this machine's disk, every worker is prepared the same way
(BLAS on one thread, kernels compiled or loaded) before the first task reaches it; start the
workers themselves with ``--nthreads 1`` and ``NUMBA_NUM_THREADS=1`` in their environment.
"""
from __future__ import annotations

import functools
import os
from concurrent.futures import Executor, ProcessPoolExecutor

__all__ = ["make_executor", "simulation_version", "source_hash", "warm_kernels", "worker_count"]

_SINGLE_THREAD_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
                      "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def worker_count(workers: int | None = None) -> int:
    """The number of local workers: ``workers``, or the cores this process may use."""
    if workers is not None:
        if workers < 1:
            from beadcol.common.errors import ParameterError
            raise ParameterError(f"workers: expected an integer >= 1, got {workers!r}")
        return int(workers)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def source_hash(*modules) -> str:
    """A hash (12 hex digits) of the ``.py`` files of the given packages or modules: the
    part of a stored result's key that changes when the code that made it changes."""
    import hashlib
    from pathlib import Path
    h = hashlib.sha256()
    for mod in modules:
        f = Path(mod.__file__)
        files = sorted(f.parent.glob("*.py")) if f.name == "__init__.py" else [f]
        for p in files:
            h.update(p.name.encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:12]


@functools.lru_cache(maxsize=1)
def simulation_version() -> str:
    """beadcol's version and a hash of the sources a simulation's numbers depend on.

    The hash covers the ``.py`` files of :mod:`beadcol.sim` and :mod:`beadcol.common`; stores
    of finished simulations (sweeps, a fit's design) put it in their keys, so that a change
    of the simulation invalidates them and nothing else does.
    """
    from beadcol import __version__
    import beadcol.common as common
    import beadcol.sim as sim
    return f"{__version__}+{source_hash(sim, common)}"


def _init_worker() -> None:
    os.environ.update(_SINGLE_THREAD_ENV)
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        pass


def _prepare_dask_worker() -> None:
    _init_worker()
    warm_kernels()


def warm_kernels() -> None:
    """Compile (or load from the cache) every kernel of the simulation in this process:
    both cluster methods, every observable, a few tiny runs (a second or so once cached)."""
    from beadcol.sim import Observables, SimParams, simulate
    obs = Observables(profile_bins=20, cm_samples=True, flight_times=True, collisions=True,
                      event_intervals=True, frame_rate_hz=500.0)
    for method in ("lrv", "icw"):
        for eps in (0.95, 0.6):
            simulate(SimParams.from_gamma(3.0, beads=4, eps=eps, method=method), periods=20,
                     seed=1, observables=obs)
    simulate(SimParams.from_gamma(3.0, beads=3, eps=0.9), periods=2, seed=1,
             observables=Observables(trajectory_events=True))


def make_executor(scheduler: str | None = None, workers: int | None = None) -> Executor:
    """An executor for simulations.

    Parameters
    ----------
    scheduler : str or None
        ``None``: local worker processes (one per core, or ``workers``).  ``'tcp://HOST:PORT'``
        (or any address ``dask.distributed.Client`` accepts): the Dask cluster there, through
        ``Client.get_executor()``; needs ``pip install 'beadcol[dask]'``.
    workers : int or None
        Number of local worker processes (ignored with a scheduler).

    Returns
    -------
    concurrent.futures.Executor
        Use it as a context manager; shutting it down closes the pool (or the Dask client).
    """
    if scheduler is not None:
        try:
            from distributed import Client
        except ImportError:
            from beadcol.common.errors import ParameterError
            raise ParameterError(f"--scheduler {scheduler}: dask.distributed is not installed "
                                 "(pip install 'beadcol[dask]')") from None
        client = Client(scheduler)
        client.run(_prepare_dask_worker)
        ex = client.get_executor()
        _close = ex.shutdown

        def shutdown(wait: bool = True, **kw):  # closing the executor closes its client
            _close(wait=wait)
            client.close()
        ex.shutdown = shutdown
        return ex
    import multiprocessing as mp
    import sys
    # fork is fastest and inherits the warmed state; it is unsafe once threads run (Python >= 3.12 warns)
    method = "fork" if sys.platform.startswith("linux") and sys.version_info < (3, 12) else "spawn"
    return ProcessPoolExecutor(max_workers=worker_count(workers), initializer=_init_worker,
                               mp_context=mp.get_context(method))
