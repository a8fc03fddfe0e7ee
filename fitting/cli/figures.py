"""``beadcol figures``: the paper's figures and scaling table, from sweeps (local or Dask)."""
from __future__ import annotations

import argparse

from beadcol.fitting.cli._common import add_common_args, compile_notice, out_dir, progress

HELP = """Regenerate the figures of Luding et al. (1994) from simulation sweeps.

Each figure is written as ID.png, ID.pdf and ID.csv (the plotted data, units in the
columns); the scaling constants (beta1, beta2, F(X) X at small X, a1, a2, X_c, a3, a4,
gamma, Gamma_c) are fitted to our runs and written beside the paper's values as
scaling.csv and scaling.md.  The sweeps' runs are kept under --out/sweeps/: a second call
reuses them (and an interrupted one resumes).  Specs: data/sweeps/*.toml.

Examples:
  beadcol figures --quick                       # every figure at reduced statistics
  beadcol figures --only 6,7a,7b,8a,8b,scaling --scheduler tcp://HOST:8786
"""


def register(sub) -> None:
    p = sub.add_parser("figures", help="regenerate the paper's figures and scaling table",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", default=None, metavar="IDS",
                   help="comma-separated figure ids (e.g. 2,3a,8b) and/or 'scaling' (default: all)")
    p.add_argument("--quick", action="store_true",
                   help="reduced statistics (minutes on a laptop) instead of the full sweeps")
    p.add_argument("--scheduler", metavar="ADDR", default=None,
                   help="Dask scheduler address (tcp://HOST:PORT); default: local processes")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: one per core)")
    add_common_args(p, out_help="folder of the figures and of the sweeps' stores (default "
                                "beadcol-out/figures/full or /quick); kept between calls")
    p.set_defaults(func=run)


def run(args) -> int:
    from beadcol.fitting.figures import make_figures

    ids = None if args.only is None else [s.strip() for s in args.only.split(",") if s.strip()]
    out = out_dir(args, "figures", "quick" if args.quick else "full")
    compile_notice(args, "beadcol.sim._kernels", "run_batch", 60)
    res = make_figures(ids, out, quick=args.quick, scheduler=args.scheduler, workers=args.workers,
                       progress=progress(args))
    d = res.to_dict()
    if args.json:
        from beadcol.fitting.cli import emit_json
        emit_json(d)
    elif not args.quiet:
        print(f"beadcol figures: {len(res.figures)} made in {out}"
              + (f", {len(res.failed)} failed" if res.failed else ""))
        for fid, paths in res.figures.items():
            print(f"  {fid:8s} {', '.join(p.name for p in paths)}")
        for fid, err in res.failed.items():
            print(f"  {fid:8s} FAILED: {err}")
        if res.scaling is not None:
            print("  scaling    ours                    paper")
            for r in res.scaling.to_dict("records"):
                paper = "" if r["paper"] is None else f"{r['paper']:.4g}"
                print(f"  {r['name']:18s} {r['value']:9.4g} ± {r['err']:<9.2g} {paper}")
        print(f"  cost: {d['core_hours']:.3g} core-hours of simulation (CPU time of the runs) for "
              f"this set at {'quick' if args.quick else 'full'} statistics")
        if args.quick:
            print(f"  the same figures at full statistics: about {d['full_set_core_hours']:.3g} "
                  "core-hours (each sweep's cost scaled by its runs and run length)")
    return 1 if res.failed else 0
