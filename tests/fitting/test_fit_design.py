"""The design's simulations: same results in worker processes as in this one, every finished
simulation kept at once (Ctrl-C loses only what was running), reruns reuse them."""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.fitting import design
from beadcol.fitting.design import Conditions, SimCache, SimTask, run_tasks, simulate_task
from beadcol.fitting.executor import make_executor

COND = Conditions(beads=4, diameter_m=3e-3, frequency_hz=21.0, amplitude_m=1.97e-3)


def _tasks(n=4):
    return [SimTask(conditions=COND, eps=0.9 + 0.01 * i, eps_plate=1.0, seed=i, periods=60,
                    transient_periods=20, kinds=("video", "audio"), edges_mm=(5.0, 10.0),
                    frame_rate_hz=50.0, segment_frames=40) for i in range(n)]


def test_workers_give_the_results_of_this_process():
    tasks = _tasks()
    here = run_tasks(tasks, None)
    with make_executor(workers=2) as ex:
        there = run_tasks(tasks, ex)
    for a, b in zip(here, there):
        assert a.key == b.key
        assert a.video == b.video and a.audio == b.audio
        assert a.video_segments == b.video_segments


def test_video_summary_is_the_mean_of_its_frames():
    r = simulate_task(_tasks(1)[0])
    assert len(r.video) == 3
    # h_cm of 4 beads of 3 mm lies above the resting column's 6 mm; counts within [0, N]
    assert r.video[0] > 6.0
    assert 0 <= r.video[1] <= 4 and 0 <= r.video[2] <= 4
    assert len(r.video_segments) >= 2
    np.testing.assert_allclose(np.mean(r.video_segments, axis=0)[1:], r.video[1:], atol=1.0)


def test_interrupt_keeps_finished_simulations(tmp_path, monkeypatch):
    tasks = _tasks(5)
    calls = []
    real = design.simulate_task
    stop = {"at": 3}

    def flaky(t):
        calls.append(t.seed)
        if len(calls) == stop["at"]:
            raise KeyboardInterrupt
        return real(t)
    monkeypatch.setattr(design, "simulate_task", flaky)
    with pytest.raises(KeyboardInterrupt):
        run_tasks(tasks, None, cache=SimCache(tmp_path))
    assert len(list((tmp_path / "runs").glob("*.json"))) == 2
    # the rerun simulates only what is missing
    calls.clear()
    stop["at"] = None
    out = run_tasks(tasks, None, cache=SimCache(tmp_path))
    assert calls == [t.seed for t in tasks[2:]]
    assert [o.seed for o in out] == [t.seed for t in tasks]


def test_cache_is_the_sweeps_store(tmp_path):
    """One store for finished simulations: a fit's design writes OUT/runs/KEY.json as a
    sweep does (fitting.sweep.store_write), and a new cache reads it back."""
    from beadcol.fitting.sweep import store_read
    t = SimTask(conditions=_tasks(1)[0].conditions, eps=0.9, eps_plate=1.0, seed=3,
                periods=30, transient_periods=5, kinds=("video", "audio"), edges_mm=(10.0,))
    r = simulate_task(t)
    SimCache(tmp_path).put(r)
    f = tmp_path / "runs" / f"{r.key}.json"
    assert store_read(f)["key"] == r.key
    got = SimCache(tmp_path).get(r.key)
    assert got.video == r.video
    np.testing.assert_array_equal(np.asarray(got.audio, float), np.asarray(r.audio, float))


def test_an_older_jsonl_cache_is_still_read_with_a_line_cut_short(tmp_path):
    r = simulate_task(_tasks(1)[0])
    with open(tmp_path / "simulations.jsonl", "w") as fh:
        fh.write(r.to_json() + "\n")
        fh.write('{"key": "abc", "eps"')  # a crash in the middle of a write
    c2 = SimCache(tmp_path)
    assert c2.get(r.key).video == r.video


def test_a_change_of_the_simulation_code_is_a_cache_miss(monkeypatch):
    """Stored simulations are keyed by the simulation's code: another version, another key."""
    from beadcol.fitting import executor
    task = _tasks(1)[0]
    key = task.key()
    assert task.key() == key
    monkeypatch.setattr(executor, "simulation_version", lambda: "0.0.0+000000000000")
    assert task.key() != key
