"""Regenerate this demo run folder (deterministic: seeded), from the project root:

    .venv/bin/python data/demo/aluminium_mic/regenerate.py

Simulates an aluminium column (event-driven, N = 10, eps = 0.6, eps_plate = 1, d = 3 mm,
f = 25 Hz, Gamma = 4.1: period 2) and renders its collision log after a 20-period
transient (fitting.sim_audio.make_simulated_demo_run -> acoustics.synthetic.make_demo_run).
Writes experiment.toml, mic.wav (2 channels: microphone, drive reference; 8 bit, 50 kHz,
8 s) and the ground truth truth.csv / truth.json (one row per click: collisions at the same
instant -- a cluster's cascade -- are merged, their count in `collisions`).
"""
from pathlib import Path

from beadcol.fitting.sim_audio import make_simulated_demo_run

if __name__ == "__main__":
    here = Path(__file__).resolve().parent
    tr, run = make_simulated_demo_run(here)
    print(tr.summary())
    print(f"  sim T_fl branches {sorted(set(round(x, 5) for x in run.flight_times_s))}")
    for p in here.iterdir():
        p.chmod(0o644)
