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


def _gauss_dev(g, mu, sd, offset=0.0):
    return ((g - mu) / sd) ** 2 + offset


@pytest.mark.parametrize("delta_dev", [0.0, 20.0])
def test_marginal_is_the_evidence_weighted_mixture_along_the_ridge(monkeypatch, delta_dev):
    # the posterior at eps_plate = 1 is N(0.92, 0.002); the repeated fit at eps_plate = 0.9
    # finds N(0.935, 0.002) with its deviance delta_dev higher.  With equal evidence the
    # marginal is the Gaussian convolved with a uniform of width 0.015 (median 0.9275, sd
    # sqrt(0.002^2 + 0.015^2 / 12)); with the 0.9 end 20 units of deviance worse, the
    # weights fall as exp(-10 t) along the prior and the marginal stays near 0.92
    import beadcol.fitting.fit as F
    from beadcol.fitting.likelihood import posterior_1d
    g = np.linspace(0.85, 0.99, 2001)
    axes, grid = [g], g[:, None]
    main = _gauss_dev(g, 0.92, 0.002)

    def fake_design(runs, axes, grid, ranges, first, settings, *a, **k):
        dev = _gauss_dev(g, 0.935, 0.002, delta_dev)
        return [], dev, dev, {}, posterior_1d(g, dev), (0.0, 0.0), dev
    monkeypatch.setattr(F, "_run_design", fake_design)

    class Run:  # what _marginalise_plate reads of a run
        summaries = [object()]
        conditions = STEEL
    out = F._marginalise_plate([Run()], axes, grid, [(0.85, 0.99)], main, main,
                               posterior_1d(g, main), FitSettings(), None, None, False)
    m = out["posterior"]
    assert out["shift"]["0.9"] == pytest.approx(0.015, abs=2e-4)
    if delta_dev == 0.0:
        assert out["evidence_ratio"]["0.9"] == pytest.approx(1.0, rel=1e-6)
        assert m["median"] == pytest.approx(0.9275, abs=3e-4)
        assert m["sd"] == pytest.approx(np.sqrt(0.002 ** 2 + 0.015 ** 2 / 12), rel=0.05)
    else:
        assert out["evidence_ratio"]["0.9"] == pytest.approx(np.exp(-10.0), rel=1e-3)
        # weights exp(-10 t), t in [0, 1]: mean shift 0.015 * (1/10 - e^-10 / (1 - e^-10))
        assert m["mean"] == pytest.approx(0.92 + 0.0015, abs=3e-4)
        assert m["hi95"] < 0.9275


def test_repeated_fit_is_read_inside_its_designs_range(monkeypatch):
    # the repeated fit at eps_plate = 0.9 is designed near the first posterior; its
    # emulator extrapolates elsewhere, and a spurious deep minimum there (here at 0.70)
    # must not become the posterior (it took one recording at eps = 0.947 to 0.80 +- 0.11)
    import beadcol.fitting.fit as F
    from beadcol.fitting.likelihood import posterior_1d
    g = np.linspace(0.5, 0.99, 2001)
    main = _gauss_dev(g, 0.92, 0.002)

    def fake_design(runs, axes, grid, ranges, first, settings, *a, **k):
        dev = np.minimum(_gauss_dev(g, 0.935, 0.002), _gauss_dev(g, 0.70, 0.01, -50.0))
        return [], dev, dev, {}, posterior_1d(g, dev), (0.0, 0.0), dev
    monkeypatch.setattr(F, "_run_design", fake_design)

    class Run:
        summaries = [object()]
        conditions = STEEL
    out = F._marginalise_plate([Run()], [g], g[:, None], [(0.5, 0.99)], main, main,
                               posterior_1d(g, main), FitSettings(), None, None, False)
    assert out["shift"]["0.9"] == pytest.approx(0.015, abs=5e-4)
    assert 0.92 < out["posterior"]["median"] < 0.935


def test_the_any_plate_interval_holds_each_ends_interval(fits):
    """The union over eps_plate's prior of eps's conditional intervals: it holds the
    interval at eps_plate held at the design's value (the fixed fit's, same simulations)
    and the marginal's, and its width carries the ridge's shift across the prior."""
    marg, fixed = fits
    for name, width in (("68", 1.0), ("95", 1.96)):
        a, b = getattr(marg, f"eps_interval_{name}_any_plate")
        lo, hi = getattr(marg, f"eps_interval_{name}")
        flo, fhi = getattr(fixed, f"eps_interval_{name}")
        assert a <= lo and hi <= b, (a, b, lo, hi)
        tol = 2 * (0.99 - 0.85) / 2000  # two steps of the dense grid (quantiles read apart)
        assert a <= flo + tol and fhi - tol <= b, (a, b, flo, fhi)
        # the shift moves the conditional interval at eps_plate = 0.9 upward by it
        assert b - a >= marg.eps_plate_shift["0.9"] + 0.5 * (fhi - flo), marg.summary()
    d = marg.to_dict()
    assert d["eps_interval_68_any_plate"] == list(marg.eps_interval_68_any_plate)
    assert fixed.to_dict()["eps_interval_68_any_plate"] is None
    assert "for any eps_plate in [0.9, 1]" in marg.summary()
