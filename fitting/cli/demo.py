"""``beadcol demo``: the whole chain on the shipped demo runs, ending with the report's path.

The demo set (``beadcol.data.demo_dir()``) holds synthetic recordings made by the forward
models, each with its ground truth: steel-like columns filmed (video -> rho(z), h_cm) and
aluminium-like columns recorded by a microphone (trace -> T_fl).  One eps is fitted per
material (runs of different materials are never fitted together), each with its report.
"""
from __future__ import annotations

import json
from pathlib import Path

from beadcol.fitting.cli._common import add_common_args, out_dir, progress


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo", help="run the whole chain on the shipped demo runs and print where the report is",
        description="Analyse the demo run folders shipped with beadcol (videos of steel-like "
                    "columns, microphone traces of aluminium-like ones), fit eps per material "
                    "and write one report per material into --out (default beadcol-out/demo). "
                    "Each demo run's truth.json holds the eps it was made with.")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: the cores)")
    p.add_argument("--periods", type=float, default=1000.0,
                   help="periods per simulation (default 1000)")
    add_common_args(p, out_help="output folder (default beadcol-out/demo); replaced whole")
    p.set_defaults(func=run)


def _truth_eps(folder: Path):
    f = folder / "truth.json"
    if not f.is_file():
        return None
    t = json.loads(f.read_text())
    for path in (("sim", "eps"), ("eps",), ("params", "demo", "sim", "eps")):
        d = t
        for k in path:
            d = d.get(k) if isinstance(d, dict) else None
        if isinstance(d, (int, float)):
            return float(d)
    return None


def run(args) -> int:
    from beadcol import __version__
    from beadcol.common.runfolder import read_experiment
    from beadcol.common.tables import output_dir, write_json
    from beadcol.data import demo_dir
    from beadcol.fitting.cli import emit_json
    from beadcol.fitting.executor import make_executor, warm_kernels
    from beadcol.fitting.fit import FitSettings, fit_restitution
    from beadcol.fitting.report import write_report
    out = out_dir(args, "demo")
    runs = sorted(p for p in demo_dir().iterdir() if (p / "experiment.toml").is_file())
    groups: dict[str, list[Path]] = {}
    for r in runs:
        mat = (read_experiment(r).material or "unknown").split()[0].lower()
        groups.setdefault(mat, []).append(r)
    warm_kernels()
    results = {}
    ranges = {"aluminium": (0.3, 0.95)}
    with make_executor(None, args.workers) as ex:
        for mat, folders in groups.items():
            s = FitSettings(periods=args.periods, eps_range=ranges.get(mat, (0.5, 0.99)))
            results[mat] = (folders, fit_restitution(folders, settings=s, executor=ex,
                                                     cache_dir=out.parent / "cache",
                                                     progress=progress(args)))
    payload = {"materials": {}}
    with output_dir(out, marker={"command": "demo", "version": __version__}) as tmp:
        for mat, (folders, res) in results.items():
            (tmp / mat).mkdir()
            write_report(res, tmp / mat)
            res.report = str(out / mat / "index.html")
            write_json(res.to_dict(), tmp / mat / "fit.json")
            truths = sorted({t for t in (_truth_eps(f) for f in folders) if t is not None})
            payload["materials"][mat] = {**res.to_dict(), "truth_eps": truths}
    if args.json:
        emit_json(payload)
    elif not args.quiet:
        for mat, (folders, res) in results.items():
            truths = payload["materials"][mat]["truth_eps"]
            value = (f"{res.bound_text()}, the recordings bound it from "
                     f"{'above' if res.eps_bound_kind == 'upper' else 'below'} only"
                     if res.eps_bound_kind else f"eps = {res.eps:.4f} +- {res.eps_err:.4f}")
            print(f"[{mat}] {len(folders)} run(s): {value}"
                  + (f" (made with eps = {', '.join(f'{t:g}' for t in truths)})" if truths else "")
                  + f"; chi2/dof = {res.chi2_dof:.3g}")
            for w in res.warnings:
                print(f"    warning: {w}")
        for mat, (_, res) in results.items():
            print(f"report: {res.report}")
    return 0
