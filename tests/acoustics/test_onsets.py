"""beadcol.acoustics.onsets: sub-sample onsets, robust to hum, DC, noise, clipping, ringing."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.acoustics.onsets import OnsetParams, detect_onsets
from beadcol.common.errors import ParameterError

FS = 50_000.0


def ringing(t, t0, amp=1.0, f=3300.0, decay=3e-3):
    tau = t - t0
    return np.where(tau > 0, amp * np.exp(-tau / decay) * np.sin(2 * np.pi * f * tau), 0.0)


@pytest.mark.parametrize("engine", ["numba", "python"])
def test_single_ringing_sub_sample(engine, rng):
    t = np.arange(int(0.06 * FS)) / FS
    onsets = [0.01013, 0.03057]  # between samples
    x = sum(ringing(t, t0) for t0 in onsets) + 1e-3 * rng.standard_normal(t.size)
    on = detect_onsets(x, FS, engine=engine)
    assert len(on) == 2
    np.testing.assert_allclose(on.t_s, onsets, atol=2e-6)


def test_hum_dc_and_noise(rng):
    t = np.arange(int(0.2 * FS)) / FS
    t0s = np.array([0.02, 0.0612, 0.1004, 0.14133])
    x = sum(ringing(t, t0, amp=a) for t0, a in zip(t0s, [1.0, 0.6, 1.0, 0.6]))
    hum = sum(0.8 / k * np.sin(2 * np.pi * 25 * k * t + k) for k in range(1, 7))
    x = x + hum + 0.3 + 0.05 * rng.standard_normal(t.size)  # 26 dB above noise, hum 0.8
    on = detect_onsets(x, FS)
    assert len(on) == 4
    assert np.max(np.abs(on.t_s - t0s)) < 15e-6


def test_second_click_in_ringing_of_first(rng):
    t = np.arange(int(0.05 * FS)) / FS
    x = ringing(t, 0.01, amp=1.0, decay=8e-3) + ringing(t, 0.0135, amp=0.5, f=5200.0)
    x += 2e-3 * rng.standard_normal(t.size)
    on = detect_onsets(x, FS)
    assert len(on) == 2
    np.testing.assert_allclose(on.t_s, [0.01, 0.0135], atol=10e-6)


@pytest.mark.parametrize("rail", [0.8, 0.65])
def test_clipped_click_still_timed(rng, rail):
    """Clipped samples get zero weight; needs two unclipped samples on the rise.

    Known limitation: with the rails below about half the peak (first rise samples
    clipped) the error grows to ~30 us (see README).
    """
    t = np.arange(int(0.04 * FS)) / FS
    x = ringing(t, 0.0200731, amp=1.0) + 2e-3 * rng.standard_normal(t.size)
    xc = np.clip(x, -rail, rail)
    on = detect_onsets(xc, FS, full_scale=rail, bits=None)
    assert len(on) == 1 and bool(on.table["clipped"].iloc[0])
    assert abs(on.t_s[0] - 0.0200731) < 10e-6


def test_pure_noise_has_no_clicks(rng):
    x = rng.standard_normal(int(2 * FS)) + np.sin(2 * np.pi * 30 * np.arange(int(2 * FS)) / FS)
    assert len(detect_onsets(x, FS)) == 0


@given(shift=st.integers(0, 400))
@settings(max_examples=10, deadline=None)
def test_onsets_shift_with_the_trace(shift):
    rng = np.random.default_rng(3)
    t = np.arange(int(0.05 * FS)) / FS
    x = ringing(t, 0.02013) + 1e-3 * rng.standard_normal(t.size)
    a = detect_onsets(x, FS).t_s
    b = detect_onsets(np.concatenate((1e-3 * rng.standard_normal(shift), x)), FS).t_s
    np.testing.assert_allclose(b - shift / FS, a, atol=1e-6)


def test_chunked_equals_whole(period2_trace):
    x = period2_trace.samples[:, 0]
    fs = period2_trace.sample_rate_hz
    a = detect_onsets(x, fs)
    b = detect_onsets(x, fs, chunk_samples=20_000)
    # onsets identical but for those near chunk edges, which see other noise estimates
    np.testing.assert_allclose(b.t_s, a.t_s, atol=2e-6)


@pytest.mark.parametrize("kw, match", [
    (dict(engine="gpu"), "engine: expected one of 'auto', 'python', 'numba', got 'gpu'"),
    (dict(params=OnsetParams(threshold=-1)), "threshold: expected a value > 0"),
    (dict(params=OnsetParams(highpass_hz=40_000)), r"highpass_hz: expected a value in \(0, 22500\]"),
    (dict(params=OnsetParams(rise_order=5)), "rise_order: expected 1, 2 or 3"),
])
def test_bad_parameters(kw, match):
    with pytest.raises(ParameterError, match=match):
        detect_onsets(np.zeros(5000), FS, **kw)


def test_bad_samples():
    with pytest.raises(ParameterError, match="x: expected a 1-D array"):
        detect_onsets(np.zeros((100, 2)), FS)
    with pytest.raises(ParameterError, match="NaN or infinity"):
        detect_onsets(np.full(100, np.nan), FS)
