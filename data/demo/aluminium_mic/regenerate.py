"""Regenerate this demo run folder (deterministic: seeded), from the project root:

    .venv/bin/python data/demo/aluminium_mic/regenerate.py

Writes experiment.toml, mic.wav (2 channels: microphone, drive reference; 8 bit, 50 kHz,
8 s) and the ground truth truth.csv / truth.json, by acoustics.synthetic.make_demo_run.
"""
from pathlib import Path

from acoustics.synthetic import make_demo_run

if __name__ == "__main__":
    tr = make_demo_run(Path(__file__).resolve().parent)
    print(tr.summary())
    for p in Path(__file__).resolve().parent.iterdir():
        p.chmod(0o644)
