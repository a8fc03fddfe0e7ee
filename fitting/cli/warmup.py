"""``beadcol warmup``: compile every stage's numba kernels once, so that no later command waits."""
from __future__ import annotations

import argparse
import time

from beadcol.fitting.cli._common import add_common_args, fmt

HELP = """Compile the numba kernels of the simulation, the video analyser and the microphone
analyser into numba's on-disk cache (beside the installed package, or NUMBA_CACHE_DIR).
The first run of any command otherwise compiles what it needs (it says so) and later runs
start at once.  Run it after installing, or in a batch job before starting workers.

It runs a short simulation with every observable, and analyses the shipped demo run
folders (their video and microphone trace), writing nothing.
"""


def register(sub) -> None:
    p = sub.add_parser("warmup", help="compile every stage's kernels now (first use only)",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p, out=False)
    p.set_defaults(func=run)


def _demo_runs(kind: str):
    from beadcol.data import demo_dir
    names = ("video.avi", "video.mp4") if kind == "video" else ("mic.wav", "mic.csv")
    for d in sorted(demo_dir().glob("*/")):
        if (d / "experiment.toml").is_file() and any((d / n).is_file() for n in names):
            yield d


def warm_sim() -> None:
    from beadcol.fitting.executor import warm_kernels
    warm_kernels()


def warm_video() -> None:
    from beadcol.vision import analyse_run
    for run in _demo_runs("video"):
        analyse_run(run, max_frames=150, progress=False)
        analyse_run(run, max_frames=150, progress=False, fast=True)
        return


def warm_audio() -> None:
    from beadcol.acoustics import analyse_run
    for run in _demo_runs("audio"):
        analyse_run(run)
        return


STAGES = (("simulation", warm_sim), ("video", warm_video), ("microphone", warm_audio))


def run(args) -> int:
    from beadcol.fitting.cli import emit_json
    took = {}
    for name, fn in STAGES:
        if not args.quiet and not args.json:
            print(f"beadcol warmup: {name} ...", end="", flush=True)
        t0 = time.perf_counter()
        fn()
        took[name] = time.perf_counter() - t0
        if not args.quiet and not args.json:
            print(f" {fmt(took[name], 3)} s", flush=True)
    if args.json:
        emit_json({f"{k}_s": v for k, v in took.items()})
    return 0
