"""beadcol audio: the CLI contract (JSON keys, outputs, exit codes, nothing partial)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from beadcol.common.tables import OUTPUT_MARKER
from beadcol.fitting.cli import main

DEMO = Path(__file__).resolve().parents[2] / "data" / "demo" / "aluminium_mic"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    from beadcol.acoustics.synthetic import make_demo_run
    d = tmp_path_factory.mktemp("run")
    make_demo_run(d, duration_s=1.5, seed=5)
    return d


def test_json_and_outputs(small_run, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["audio", str(small_run), "--out", str(out), "--json", "-q"]) == 0
    d = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for k in ("sample_rate_hz", "duration_s", "impacts", "flight_time_mean_s",
              "flight_time_std_s", "flight_times_s", "branches_s"):
        assert k in d
    truth = json.loads((small_run / "truth.json").read_text())
    assert d["impacts"] == truth["impacts"]
    np.testing.assert_allclose(d["branches_s"], truth["branches_s"], atol=20e-6)
    names = sorted(p.name for p in out.iterdir())
    assert names == [OUTPUT_MARKER, "branches.parquet", "clicks.parquet", "flight_times.parquet",
                     "impacts.parquet", "summary.json", "trace.png"]


def test_demo_folder_is_shipped_and_small():
    assert (DEMO / "experiment.toml").is_file() and (DEMO / "mic.wav").is_file()
    assert sum(p.stat().st_size for p in DEMO.iterdir()) < 3e6


def test_missing_folder(tmp_path, capsys):
    assert main(["audio", str(tmp_path / "nope"), "--json"]) == 1
    err = capsys.readouterr().err
    assert "nope: not a run folder" in err and len(err.strip().splitlines()) == 1


def test_truncated_wav_names_file_and_writes_nothing(small_run, tmp_path, capsys):
    bad = tmp_path / "bad"
    shutil.copytree(small_run, bad)
    raw = (bad / "mic.wav").read_bytes()
    (bad / "mic.wav").write_bytes(raw[: len(raw) // 3])
    out = tmp_path / "out"
    assert main(["audio", str(bad), "--out", str(out)]) == 1
    assert "mic.wav: truncated" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_bad_option_exit_2(small_run, capsys):
    assert main(["audio", str(small_run), "--gap-s", "-1", "-q"]) == 2
    assert "gap_s: expected a value > 0" in capsys.readouterr().err


def test_csv_run(small_run, tmp_path, capsys):
    from beadcol.acoustics.synthetic import make_demo_run
    d = tmp_path / "csvrun"
    tr = make_demo_run(d, duration_s=1.0, seed=6)
    (d / "mic.wav").unlink()
    tr.write_run(d, fmt="csv")
    assert main(["audio", str(d), "--json", "-q"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["impacts"] == int(tr.truth["impact"].sum())


def test_several_runs_in_workers(small_run, tmp_path, capsys):
    """Several RUN_DIRs are analysed by worker processes: each run's JSON equals its
    one-run JSON, the bifurcation diagram is written; runs of the same name get
    distinct output folders; a bad run among them exits 1 naming its file while the
    good runs' outputs are kept; --workers below 1 exits 2."""
    from beadcol.acoustics.synthetic import make_demo_run
    other = tmp_path / "day2" / small_run.name
    make_demo_run(other, duration_s=1.2, seed=8)
    single = []
    for d in (small_run, other):
        assert main(["audio", str(d), "--json", "-q"]) == 0
        single.append(json.loads(capsys.readouterr().out.strip().splitlines()[-1]))
    out = tmp_path / "out"
    assert main(["audio", str(small_run), str(other), "--out", str(out), "--json", "-q",
                 "--workers", "2", "--no-plot"]) == 0
    both = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    by_source = {r["source"]: r for r in both["runs"]}
    for s_ in single:
        got = dict(by_source[s_["source"]])
        got.pop("name")
        assert {k: v for k, v in got.items() if k != "timings_s"} == \
            {k: v for k, v in s_.items() if k != "timings_s"}
    dirs = sorted(p.name for p in out.iterdir() if p.is_dir())
    assert len(dirs) == 2 and all((out / d_ / "impacts.parquet").is_file() for d_ in dirs)
    assert (out / "bifurcation.csv").is_file()
    bad = tmp_path / "bad"
    shutil.copytree(small_run, bad)
    raw = (bad / "mic.wav").read_bytes()
    (bad / "mic.wav").write_bytes(raw[: len(raw) // 3])
    out2 = tmp_path / "out2"
    assert main(["audio", str(small_run), str(bad), str(other), "--out", str(out2), "-q",
                 "--no-plot"]) == 1
    assert "mic.wav: truncated" in capsys.readouterr().err
    kept = sorted(p.name for p in out2.iterdir() if p.is_dir())
    assert len(kept) == 2 and "bad" not in kept
    assert main(["audio", str(small_run), str(other), "--workers", "0", "-q"]) == 2
    assert "--workers: expected >= 1" in capsys.readouterr().err



def _default_sigint():
    """In the child before exec: Ctrl-C's default action, whatever the suite inherited (a
    shell starts background jobs with SIGINT ignored, and an ignored signal stays ignored
    across exec, so Python would install no KeyboardInterrupt handler)."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_keeps_the_finished_runs(small_run, tmp_path):
    """SIGINT during a batch: exit 130, the runs finished before it are in --out whole,
    no run half-written."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from beadcol.acoustics.synthetic import make_demo_run
    runs = [small_run]
    for k in range(4):
        d = tmp_path / f"day{k}" / "run"
        make_demo_run(d, duration_s=6.0, seed=20 + k)
        runs.append(d)
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "beadcol", "audio", *map(str, runs), "--out",
                          str(out), "--workers", "1", "--no-plot", "-q"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=_default_sigint)
    first = out / small_run.name / "summary.json"
    t0 = time.monotonic()
    while not first.exists() and p.poll() is None and time.monotonic() - t0 < 300:
        time.sleep(0.05)
    assert first.exists(), p.communicate()
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "finished run(s) kept" in err and "Traceback" not in err
    done = sorted(d.name for d in out.iterdir() if d.is_dir() and not d.name.startswith("."))
    assert small_run.name in done and len(done) < len(runs)
    for d in done:  # each one whole
        assert {"summary.json", "impacts.parquet", "flight_times.parquet"} <= set(os.listdir(out / d))
    assert not [d for d in os.listdir(out) if d.startswith(".") and d != OUTPUT_MARKER]


def test_stated_drive_far_off_names_the_field(small_run, tmp_path, capsys):
    """experiment.toml's drive frequency in rad/s: exit 1, the field named, nothing written."""
    bad = tmp_path / "radps"
    shutil.copytree(small_run, bad)
    toml = (bad / "experiment.toml").read_text()
    import re
    f = float(re.search(r"frequency_hz\s*=\s*([0-9.eE+-]+)", toml).group(1))
    (bad / "experiment.toml").write_text(re.sub(r"frequency_hz\s*=\s*[0-9.eE+-]+",
                                                f"frequency_hz = {2 * np.pi * f!r}", toml))
    out = tmp_path / "out"
    assert main(["audio", str(bad), "--out", str(out), "-q"]) == 1
    err = capsys.readouterr().err
    assert "drive.frequency_hz" in err and "experiment.toml" in err
    assert not out.exists()


def test_a_csv_without_time_column_is_plotted(tmp_path, capsys):
    """A CSV of samples alone, its rate in ``experiment.toml``: ``trace.png`` is drawn from the
    same channel at the same rate as the analysis read (the result's ``params['channel']``,
    ``sample_rate_hz``), not refused for want of a time column."""
    import math
    from beadcol.acoustics import synthetic_lab as lab
    from beadcol.acoustics.synthetic import block_collisions
    f, gamma = 25.0, 4.1
    a_mm = gamma * 9.81 / (2 * math.pi * f) ** 2 * 1e3
    rng = np.random.default_rng(4)
    log = block_collisions(f, a_mm, 1.1, rng=rng)
    lab.render_lab_trace(tmp_path / "r", log.t_s, np.where(log.pair == 0, "plate", "bead"),
                         log.v_rel_m_s, beads=10, bead_diameter_mm=3.0, frequency_hz=f,
                         amplitude_mm=a_mm, duration_s=1.0, sample_rate_hz=50_000,
                         snr_db=20.0, fmt="csv", bits=8, nuisances=lab.lab_case("clean"),
                         rng=rng, csv_layout="no_time")
    assert main(["audio", str(tmp_path / "r"), "--out", str(tmp_path / "out"), "-q"]) == 0
    png = tmp_path / "out" / "trace.png"
    assert png.is_file() and png.stat().st_size > 10_000
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["params"]["channel"] == 0
