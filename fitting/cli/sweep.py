"""``beadcol sweep SPEC.toml``: run a parameter sweep, one stored result per run."""
from __future__ import annotations

import argparse
from pathlib import Path

from beadcol.fitting.cli._common import add_common_args, compile_notice, out_dir, progress

HELP = """Run a grid, a list or a random draw of simulations; one row per run in a Parquet table.

The spec (TOML; the format is in beadcol.fitting.sweep and docs/figures.md):

  [sweep]
  periods = 3000
  seeds = [1, 2]
  observables = ["h_cm", "tau_d", "flight_times"]
  [params]
  beads = [6, 10]
  eps = [0.9, 0.95]
  eps_plate = 1.0
  frequency_hz = 20
  gamma = {start = 2.0, stop = 8.0, num = 4}

Each finished run is stored at once under --out/runs/ (keyed by its parameters, seed,
run length, observables and the code version): Ctrl-C or a crash loses no finished run,
and running the same spec again computes only what is missing.  A failing run is
reported (--out/failures.csv, exit 1 after the others finish) and retried next time.

Files in --out (default beadcol-out/sweep/SPEC): table.parquet (one row per run: a
column per parameter, seed, the observables such as h_cm_m, tau_d_s), runs/, sweep.json.
--scheduler tcp://HOST:PORT runs on a Dask cluster (pip install 'beadcol[dask]').
"""


def register(sub) -> None:
    p = sub.add_parser("sweep", help="run a parameter sweep (locally or on a Dask cluster)",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", type=Path, metavar="SPEC.toml", help="the sweep spec")
    p.add_argument("--scheduler", metavar="ADDR", default=None,
                   help="Dask scheduler address (tcp://HOST:PORT); default: local processes")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: one per core)")
    add_common_args(p, out_help="the sweep's folder (default beadcol-out/sweep/SPEC); "
                                "it keeps every finished run, so a rerun resumes")
    p.set_defaults(func=run)


def run(args) -> int:
    from beadcol.fitting.sweep import load_spec, run_sweep
    from beadcol.fitting.executor import worker_count

    spec = load_spec(args.spec)  # every run validated before any work
    out = out_dir(args, "sweep", spec.name)
    if args.workers is not None:
        worker_count(args.workers)
    compile_notice(args, "beadcol.sim._kernels", "run_batch", 60)
    res = run_sweep(spec, out, scheduler=args.scheduler, workers=args.workers,
                    progress=progress(args))
    if args.json:
        from beadcol.fitting.cli import emit_json
        emit_json(res.to_dict())
    elif not args.quiet:
        print(res.summary())
    if res.interrupted:
        return 130
    return 1 if res.failed else 0
