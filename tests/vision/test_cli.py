"""``beadcol video``: the --json contract and exit codes."""
from __future__ import annotations

import json

import numpy as np

from beadcol.fitting.cli import main
from tests.vision._helpers import make_run


def test_video_json_contract(tmp_path, capsys):
    make_run(tmp_path / "run", np.random.default_rng(2), n_frames=30)
    rc = main(["video", str(tmp_path / "run"), "--out", str(tmp_path / "out"), "--json",
               "--setup-frames", "20"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("frames", "fps", "mm_per_px", "beads_detected_fraction", "h_cm_mm", "h_cm_err_mm",
                "z_mm", "density"):
        assert key in d
    assert d["frames"] == 30 and len(d["z_mm"]) == len(d["density"])
    dz = d["z_mm"][1] - d["z_mm"][0]
    assert abs(sum(d["density"]) * dz - 4) < 1e-6


def test_video_missing_folder_exit_1(tmp_path, capsys):
    assert main(["video", str(tmp_path / "nope"), "--json"]) == 1
    err = capsys.readouterr().err
    assert "not a run folder" in err and len(err.strip().splitlines()) == 1


def test_video_bad_option_exit_2(tmp_path, capsys):
    make_run(tmp_path / "run", np.random.default_rng(2), n_frames=10)
    assert main(["video", str(tmp_path / "run"), "--threshold-sigma", "0.5", "--json"]) == 2
    assert "threshold_sigma" in capsys.readouterr().err
