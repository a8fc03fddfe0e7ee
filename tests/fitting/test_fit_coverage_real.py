"""Coverage on the path a real fit takes (fitting.calibration.coverage(real_path=True)).

Every recording is fitted as fit_restitution fits a video: its own summary bins, the
design with its refinement stages, simulations of its own (no design shared between
recordings), and eps marginalised over eps_plate's prior, the recordings' eps_plate being
drawn from that prior.  The fast slice uses a smaller design; the full calibration
(200 recordings, the default settings) is marked slow and is what ``beadcol bench fit``
prints as ``[coverage, real path]``.
"""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.fitting.calibration import coverage
from beadcol.fitting.design import Conditions
from beadcol.fitting.fit import DEFAULT_EPS_PLATE_PRIOR, FitSettings

STEEL = Conditions(beads=10, diameter_m=2.99e-3, frequency_hz=21.0, amplitude_m=1.97e-3)


def _draw(n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.91, 0.96, n), rng.uniform(*DEFAULT_EPS_PLATE_PRIOR, n)


def test_real_path_slice_has_no_overconfident_fit():
    truths, plates = _draw(8, 61)
    s = FitSettings(points=8, stages=1, refine_points=6, periods=500, eps_range=(0.85, 0.99))
    r = coverage(STEEL, truths, settings=s, seed=61, real_path=True, eps_plate=plates)
    pulls = (r.eps - r.truth) / r.eps_err
    # a far too confident fit (the symptom of a collapsed covariance) shows as a pull of
    # many error bars; 8 honest fits stay within 3.5 (P(any beyond) ~ 0.4 %)
    assert np.max(np.abs(pulls)) < 3.5, r.summary()
    assert np.all(np.abs(r.eps - r.truth) < 0.02), r.summary()
    assert r.cover95 >= 6 / 8, r.summary()


@pytest.mark.slow
def test_real_path_coverage_of_200_recordings():
    truths, plates = _draw(200, 8)
    from beadcol.fitting.executor import make_executor
    with make_executor() as ex:
        r = coverage(STEEL, truths, executor=ex, seed=8, real_path=True, eps_plate=plates)
    assert abs(r.cover68 - 0.68) <= 0.05, r.summary()
    assert abs(r.cover95 - 0.95) <= 0.05, r.summary()
    assert r.rank_ks_p > 0.01, r.summary()
