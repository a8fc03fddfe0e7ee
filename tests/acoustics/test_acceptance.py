"""Statistical acceptance of the analyser against both forward models' ground truth.

Many noise draws per case of ``beadcol bench audio``'s matrix (:func:`evaluate_case`),
checked against the issue's targets (:func:`targets_met`): at >= 20 dB no missed and no
false plate impacts; below, at most 1 % missed and none false (summed over the draws);
the T_fl mean within 0.5 % and the count within 2 % of the truth in every draw; the
branches right where the truth is periodic; timing <= 10 us RMS at 20 dB.  The whole
matrix (10 draws of 4 s per case) is marked slow; a fast slice (3 draws of 2 s) runs in
the default suite.  Each case is rendered and analysed once; its detection and timing
are separate tests.  A target the analyser does not meet is an expected failure stating
what was measured (strict in the fast slice: meeting it fails the test until the mark is
removed).
"""
from __future__ import annotations

import pytest

from beadcol.benchmarks import audio as bench

SEED = 7

FAST = [("ours", "period2", "none"), ("lab", "period2", "none"), ("ours", "period1", "mains"),
        ("lab", "period2", "mains"), ("lab", "period1", "bead_clicks"),
        ("ours", "period2", "clip"), ("lab", "period2", "all"), ("ours", "period2w", "echo")]
"""At 20 dB: the plain period-2 state, hum, bead-bead clicks, clipping of most impacts, every
nuisance together, echoes over the faint second branch."""
TIMING_NOT_MET = {
    ("lab", "period2", "all"): "RMS 24 us (bias 23 us, jitter 6 us): the lab model's recorder "
                               "low-pass, not declared in experiment.toml, delays every impact",
}
DETECTION_NOT_MET: dict = {}
"""(Every case of the slice meets its detection, T_fl and branch targets: 0 missed and 0
false of 150 impacts in each.)"""

_cache: dict = {}


def _case(tmp_path_factory, model, state, nuisance, snr, draws, duration_s):
    key = (model, state, nuisance, snr, draws, duration_s)
    if key not in _cache:
        _cache[key] = bench.evaluate_case(model, state, nuisance, snr, draws=draws,
                                          duration_s=duration_s, seed=SEED,
                                          folder=tmp_path_factory.mktemp("audio"))
    return _cache[key]


def _xfail(why, strict=True):
    return pytest.mark.xfail(strict=strict, reason=f"not met: {why}")


def _marked(cases, not_met, strict=True):
    return [pytest.param(*c, marks=_xfail(not_met[c], strict)) if c in not_met else c
            for c in cases]


@pytest.mark.parametrize("model, state, nuisance", _marked(FAST, DETECTION_NOT_MET))
def test_fast_slice_detection_and_flight_times(tmp_path_factory, model, state, nuisance):
    """At 20 dB, 3 draws of 2 s: every impact found, none false, the T_fl mean and
    count, the branches."""
    r = _case(tmp_path_factory, model, state, nuisance, 20.0, 3, 2.0)
    assert not {"detection", "T_fl", "branches"} & set(bench.targets_met(r)), r


@pytest.mark.parametrize("model, state, nuisance", _marked(FAST, TIMING_NOT_MET))
def test_fast_slice_timing(tmp_path_factory, model, state, nuisance):
    """At 20 dB, 3 draws of 2 s: timing within 10 us RMS of the true impact times."""
    r = _case(tmp_path_factory, model, state, nuisance, 20.0, 3, 2.0)
    assert r["rms_us"] <= 10.0, r


def _matrix_known(model, state, nuisance, snr):
    """Why a case of the whole matrix is expected to miss its detection targets, or None."""
    if state == "chaotic":
        return ("the chaotic column: clicks every ~0.5-1 ms, plate and bead-bead clicks "
                "overlapping, a quarter of the impacts more than 6 dB below the trace's SNR "
                "(the lab model's down to -12 dB): 20-50 % missed or false")
    if snr < 20 and state in ("period2", "period2w"):
        return ("10 dB: the faint branch of period2w (~2-3 dB peak SNR) keeps 0-3.5 % of "
                "the impacts missed (landings whose matched-filter output stays below about "
                "3.0-3.4 noise spreads even judged with their branch; beadcol bench audio "
                "--states period2w --snr-db 10 --draws 3 --duration-s 3: 19 of 1998 first "
                "model, 57 of 3648 lab, none false; --draws 10: 76 of 6660, 269 of 12160), "
                "and one miss in a draw puts its T_fl and branches off; lab period2 all 3 "
                "missed")
    return None


_MATRIX = [(m, s, n, snr) for m in bench.MODELS for s in bench.STATES
           for n in bench.ALL_NUISANCES for snr in (40.0, 20.0, 10.0)
           if not (m == "ours" and n not in bench.NUISANCES)]


@pytest.mark.slow
@pytest.mark.parametrize("model, state, nuisance, snr", [
    pytest.param(*c, marks=_xfail(_matrix_known(*c), strict=False)) if _matrix_known(*c)
    else c for c in _MATRIX])
def test_matrix_detection_and_flight_times(tmp_path_factory, model, state, nuisance, snr):
    """The whole matrix, 10 draws of 4 s per case: missed and false impacts, T_fl mean and
    count, the branches."""
    r = _case(tmp_path_factory, model, state, nuisance, snr, 10, 4.0)
    assert not {"detection", "T_fl", "branches"} & set(bench.targets_met(r)), r


def _timing_known(model, state, nuisance, snr):
    """Why a case of the whole matrix is expected to miss the timing target, or None
    (``beadcol bench audio --draws 3 --duration-s 3``, 20 dB)."""
    if state == "chaotic":
        return "the chaotic column: merged and mixed clicks, jitter 30-75 us"
    if model == "lab" and nuisance in ("band_pass", "all"):
        return ("the lab model's recorder low-pass, not declared in experiment.toml, delays "
                "every impact by +22 to +45 us")
    return None


@pytest.mark.slow
@pytest.mark.parametrize("model, state, nuisance, snr", [
    pytest.param(*c, marks=_xfail(_timing_known(*c), strict=False)) if _timing_known(*c)
    else c for c in _MATRIX if c[3] >= 20])
def test_matrix_timing(tmp_path_factory, model, state, nuisance, snr):
    """The whole matrix at >= 20 dB: timing within 10 us RMS."""
    r = _case(tmp_path_factory, model, state, nuisance, snr, 10, 4.0)
    assert r["rms_us"] <= 10.0, r
