"""One simulated run filmed and recorded at once, fitted with both observables in one chi2
(fitting.calibration.combined_pipeline_coverage).  The fast slice checks the machinery on
one run: both pipelines read their recording of the same simulation (h_cm and the mean
flight near the simulation's own), both summaries enter the fit, the video-alone fit is
kept beside it, and the fit lands near the truth.  Its coverage over tens of runs is
``beadcol bench fit --combined-pipeline-coverage N``.
"""
from __future__ import annotations

from beadcol.fitting.calibration import combined_pipeline_coverage
from beadcol.fitting.fit import FitSettings

SMALL = FitSettings(stages=0, points=8, replicates=3, refine_points=6, refine_replicates=3,
                    periods=400, check_replicates=2, eps_range=(0.85, 0.99))


def test_a_run_filmed_and_recorded_is_fitted_with_both(tmp_path):
    r = combined_pipeline_coverage(1, tmp_path / "store", settings=SMALL, seed=2)
    row = r.rows.iloc[0]
    assert row["error"] == "", r.summary()
    assert abs(row["h_cm_measured_mm"] - row["h_cm_true_mm"]) < 0.05, row
    # the fluidized ten-bead column's flights, read from the lab model's clean trace
    assert abs(row["t_fl_mean_periods"] / row["t_fl_mean_periods_true"] - 1) < 0.1, row
    assert abs(row["eps"] - row["truth"]) < 0.02 and abs(row["eps_video"] - row["truth"]) < 0.02
    assert row["eps"] != row["eps_video"]  # the trace is in the chi2
    # the design simulates both summaries (one set of tasks), the video-alone fit its own
    assert row["new_simulations"] >= SMALL.points * SMALL.replicates
