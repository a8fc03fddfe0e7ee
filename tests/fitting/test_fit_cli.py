"""``beadcol fit`` end to end on a synthetic recording made at a known eps.

The run is the shipped demo video (rendered by vision.synthetic from a simulation at the
eps in its truth.json), copied with a broken microphone trace beside it: the fit must use
the video, leave the trace out with its reason, recover the truth within its 95 % interval,
write the report, and reuse the video's analysis on a second call.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from beadcol.data import demo_dir

FAST = ["--points", "8", "--stages", "1", "--periods", "500", "--workers", "2"]
# the demo video was simulated with eps_plate = 1: held there, the fit's accuracy is the
# pipeline's (the default marginalises over eps_plate in [0.9, 1]: tests/fitting/test_fit_plate.py)
KNOWN_PLATE = ["--eps-plate", "1"]


def _beadcol(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "beadcol", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def steel_run(tmp_path_factory):
    src = demo_dir() / "steel-n10-f21"
    dst = tmp_path_factory.mktemp("runs") / "steel"
    shutil.copytree(src, dst)
    (dst / "mic.csv").write_text("t_s,mic\n0.0,0.1\n0.001,0.2\n")  # unusable: 2 samples
    return dst


@pytest.fixture(scope="module")
def fitted(steel_run, tmp_path_factory):
    base = tmp_path_factory.mktemp("fit")
    p = _beadcol("fit", steel_run, "--out", base / "out", "--cache", base / "cache", "--json",
                 *FAST, *KNOWN_PLATE)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1]), base, p


def test_recovers_the_truth_within_its_interval(fitted, steel_run):
    d, _, _ = fitted
    truth = json.loads((steel_run / "truth.json").read_text())["sim"]["eps"]
    lo, hi = d["eps_interval_95"]
    assert lo <= truth <= hi, d
    assert abs(d["eps"] - truth) < 0.01
    assert 0 < d["eps_err"] < 0.01


def test_json_keys_and_report(fitted):
    d, base, _ = fitted
    for key in ("eps", "eps_err", "chi2_dof", "runs", "report"):
        assert key in d
    assert "eps_plate" not in d and d["eps_plate_fixed"] == 1.0
    run = d["runs"][0]
    assert run["used"] == ["video"]
    v = run["observables"]["video"]
    assert v["labels"][0] == "h_cm_mm"
    assert len(v["measured"]) == len(v["simulated"]) == len(v["labels"])
    report = Path(d["report"])
    assert report == base / "out" / "index.html" and report.is_file()
    for f in ("parameters.csv", "grid.csv", "design.csv", "observables.csv", "chi2.png",
              "fit.json"):
        assert (base / "out" / f).is_file(), f


def test_unusable_trace_is_left_out_with_its_reason(fitted):
    d, _, p = fitted
    skipped = d["runs"][0]["skipped"]
    assert [k for k, _ in skipped] == ["audio"]
    assert "mic.csv" in skipped[0][1]
    assert any("audio left out" in w for w in d["warnings"])
    assert "left out" in p.stderr


def test_second_fit_reuses_the_analysis(fitted, steel_run):
    _, base, _ = fitted
    p = _beadcol("fit", steel_run, "--out", base / "out2", "--cache", base / "cache", "--json",
                 "--no-report", *FAST, *KNOWN_PLATE)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.strip().splitlines()[-1])
    assert d["runs"][0]["observables"]["video"]["reused_analysis"] is True
    assert d["eps"] == fitted[0]["eps"]  # same simulations (seeded, cached), same answer


def test_run_without_recording(tmp_path):
    run = tmp_path / "empty"
    run.mkdir()
    shutil.copy(demo_dir() / "steel-n10-f21" / "experiment.toml", run)
    p = _beadcol("fit", run, "--out", tmp_path / "o", "--cache", tmp_path / "c", *FAST)
    assert p.returncode == 1
    assert "no recording to fit" in p.stderr and str(run) in p.stderr


def test_different_materials_need_to_be_asked_for(tmp_path):
    p = _beadcol("fit", demo_dir() / "steel-n10-f21", demo_dir() / "aluminium_mic",
                 "--out", tmp_path / "o", "--cache", tmp_path / "c", *FAST)
    assert p.returncode == 1
    assert "different materials" in p.stderr and "--mixed-materials" in p.stderr
    assert not (tmp_path / "o").exists()


def test_cache_inside_a_run_folder_is_refused(tmp_path, steel_run):
    p = _beadcol("fit", steel_run, "--out", tmp_path / "o", "--cache", steel_run / "cache")
    assert p.returncode == 2 and "--cache" in p.stderr
    assert not (steel_run / "cache").exists()


def test_a_trace_goes_through_the_acoustics_analyser_into_the_fit():
    """The fit's adapter calls the acoustics stage as it is: T_fl of the demo trace, in periods."""
    import numpy as np
    from beadcol.fitting.observed import observe_run
    run = demo_dir() / "aluminium-g3.2"
    truth = json.loads((run / "truth.json").read_text())
    obs = observe_run(run, kinds=("audio",))
    assert obs.skipped == []
    (s,) = obs.summaries
    assert s.kind == "audio"
    f = obs.experiment.frequency_hz
    mean_periods = float(np.mean(truth["flight_times_s"])) * f
    assert s.value[0] == pytest.approx(mean_periods, rel=0.005)
