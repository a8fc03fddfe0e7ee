"""``beadcol audio RUN_DIR [RUN_DIR ...]``: microphone trace -> impacts, T_fl, branches.

A thin layer over :func:`beadcol.acoustics.iter_analyse_runs`; no signal processing here.
"""
from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

from beadcol.common.errors import InputError, ParameterError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "audio", help="microphone trace -> block-plate impacts, flight times T_fl and branches",
        description="Detect the collision clicks in a run folder's microphone trace (mic.wav or "
                    "mic.csv beside experiment.toml), tell block-plate impacts from bead-bead "
                    "clicks, and report the flight times T_fl between impacts, their branches "
                    "(period-n states) and each impact's drive phase. The stated drive is "
                    "checked against the trace. With several run folders, also the bifurcation "
                    "diagram T_fl against Gamma.",
        epilog="Outputs in --out (one sub-folder per run when several, named after the run "
               "folder, or its parent_name where two share a name; each written when its run "
               "finishes): impacts, clicks, flight_times and branches tables, summary.json, "
               "trace.png; with several runs also bifurcation.csv/.png. Exit 1: bad or missing "
               "input (named), any run of a batch that failed (the others are kept); 2: bad "
               "option.")
    p.add_argument("run_dir", nargs="+", metavar="RUN_DIR", help="run folder(s)")
    p.add_argument("--out", metavar="DIR", help="write the tables and plots here")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--format", choices=("parquet", "csv"), default="parquet",
                   help="table format in --out (default parquet)")
    p.add_argument("--gap-s", type=float, default=None,
                   help="chatter-grouping gap (s); default 0.1/f, the rule the simulation uses")
    p.add_argument("--branch-tol-s", type=float, default=None,
                   help="tolerance for the T_fl branches (s); default 0.01/f")
    p.add_argument("--phase", choices=("auto", "reference", "inelastic-fit", "none"),
                   default="auto", help="drive phase from the reference channel, or fitted from "
                   "the impacts (completely inelastic block), or none (default auto)")
    p.add_argument("--alpha", type=float, default=0.01,
                   help="false clicks per trace the detection threshold allows (default 0.01)")
    p.add_argument("--no-refine", action="store_true",
                   help="coarse onsets only (no sub-sample template timing)")
    p.add_argument("--no-check", action="store_true",
                   help="do not check experiment.toml's drive against the trace")
    p.add_argument("--engine", choices=("auto", "numba", "python"), default="auto")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="with several RUN_DIRs: analyse N at once in worker processes "
                        "(default: the cores)")
    p.add_argument("--no-plot", action="store_true", help="do not write trace.png")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no report")
    p.add_argument("-v", "--verbose", action="store_true", help="INFO logging")
    p.set_defaults(func=run)


def run(args) -> int:
    from beadcol import acoustics
    from beadcol.fitting.cli import emit_json
    if args.quiet:
        acoustics.quiet()
    if args.verbose:
        logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    folders = [Path(d) for d in args.run_dir]
    if len(folders) == 1 and not folders[0].is_dir():
        raise InputError(f"{folders[0]}: not a run folder (no such directory)")
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"--workers: expected >= 1, got {args.workers}")
    if not 0 < args.alpha < 1:
        raise ParameterError(f"--alpha: expected a value in (0, 1), got {args.alpha}")
    out = Path(args.out) if args.out else None
    if out is not None and out.exists() and not out.is_dir():
        raise ParameterError(f"--out: {out} exists and is not a directory")
    settings = dict(gap_s=args.gap_s, branch_tol_s=args.branch_tol_s, phase=args.phase,
                    refine=not args.no_refine, check=not args.no_check, alpha=args.alpha,
                    engine=args.engine)
    bar = not args.quiet and sys.stderr.isatty()
    if len(folders) == 1:
        r = acoustics.analyse_run(folders[0], **settings)
        if out is not None:
            acoustics.write_outputs(r, out, fmt=args.format, plot=not args.no_plot)
        if args.json:
            emit_json(r.to_dict())
        elif not args.quiet:
            print(r.summary())
        return 0
    workers = args.workers or os.cpu_count() or 1
    outcomes = []
    for o in acoustics.iter_analyse_runs(folders, workers=workers, out=out, fmt=args.format,
                                         plot=not args.no_plot, progress=bar, **settings):
        outcomes.append(o)
        if not o.ok:
            print(f"beadcol audio: error: {o.error}", file=sys.stderr)
        elif not args.quiet and not args.json:
            print(o.result.summary())
    good = [o.result for o in sorted(outcomes, key=lambda o: folders.index(o.folder)) if o.ok]
    diag = acoustics.bifurcation_diagram(good) if good else None
    if out is not None and diag is not None:
        from beadcol.common.tables import write_table
        write_table(diag, out / "bifurcation.csv")
        if not args.no_plot:
            acoustics.plot_bifurcation(diag, out / "bifurcation.png",
                                       frequency_hz=good[0].frequency_hz)
    if args.json:
        emit_json({"runs": [dict(o.result.to_dict(), name=o.name) if o.ok
                            else {"source": str(o.folder), "name": o.name, "error": o.error}
                            for o in outcomes],
                   "failed": sum(not o.ok for o in outcomes),
                   "bifurcation": {"gamma": diag["gamma"].to_numpy() if diag is not None else [],
                                   "branch_s": diag["branch_s"].to_numpy() if diag is not None
                                   else []}})
    return 1 if any(not o.ok for o in outcomes) else 0
