"""Coverage through the whole pipeline (fitting.calibration.pipeline_coverage).

Recordings at known eps are rendered by both video forward models in turn, analysed by
the vision pipeline and fitted.  The fast slice checks the machinery on three recordings
with a small design: each fit near its truth, the vision's h_cm near the truth of the
same frames, a group's recordings sharing its design's simulations, every finished
recording kept in the store and read back, an interrupted call resumed where it stopped.
The calibration itself (200 recordings, ``beadcol bench fit --pipeline-coverage 200``) is
marked slow.
"""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.common.errors import ParameterError
from beadcol.fitting import calibration
from beadcol.fitting.calibration import pipeline_coverage
from beadcol.fitting.fit import FitSettings
from tests.fitting._interrupt import interrupted_at_second_fit

SMALL = FitSettings(stages=0, points=10, replicates=3, periods=500, check_replicates=2,
                    eps_range=(0.85, 0.99), eps_plate_prior=None)
D_MM = 2.99


@pytest.fixture(scope="module")
def slice_store(tmp_path_factory):
    """Three recordings in one group; the first call interrupted in the second's fit."""
    store = tmp_path_factory.mktemp("pipe") / "store"
    kw = dict(settings=SMALL, per_design=3, seed=5)
    interrupted_at_second_fit(pipeline_coverage, 3, store, **kw)
    stored_after_interrupt = sorted(p.name for p in (store / "rows").iterdir())
    res = pipeline_coverage(3, store, **kw)
    return store, kw, stored_after_interrupt, res


def test_interrupted_call_keeps_finished_recordings_and_resumes(slice_store):
    store, _, stored, res = slice_store
    assert stored == ["00000.json"]
    assert res.resumed == 1
    assert sorted(p.name for p in (store / "rows").iterdir()) == [f"{i:05d}.json" for i in range(3)]
    assert list(res.rows["index"]) == [0, 1, 2]
    assert res.rows["code"].nunique() == 1 and "versions of the code" not in res.summary()
    assert list(res.rows["renderer"]) == ["synthetic", "synthetic_lab", "synthetic"]


def test_fits_hold_their_truth_and_vision_reads_the_heights(slice_store):
    _, _, _, res = slice_store
    r = res.rows
    assert (r["error"] == "").all(), res.summary()
    pull = (r["eps"] - r["truth"]) / r["eps_err"]
    # machinery, not calibration: a fit far off (a lost bead, a wrong scale, a design not
    # shared but mixed up) shows as a pull of many error bars
    assert np.all(np.abs(pull) < 4), res.summary()
    assert np.all(np.abs(r["eps"] - r["truth"]) < 0.02), res.summary()
    assert np.all(np.abs(r["h_cm_measured_mm"] - r["h_cm_true_mm"]) < 0.015 * D_MM), r
    assert np.all((r["rank"] >= 0) & (r["rank"] <= 1))
    assert res.coverage is not None and res.coverage.truth.size == 3
    assert set(res.by_renderer) == {"synthetic", "synthetic_lab"}


def test_a_groups_recordings_share_its_designs_simulations(slice_store):
    _, _, _, res = slice_store
    r = res.rows.set_index("index")
    design = SMALL.points * SMALL.replicates
    assert r.loc[0, "new_simulations"] == design + SMALL.check_replicates
    # the third is the first forward model's again, with the same frames: only its checks
    assert r.loc[2, "new_simulations"] == SMALL.check_replicates, r


def test_a_finished_store_is_read_back_without_rendering(slice_store, monkeypatch):
    store, kw, _, res = slice_store

    def no(job):
        raise AssertionError(f"recording {job['index']} rendered again")

    monkeypatch.setattr(calibration, "_render_and_observe", no)
    again = pipeline_coverage(3, store, **kw)
    assert again.resumed == 3
    np.testing.assert_allclose(again.rows["eps"], res.rows["eps"])
    assert again.coverage.cover95 == res.coverage.cover95


def test_a_store_of_other_arguments_is_refused(slice_store):
    store, kw, _, _ = slice_store
    with pytest.raises(ParameterError, match="per_design: stored 3, asked 4"):
        pipeline_coverage(3, store, **{**kw, "per_design": 4})
    with pytest.raises(ParameterError, match="design: expected 'shared' or 'own'"):
        pipeline_coverage(3, store, **{**kw, "design": "mine"})


def test_own_designs_fit_as_beadcol_fit_does(tmp_path):
    """design='own': the recording's eps_plate drawn from the prior, eps marginalised over
    it, simulations of its own (none shared, so all run)."""
    s = FitSettings(stages=0, points=8, replicates=3, refine_points=6, refine_replicates=3,
                    periods=400, check_replicates=2, eps_range=(0.85, 0.99))
    r = pipeline_coverage(1, tmp_path / "own", design="own", settings=s, seed=3)
    row = r.rows.iloc[0]
    assert row["error"] == "", r.summary()
    assert 0.9 <= row["eps_plate"] <= 1.0 and row["eps_plate"] != 1.0
    assert abs(row["eps"] - row["truth"]) < 0.02, r.summary()
    # the design at eps_plate 1, the repeat at 0.9, the checks
    assert row["new_simulations"] == 8 * 3 + 6 * 3 + 2, row


@pytest.mark.slow
def test_pipeline_coverage_of_200_recordings(tmp_path):
    """The calibration: 200 recordings, 68 % and 95 % intervals within +-5 % of their rate,
    SBC ranks uniform (``beadcol bench fit --pipeline-coverage 200`` prints the same)."""
    from beadcol.fitting.executor import make_executor
    with make_executor() as ex:
        r = pipeline_coverage(200, tmp_path / "store", executor=ex)
    assert r.failed == 0, r.summary()
    c = r.coverage
    assert abs(c.cover68 - 0.68) <= 0.05, r.summary()
    assert abs(c.cover95 - 0.95) <= 0.05, r.summary()
    assert c.rank_ks_p > 0.01, r.summary()
