"""beadcol.fitting.sweep: specs expand as documented; runs are stored one by one and resumed;
local processes, a Dask LocalCluster and serial calls give the same table."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.common.errors import InputError, ParameterError
from beadcol.fitting import sweep as S

ISSUE_SPEC = """
[sweep]
periods = 3000
seeds = [1, 2]
observables = ["h_cm", "tau_d", "flight_times"]
[params]
beads = [6, 10]
eps = [0.9, 0.95]
eps_plate = 1.0
frequency_hz = 20
gamma = {start = 2.0, stop = 8.0, num = 4}
"""

# columns that measure the machine, not the physics
TIMING = ("wall_s", "cpu_s", "worker_wall_s", "worker_cpu_s")


def tiny(n_beads=(3, 4), seeds=(1, 2), periods=60, **extra):
    return {"sweep": {"periods": periods, "seeds": list(seeds),
                      "observables": ["h_cm", "tau_d", "lambda", "flight_times"], **extra},
            "params": {"beads": list(n_beads), "eps": 0.9, "gamma": 4.0, "frequency_hz": 20}}


def physics(df: pd.DataFrame) -> pd.DataFrame:
    cols = [c for c in df.columns if c not in TIMING]
    return df[cols].sort_values(["beads", "seed"]).reset_index(drop=True)


def test_issue_spec_expands_to_the_grid_product(tmp_path):
    p = tmp_path / "issue.toml"
    p.write_text(ISSUE_SPEC)
    spec = S.load_spec(p)
    assert len(spec) == 2 * 2 * 4 * 2 and spec.name == "issue"
    gammas = sorted({r["gamma"] for r in spec.runs})
    assert gammas == pytest.approx([2.0, 4.0, 6.0, 8.0])
    assert {(r["beads"], r["eps"], r["seed"]) for r in spec.runs} == {
        (b, e, s) for b in (6, 10) for e in (0.9, 0.95) for s in (1, 2)}
    assert all(r["eps_plate"] == 1.0 and r["frequency_hz"] == 20 for r in spec.runs)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(1, 3), min_size=1, max_size=3), st.integers(1, 3))
def test_grid_size_is_the_product_and_keys_are_distinct(lengths, n_seeds):
    names = ["beads", "eps", "gamma"][:len(lengths)]
    values = {"beads": [2, 3, 4], "eps": [0.5, 0.7, 0.9], "gamma": [2.0, 3.0, 5.0]}
    raw = {"sweep": {"periods": 10, "seeds": n_seeds},
           "params": {k: values[k][:n] for k, n in zip(names, lengths)}}
    spec = S.expand(raw)
    assert len(spec) == int(np.prod(lengths)) * n_seeds
    keys = {S.run_key(r, spec.settings, "v") for r in spec.runs}
    assert len(keys) == len(spec)
    # the key changes with the run length, the observables and the code version
    r = spec.runs[0]
    k = S.run_key(r, spec.settings, "v")
    assert S.run_key(r, {**spec.settings, "periods": 11}, "v") != k
    assert S.run_key(r, {**spec.settings, "observables": ["h_cm", "profile"]}, "v") != k
    assert S.run_key(r, spec.settings, "w") != k


def test_random_draw_is_reproducible_and_within_bounds():
    raw = {"sweep": {"periods": 10},
           "random": {"num": 50, "seed": 3, "beads": {"low": 10, "high": 100, "log": True, "integer": True},
                      "x": {"low": 0.01, "high": 2.8}, "gamma": {"low": 10, "high": 1e4, "log": True},
                      "eps_plate": {"choices": [1.0, "eps"]}}}
    a, b = S.expand(raw), S.expand(raw)
    assert a.runs == b.runs and len(a) == 50
    for r in a.runs:
        p = S.resolve_params(r)
        assert 10 <= p.beads <= 100 and 10 <= p.gamma <= 1e4 * (1 + 1e-12)
        assert p.x_dissipation == pytest.approx(r["x"])  # X (Eq. 13) with either eps_p rule
        assert p.eps_plate in (1.0, p.eps)


@pytest.mark.parametrize("raw, match", [
    ({"params": {"bead": [3]}}, "params.bead: unknown parameter"),
    ({"sweep": {"observables": ["hcm"]}}, "unknown observable 'hcm'"),
    ({"sweep": {"periods": -1}}, "sweep.periods"),
    ({"params": {"eps": [0.5, 1.5]}}, r"run 1 .*eps: expected a value in \[0, 1\]"),
    ({"params": {"gamma": {"start": 1, "stop": 2}}}, "params.gamma"),
    ({"sweep": {"seeds": [1.5]}}, "sweep.seeds"),
])
def test_bad_specs_name_the_field(raw, match):
    with pytest.raises(ParameterError, match=match):
        S.expand(raw)


def test_missing_or_broken_spec_file(tmp_path):
    with pytest.raises(InputError, match="no such spec file"):
        S.load_spec(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("[sweep\nperiods = 3")
    with pytest.raises(InputError, match="bad.toml: not a TOML file"):
        S.load_spec(tmp_path / "bad.toml")


def test_serial_rows_equal_direct_simulations_and_rerun_is_cached(tmp_path):
    from beadcol.sim import SimParams, simulate
    with ThreadPoolExecutor(2) as ex:
        res = S.run_sweep(tiny(), tmp_path / "sw", executor=ex)
    assert (res.runs, res.done, res.cached, res.failed) == (4, 4, 0, 0)
    t = pd.read_parquet(res.table_path)
    for row in t.itertuples():
        direct = simulate(SimParams.from_gamma(4.0, frequency_hz=20, beads=row.beads, eps=0.9),
                          periods=60, transient_periods=12, seed=row.seed)
        assert row.h_cm_m == direct.h_cm_m and row.tau_d_s == direct.tau_d_s
    assert {"beads", "eps", "gamma", "seed", "h_cm_m", "tau_d_s", "lambda",
            "flight_time_mean_s"} <= set(t.columns)
    assert len(list((tmp_path / "sw" / "runs").glob("*.json"))) == 4
    with ThreadPoolExecutor(2) as ex:
        again = S.run_sweep(tiny(), tmp_path / "sw", executor=ex)
    assert (again.done, again.cached) == (0, 4)
    pd.testing.assert_frame_equal(physics(again.table), physics(res.table))


def test_a_failing_run_is_reported_and_the_others_finish(tmp_path, monkeypatch):
    real = S._run_one

    def flaky(run, settings, t0):
        if run["beads"] == 4 and run["seed"] == 2:
            raise FloatingPointError("injected failure")
        return real(run, settings, t0)

    monkeypatch.setattr(S, "_run_one", flaky)
    with ThreadPoolExecutor(2) as ex:
        res = S.run_sweep(tiny(), tmp_path / "sw", executor=ex)
    assert (res.done, res.failed) == (3, 1)
    f = pd.read_csv(tmp_path / "sw" / "failures.csv")
    assert f.loc[0, "beads"] == 4 and f.loc[0, "seed"] == 2
    assert "FloatingPointError: injected failure" in f.loc[0, "error"]
    assert "injected failure" in res.summary()
    monkeypatch.setattr(S, "_run_one", real)  # the failed run is retried, nothing else
    with ThreadPoolExecutor(2) as ex:
        again = S.run_sweep(tiny(), tmp_path / "sw", executor=ex)
    assert (again.done, again.cached, again.failed) == (1, 3, 0)
    assert not (tmp_path / "sw" / "failures.csv").exists()


def test_sized_runs_meet_their_event_target(tmp_path):
    raw = tiny(n_beads=(4,), seeds=(1,), periods={"events": 20000, "min": 10})
    with ThreadPoolExecutor(1) as ex:
        res = S.run_sweep(raw, None, executor=ex)
    row = res.table.iloc[0]
    # sized from the pilot's events per period: the run has the target's order of events
    assert 0.3 * 20000 < row["events"] < 3 * 20000
    assert row["pilot_events"] >= 2000 and row["periods"] > 10


def test_local_processes_and_dask_cluster_give_the_local_table(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = tiny(n_beads=(3, 5), seeds=(1, 2))
    local = S.run_sweep(spec, tmp_path / "local", workers=2)
    with ThreadPoolExecutor(1) as ex:
        serial = S.run_sweep(spec, tmp_path / "serial", executor=ex)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=40) as cluster:
        dask = S.run_sweep(spec, tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert local.done == dask.done == 4
    pd.testing.assert_frame_equal(physics(local.table), physics(serial.table))
    pd.testing.assert_frame_equal(physics(dask.table), physics(local.table))


def test_a_killed_sweep_reruns_only_what_was_missing(tmp_path):
    """``beadcol sweep`` in a subprocess is killed with SIGKILL after a few runs are stored;
    the rerun computes exactly the runs that were missing."""
    spec_file = tmp_path / "kill.toml"
    spec_file.write_text("""
