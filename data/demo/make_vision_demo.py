"""Regenerate data/demo/steel-n10-f21/ (the vision demo run) deterministically:

    .venv/bin/python data/demo/make_vision_demo.py

The bead trajectories come from the event-driven simulation (:mod:`sim`, the
column of the paper's Fig. 10, seed 1, 200 periods of transient), recorded at
5 kHz from the end of the transient; :func:`vision.synthetic.make_demo` renders
them.  Beside the video and the forward model's ground truth (``truth.parquet``,
``truth.json``) the folder gets ``sim_profile.csv``: the simulation's own density
profile over the filmed window (z in mm above the plate's mean surface, beads
per mm, bins aligned with ``truth.json``'s ``sim.bin_mm``), and ``truth.json``
gets the simulation's parameters and h_cm under ``sim``.
"""
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

import pandas as pd  # noqa: E402

from beadcol.common.tables import write_json, write_table  # noqa: E402
from beadcol.fitting.sim_vision import REFERENCE, sim_trajectory  # noqa: E402
from beadcol.vision.synthetic import make_demo  # noqa: E402

SIM_SEED = 1
TRANSIENT_PERIODS = 200.0
N_FRAMES = 300

if __name__ == "__main__":
    folder = HERE / "steel-n10-f21"
    tr, res, dz_mm = sim_trajectory(N_FRAMES, seed=SIM_SEED, transient_periods=TRANSIENT_PERIODS)
    info = make_demo(folder, tr, n_frames=N_FRAMES)
    prof = res.profile
    write_table(pd.DataFrame({"z_mm": prof.z_m * 1e3, "density_per_mm": prof.rho_per_m * 1e-3,
                              "density_err_per_mm": prof.rho_err_per_m * 1e-3}),
                folder / "sim_profile.csv",
                metadata={"units": "z_mm: mm above the plate's mean surface; density: beads per "
                                   "mm, integral = N; error: the simulation's (Poisson)",
                          "window_s": [float(tr.t_s[0]), float(tr.t_s[-1])]})
    info["sim"] = {**REFERENCE, "seed": SIM_SEED, "transient_periods": TRANSIENT_PERIODS,
                   "sample_rate_hz": 5000.0, "bin_mm": dz_mm,
                   "h_cm_mm": float(res.h_cm_m * 1e3),
                   "events": int(res.events)}
    write_json(info, folder / "truth.json", digits=None)
    print(f"wrote {info['frames_written']} frames; true h_cm = {info['h_cm_mm']:.4f} mm "
          f"(simulation's time average {info['sim']['h_cm_mm']:.4f} mm)")
