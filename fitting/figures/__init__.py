"""The paper's figures, each from the table of a sweep (specs in ``data/sweeps/``).

One module per figure (``fig04`` ... ``fig15``) exposes ``FIGURES`` (figure id -> the
sweeps it plots) and ``plot(tables, out, scaling)``: it only reads the sweeps' tables and
writes ``ID.png``, ``ID.pdf`` and ``ID.csv`` (the plotted data, units in the columns).
Shared style: :mod:`._style`.  :func:`make_figures` runs the sweeps (cached run by run
under ``OUT/sweeps/``), fits the scaling laws (:mod:`beadcol.fitting.scaling`) and plots.

A spec's ``[quick]`` table overrides its ``[sweep]``, ``[params]`` and ``[random]`` entries
for ``--quick`` (reduced statistics).
"""
from __future__ import annotations

import importlib
import logging
import time
from pathlib import Path
from typing import Iterable

import pandas as pd

__all__ = ["MODULES", "figure_ids", "sweep_spec", "make_figures", "FigureSet"]

log = logging.getLogger("beadcol.figures")

MODULES = ("fig06", "fig04", "fig07", "fig08", "fig02", "fig03", "fig05", "fig15",
           "fig12_14", "fig09_11")
"""Figure modules in the order they are made."""

SCALING_SWEEPS = ("fig7a", "fig7b", "fig8a", "fig8b")


def _module(name: str):
    return importlib.import_module(f"beadcol.fitting.figures.{name}")


def _available() -> dict[str, str]:
    out = {}
    for m in MODULES:
        try:
            mod = _module(m)
        except ModuleNotFoundError as exc:
            if exc.name == f"beadcol.fitting.figures.{m}":
                continue
            raise
        for fid in mod.FIGURES:
            out[fid] = m
    return out


def figure_ids() -> list[str]:
    """The figure ids this version makes (``'2'``, ``'3a'``, ... ``'8b'``)."""
    return list(_available())


def sweep_spec(name: str, quick: bool = False) -> dict:
    """The raw spec ``data/sweeps/NAME.toml``, with its ``[quick]`` overrides if ``quick``."""
    import tomllib
    from beadcol.data import _HERE
    raw = tomllib.loads((_HERE / "sweeps" / f"{name}.toml").read_text())
    q = raw.pop("quick", {})
    if quick:
        for table, over in q.items():
            raw[table] = {**raw.get(table, {}), **over}
    raw.setdefault("sweep", {})["name"] = name
    return raw


def _length(settings: dict) -> float:
    p = settings["periods"]
    if isinstance(p, dict):
        return float(p.get("events", 0) or p.get("tau_d", 1))
    return float(p)


def _full_over_quick(name: str) -> float:
    """How much more a sweep costs at full statistics: ratio of runs times ratio of run length."""
    from beadcol.fitting.sweep import expand
    full, quick = expand(sweep_spec(name, False)), expand(sweep_spec(name, True))
    return len(full) / len(quick) * _length(full.settings) / _length(quick.settings)


class FigureSet:
    """What :func:`make_figures` made: figure id -> files, the scaling table, the costs."""

    def __init__(self):
        self.figures: dict[str, list[Path]] = {}
        self.scaling: pd.DataFrame | None = None
        self.sweeps: dict[str, dict] = {}
        self.failed: dict[str, str] = {}

    def to_dict(self) -> dict:
        sc = {}
        if self.scaling is not None:
            for r in self.scaling.to_dict("records"):
                sc[r["name"]] = {"value": r["value"], "err": r["err"], "paper": r["paper"],
                                 "points": r["points"]}
        core_s = sum(s["core_s"] for s in self.sweeps.values())
        full_s = sum(s["projected_full_core_s"] for s in self.sweeps.values())
        return {"figures": {k: [str(p) for p in v] for k, v in self.figures.items()},
                "scaling": sc, "sweeps": self.sweeps, "core_hours": core_s / 3600,
                "full_set_core_hours": full_s / 3600,
                "failed": self.failed}


def make_figures(ids: Iterable[str] | None, out: Path, *, quick: bool = False,
                 scheduler: str | None = None, workers: int | None = None,
                 progress: bool = False) -> FigureSet:
    """Run the sweeps the figures ``ids`` need, fit the scaling laws and plot.

    Parameters
    ----------
    ids : iterable of str or None
        Figure ids (``'6'``, ``'8b'``, ...) and/or ``'scaling'``; ``None``: all.
    out : Path
        Folder of the figures (``OUT/ID.png|pdf|csv``), the scaling table
        (``OUT/scaling.csv``, ``OUT/scaling.md``) and the sweeps' stores (``OUT/sweeps/``).
    quick : bool
        Reduced statistics (each spec's ``[quick]`` table).
    """
    from beadcol.common.tables import write_table
    from beadcol.fitting.sweep import run_sweep
    from beadcol.fitting import scaling as S

    avail = _available()
    want = list(avail) + ["scaling"] if ids is None else list(ids)
    from beadcol.common.errors import ParameterError
    bad = [i for i in want if i not in avail and i != "scaling"]
    if bad:
        raise ParameterError(f"--only: unknown figure(s) {', '.join(bad)}; this version makes "
                             f"{', '.join(avail)} and 'scaling'")
    mods: dict[str, list[str]] = {}
    for fid in want:
        if fid != "scaling":
            mods.setdefault(avail[fid], []).append(fid)
    sweeps: list[str] = []
    for m in mods:
        sweeps += [s for s in _module(m).SWEEPS if s not in sweeps]
    need_scaling = "scaling" in want or any(_module(m).USES_SCALING for m in mods)
    if need_scaling:
        sweeps += [s for s in SCALING_SWEEPS if s not in sweeps]
    from beadcol.common.tables import OUTPUT_MARKER, check_output_dir, write_json
    out = check_output_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    if not (out / OUTPUT_MARKER).exists():
        write_json({"command": "figures", "quick": quick}, out / OUTPUT_MARKER)
    res = FigureSet()
    tables: dict[str, pd.DataFrame] = {}
    for name in sweeps:
        t0 = time.perf_counter()
        r = run_sweep(sweep_spec(name, quick), out / "sweeps" / name, scheduler=scheduler,
                      workers=workers, progress=progress)
        tables[name] = r.table
        res.sweeps[name] = {"runs": r.runs, "done": r.done, "cached": r.cached, "failed": r.failed,
                            "core_s": float(r.table["worker_cpu_s"].sum()) if len(r.table) else 0.0,
                            "wall_s": time.perf_counter() - t0}
        res.sweeps[name]["projected_full_core_s"] = (
            res.sweeps[name]["core_s"] * _full_over_quick(name) if quick else res.sweeps[name]["core_s"])
        if r.interrupted:
            raise KeyboardInterrupt
    if need_scaling:
        res.scaling = S.scaling_table(tables)
        write_table(res.scaling, out / "scaling.csv", {"kind": "scaling table", "quick": quick})
        from beadcol.common.tables import atomic_path
        with atomic_path(out / "scaling.md") as tmp:
            tmp.write_text(S.table_markdown(res.scaling))
        if "scaling" in want:
            res.figures["scaling"] = [out / "scaling.csv", out / "scaling.md"]
    for m, fids in mods.items():
        mod = _module(m)
        for fid in fids:
            try:
                res.figures[fid] = mod.plot(fid, tables, out, res.scaling)
            except Exception as exc:  # one figure's failure does not lose the others
                log.warning("figure %s failed: %s: %s", fid, type(exc).__name__, exc)
                res.failed[fid] = f"{type(exc).__name__}: {exc}"
    return res
