"""Coverage through the whole pipeline from microphone traces
(fitting.calibration.audio_pipeline_coverage).

Simulated runs at known eps are rendered by both acoustic forward models in turn
(fitting.sim_audio.render_trace), analysed by the acoustic pipeline and fitted.  The fast
slice runs the machinery on two traces of the aluminium block (few collisions: quick to
render), where the analysis reads the period-2 flights exactly and the fit can only bound
eps from above: each bound must hold its truth, an interrupted call must resume, a finished
store must be read back without rendering, a store of other arguments must be refused.
The calibration itself (``beadcol bench fit --audio-pipeline-coverage N``) is marked slow.
"""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.common.errors import ParameterError
from beadcol.fitting import calibration
from beadcol.fitting.calibration import AUDIO_REGIMES, audio_pipeline_coverage
from beadcol.fitting.design import _audio_segments
from beadcol.fitting.fit import FitSettings
from beadcol.fitting.observed import AUDIO_FLOOR_PERIODS, summarise_flights
from tests.fitting._interrupt import interrupted_at_second_fit

SMALL = FitSettings(stages=0, points=8, replicates=2, periods=400, check_replicates=2,
                    eps_range=AUDIO_REGIMES["aluminium-n10"]["eps_range"],
                    eps_plate_prior=None)


@pytest.fixture(scope="module")
def slice_store(tmp_path_factory):
    """Two traces sharing a design; the first call interrupted in the second's fit."""
    store = tmp_path_factory.mktemp("apipe") / "store"
    kw = dict(regime="aluminium-n10", settings=SMALL, per_design=2, seed=4, duration_s=6.0)
    interrupted_at_second_fit(audio_pipeline_coverage, 2, store, **kw)
    stored = sorted(p.name for p in (store / "rows").iterdir())
    return store, kw, stored, audio_pipeline_coverage(2, store, **kw)


def test_interrupted_call_keeps_the_finished_trace_and_resumes(slice_store):
    store, _, stored, res = slice_store
    assert stored == ["00000.json"]
    assert res.resumed == 1
    assert list(res.rows["renderer"]) == ["synthetic", "synthetic_lab"]
    assert (res.rows["error"] == "").all(), res.summary()
    assert res.rows["snr_db"].between(20, 40).all()


def test_the_analysis_reads_the_flights_and_the_bound_holds_the_truth(slice_store):
    _, _, _, res = slice_store
    r = res.rows
    # the block lands in the same period-2 state at every eps here: the analysis must read
    # the simulation's own mean flight (0.999 periods), and the fit can only bound eps
    np.testing.assert_allclose(r["t_fl_mean_periods"], r["t_fl_mean_periods_true"], rtol=0.01)
    assert (r["bound_kind"] == "upper").all(), res.summary()
    assert (r["truth"] <= r["eps_upper_95"]).all(), res.summary()
    b = res.bounds()
    assert b["upper"] == 2 and b["bound_holds"] == 1.0 and b["interval"] == 0
    assert res.coverage is None  # no two-sided interval to count
    assert "one-sided bounds: 2 upper" in res.summary()


def test_traces_of_one_group_share_the_designs_simulations(slice_store):
    """The design's simulations are keyed by the trace's length to the second, so the
    second trace of a group runs only its checks and its bound's edge, not the design."""
    _, _, _, res = slice_store
    r = res.rows.set_index("index")
    design = SMALL.points * SMALL.replicates
    assert r.loc[0, "new_simulations"] >= design + SMALL.check_replicates
    assert r.loc[1, "new_simulations"] < design, r


def test_a_finished_store_is_read_back_without_rendering(slice_store, monkeypatch):
    store, kw, _, res = slice_store

    def no(job):
        raise AssertionError(f"trace {job['index']} rendered again")

    monkeypatch.setattr(calibration, "_render_and_analyse_trace", no)
    again = audio_pipeline_coverage(2, store, **kw)
    assert again.resumed == 2
    np.testing.assert_allclose(again.rows["eps_upper_95"], res.rows["eps_upper_95"])


def test_a_store_of_other_arguments_or_bad_arguments_are_refused(slice_store):
    store, kw, _, _ = slice_store
    with pytest.raises(ParameterError, match="case: stored 'all', asked 'clean'"):
        audio_pipeline_coverage(2, store, **{**kw, "case": "clean"})
    with pytest.raises(ParameterError, match="regime: expected one of"):
        audio_pipeline_coverage(2, store, **{**kw, "regime": "brass"})
    with pytest.raises(ParameterError, match="snr_db"):
        audio_pipeline_coverage(2, store, **{**kw, "snr_db": (40, 20)})


