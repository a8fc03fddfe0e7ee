"""Statistical acceptance of the analyser against both forward models' ground truth.

Many noise draws per case of ``beadcol bench audio``'s matrix (:func:`evaluate_case`),
checked against the issue's targets (:func:`targets_met`): at >= 20 dB no missed and no
false plate impacts; below, at most 1 % missed and none false; the T_fl mean within
0.5 % and the count within 2 % of the truth; the branches right where the truth is
periodic; timing <= 10 us RMS at 20 dB.  The whole matrix is marked slow; a fast slice
runs in the default suite.
"""
from __future__ import annotations

import pytest

from beadcol.benchmarks import audio as bench

def _xfail(why):
    return pytest.mark.xfail(strict=True, reason=f"not met: {why}")


FAST = [("ours", "period2", "none"), ("lab", "period2", "none"), ("ours", "period1", "mains"),
        ("lab", "period2", "mains"), ("lab", "period1", "bead_clicks")]
DETECTION_NOT_MET: dict = {}
TIMING_NOT_MET: dict = {}


def _case(tmp_path, model, state, nuisance, snr, draws, duration_s=2.0):
    return bench.evaluate_case(model, state, nuisance, snr, draws=draws, duration_s=duration_s,
                               seed=7, folder=tmp_path)


@pytest.mark.parametrize("model, state, nuisance", [
    pytest.param(*c, marks=_xfail(DETECTION_NOT_MET[c])) if c in DETECTION_NOT_MET else c
    for c in FAST])
def test_fast_slice_detection_and_flight_times(tmp_path, model, state, nuisance):
    """At 20 dB, 3 draws of 2 s: every impact found, none false, the T_fl mean and
    count, the branches."""
    r = _case(tmp_path, model, state, nuisance, 20.0, draws=3)
    missed = bench.targets_met(r)
    assert not {"detection", "T_fl", "branches"} & set(missed), r


@pytest.mark.parametrize("model, state, nuisance", [
    pytest.param(*c, marks=_xfail(TIMING_NOT_MET[c])) if c in TIMING_NOT_MET else c
    for c in FAST])
def test_fast_slice_timing(tmp_path, model, state, nuisance):
    """At 20 dB, 3 draws of 2 s: timing within 10 us RMS of the true impact times."""
    r = _case(tmp_path, model, state, nuisance, 20.0, draws=3)
    assert r["rms_us"] <= 10.0, r


@pytest.mark.slow
@pytest.mark.parametrize("snr", [40.0, 20.0, 10.0])
@pytest.mark.parametrize("nuisance", bench.ALL_NUISANCES)
@pytest.mark.parametrize("state", list(bench.STATES))
@pytest.mark.parametrize("model", list(bench.MODELS))
def test_matrix(tmp_path, model, state, nuisance, snr):
    """The whole matrix, 10 draws of 4 s per case: every target of the issue."""
    r = _case(tmp_path, model, state, nuisance, snr, draws=10, duration_s=4.0)
    if r is None:
        pytest.skip(f"the {model} model does not render {nuisance}")
    assert bench.targets_met(r) == [], r
