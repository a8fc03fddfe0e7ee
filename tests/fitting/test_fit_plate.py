"""eps_plate not fitted: eps's error bar holds what is not known of eps_plate.

The simulation's eps_plate is a nuisance the recordings of one run cannot tell from eps
(both set the dissipation X, Eq. 13).  A recording made with eps_plate = 0.95 and fitted
holding eps_plate at 1 comes out low by several error bars; fitted with the default (eps
marginalised over eps_plate in [0.9, 1]) its eps is within 0.01 of the truth and its
interval holds the truth.
"""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.common.errors import ParameterError
from beadcol.fitting.calibration import simulated_video_run
from beadcol.fitting.design import Conditions
from beadcol.fitting.fit import DEFAULT_EPS_PLATE_PRIOR, FitSettings, fit_observed

STEEL = Conditions(beads=10, diameter_m=2.99e-3, frequency_hz=21.0, amplitude_m=1.97e-3)
FAST = dict(points=10, stages=1, refine_points=8, periods=600, eps_range=(0.85, 0.99))
TRUTH = 0.93


@pytest.fixture(scope="module")
def fits():
    run = simulated_video_run(STEEL, TRUTH, seed=41, n_frames=300, eps_plate=0.95,
                              cal_err_mm=0.05, rng=np.random.default_rng(3))
    return (fit_observed([run], settings=FitSettings(**FAST)),
            fit_observed([run], settings=FitSettings(**FAST, eps_plate_prior=None)))


def test_default_fit_of_another_plate_is_within_0_01_and_its_interval(fits):
    marg, _ = fits
    assert DEFAULT_EPS_PLATE_PRIOR == (0.9, 1.0)
    assert abs(marg.eps - TRUTH) < 0.01, marg.summary()
    assert marg.eps_interval_95[0] <= TRUTH <= marg.eps_interval_95[1], marg.summary()
    assert abs(marg.eps - TRUTH) < 2 * marg.eps_err, marg.summary()


def test_holding_the_wrong_plate_is_biased_and_the_marginal_says_why(fits):
    marg, fixed = fits
    # lower eps_plate dissipates more: the move to eps_plate = 0.9 along the ridge is
    # upward, about 0.1 / (N - 1) or more, and the marginal lies above the fixed fit (one
    # recording's own noise, 0.004 here, can hide the fixed fit's bias; the bench's
    # whole-pipeline group with eps_plate = 0.95 shows it: beadcol bench fit)
    assert marg.eps > fixed.eps
    assert marg.eps_plate_shift["0.9"] > 0.1 / 9 * 0.7, marg.eps_plate_shift
    assert marg.eps_err > fixed.eps_err
    assert marg.eps_err_at_eps_plate == pytest.approx(fixed.eps_err, rel=0.6)
    d = marg.to_dict()
    assert d["eps_plate_prior"] == [0.9, 1.0] and d["eps_plate_fixed"] == 1.0
    assert "marginalised" in marg.summary()
    assert fixed.to_dict()["eps_plate_prior"] is None


def test_prior_must_hold_the_designs_eps_plate():
    with pytest.raises(ParameterError, match="eps_plate_prior"):
        FitSettings(eps_plate=0.8)
    FitSettings(eps_plate=0.8, eps_plate_prior=None)
    FitSettings(eps_plate=0.95, eps_plate_prior=(0.9, 1.0))