def test_audio_segments_are_the_recordings_summaries_of_each_stretch():
    rng = np.random.default_rng(2)
    ft = rng.uniform(0.01, 0.05, 2000)  # 60 s of flights
    segs, covs = _audio_segments(ft, 25.0, 10.0)
    t = np.concatenate([[0.0], np.cumsum(ft)])
    assert len(segs) == int(t[-1] // 10.0)
    for k in (0, len(segs) - 1):
        sel = (t[:-1] >= 10.0 * k) & (t[1:] <= 10.0 * (k + 1))
        s = summarise_flights(ft[sel], 25.0)
        np.testing.assert_allclose(segs[k], s.value)
        # the block estimate alone: the recording's timing floor is not part of it
        np.testing.assert_allclose(covs[k], s.cov - np.eye(2) * AUDIO_FLOOR_PERIODS ** 2)


def test_a_locked_states_segments_add_no_covariance():
    """Flights all alike (period 1): the segments neither scatter nor have a block
    variance, so the short-record term is zero, not minus the timing floor."""
    from beadcol.fitting.fit import _short_record_cov
    ft = np.full(3000, 0.04)
    segs, covs = _audio_segments(ft, 25.0, 8.0)
    assert len(segs) >= 4
    extra = _short_record_cov([0], {0: (segs, covs)}, 2)[0]
    np.testing.assert_allclose(extra, 0.0, atol=1e-12)


@pytest.mark.slow
def test_the_aluminium_blocks_bounds_hold_their_truth(tmp_path):
    """100 traces of the block (``beadcol bench fit --audio-pipeline-coverage 100
    --audio-regime aluminium-n10``): each fit a one-sided bound, holding its truth at
    least at the bound's 95 % rate, and the analysis reading the simulation's flights."""
    from beadcol.fitting.executor import make_executor
    with make_executor() as ex:
        r = audio_pipeline_coverage(100, tmp_path / "store", regime="aluminium-n10", executor=ex)
    assert r.failed == 0, r.summary()
    b = r.bounds()
    assert b["upper"] == 100, r.summary()
    assert b["bound_holds"] >= 0.95, r.summary()
    np.testing.assert_allclose(r.rows["t_fl_mean_periods"], r.rows["t_fl_mean_periods_true"],
                               rtol=0.01)


@pytest.fixture(scope="module")
def steel_clean(tmp_path_factory):
    """100 traces of the fluidized 5-bead column, both forward models without their extra
    nuisances (``--audio-pipeline-coverage 100 --audio-regime steel-n5 --audio-case clean``)."""
    from beadcol.fitting.executor import make_executor
    with make_executor() as ex:
        return audio_pipeline_coverage(100, tmp_path_factory.mktemp("steel") / "store",
                                       regime="steel-n5", case="clean", executor=ex)


@pytest.mark.slow
def test_lab_traces_of_the_fluidized_column_place_eps(steel_clean):
    """Where the analysis reads the trace (the lab model's clean traces: mean flight within a
    few %), the intervals cover within their binomial bands and eps lands within +-0.01
    of the truth in most traces."""
    r = steel_clean
    c = r.by_renderer["synthetic_lab"]
    n = c.truth.size
    assert n >= 40, r.summary()
    assert abs(c.cover68 - 0.68) <= 3 * np.sqrt(0.68 * 0.32 / n), r.summary()
    assert c.cover95 >= 0.95 - 3 * np.sqrt(0.95 * 0.05 / n), r.summary()
    assert c.rmse < 0.01 and c.within(0.01) >= 0.8, r.summary()


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="the acoustic analysis reads a fluidized column's mean "
                   "flight +1.3 % long on the median (largest 6 %: landings inside other "
                   "clicks' ringing missed): on these 100 traces the 68 % intervals covered "
                   "60 % (both forward models), the 95 % ones 95 %, rmse 0.006")
def test_every_trace_of_the_fluidized_column_places_eps(steel_clean):
    r = steel_clean
    assert r.bounds()["upper"] == 0, r.summary()
    c = r.coverage
    assert abs(c.cover68 - 0.68) <= 0.05 and abs(c.cover95 - 0.95) <= 0.05, r.summary()
