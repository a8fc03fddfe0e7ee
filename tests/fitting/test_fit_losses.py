"""The wall-friction bench's recordings: soft-sphere heights reduced as a video's."""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.benchmarks.fit_losses import dem_heights, dem_video_run, summarise_losses


def test_soft_sphere_recording_is_a_video_summary():
    z, h_cm = dem_heights(0.92, seed=3, n_frames=60, transient_periods=20.0)
    assert z.shape == (60, 10)
    assert np.all(np.diff(z, axis=1) > 0.99 * 2.99)  # ordered, overlaps of microns only
    assert np.all(z[:, 0] > 2.99 / 2 - 1.97 - 0.01)  # above the plate's lowest position
    run = dem_video_run(0.92, seed=3, heights_mm=z, rng=np.random.default_rng(0))
    s = run.summaries[0]
    assert s.kind == "video" and run.conditions.beads == 10
    # h_cm of the summary: the frames' mean height (plus the drawn calibration offset)
    assert s.value[0] == pytest.approx(z.mean(), abs=0.2)
    assert 15.0 < h_cm < 40.0


def test_summary_of_losses_counts_the_target():
    rows = [{"wall_decel_m_s2": a, "error": e, "eps_err": 0.005, "in95": abs(e) < 0.01,
             "h_cm_mm": 25.0} for a, e in ((0.0, 0.002), (0.0, -0.004), (1.0, -0.012),
                                           (1.0, -0.006))]
    s = summarise_losses(rows)
    assert [r["wall_decel_m_s2"] for r in s] == [0.0, 1.0]
    assert s[0]["within"] == 2 and s[1]["within"] == 1
    assert s[1]["bias"] == pytest.approx(-0.009)
