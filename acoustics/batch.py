"""Many runs: analysed one per core, each run's outputs written as soon as it is done.

:func:`iter_analyse_runs` yields a :class:`RunOutcome` per run folder as each
finishes (in worker processes when ``workers > 1``): the result, or the error that
run raised -- a bad run is reported and the others go on.  With ``out`` given, each
finished run's outputs are written at once into their own folder (:func:`write_outputs`),
named by :func:`output_names` so that runs of the same name (``day1/run``,
``day2/run``) do not collide; an interrupted batch keeps every run finished before
the interruption.  The runtime -- how many worker processes -- is the explicit
``workers`` argument; each worker runs the same single-threaded analysis as
:func:`~beadcol.acoustics.analyse_run`.
"""
from __future__ import annotations

import logging
import os
import signal
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from beadcol.acoustics.analysis import FlightTimeResult, analyse_run
from beadcol.common.errors import BeadcolError, ParameterError

__all__ = ["RunOutcome", "iter_analyse_runs", "output_names", "write_outputs"]


@dataclass
class RunOutcome:
    """One run of a batch: its result, or the error it raised.

    Attributes
    ----------
    folder : Path
    name : str
        Its output folder's name (:func:`output_names`).
    result : FlightTimeResult or None
    error : str or None
        The message of the run's error (an input or parameter error).
    output : Path or None
        Where its outputs were written.
    """

    folder: Path
    name: str
    result: FlightTimeResult | None = None
    error: str | None = None
    output: Path | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def output_names(folders: Iterable[str | Path]) -> list[str]:
    """Distinct output-folder names: each run folder's name, or where two share it,
    its last path components joined by ``_`` (``day1_run``, ``day2_run``), numbered
    when even those agree."""
    paths = [Path(os.path.abspath(f)) for f in folders]
    names = []
    for p in paths:
        depth = 1
        while True:
            cand = "_".join(p.parts[-depth:]).strip("/_") or "run"
            same = [q for q in paths if q != p and "_".join(q.parts[-depth:]) == cand]
            if not same or depth >= len(p.parts):
                break
            depth += 1
        names.append(cand)
    seen: dict[str, int] = {}
    out = []
    for n in names:
        k = seen.get(n, 0)
        seen[n] = k + 1
        out.append(n if k == 0 else f"{n}_{k + 1}")
    return out


def write_outputs(result: FlightTimeResult, folder: str | Path, *, fmt: str = "parquet",
                  plot: bool = True) -> Path:
    """Write one run's outputs into the existing folder ``folder``.

    ``impacts.FMT``, ``clicks.FMT``, ``flight_times.FMT`` (``t_s``, ``t_fl_s``),
    ``branches.FMT`` (:meth:`FlightTimeResult.branch_table`), ``summary.json``
    (``to_dict()`` and the settings) and, with ``plot``, ``trace.png``.  Call it on the
    temporary folder of :func:`beadcol.common.tables.output_dir`, which swaps the
    finished set in whole.
    """
    import numpy as np
    import pandas as pd
    from beadcol.common.tables import write_json, write_table
    if fmt not in ("parquet", "csv"):
        raise ParameterError(f"fmt: expected 'parquet' or 'csv', got {fmt!r}")
    folder = Path(folder)
    meta = {"source": result.source, "sample_rate_hz": result.sample_rate_hz,
            "unit": result.unit, "gap_s": result.gap_s, "phase_source": result.phase_source}
    write_table(result.impacts, folder / f"impacts.{fmt}", meta)
    write_table(result.clicks, folder / f"clicks.{fmt}", meta)
    t = result.impact_times_s
    write_table(pd.DataFrame({"t_s": t[:-1] if t.size else np.zeros(0),
                              "t_fl_s": result.flight_times_s}), folder / f"flight_times.{fmt}", meta)
    write_table(result.branch_table(), folder / f"branches.{fmt}", meta)
    summary = result.to_dict()
    summary["params"] = result.params
    write_json(summary, folder / "summary.json")
    if plot:
        from beadcol.acoustics.plots import plot_trace
        from beadcol.acoustics.traces import open_trace
        plot_trace(open_trace(result.source, sample_rate_hz=result.sample_rate_hz), result,
                   folder / "trace.png", channel=int(result.params.get("channel", 0)))
    return folder


