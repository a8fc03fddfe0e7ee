"""``beadcol audio RUN_DIR [RUN_DIR ...]``: microphone trace -> impacts, T_fl, branches.

A thin layer over :func:`acoustics.analyse_run`; no signal processing here.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from beadcol.common.errors import InputError, ParameterError
from beadcol.fitting.cli._common import add_common_args, compile_notice, out_dir, progress

COLD_START_S = 50
"""Typical first start of ``beadcol audio`` (s) while numba compiles the analyser's kernels
(``beadcol bench startup`` measures it on this machine)."""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "audio", help="microphone trace -> block-plate impacts, flight times T_fl and branches",
        description="Detect the collision clicks in a run folder's microphone trace (mic.wav or "
                    "mic.csv beside experiment.toml), tell block-plate impacts from bead-bead "
                    "clicks, and report the flight times T_fl between impacts, their branches "
                    "(period-n states) and each impact's drive phase. With several run folders, "
                    "also the bifurcation diagram T_fl against Gamma.",
        epilog="Outputs in --out: impacts.parquet (t_s, phase_rad, amplitude, snr_db, clicks, "
               "clipped), clicks.parquet (every click with its kind), flight_times.parquet "
               "(t_s, t_fl_s), summary.json (branches, period, settings), trace.png (the trace "
               "with impacts marked); with several runs also bifurcation.csv/.png. "
               "Exit 1: bad or missing input file (named); 2: bad option.")
    p.add_argument("run_dir", nargs="+", metavar="RUN_DIR", help="run folder(s)")
    p.add_argument("--format", choices=("parquet", "csv"), default="parquet",
                   help="table format in --out (default parquet)")
    p.add_argument("--gap-s", type=float, default=None,
                   help="chatter-grouping gap (s); default 0.1/f, the rule the simulation uses")
    p.add_argument("--branch-tol-s", type=float, default=None,
                   help="tolerance for the T_fl branches (s); default 0.01/f")
    p.add_argument("--phase", choices=("auto", "reference", "inelastic-fit", "none"),
                   default="auto", help="drive phase from the reference channel, or fitted from "
                   "the impacts (completely inelastic block), or none (default auto)")
    p.add_argument("--threshold", type=float, default=None,
                   help="detection threshold (robust standard deviations, default 10)")
    p.add_argument("--highpass-hz", type=float, default=None,
                   help="high-pass corner removing DC and hum (Hz, default 1000)")
    p.add_argument("--no-refine", action="store_true",
                   help="skip the template refinement of impact times")
    p.add_argument("--no-second-pass", action="store_true",
                   help="skip the matched-filter pass for impacts too weak for the first pass")
    p.add_argument("--engine", choices=("auto", "numba", "python"), default="auto")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="with several RUN_DIRs: analyse N at once, one per core in worker "
                        "processes (default: the cores; the same results as one at a time)")
    p.add_argument("--no-plot", action="store_true", help="do not write trace.png")
    add_common_args(p, out_help="output folder (default beadcol-out/audio/RUN_NAME, or "
                                "beadcol-out/audio with one sub-folder per run when several); "
                                "each run's folder is replaced whole")
    p.set_defaults(func=run)


def _settings(args) -> dict:
    """The analysis settings of the options (keyword arguments of analyse_run)."""
    from beadcol.acoustics.onsets import OnsetParams
    kw = {}
    for name in ("threshold", "highpass_hz"):
        v = getattr(args, name)
        if v is not None:
            kw[name] = v
    return dict(gap_s=args.gap_s, branch_tol_s=args.branch_tol_s, phase=args.phase,
                refine=not args.no_refine, second_pass=not args.no_second_pass,
                params=OnsetParams(**kw), engine=args.engine)


def _write(result, out: Path, fmt: str, plot: bool) -> list[Path]:
    import numpy as np
    import pandas as pd
    from beadcol.acoustics import open_trace, plot_trace
    from beadcol.common.tables import write_json, write_table
    meta = {"source": result.source, "sample_rate_hz": result.sample_rate_hz, "unit": result.unit,
            "gap_s": result.gap_s, "phase_source": result.phase_source}
    paths = [
        write_table(result.impacts, out / f"impacts.{fmt}", meta),
        write_table(result.clicks, out / f"clicks.{fmt}", meta),
        write_table(pd.DataFrame({"t_s": result.impacts["t_s"].to_numpy()[:-1]
                                  if len(result.impacts) else np.zeros(0),
                                  "t_fl_s": result.flight_times_s}), out / f"flight_times.{fmt}", meta),
    ]
    summary = result.to_dict()
    summary["params"] = result.params
    paths.append(write_json(summary, out / "summary.json"))
    if plot:
        tr = open_trace(result.source)
        paths.append(plot_trace(tr, result, out / "trace.png"))
    return paths


def run(args) -> int:
    from beadcol import acoustics
    from beadcol.fitting.cli import emit_json
    folders = [Path(d) for d in args.run_dir]
    for f in folders:
        if not f.is_dir():
            raise InputError(f"{f}: not a run folder (no such directory)")
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"--workers: expected >= 1, got {args.workers}")
    out = out_dir(args, "audio", *([folders[0].resolve().name] if len(folders) == 1 else []))
    compile_notice(args, "beadcol.acoustics._kernels", "_detect_pass", COLD_START_S)
    # analyse everything first: nothing is written unless every run succeeded
    bar = progress(args)
    if len(folders) == 1:  # (one run: its own threads, its own progress bar)
        results = [acoustics.analyse_run(folders[0], progress=bar, **_settings(args))]
    else:
        results = acoustics.analyse_runs(folders, workers=args.workers, progress=bar,
                                         **_settings(args))
    from beadcol import __version__
    from beadcol.common.tables import output_dir
    marker = {"command": "audio", "version": __version__}
    with output_dir(out, marker=marker) as tmp:
        for f, r in zip(folders, results):
            sub = tmp if len(folders) == 1 else tmp / f.name
            sub.mkdir(exist_ok=True)
            _write(r, sub, args.format, not args.no_plot)
        if len(results) > 1:
            from beadcol.acoustics import bifurcation_diagram, plot_bifurcation
            from beadcol.common.tables import write_table
            diag = bifurcation_diagram(results)
            write_table(diag, tmp / "bifurcation.csv")
            if not args.no_plot:
                plot_bifurcation(diag, tmp / "bifurcation.png",
                                 frequency_hz=results[0].frequency_hz)
    if args.json:
        if len(results) == 1:
            emit_json(results[0].to_dict())
        else:
            from beadcol.acoustics import bifurcation_diagram
            diag = bifurcation_diagram(results)
            emit_json({"runs": [r.to_dict() for r in results],
                       "bifurcation": {"gamma": diag["gamma"].to_numpy(),
                                       "branch_s": diag["branch_s"].to_numpy()}})
    elif not args.quiet:
        for r in results:
            print(r.summary())
        print(f"  wrote       {out}")
    return 0
