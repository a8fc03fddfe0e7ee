"""``beadcol fit RUN_DIR [RUN_DIR ...]``: the restitution coefficient(s) of recorded runs.

A thin layer over :func:`beadcol.fitting.fit.fit_restitution` and
:func:`beadcol.fitting.report.write_report`.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from beadcol.common.errors import InputError, ParameterError
from beadcol.fitting.cli._common import DEFAULT_OUT, add_common_args, out_dir, progress


def _pair(text: str) -> tuple:
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LOW,HIGH (two numbers), got {text!r}") from None
    return lo, hi


def _prior(text: str):
    if text.strip().lower() == "none":
        return "none"
    return _pair(text)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "fit", help="fit eps (and eps_plate) to recorded runs: value, error bar, report",
        description="Fit the bead-bead restitution eps (optionally also the bead-plate "
                    "restitution eps_plate) to one or several run folders.  Each run's video "
                    "gives rho(z) and h_cm, its microphone trace the flight times T_fl (only what "
                    "the run has); earlier analyses are reused when the recording is unchanged. "
                    "The simulation is run at a design of eps values with several seeds each, "
                    "emulated smoothly over eps, and scored with a Gaussian synthetic likelihood; "
                    "the design is refined where the likelihood lives.  Writes the report "
                    "(index.html, PNG, CSV) into --out (default beadcol-out/fit).",
        epilog="JSON keys: eps, eps_err, eps_interval_68, eps_interval_95, eps_bound_kind "
               "('upper' or 'lower' when the likelihood is flat on one side and the recordings "
               "only bound eps, else null), eps_upper_95, eps_lower_95 (that one-sided 95 % "
               "bound), eps_end_ratio, chi2, dof, chi2_dof, "
               "runs (per run: its observables measured and simulated at the best eps), report; "
               "with --params eps,eps_plate also eps_plate, eps_plate_err, correlation, "
               "eps_plate_identified, eps_plate_interval_68/_95, eps_plate_profile_68/_95; "
               "else eps_plate_fixed, eps_plate_prior, eps_plate_shift, "
               "eps_err_at_eps_plate, eps_interval_68_any_plate, eps_interval_95_any_plate.  "
               "Exit 1: a run folder without recordings, runs of different materials, no "
               "usable recording; 2: bad option; 130: interrupted (finished simulations are "
               "kept in --cache and reused by the next run).")
    p.add_argument("run_dir", nargs="+", metavar="RUN_DIR", help="run folder(s)")
    p.add_argument("--params", choices=("eps", "eps,eps_plate"), default="eps",
                   metavar="eps|eps,eps_plate",
                   help="what to fit (default eps, with eps_plate held at --eps-plate)")
    p.add_argument("--eps-plate", type=float, default=None,
                   help="eps_plate of the simulations when it is not fitted (default 1, as "
                        "the paper assumes); given alone, eps_plate is held at it exactly")
    p.add_argument("--eps-plate-prior", type=_prior, default=None, metavar="LOW,HIGH|none",
                   help="when eps_plate is not fitted: the range it is known to lie in; eps "
                        "is marginalised over it, so its error bar holds what is not known "
                        "of eps_plate (default 0.9,1 unless --eps-plate is given; 'none' "
                        "holds eps_plate at --eps-plate)")
    p.add_argument("--eps-range", type=_pair, default=(0.5, 0.99), metavar="LOW,HIGH",
                   help="prior range of eps (default 0.5,0.99)")
    p.add_argument("--eps-plate-range", type=_pair, default=(0.5, 0.99), metavar="LOW,HIGH",
                   help="prior range of eps_plate with --params eps,eps_plate (default 0.5,0.99)")
    p.add_argument("--periods", type=float, default=1000.0,
                   help="periods averaged per simulation (default 1000)")
    p.add_argument("--points", type=int, default=12,
                   help="design points of the first stage (default 12; per axis sqrt in 2-D)")
    p.add_argument("--replicates", type=int, default=3,
                   help="seeds per design point in the first stage (default 3; later stages 4)")
    p.add_argument("--stages", type=int, default=2, help="refinement stages (default 2)")
    p.add_argument("--seed", type=int, default=0, help="base seed of the simulations (default 0)")
    p.add_argument("--only", choices=("video", "audio"), default=None,
                   help="use only this kind of recording")
    p.add_argument("--mixed-materials", action="store_true",
                   help="fit runs whose column.material differ together")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes for the simulations (default: the cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the simulations on a Dask cluster (tcp://HOST:PORT)")
    p.add_argument("--cache", type=Path, default=None, metavar="DIR",
                   help="analyses and finished simulations kept for reuse (default "
                        f"{DEFAULT_OUT}/cache)")
    p.add_argument("--no-report", action="store_true", help="tables only, no figures/HTML")
    add_common_args(p, out_help="report folder (default beadcol-out/fit); replaced whole "
                                "when the fit succeeds")
    p.set_defaults(func=run)


def run(args) -> int:
    from beadcol import __version__
    from beadcol.common.tables import output_dir
    from beadcol.fitting.cli import emit_json
    from beadcol.fitting.executor import make_executor, warm_kernels
    from beadcol.fitting.fit import FitSettings, fit_restitution
    from beadcol.fitting.report import write_report
    folders = [Path(d) for d in args.run_dir]
    for f in folders:
        if not f.is_dir():
            raise InputError(f"{f}: not a run folder (no such directory)")
    out = out_dir(args, "fit")
    cache = args.cache if args.cache is not None else DEFAULT_OUT / "cache"
    for f in folders:
        try:
            cache.resolve().relative_to(f.resolve())
        except ValueError:
            continue
        raise ParameterError(f"--cache: {cache} is inside the run folder {f}; recordings' "
                             "folders are never written")
    params = tuple(args.params.split(","))
    from beadcol.fitting.fit import DEFAULT_EPS_PLATE_PRIOR
    if args.eps_plate_prior == "none":
        prior = None
    elif args.eps_plate_prior is not None:
        prior = args.eps_plate_prior
    else:  # the documented default, unless an eps_plate was named
        prior = None if args.eps_plate is not None else DEFAULT_EPS_PLATE_PRIOR
    eps_plate = args.eps_plate if args.eps_plate is not None else 1.0
    if prior is not None and not prior[0] <= eps_plate <= prior[1]:
        raise ParameterError(f"--eps-plate-prior: {prior[0]:g},{prior[1]:g} must hold "
                             f"--eps-plate {eps_plate:g} (the simulations' value)")
    settings = FitSettings(eps_range=args.eps_range, eps_plate_range=args.eps_plate_range,
                           eps_plate=eps_plate, eps_plate_prior=prior,
                           periods=args.periods, points=args.points,
                           replicates=args.replicates, stages=args.stages, seed=args.seed)
    kinds = (args.only,) if args.only else ("video", "audio")
    warm_kernels()
    with make_executor(args.scheduler, args.workers) as ex:
        res = fit_restitution(folders, params=params, settings=settings, executor=ex,
                              cache_dir=cache, mixed_materials=args.mixed_materials,
                              progress=progress(args), kinds=kinds)
    with output_dir(out, marker={"command": "fit", "version": __version__}) as tmp:
        if args.no_report:
            from beadcol.common.tables import write_table
            write_table(res.to_frame(), tmp / "parameters.csv")
            write_table(res.grid, tmp / "grid.csv")
            write_table(res.design, tmp / "design.csv")
            res.report = None
        else:
            write_report(res, tmp)
            res.report = str(out / "index.html")
        from beadcol.common.tables import write_json
        write_json(res.to_dict(), tmp / "fit.json")
    if args.json:
        emit_json(res.to_dict())
    elif not args.quiet:
        print(res.summary())
        print(f"  wrote       {out}")
    return 0
