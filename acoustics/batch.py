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

import os
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from beadcol.acoustics.analysis import FlightTimeResult, analyse_run
from beadcol.common.errors import BeadcolError, ParameterError

__all__ = ["RunOutcome", "iter_analyse_runs", "analyse_runs", "output_names", "write_outputs"]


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
    """Write one run's outputs into ``folder``, replacing it whole and atomically.

    ``impacts.FMT``, ``clicks.FMT``, ``flight_times.FMT`` (``t_s``, ``t_fl_s``),
    ``branches.FMT`` (:meth:`FlightTimeResult.branch_table`), ``summary.json``
    (``to_dict()`` and the settings) and, with ``plot``, ``trace.png``.  Everything
    goes to a temporary sibling folder first, which then takes the place of
    ``folder``: an interrupted write leaves the old outputs or none.
    """
    import numpy as np
    import pandas as pd
    from beadcol.common.tables import write_json, write_table
    if fmt not in ("parquet", "csv"):
        raise ParameterError(f"fmt: expected 'parquet' or 'csv', got {fmt!r}")
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        meta = {"source": result.source, "sample_rate_hz": result.sample_rate_hz,
                "unit": result.unit, "gap_s": result.gap_s, "phase_source": result.phase_source}
        write_table(result.impacts, tmp / f"impacts.{fmt}", meta)
        write_table(result.clicks, tmp / f"clicks.{fmt}", meta)
        t = result.impact_times_s
        write_table(pd.DataFrame({"t_s": t[:-1] if t.size else np.zeros(0),
                                  "t_fl_s": result.flight_times_s}), tmp / f"flight_times.{fmt}", meta)
        write_table(result.branch_table(), tmp / f"branches.{fmt}", meta)
        summary = result.to_dict()
        summary["params"] = result.params
        write_json(summary, tmp / "summary.json")
        if plot:
            from beadcol.acoustics.plots import plot_trace
            from beadcol.acoustics.traces import open_trace
            plot_trace(open_trace(result.source), result, tmp / "trace.png")
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o777 & ~mask)
        old = None
        if folder.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{folder.name}.old.", dir=folder.parent))
            os.replace(folder, old / "x")
        os.replace(tmp, folder)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return folder


def _analyse(folder: str, kwargs: dict):
    try:
        return analyse_run(folder, **kwargs), None
    except BeadcolError as exc:
        return None, str(exc)


def iter_analyse_runs(folders: Iterable[str | Path], *, workers: int = 1,
                      out: str | Path | None = None, fmt: str = "parquet", plot: bool = True,
                      progress: bool = False, **kwargs) -> Iterator[RunOutcome]:
    """Analyse run folders, yielding each :class:`RunOutcome` as it finishes.

    Parameters
    ----------
    folders : iterable of path
    workers : int
        Worker processes (1: one run after the other in this process).
    out : path, optional
        Write each finished run's outputs into ``out / name``
        (:func:`output_names`, :func:`write_outputs`).
    fmt, plot
        As :func:`write_outputs`.
    progress : bool
        A tqdm progress bar over the runs.
    **kwargs
        Settings of :func:`~beadcol.acoustics.analyse_run`.

    Ctrl-C stops the batch: the runs not started are cancelled; those finished have
    their outputs written already.
    """
    folders = [Path(f) for f in folders]
    if not isinstance(workers, int) or workers < 1:
        raise ParameterError(f"workers: expected an integer >= 1, got {workers!r}")
    names = output_names(folders)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(folders), unit="run", leave=False)

    def finish(i, res, err):
        o = RunOutcome(folder=folders[i], name=names[i], result=res, error=err)
        if res is not None and out is not None:
            o.output = write_outputs(res, Path(out) / names[i], fmt=fmt, plot=plot)
        if bar is not None:
            bar.update(1)
        return o

    try:
        if workers == 1 or len(folders) <= 1:
            for i, f in enumerate(folders):
                yield finish(i, *_analyse(str(f), kwargs))
            return
        with ProcessPoolExecutor(max_workers=min(workers, len(folders))) as pool:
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


def analyse_runs(folders: Iterable[str | Path], **kwargs) -> list[RunOutcome]:
    """:func:`iter_analyse_runs`, collected in the order of ``folders``."""
    folders = [Path(f) for f in folders]
    got = list(iter_analyse_runs(folders, **kwargs))
    order = {id(f): i for i, f in enumerate(folders)}
    by_folder = {str(o.folder): o for o in got}
    return [by_folder[str(f)] for f in folders]
