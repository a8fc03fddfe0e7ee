"""acoustics._filters: the analyser's Butterworth sections, their steady state and the
normal quantile, against scipy (the independent reference: scipy.signal / scipy.special
are imported here, in the tests, never by the analyser)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beadcol.acoustics._filters import butter2_sos, norm_isf, sosfilt_zi
from beadcol.common.errors import ParameterError

ROOT = Path(__file__).resolve().parents[2]

RATES = st.sampled_from([8000.0, 44100.0, 48000.0, 50000.0, 96000.0, 250000.0, 800000.0])


@settings(max_examples=300, deadline=None)
@given(fs=RATES, u=st.floats(0.0, 1.0), v=st.floats(0.0, 1.0), band=st.booleans())
def test_butter2_sos_equals_scipy_to_the_bit(fs, u, v, band):
    from scipy.signal import butter, sosfilt_zi as zi_ref
    lo = float(np.exp(np.log(5.0) + u * (np.log(0.4 * fs) - np.log(5.0))))
    if band:
        hi = float(np.exp(np.log(1.01 * lo) + v * (np.log(0.49 * fs) - np.log(1.01 * lo))))
        ref = butter(2, [lo, hi], btype="bandpass", fs=fs, output="sos")
        got = butter2_sos(fs, lo, hi)
    else:
        ref = butter(2, lo, btype="highpass", fs=fs, output="sos")
        got = butter2_sos(fs, lo)
    assert got.shape == ref.shape
    assert np.array_equal(got, ref), (got - ref)
    assert np.array_equal(sosfilt_zi(got), zi_ref(ref))


def test_butter2_sos_is_a_butterworth():
    """Independent of scipy: |H| = 1/sqrt(2) at the corners, 1 at the geometric centre
    of the (prewarped) band for the band-pass, and -> 1 at Nyquist for the high-pass."""
    fs = 50000.0

    def gain(sos, f):
        zz = np.exp(2j * np.pi * f / fs)
        h = 1.0
        for b0, b1, b2, a0, a1, a2 in sos:
            h *= (b0 + b1 / zz + b2 / zz ** 2) / (a0 + a1 / zz + a2 / zz ** 2)
        return abs(h)

    hp = butter2_sos(fs, 1000.0)
    assert gain(hp, 1000.0) == pytest.approx(2 ** -0.5, rel=1e-12)
    assert gain(hp, fs / 2) == pytest.approx(1.0, rel=1e-12)
    bp = butter2_sos(fs, 1000.0, 12000.0)
    assert gain(bp, 1000.0) == pytest.approx(2 ** -0.5, rel=1e-12)
    assert gain(bp, 12000.0) == pytest.approx(2 ** -0.5, rel=1e-12)
    w = 2 * fs * np.tan(np.pi * np.array([1000.0, 12000.0]) / fs)
    f0 = fs / np.pi * np.arctan(np.sqrt(w[0] * w[1]) / (2 * fs))
    assert gain(bp, f0) == pytest.approx(1.0, rel=1e-12)


def test_sosfilt_zi_is_the_step_steady_state():
    """Filtering a constant from the state zi * c leaves it in that state (and gives the
    DC gain times c), independent of scipy."""
    from beadcol.acoustics._kernels import _sosfilt
    sos = butter2_sos(50000.0, 300.0, 15000.0)
    zi = sosfilt_zi(sos)
    x = np.full(64, 3.0)
    y = np.empty_like(x)
    _sosfilt(sos, x, zi * 3.0, y)
    assert np.max(np.abs(y)) < 1e-12  # band-pass: zero DC gain, no start-up step


def test_filters_reject_bad_corners():
    with pytest.raises(ParameterError, match="corners"):
        butter2_sos(50000.0, 30000.0)
    with pytest.raises(ParameterError, match="low_hz < high_hz"):
        butter2_sos(50000.0, 5000.0, 2000.0)
    with pytest.raises(ParameterError, match="0 < q < 1"):
        norm_isf(0.0)


def test_norm_isf_against_scipy():
    from scipy.special import ndtri
    q = np.geomspace(1e-15, 0.45, 400)
    got = np.array([norm_isf(v) for v in q])
    assert np.max(np.abs(got + ndtri(q)) / np.abs(ndtri(q))) < 4e-15


def test_analysis_imports_no_scipy_signal():
    """The analysis of a run (drive reference, first pass, drive-locked pass, re-timing)
    must not import scipy.signal / scipy.stats / scipy.special: ~0.7 s of a fresh
    process's first analysis."""
    code = ("import sys; from beadcol import acoustics; acoustics.quiet(); "
            "acoustics.analyse_run(sys.argv[1]).to_dict(); "
            "print(','.join(m for m in ('scipy.signal', 'scipy.stats', 'scipy.special') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code, str(ROOT / "data/demo/aluminium_mic")],
                         capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"imported: {out.stdout.strip()}"
