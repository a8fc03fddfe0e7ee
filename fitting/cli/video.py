"""``beadcol video RUN_DIR``: bead heights, density profile and h_cm from the CCD video."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "video", help="CCD video of the light dots -> bead heights, density profile, h_cm",
        description="Analyse the video of a run folder (experiment.toml + video.avi, video.mp4 "
                    "or frames/*.png): per-frame bead heights, the density profile rho(z) "
                    "(beads/mm, integral N, z above the plate's mean surface), h_cm, the mean "
                    "dilatation and the detection quality.  Writes heights.parquet, density.csv, "
                    "summary.json and overlay.png into --out.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="the run folder")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder (default: beadcol-out/<run name>/video)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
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
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no report")
    p.add_argument("-v", "--verbose", action="store_true", help="log per stage")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from beadcol.fitting.cli import emit_json
    from beadcol.vision import analyse_run
    if args.verbose:
        logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    out = args.out
    if out is None:
        out = Path("beadcol-out") / Path(args.run_dir).resolve().name / "video"
    res = analyse_run(args.run_dir, out_dir=out, fast=args.fast, method=args.method,
                      threshold_sigma=args.threshold_sigma, setup_frames=args.setup_frames,
                      bin_mm=args.bin_mm, max_frames=args.max_frames,
                      progress=None if not (args.quiet or args.json) else False,
                      engine=args.engine)
    if args.json:
        emit_json(res.to_dict())
    elif not args.quiet:
        print(res.summary())
    return 0
