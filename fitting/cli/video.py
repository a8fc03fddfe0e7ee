"""``beadcol video RUN_DIR``: bead heights, density profile and h_cm from the CCD video."""
from __future__ import annotations

import argparse
from pathlib import Path

from beadcol.fitting.cli._common import add_common_args, compile_notice, out_dir, progress

COLD_START_S = 15
"""Typical first start of ``beadcol video`` (s) while numba compiles the detection kernels
(``beadcol bench startup`` measures it on this machine)."""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "video", help="CCD video of the light dots -> bead heights, density profile, h_cm",
        description="Analyse the video of a run folder (experiment.toml + video.avi, video.mp4 "
                    "or frames/*.png): per-frame bead heights, the density profile rho(z) "
                    "(beads/mm, integral N, z above the plate's mean surface), h_cm, the mean "
                    "dilatation and the detection quality.  Writes heights.parquet, density.csv "
                    "(+ density.meta.json), summary.json and overlay.png into --out (default "
                    "beadcol-out/video/RUN_NAME; replaced whole).",
        epilog="Exit 1: unreadable or missing recording (named); 2: bad option or --out.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="the run folder")
    p.add_argument("--fast", action="store_true",
                   help="density only, by projecting the accumulated frames (no per-frame detection)")
    p.add_argument("--method", choices=("gauss", "centroid"), default="gauss",
                   help="localiser of round dots (default gauss: least-squares Gaussian fit)")
    p.add_argument("--threshold-sigma", type=float, default=6.0,
                   help="detection threshold in noise standard deviations (default 6)")
    p.add_argument("--setup-frames", type=int, default=100,
                   help="frames used to find the column (default 100)")
    p.add_argument("--bin-mm", type=float, default=None, help="density bin width (default d/10)")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--engine", choices=("auto", "python", "numba"), default="auto")
    add_common_args(p, out_help="output folder (default beadcol-out/video/RUN_NAME); "
                                "replaced whole when the analysis succeeds")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from beadcol import __version__
    from beadcol.common.errors import InputError
    from beadcol.common.tables import output_dir
    from beadcol.fitting.cli import emit_json
    from beadcol.vision import analyse_run
    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise InputError(f"{run_dir}: not a run folder (no such directory)")
    out = out_dir(args, "video", run_dir.resolve().name)
    compile_notice(args, "beadcol.vision._kernels", "_detect_frames", COLD_START_S)
    with output_dir(out, marker={"command": "video", "version": __version__}) as tmp:
        res = analyse_run(run_dir, out_dir=tmp, fast=args.fast, method=args.method,
                          threshold_sigma=args.threshold_sigma, setup_frames=args.setup_frames,
                          bin_mm=args.bin_mm, max_frames=args.max_frames,
                          progress=progress(args), engine=args.engine)
    res.outputs = {k: str(out / Path(v).name) for k, v in (res.outputs or {}).items()}
    if args.json:
        d = res.to_dict()
        for key in ("h_cm_mm", "h_cm_err_mm"):  # the same quantities in SI, as simulate's
            if d.get(key) is not None:
                d.setdefault(key[:-3] + "_m", d[key] * 1e-3)
        emit_json(d)
    elif not args.quiet:
        print(res.summary())
        print(f"  wrote       {out}")
    return 0
