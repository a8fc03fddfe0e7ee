"""Many run folders at once: one analysis per core, in worker processes.

:func:`acoustics.analyse_run` spreads one trace over the machine's cores with
threads (blocks of the first pass, halves of the fold, phase rows), but much of an
analysis is serial Python and numpy that holds the GIL: on two cores a 10-s trace
takes ~14 ms with the second thread against ~17 ms without it (``beadcol bench audio
--stages``: ``wall_ms`` against ``inline_wall_ms``).  A batch -- the runs
of a bifurcation diagram, the noise draws of a benchmark, the traces a fit
simulates -- goes faster with one single-threaded analysis per core in its own
process: ~9 ms per 10-s trace on two cores (``beadcol bench audio``'s ``batch x``
column measures it).  Each worker runs the very same analysis with every pool call
inline (:data:`acoustics.onsets._SINGLE_THREAD`), so its results equal
:func:`~acoustics.analyse_run`'s to the bit.

The worker processes are started once and kept (like the analysis' thread pool):
forked from the calling process on Linux (they inherit its compiled kernels), started
by a fork server or spawned elsewhere (:func:`_start_method`; then each loads the
numba cache once, ~0.5 s); either way with the caller's ``acoustics`` log level.  They ignore Ctrl-C: the caller's
``KeyboardInterrupt`` cancels the runs not started, and the runs done are kept by
:func:`iter_analyse_runs`'s consumer.
"""
from __future__ import annotations

import atexit
import logging
import os
import signal
import threading
from pathlib import Path
from typing import Iterable, Iterator

from beadcol.common.errors import ParameterError

_POOL = None  # (executor, workers)
_POOL_LOCK = threading.Lock()


def default_workers() -> int:
    """The cores this process may run on (``os.sched_getaffinity`` where available)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


def _init_worker(log_level: int) -> None:
    """In each worker: no threads of its own -- neither the analysis' pool nor BLAS's
    (the template correlations are ``dgemm`` calls: with OpenBLAS's threads in every
    worker, two workers on two cores took 80 ms per 6-s Gamma = 4.6 trace at 10 dB
    instead of 20: the bench's batch column at 149-157x instead of 580-593x) -- the caller's log level, and no Ctrl-C (the caller handles it and
    cancels what has not started)."""
    import beadcol.acoustics.onsets as onsets
    onsets._SINGLE_THREAD = True
    try:
        from threadpoolctl import threadpool_limits
        # (scipy's BLAS, whose dgemm the numba kernels call, loaded first -- numpy's came
        # with acoustics -- so that the limit holds for both: a spawned worker has not
        # loaded scipy's yet)
        import scipy.linalg.cython_blas  # noqa: F401
        threadpool_limits(1)  # (for the life of the worker)
    except ImportError:  # pragma: no cover - a dependency; without it, BLAS keeps its threads
        pass
    logging.getLogger("beadcol.acoustics").setLevel(log_level)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _start_method() -> str:
    """``fork`` on Linux (the workers inherit the compiled kernels: no start-up), unless
    Python >= 3.12 sees other threads alive (it warns that forking them may deadlock;
    the analysis' own pool threads are idle and never used by a worker, but the warning
    is right in general); else ``forkserver`` or ``spawn`` (macOS, Windows: each worker
    then loads the numba cache once, ~0.5 s)."""
    import multiprocessing as mp
    import sys
    methods = mp.get_all_start_methods()
    if (sys.platform.startswith("linux") and "fork" in methods
            and (sys.version_info < (3, 12) or threading.active_count() == 1)):
        return "fork"
    return "forkserver" if "forkserver" in methods else "spawn"


def _analyse(folder: str, kwargs: dict):
    from beadcol.acoustics.flight_times import analyse_run
    return analyse_run(folder, **kwargs)


def _executor(workers: int):
    global _POOL
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    with _POOL_LOCK:
        if _POOL is not None and _POOL[1] == workers and not getattr(_POOL[0], "_broken", False):
            return _POOL[0]
        if _POOL is not None:
            _POOL[0].shutdown(wait=False, cancel_futures=True)
        ex = ProcessPoolExecutor(workers, mp_context=mp.get_context(_start_method()),
                                 initializer=_init_worker,
                                 initargs=(logging.getLogger("beadcol.acoustics").getEffectiveLevel(),))
        _POOL = (ex, workers)
        return ex


def shutdown() -> None:
    """Stop the worker processes (they are otherwise kept until the interpreter exits)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is not None:
            _POOL[0].shutdown(wait=True, cancel_futures=True)
            _POOL = None


atexit.register(shutdown)  # (the workers stopped before the interpreter's teardown, not during it)


def iter_analyse_runs(folders: Iterable[str | Path], *, workers: int | None = None,
                      progress: bool = False, **kwargs) -> Iterator:
    """:func:`acoustics.analyse_run` on each folder, one analysis per core; yields the
    results in the order of ``folders`` as they are done.

    Parameters
    ----------
    folders : iterable of path
        Run folders (``experiment.toml`` + ``mic.wav``/``mic.csv``); consumed as the
        workers need them (a generator may write each folder just in time).
    workers : int, optional
        Worker processes (default: the cores this process may use).  With 1, the runs
        are analysed here, one after the other, each with the usual threads.
    progress : bool
        A tqdm bar over the runs.
    **kwargs
        Passed to :func:`~acoustics.analyse_run` (picklable values only).

    Yields
    ------
    FlightTimeResult
        One per folder, in order.  The first run that fails raises its error (an
        :class:`~common.errors.InputError` naming the file) here, after the results
        before it; the runs after it are cancelled.
    """
    from beadcol.acoustics.flight_times import analyse_run
    workers = default_workers() if workers is None else workers
    if not (isinstance(workers, int) and workers >= 1):
        raise ParameterError(f"workers: expected an integer >= 1, got {workers!r}")
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(desc="runs", unit="run", leave=False)
    try:
        if workers == 1:
            for f in folders:
                yield analyse_run(f, **kwargs)
                if bar is not None:
                    bar.update()
            return
        ex = _executor(workers)
        it = iter(folders)
        pending = []  # futures in the order of the folders; at most 2 per worker ahead
        done_all = False
        try:
            while True:
                while not done_all and len(pending) < 2 * workers:
                    try:
                        f = next(it)
                    except StopIteration:
                        done_all = True
                        break
                    pending.append(ex.submit(_analyse, str(f), kwargs))
                if not pending:
                    return
                res = pending.pop(0).result()
                if bar is not None:
                    bar.update()
                yield res
        finally:
            for fut in pending:  # (an error, Ctrl-C or an abandoned generator)
                fut.cancel()
    finally:
        if bar is not None:
            bar.close()


def analyse_runs(folders: Iterable[str | Path], *, workers: int | None = None,
                 progress: bool = False, **kwargs) -> list:
    """:func:`iter_analyse_runs` as a list (see there)."""
    return list(iter_analyse_runs(folders, workers=workers, progress=progress, **kwargs))
