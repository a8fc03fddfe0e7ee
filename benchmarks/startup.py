"""``beadcol bench startup``: the cold and warm start of each command.

Each command runs in a fresh process on a small job (``simulate`` 50 periods; ``video`` and
``audio`` on the shipped demo runs) with numba's cache in a new, empty folder
(``NUMBA_CACHE_DIR``): the first run is the cold start (the kernels it needs compile), the
following ``--repeat`` runs are warm (the cache loads).  Medians of the warm runs; the ratio
cold / warm says what ``beadcol warmup`` saves.  The baseline, in the same processes' terms,
is ``python -c 'import beadcol'`` (the interpreter and the package's imports).
"""
from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def register_args(p) -> None:
    p.add_argument("--repeat", type=int, default=3, help="warm runs per command (median; default 3)")
    p.add_argument("--only", default=None, help="comma-separated commands (default: all)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")


def _commands() -> dict[str, list[str]]:
    from beadcol.data import demo_dir
    demo = demo_dir()
    video = next((d for d in sorted(demo.glob("*/")) if any((d / n).exists() for n in ("video.avi", "video.mp4"))), None)
    audio = next((d for d in sorted(demo.glob("*/")) if any((d / n).exists() for n in ("mic.wav", "mic.csv"))), None)
    cmds = {"simulate": ["simulate", "--beads", "10", "--periods", "50", "--json"]}
    if video is not None:
        cmds["video"] = ["video", str(video), "--json"]
    if audio is not None:
        cmds["audio"] = ["audio", str(audio), "--json"]
    return cmds


def _time(argv: list[str], env: dict, cwd: str) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, *argv], env=env, cwd=cwd, capture_output=True, text=True)
    took = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({r.returncode}): {r.stderr.strip()[-400:]}")
    return took


def run(args) -> int:
    cmds = _commands()
    if args.only:
        cmds = {k: v for k, v in cmds.items() if k in args.only.split(",")}
    rows = {}
    with tempfile.TemporaryDirectory(prefix="beadcol-startup-") as tmp:
        base_env = dict(os.environ)
        imp = [_time(["-c", "import beadcol, beadcol.fitting.cli"], base_env, tmp)
               for _ in range(args.repeat)]
        baseline = statistics.median(imp)
        for name, argv in cmds.items():
            cache = Path(tmp) / f"numba-{name}"
            cache.mkdir()
            env = dict(base_env, NUMBA_CACHE_DIR=str(cache))
            full = ["-m", "beadcol", *argv, "--out", str(Path(tmp) / f"out-{name}")]
            cold = _time(full, env, tmp)
            warm = statistics.median(_time(full, env, tmp) for _ in range(args.repeat))
            rows[name] = {"cold_s": cold, "warm_s": warm, "cold_over_warm": cold / warm,
                          "warm_over_import": warm / baseline}
    machine = f"{platform.machine()} {platform.processor() or ''}".strip()
    if args.json:
        from beadcol.fitting.cli import emit_json
        emit_json({"machine": machine, "cpus": os.cpu_count(), "import_s": baseline,
                   "commands": rows})
        return 0
    print(f"beadcol bench startup: {machine}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; "
          f"'import beadcol' in a fresh process {baseline:.2f} s (median of {args.repeat})")
    print(f"{'command':10s} {'cold s':>8s} {'warm s':>8s} {'cold/warm':>10s} {'warm/import':>12s}")
    for name, r in rows.items():
        print(f"{name:10s} {r['cold_s']:8.1f} {r['warm_s']:8.2f} {r['cold_over_warm']:10.1f} "
              f"{r['warm_over_import']:12.1f}")
    return 0
