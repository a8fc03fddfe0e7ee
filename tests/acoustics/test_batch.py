"""Many runs at once (acoustics.batch): the same results as one at a time, in order, and
a bad run's error naming it."""
from __future__ import annotations

import numpy as np
import pytest

from beadcol import acoustics
from beadcol.acoustics.batch import analyse_runs, iter_analyse_runs
from beadcol.common.errors import InputError, ParameterError


@pytest.fixture(scope="module")
def runs(period2_trace, tmp_path_factory):
    """Three run folders: the period-2 trace at 20, 12 and 8 dB (the last two take the
    drive-locked pass, whose fold halves and phase rows run in the pool's thread)."""
    root = tmp_path_factory.mktemp("batch")
    return [period2_trace.with_snr(s, rng=np.random.default_rng(i)).write_run(root / f"r{i}")
            for i, s in enumerate((20.0, 12.0, 8.0))]


def _same(a, b):
    for name in ("t_s", "amplitude", "phase_rad"):
        np.testing.assert_array_equal(a.impacts[name].to_numpy(), b.impacts[name].to_numpy())
    np.testing.assert_array_equal(a.flight_times_s, b.flight_times_s)
    np.testing.assert_array_equal(a.clicks["t_s"].to_numpy(), b.clicks["t_s"].to_numpy())
    assert a.source == b.source and a.period == b.period


def test_batch_equals_one_at_a_time_to_the_bit(runs):
    one = [acoustics.analyse_run(d) for d in runs]
    assert all(r.n_impacts > 10 for r in one)
    # (each folder twice, so both workers take each kind of run; order kept)
    got = analyse_runs(runs + runs[::-1], workers=2)
    assert len(got) == 6
    for a, b in zip(one + one[::-1], got):
        _same(a, b)
    # keyword arguments reach the analysis; one worker analyses here, with threads
    kw = dict(refine=False)
    for a, b in zip([acoustics.analyse_run(d, **kw) for d in runs],
                    analyse_runs(runs, workers=1, **kw)):
        _same(a, b)
        assert b.template_onset_s is None


def test_inline_pool_is_the_threaded_analysis(runs, monkeypatch):
    """The workers' setting (every pool call inline) alone, in this process: the same
    numbers as with the pool's thread."""
    import beadcol.acoustics.onsets as onsets
    threaded = acoustics.analyse_run(runs[2])
    monkeypatch.setattr(onsets, "_SINGLE_THREAD", True)
    assert isinstance(onsets._pool(1), onsets._InlineExecutor)
    _same(threaded, acoustics.analyse_run(runs[2]))
    f = onsets._InlineExecutor().submit(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        f.result()


def test_bad_run_raises_its_error_after_the_good_ones(runs, tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "experiment.toml").write_text((runs[0] / "experiment.toml").read_text())
    (bad / "mic.wav").write_bytes(b"RIFF\x00\x00\x00\x00WAVEjunk")
    it = iter_analyse_runs([runs[0], bad, runs[1]], workers=2)
    first = next(it)
    assert first.source.endswith("mic.wav") and first.n_impacts > 10
    with pytest.raises(InputError, match="bad.*mic.wav"):
        next(it)
    with pytest.raises(InputError, match="bad"):
        analyse_runs([bad], workers=2)
    with pytest.raises(ParameterError, match="workers"):
        analyse_runs(runs, workers=0)
    assert analyse_runs([], workers=2) == []


def _worker_state():
    import beadcol.acoustics.onsets as onsets
    from threadpoolctl import threadpool_info
    return onsets._SINGLE_THREAD, [i["num_threads"] for i in threadpool_info()]


def test_workers_run_single_threaded():
    """Each worker runs without the analysis' thread pool and with BLAS on one thread
    (with OpenBLAS's own threads in each worker, two workers took 4x as long per trace
    on two cores: the template correlations are dgemm calls)."""
    from beadcol.acoustics.batch import _executor
    single, blas = _executor(2).submit(_worker_state).result()
    assert single is True
    assert blas and all(n == 1 for n in blas)


def test_workers_started_afresh_give_the_same_results(runs, monkeypatch):
    """Workers that do not inherit this process (spawned: macOS, Windows, or Python >=
    3.12 with threads alive) import the package and load the kernels themselves -- and
    give the same results to the bit."""
    import beadcol.acoustics.batch as batch
    one = [acoustics.analyse_run(d) for d in runs[1:]]
    monkeypatch.setattr(batch, "_start_method", lambda: "spawn")
    batch.shutdown()
    try:
        got = analyse_runs(runs[1:], workers=2)
        single, blas = batch._executor(2).submit(_worker_state).result()
    finally:
        batch.shutdown()  # (the next test's pool is forked again)
    for a, b in zip(one, got):
        _same(a, b)
    assert single is True and all(n == 1 for n in blas)