def _init_worker(log_level: int) -> None:
    """In each worker: BLAS on one thread (one analysis per core), the caller's log
    level, and Ctrl-C ignored (the caller handles it and cancels what has not started)."""
    from threadpoolctl import threadpool_limits
    threadpool_limits(1)
    logging.getLogger("beadcol.acoustics").setLevel(log_level)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _analyse(folder: str, kwargs: dict):
    try:
        return analyse_run(folder, **kwargs), None
    except BeadcolError as exc:
        return None, str(exc)


def iter_analyse_runs(folders: Iterable[str | Path], *, workers: int = 1,
                      out: str | Path | None = None, fmt: str = "parquet", plot: bool = True,
                      progress: bool = False, marker: dict | None = None,
                      **kwargs) -> Iterator[RunOutcome]:
    """Analyse run folders, yielding each :class:`RunOutcome` as it finishes.

    Parameters
    ----------
    folders : iterable of path
    workers : int
        Worker processes (1: one run after the other in this process).
    out : path, optional
        The batch's output folder: checked and emptied before the first run (an
        earlier beadcol output there is removed whole,
        :func:`beadcol.common.tables.output_dir`), then each finished run's outputs
        are swapped in whole as ``out / name`` (:func:`output_names`,
        :func:`write_outputs`).
    fmt, plot
        As :func:`write_outputs`.
    progress : bool
        A tqdm progress bar over the runs.
    marker : dict, optional
        Written into each output folder's marker file.
    **kwargs
        Settings of :func:`~beadcol.acoustics.analyse_run`.

    Ctrl-C stops the batch: the runs not started are cancelled; those finished have
    their outputs written already.
    """
    from beadcol.common.tables import output_dir
    folders = [Path(f) for f in folders]
    if not isinstance(workers, int) or workers < 1:
        raise ParameterError(f"workers: expected an integer >= 1, got {workers!r}")
    names = output_names(folders)
    if out is not None:
        with output_dir(out, marker=marker):
            pass  # (an empty, marked folder in place of any earlier output)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(folders), unit="run", leave=False)

    def finish(i, res, err):
        o = RunOutcome(folder=folders[i], name=names[i], result=res, error=err)
        if res is not None and out is not None:
            with output_dir(Path(out) / names[i], marker=marker) as tmp:
                write_outputs(res, tmp, fmt=fmt, plot=plot)
            o.output = Path(out) / names[i]
        if bar is not None:
            bar.update(1)
        return o

    try:
        if workers == 1 or len(folders) <= 1:
            from threadpoolctl import threadpool_limits
            for i, f in enumerate(folders):
                # BLAS on one thread, as in the workers: the analysis' matrices are small
                # (a few dozen rows), and BLAS threads on them cost more than they save
                with threadpool_limits(1):
                    got = _analyse(str(f), kwargs)
                yield finish(i, *got)
            return
        import multiprocessing as mp
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        level = logging.getLogger("beadcol.acoustics").getEffectiveLevel()
        with ProcessPoolExecutor(max_workers=min(workers, len(folders)), mp_context=ctx,
                                 initializer=_init_worker, initargs=(level,)) as pool:
            futs = {pool.submit(_analyse, str(f), kwargs): i for i, f in enumerate(folders)}
            try:
                for fut in as_completed(futs):
                    yield finish(futs[fut], *fut.result())
            except BaseException:
                for fut in futs:
                    fut.cancel()
                raise
    finally:
        if bar is not None:
            bar.close()

