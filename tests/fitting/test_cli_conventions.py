"""The command line's shared conventions: outputs, exit codes, pipes, interrupts, first use."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from beadcol.common.tables import OUTPUT_MARKER
from beadcol.fitting.cli import main

ROOT = Path(__file__).resolve().parents[2]
DEMO_VIDEO = ROOT / "data" / "demo" / "steel-n10-f21"


def _beadcol(*args, **kw):
    return subprocess.run([sys.executable, "-m", "beadcol", *args], capture_output=True, text=True,
                          timeout=kw.pop("timeout", 600), **kw)


def test_version(capsys):
    from beadcol import __version__
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"beadcol {__version__}"


def test_simulate_writes_its_folder_by_default(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--beads", "3", "--periods", "30", "--profile-bins", "10", "-q"]) == 0
    out = tmp_path / "beadcol-out" / "simulate"
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [OUTPUT_MARKER, "summary.json", "impacts.parquet", "profile.csv", "profile.meta.json"])
    prof = pd.read_csv(out / "profile.csv")  # a plain table
    assert list(prof.columns) == ["z_m", "rho_per_m", "rho_err_per_m", "theta_m2_s2"]
    s = json.loads((out / "summary.json").read_text())
    assert s["beads"] == 3 and s["h_cm_m"] > 0
    assert capsys.readouterr().out == ""  # -q: no report


def test_gamma_zero_counts_drive_periods(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--beads", "2", "--gamma", "0", "--freq-hz", "20", "--periods", "40",
                 "--json"]) == 0
    d = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert d["sim_time_s"] == pytest.approx(40 / 20.0)


def test_json_numbers_are_rounded(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    # Gamma from A and f: A omega^2 / g is not exactly 4.6 in floating point
    a_mm = 4.6 * 9.81 / (2 * np.pi * 20) ** 2 * 1e3
    assert main(["simulate", "--beads", "2", "--amplitude-mm", repr(a_mm), "--periods", "20",
                 "--json"]) == 0
    line = capsys.readouterr().out.splitlines()[-1]
    assert '"gamma": 4.6,' in line


def test_out_that_is_a_file_fails_before_the_work(tmp_path, monkeypatch, capsys):
    import beadcol.vision as vision
    monkeypatch.setattr(vision, "analyse_run", lambda *a, **k: pytest.fail("work started"))
    f = tmp_path / "afile"
    f.write_text("x")
    assert main(["video", str(DEMO_VIDEO), "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "is a file" in err and "Traceback" not in err
    assert f.read_text() == "x"


def test_out_never_writes_into_a_run_folder(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "experiment.toml").write_text("[column]\n")
    assert main(["simulate", "--beads", "2", "--periods", "10", "--out", str(run)]) == 2
    assert "run folder" in capsys.readouterr().err
    assert sorted(p.name for p in run.iterdir()) == ["experiment.toml"]


def test_fast_video_run_replaces_an_earlier_full_one(tmp_path):
    """A --fast analysis into the folder of an earlier full one leaves no stale heights table."""
    out = tmp_path / "v"
    r = _beadcol("video", str(DEMO_VIDEO), "--out", str(out), "--max-frames", "150", "-q")
    assert r.returncode == 0, r.stderr
    assert (out / "heights.parquet").exists()
    r = _beadcol("video", str(DEMO_VIDEO), "--out", str(out), "--max-frames", "150", "--fast", "-q")
    assert r.returncode == 0, r.stderr
    assert not (out / "heights.parquet").exists()
    assert (out / "density.csv").exists()
    assert pd.read_csv(out / "density.csv").shape[0] > 0


def test_internal_error_is_one_line_and_exit_3(monkeypatch, capsys, tmp_path):
    import beadcol.fitting.cli.simulate as sim_cli

    def boom(args):
        raise RuntimeError("kaboom")
    monkeypatch.setattr(sim_cli, "run", boom)
    monkeypatch.chdir(tmp_path)
    assert main(["simulate"]) == 3
    err = capsys.readouterr().err
    assert "internal error: RuntimeError: kaboom" in err and "Traceback" not in err
    assert main(["simulate", "-vv"]) == 3
    assert "Traceback" in capsys.readouterr().err


def test_closed_stdout_exits_quietly(tmp_path):
    """``beadcol simulate | head -1``: the reader leaves early; no traceback."""
    p = subprocess.Popen([sys.executable, "-m", "beadcol", "simulate", "--beads", "3",
                          "--periods", "50"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         cwd=tmp_path)
    p.stdout.close()  # nobody reads: the first write raises BrokenPipeError
    err = p.stderr.read().decode()
    rc = p.wait(timeout=600)
    assert "Traceback" not in err and "Error" not in err, err
    assert rc == 141



def _default_sigint():
    """In the child before exec: Ctrl-C's default action, whatever the suite inherited (a
    shell starts background jobs with SIGINT ignored, and an ignored signal stays ignored
    across exec, so Python would install no KeyboardInterrupt handler)."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_stops_a_slow_run_at_once_and_keeps_its_flights(tmp_path):
    """SIGINT during a long, costly-per-event run: out within a second or two, results kept."""
    args = [sys.executable, "-m", "beadcol", "simulate", "--beads", "300", "--eps", "0.99",
            "--gamma", "8", "--transient-periods", "2", "--json", "--out", "run"]
    # how long start-up, the transient and a few periods take on this machine now
    t0 = time.monotonic()
    subprocess.run(args + ["--periods", "4"], capture_output=True, check=True, cwd=tmp_path)
    reach = time.monotonic() - t0
    p = subprocess.Popen(args + ["--periods", "1e6"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                         preexec_fn=_default_sigint)
    time.sleep(max(8.0, 2.0 * reach))  # well into the averaging, with flights recorded
    assert p.poll() is None, p.communicate()
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    took = time.monotonic() - t0
    assert p.returncode == 130, err
    d = json.loads(out.strip().splitlines()[-1])
    assert d["interrupted"] is True
    assert d["flight_times_count"] > 0
    assert took < 3.0, f"took {took:.1f} s to stop"


def test_compile_notice_only_when_the_cache_is_cold(tmp_path, monkeypatch, capsys):
    """A kernel not yet in numba's cache gets the notice; once compiled, none."""
    import importlib
    mod = tmp_path / "coldmod.py"
    mod.write_text("from beadcol.common.jit import jit\n\n@jit\ndef k(x):\n    return x + 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    m = importlib.import_module("coldmod")
    from beadcol.common.jit import compile_notice, is_cached
    assert is_cached(m.k) is False
    assert compile_notice("coldmod", "k", 5) is True
    assert "compiling kernels (first run only, ~5 s" in capsys.readouterr().err
    m.k(1)
    assert is_cached(m.k) is True
    assert compile_notice("coldmod", "k", 5) is False
