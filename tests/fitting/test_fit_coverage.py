"""Coverage of the fit's intervals over synthetic recordings at known eps (a fast slice).

The recordings are made on the observable-level path (fitting.calibration: a fresh
simulation per recording, sampled at the camera's frame rate, with a drawn calibration
error; no rendering), so that many fits run in seconds; one design of simulations is
shared by all of them.  The full calibration (>= 200 recordings, SBC ranks, the
whole-pipeline path) is ``beadcol bench fit``.
"""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.fitting.calibration import coverage
from beadcol.fitting.design import Conditions
from beadcol.fitting.fit import FitSettings

STEEL = Conditions(beads=10, diameter_m=2.99e-3, frequency_hz=21.0, amplitude_m=1.97e-3)


@pytest.fixture(scope="module")
def slice_result():
    rng = np.random.default_rng(20261222)
    truths = rng.uniform(0.91, 0.96, 24)
    s = FitSettings(stages=0, points=16, replicates=4, eps_range=(0.85, 0.99), periods=600)
    return coverage(STEEL, truths, settings=s, seed=3)


def test_intervals_cover_the_truth_at_their_rates(slice_result):
    r = slice_result
    n = r.truth.size
    # binomial 3-sigma bands around the nominal rates (24 fits: 68 % -> [0.39, 0.97])
    assert abs(r.cover68 - 0.68) <= 3 * np.sqrt(0.68 * 0.32 / n), r.summary()
    assert r.cover95 >= 0.95 - 3 * np.sqrt(0.95 * 0.05 / n), r.summary()


def test_fitted_eps_is_accurate_where_h_cm_is_steep(slice_result):
    r = slice_result
    # 300 frames (6 s) of video: the error bar is a few 1e-3; the errors scale with it
    assert np.median(r.eps_err) < 0.006, r.summary()
    pulls = (r.eps - r.truth) / r.eps_err
    assert np.sqrt(np.mean(pulls ** 2)) < 1.6, r.summary()
    assert abs(r.bias) < 2 * np.median(r.eps_err), r.summary()


def test_sbc_ranks_are_not_piled_at_the_ends(slice_result):
    r = slice_result
    # an over-confident posterior piles ranks near 0 and 1; a uniform one has ~10 % in each
    ends = np.mean((r.rank < 0.05) | (r.rank > 0.95))
    assert ends <= 0.1 + 3 * np.sqrt(0.1 * 0.9 / r.truth.size), r.summary()
