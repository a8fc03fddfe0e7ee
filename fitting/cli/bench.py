"""``beadcol bench {sim,vision,audio,startup,fit,sweep}``: benchmarks that print figures (never timed tests)."""
from __future__ import annotations

import argparse
import importlib

STAGES = {"sim": "beadcol.benchmarks.sim", "vision": "beadcol.benchmarks.vision",
          "audio": "beadcol.benchmarks.audio", "startup": "beadcol.benchmarks.startup",
          "fit": "beadcol.benchmarks.fit", "sweep": "beadcol.benchmarks.sweep"}


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks: speed and accuracy figures",
                       description="Benchmarks print medians, ratios against baselines run in the "
                                   "same process, and the machine.  vision/audio compare against "
                                   "trackpy/librosa: pip install -e '.[bench]'.")
    stages = p.add_subparsers(dest="stage", metavar="STAGE", required=True)
    for name, modname in STAGES.items():
        mod = importlib.import_module(modname)
        sp = stages.add_parser(name, help=f"benchmark the {name} stage",
                               description=(mod.__doc__ or "").strip(),
                               formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.register_args(sp)
        sp.set_defaults(func=mod.run)
