"""Regenerate the fit's extra demo runs (steel-like videos across Gamma and N), deterministically:

    .venv/bin/python data/demo/make_fit_demo.py

Each run: the event-driven simulation (eps = 0.92, eps_plate = 1, d = 2.99 mm, f = 21 Hz;
200 periods of transient, seeded) rendered by :func:`vision.synthetic.render_run` with the
demo camera (tilt, glare, hot pixels, shot and read noise, MJPG), 200 frames at 50 fps, the
scale left for the pipeline to calibrate.  ``truth.json`` gets the simulation's parameters
under ``sim`` (its ``eps`` is what ``beadcol fit`` should recover).
"""
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

import numpy as np  # noqa: E402

from beadcol.common.tables import write_json  # noqa: E402
from beadcol.fitting.sim_vision import sim_trajectory  # noqa: E402
from beadcol.vision.synthetic import DEMO_CAMERA, render_run  # noqa: E402

N_FRAMES = 200
RUNS = [  # folder, beads, amplitude (mm), simulation seed
    ("steel-n10-g3", 10, 1.69, 2),
    ("steel-n8-f21", 8, 1.97, 3),
]

if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE
    for name, beads, amp, seed in RUNS:
        folder = out / name
        tr, res, dz = sim_trajectory(N_FRAMES, seed=seed, beads=beads, amplitude_mm=amp)
        info = render_run(folder, tr, DEMO_CAMERA, bead_diameter_mm=2.99, frequency_hz=21.0,
                          amplitude_mm=amp, rng=np.random.default_rng(20261222 + seed),
                          n_frames=N_FRAMES, write_mm_per_px=False)
        info["sim"] = {"beads": beads, "eps": 0.92, "eps_plate": 1.0, "frequency_hz": 21.0,
                       "amplitude_mm": amp, "diameter_mm": 2.99, "seed": seed,
                       "transient_periods": 200.0, "h_cm_mm": float(res.h_cm_m * 1e3)}
        write_json(info, folder / "truth.json")
        for p in folder.iterdir():
            p.chmod(0o644)
        print(f"{name}: {info.get('frames_written')} frames, true h_cm {info['sim']['h_cm_mm']:.2f} mm")
