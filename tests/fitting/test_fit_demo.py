"""``beadcol demo``: the whole chain on the shipped demo runs (slow: a few minutes)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_demo_recovers_the_steel_truth_and_writes_reports(tmp_path):
    p = subprocess.run([sys.executable, "-m", "beadcol", "demo", "--out", tmp_path / "demo",
                        "--json"], capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.strip().splitlines()[-1])
    steel = d["materials"]["steel"]
    assert steel["truth_eps"] == [0.92]
    lo, hi = steel["eps_interval_95"]
    assert lo <= 0.92 <= hi
    for m in d["materials"].values():
        assert (tmp_path / "demo").joinpath(*m["report"].split("/")[-2:]).is_file()