[sweep]
periods = 15000
seeds = [1, 2, 3, 4]
observables = ["h_cm", "tau_d"]
[params]
beads = [8, 10, 12]
eps = 0.92
gamma = 1.5
frequency_hz = 20
""")
    out = tmp_path / "sw"
    proc = subprocess.Popen([sys.executable, "-m", "beadcol.fitting", "sweep", str(spec_file),
                             "--out", str(out), "--workers", "1", "-q"],
                            start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    runs = out / "runs"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if runs.is_dir() and len(list(runs.glob("*.json"))) >= 2:
                break
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its worker
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
    stored = {p.name for p in runs.glob("*.json")}
    assert 2 <= len(stored) < 12
    assert not (out / "table.parquet").exists()  # the table is written at the end
    with ThreadPoolExecutor(2) as ex:
        res = S.run_sweep(S.load_spec(spec_file), out, executor=ex)
    assert (res.runs, res.cached, res.done, res.failed) == (12, len(stored), 12 - len(stored), 0)
    # the stored runs were not rewritten, and every run is now in the table
    assert stored <= {p.name for p in runs.glob("*.json")}
    assert len(res.table) == 12 and res.table["h_cm_m"].notna().all()


def test_an_interrupted_run_is_not_stored(tmp_path, monkeypatch):
    """A run whose simulation was stopped by Ctrl-C (flagged interrupted) is not a finished run."""
    import beadcol.sim as sim
    real = sim.simulate

    def interrupted(*a, **kw):
        r = real(*a, **kw)
        r.interrupted = True
        return r

    monkeypatch.setattr(sim, "simulate", interrupted)
    with ThreadPoolExecutor(1) as ex:
        res = S.run_sweep(tiny(n_beads=(3,), seeds=(1,)), tmp_path / "sw", executor=ex)
    assert res.interrupted and res.done == 0 and res.failed == 0
    assert not list((tmp_path / "sw" / "runs").glob("*.json"))
