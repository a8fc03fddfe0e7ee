"""The shared pieces: run-folder reader, impact grouping, branches, atomic tables."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from beadcol.common.errors import InputError
from beadcol.common.impacts import detect_period, find_branches, flight_times, group_impacts
from beadcol.common.runfolder import read_experiment, write_experiment
from beadcol.common.tables import read_table, write_table

GOOD = """[column]
beads = 10
bead_diameter_mm = 2.99
material = "steel"
[drive]
frequency_hz = 21.0
amplitude_mm = 1.97
[camera]
fps = 50.0
[microphone]
sample_rate_hz = 50000
channel = 0
"""


def test_read_experiment_roundtrip(tmp_path):
    (tmp_path / "experiment.toml").write_text(GOOD)
    e = read_experiment(tmp_path)
    assert e.beads == 10 and e.bead_diameter_mm == 2.99 and e.fps == 50.0
    assert e.video_path is None and e.mic_path is None
    # Gamma = A w^2 / g
    assert e.gamma == pytest.approx(1.97e-3 * (2 * np.pi * 21) ** 2 / 9.81)
    write_experiment(tmp_path / "b", beads=3, bead_diameter_mm=3.0, frequency_hz=20.0,
                     amplitude_mm=1.0, camera={"fps": 100.0})
    assert read_experiment(tmp_path / "b").fps == 100.0


@pytest.mark.parametrize("text, match", [
    (GOOD.replace("beads = 10", "beads = 10\ncolour = 1"), "unknown key 'column.colour'"),
    (GOOD.replace("amplitude_mm = 1.97\n", ""), "missing required key 'drive.amplitude_mm'"),
    (GOOD.replace("[camera]", "[lens]"), r"unknown section \[lens\]"),
    (GOOD.replace("beads = 10", "beads = 0"), "'column.beads' must be > 0"),
    (GOOD.replace("beads = 10", 'beads = "ten"'), "'column.beads' must be int"),
    ("[column\n", "not valid TOML"),
])
def test_read_experiment_errors_name_the_key(tmp_path, text, match):
    (tmp_path / "experiment.toml").write_text(text)
    with pytest.raises(InputError, match=match):
        read_experiment(tmp_path)


def test_missing_folder(tmp_path):
    with pytest.raises(InputError, match="no such directory"):
        read_experiment(tmp_path / "nope")


def test_group_impacts_chains_chatter():
    t = np.array([0.0, 0.001, 0.0025, 0.004, 0.05, 0.0502, 0.1])
    starts = group_impacts(t, gap_s=0.005)
    assert starts.tolist() == [0, 4, 6]
    assert flight_times(t[starts]) == pytest.approx([0.05, 0.05])


def test_branches_period_two_and_one(rng):
    t = np.tile([0.031, 0.069], 50) + rng.normal(0, 1e-5, 100)
    assert detect_period(t, 1e-4) == 2
    assert find_branches(t, 1e-4) == pytest.approx([0.031, 0.069], abs=1e-5)
    assert detect_period(np.full(10, 0.05), 1e-6) == 1
    assert detect_period(rng.uniform(0, 1, 200), 1e-3) is None


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_table_roundtrip_atomic(tmp_path, suffix):
    df = pd.DataFrame({"t_s": [0.0, 0.5], "z_mm": [1.0, 2.0]})
    p = write_table(df, tmp_path / f"x{suffix}", {"fps": 50.0})
    back, meta = read_table(p)
    assert meta == {"fps": 50.0}
    pd.testing.assert_frame_equal(back, df)
    pd.testing.assert_frame_equal(pd.read_csv(p) if suffix == ".csv" else pd.read_parquet(p), df)
    assert not [q.name for q in tmp_path.iterdir() if q.name.startswith(".")]  # no temporaries
