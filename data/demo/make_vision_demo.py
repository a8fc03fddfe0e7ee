"""Regenerate data/demo/steel-n10-f21/ (the vision demo run) deterministically:

    .venv/bin/python data/demo/make_vision_demo.py
"""
from pathlib import Path

from vision.synthetic import make_demo

if __name__ == "__main__":
    info = make_demo(Path(__file__).resolve().parent / "steel-n10-f21")
    print(f"wrote {info['frames_written']} frames; true h_cm = {info['h_cm_mm']:.4f} mm")
