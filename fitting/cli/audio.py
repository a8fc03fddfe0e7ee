"""``beadcol audio RUN_DIR [RUN_DIR ...]``: microphone trace -> impacts, T_fl, branches.

A thin layer over :func:`beadcol.acoustics.iter_analyse_runs`; no signal processing here.
"""
from __future__ import annotations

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
                    "(period-n states) and each impact's drive phase. The stated drive is "
                    "checked against the trace. With several run folders, also the bifurcation "
                    "diagram T_fl against Gamma.",
        epilog="Outputs in --out (with several runs one sub-folder per run, named after the run "
               "folder, or parent_name where two share a name, each written as soon as its run "
               "finishes): impacts (t_s, phase_rad, amplitude, snr_db, clicks, clipped, "
               "correlation), clicks (every click with its kind), flight_times (t_s, t_fl_s), "
               "branches tables, summary.json, trace.png; with several runs also "
               "bifurcation.csv/.png. Exit 1: bad or missing input (named), or any run of a "
               "batch that failed (the others are kept); 2: bad option.")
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
    p.add_argument("--alpha", type=float, default=0.01,
                   help="false clicks per trace the detection threshold allows (default 0.01)")
    p.add_argument("--threshold", type=float, default=None,
                   help="detection threshold as a window energy over the noise floor's mean "
                        "(default: set by --alpha from the noise's own statistics)")
    p.add_argument("--highpass-hz", type=float, default=None,
                   help="lowest corner of the detection band learned from the trace (Hz, "
                        "default 300)")
    p.add_argument("--no-refine", action="store_true",
                   help="coarse onsets only (no sub-sample template timing)")
    p.add_argument("--no-second-pass", action="store_true",
                   help="skip the drive-locked search for landings too faint for the first pass")
    p.add_argument("--no-check", action="store_true",
                   help="do not check experiment.toml's drive against the trace")
    p.add_argument("--engine", choices=("auto", "numba", "python"), default="auto")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="with several RUN_DIRs: analyse N at once in worker processes "
                        "(default: the cores)")
    p.add_argument("--no-plot", action="store_true", help="do not write trace.png")
    add_common_args(p, out_help="output folder (default beadcol-out/audio/RUN_NAME, or "
                                "beadcol-out/audio with one sub-folder per run when several); "
                                "replaced whole (a batch's: emptied first, then each run's "
                                "sub-folder written when it finishes)")
    p.set_defaults(func=run)


def _settings(args) -> dict:
    """The analysis settings of the options (keyword arguments of analyse_run)."""
    if not 0 < args.alpha < 1:
        raise ParameterError(f"--alpha: expected a value in (0, 1), got {args.alpha}")
    if args.threshold is not None and not args.threshold > 1:
        raise ParameterError(f"--threshold: expected a ratio > 1, got {args.threshold}")
    if args.highpass_hz is not None and not args.highpass_hz > 0:
        raise ParameterError(f"--highpass-hz: expected > 0 Hz, got {args.highpass_hz}")
    kw = dict(gap_s=args.gap_s, branch_tol_s=args.branch_tol_s, phase=args.phase,
              refine=not args.no_refine, second_pass=not args.no_second_pass,
              check=not args.no_check, alpha=args.alpha, threshold=args.threshold,
              engine=args.engine)
    if args.highpass_hz is not None:
        kw["min_low_hz"] = args.highpass_hz
    return kw


def run(args) -> int:
    from beadcol import __version__, acoustics
    from beadcol.common.tables import output_dir, write_table
    from beadcol.fitting.cli import emit_json
    folders = [Path(d) for d in args.run_dir]
    if len(folders) == 1 and not folders[0].is_dir():
        raise InputError(f"{folders[0]}: not a run folder (no such directory)")
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"--workers: expected >= 1, got {args.workers}")
    settings = _settings(args)
    out = out_dir(args, "audio", *([folders[0].resolve().name] if len(folders) == 1 else []))
    compile_notice(args, "beadcol.acoustics._kernels", "_band_energy", COLD_START_S)
    bar = progress(args)
    marker = {"command": "audio", "version": __version__}
    if len(folders) == 1:
        r = acoustics.analyse_run(folders[0], **settings)
        with output_dir(out, marker=marker) as tmp:
            acoustics.write_outputs(r, tmp, fmt=args.format, plot=not args.no_plot)
        if args.json:
            emit_json(r.to_dict())
        elif not args.quiet:
            print(r.summary())
            print(f"  wrote            {out}")
        return 0
    from beadcol.fitting.executor import worker_count
    outcomes = []
    try:
        for o in acoustics.iter_analyse_runs(folders, workers=worker_count(args.workers),
                                             out=out, fmt=args.format, plot=not args.no_plot,
                                             progress=bar, marker=marker, **settings):
            outcomes.append(o)
            if not o.ok:
                print(f"beadcol audio: error: {o.error}", file=sys.stderr)
            elif not args.quiet and not args.json:
                print(o.result.summary())
    except KeyboardInterrupt:
        print(f"beadcol audio: interrupted; {sum(o.ok for o in outcomes)} finished run(s) kept "
              f"in {out}", file=sys.stderr)
        raise
    order = {str(f): i for i, f in enumerate(folders)}
    outcomes.sort(key=lambda o: order[str(o.folder)])
    good = [o.result for o in outcomes if o.ok]
    diag = acoustics.bifurcation_diagram(good) if good else None
    if diag is not None:
        write_table(diag, out / "bifurcation.csv")
        if not args.no_plot:
            acoustics.plot_bifurcation(diag, out / "bifurcation.png",
                                       frequency_hz=good[0].frequency_hz)
    failed = sum(not o.ok for o in outcomes)
    if args.json:
        emit_json({"runs": [dict(o.result.to_dict(), name=o.name) if o.ok
                            else {"source": str(o.folder), "name": o.name, "error": o.error}
                            for o in outcomes],
                   "failed": failed,
                   "bifurcation": {"gamma": diag["gamma"].to_numpy() if diag is not None else [],
                                   "branch_s": diag["branch_s"].to_numpy() if diag is not None
                                   else []}})
    elif not args.quiet:
        print(f"  wrote            {out} ({len(good)} run(s){f', {failed} failed' if failed else ''})")
    return 1 if failed else 0
