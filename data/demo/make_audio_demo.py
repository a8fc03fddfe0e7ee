"""Regenerate the fit's extra aluminium-like demo runs (microphone traces across Gamma):

    .venv/bin/python data/demo/make_audio_demo.py

Each run: the event-driven simulation of the aluminium column of ``aluminium_mic``
(N = 10, eps = 0.6, eps_plate = 1, d = 3 mm, f = 25 Hz) at another Gamma, rendered by
:func:`fitting.sim_audio.make_simulated_demo_run` (8 s, 20 dB SNR, drive reference channel);
``truth.json`` holds the simulation's parameters under ``sim``.
"""
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from beadcol.common.tables import write_json  # noqa: E402
from beadcol.fitting.sim_audio import make_simulated_demo_run  # noqa: E402

RUNS = [("aluminium-g3.2", 3.2, 2), ("aluminium-g5", 5.0, 3)]  # folder, Gamma, sim seed

if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE
    for name, gamma, seed in RUNS:
        folder = out / name
        tr, run = make_simulated_demo_run(folder, gamma=gamma, sim_seed=seed,
                                          seed=20261222 + seed)
        truth = json.loads((folder / "truth.json").read_text())
        truth["sim"] = {"gamma": gamma, "eps": 0.6, "eps_plate": 1.0, "beads": 10,
                        "diameter_m": 3e-3, "frequency_hz": 25.0, "seed": seed,
                        "transient_periods": 20}
        write_json(truth, folder / "truth.json")
        for p in folder.iterdir():
            p.chmod(0o644)
        print(f"{name}: Gamma {gamma}, {len(run.flight_times_s)} flights, sim branches "
              f"{sorted(set(round(x, 4) for x in run.flight_times_s))[:4]}")
