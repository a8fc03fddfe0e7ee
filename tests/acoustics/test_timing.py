"""beadcol.acoustics.timing: the impacts' onsets from the phases of their ringing.

Checked against what the onset estimator did not make: scipy's filters, clicks struck
from rest rendered here in closed form, and both forward models' ground truth.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st
from scipy import signal

from beadcol.acoustics.condition import butterworth_sos
from beadcol.acoustics.timing import (mic_response, pencil_rates, ringing_onset,
                                      zero_phase_response)

FS = 50_000.0


def test_mic_response_is_scipys_analogue_butterworth_pair():
    f = np.array([100.0, 2400.0, 7100.0, 15000.0])
    bh, ah = signal.butter(2, 2 * np.pi * 40.0, "highpass", analog=True)
    bl, al = signal.butter(2, 2 * np.pi * 16000.0, "lowpass", analog=True)
    want = (signal.freqs(bh, ah, 2 * np.pi * f)[1] * signal.freqs(bl, al, 2 * np.pi * f)[1])
    np.testing.assert_allclose(mic_response(2j * np.pi * f, (40.0, 16000.0)), want, rtol=1e-12)


def test_zero_phase_response_of_a_damped_mode_matches_sosfiltfilt():
    """A damped mode run forwards and backwards through the sections comes out as the
    mode times H(z) H(1/z), away from the ends."""
    sos = butterworth_sos(FS, 1500.0, None)
    lam = complex(-1.0 / (1.5e-3 * FS), 2 * np.pi * 3300.0 / FS)
    n = np.arange(4000)
    x = np.exp(lam * (n - 2000))
    y = signal.sosfiltfilt(sos, x.real, padtype=None) + 1j * signal.sosfiltfilt(
        sos, x.imag, padtype=None)
    g = zero_phase_response(sos, np.array([lam]))[0]
    mid = slice(1800, 2200)
    np.testing.assert_allclose(y[mid], g * x[mid], rtol=1e-6, atol=1e-9)


def test_pencil_recovers_modes():
    lam = np.array([complex(-1 / (1.8e-3 * FS), 2 * np.pi * 2400 / FS),
                    complex(-1 / (1.0e-3 * FS), 2 * np.pi * 3650 / FS),
                    complex(-1 / (0.6e-3 * FS), 2 * np.pi * 5300 / FS)])
    n = np.arange(100)
    y = sum((a * np.exp(lm * n)).imag for a, lm in zip((1.0, -0.7j, 0.4), lam))
    got = pencil_rates(y + 1e-6 * np.random.default_rng(0).standard_normal(n.size))
    for lm in lam:  # each mode found (beside a few weak ones the noise makes)
        assert np.min(np.abs(got - lm)) < 1e-4 * abs(lm)


def _pencil_by_svd(y, max_poles=16, floor_factor=3.0):
    """The matrix pencil as Hua and Sarkar write it: the Hankel matrix's SVD, the
    shifted right singular vectors' pseudo-inverse."""
    n = y.size
    lp = int(np.clip(round(0.5 * n), 2, n - 2))
    hank = y[np.arange(n - lp)[:, None] + np.arange(lp + 1)[None, :]]
    _, sv, vh = np.linalg.svd(hank, full_matrices=False)
    floor = float(np.median(sv[sv.size // 2:]))
    m = int(min(max_poles, np.count_nonzero(sv > floor_factor * floor), lp - 1))
    v = vh[:m].T
    lam = np.log(np.linalg.eigvals(np.linalg.pinv(v[:-1]) @ v[1:]).astype(complex))
    return lam[lam.imag > -1e-9]


@given(seed=st.integers(0, 2 ** 31), n=st.integers(40, 160), modes=st.integers(1, 4),
       noise=st.sampled_from([1e-6, 1e-3, 3e-2]))
@settings(max_examples=30, deadline=None)
def test_pencil_equals_the_svd_pencil(seed, n, modes, noise):
    """The Sherman-Morrison inverse gives the rates of the textbook pencil (SVD,
    pseudo-inverse), the noise's weak poles included, to rounding."""
    r = np.random.default_rng(seed)
    lam = -r.uniform(0.005, 0.1, modes) + 2j * np.pi * r.uniform(0.02, 0.4, modes)
    k = np.arange(n)
    y = sum((r.standard_normal() * np.exp(1j * r.uniform(0, 2 * np.pi)) * np.exp(lm * k)).imag
            for lm in lam) + noise * r.standard_normal(n)
    got, want = np.sort_complex(pencil_rates(y)), np.sort_complex(_pencil_by_svd(y))
    assert got.size == want.size
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-9)


def _struck(t0, modes, amps, n, oversample=8, tc=15e-6, mic=(20.0, 20000.0)):
    """A click struck from rest: half-sine force of ``tc`` centred on ``t0`` (samples at
    FS) on damped modes, through a causal microphone band-pass rendered at
    ``oversample`` x FS, sampled at FS."""
    fs_hi = FS * oversample
    t = np.arange(n * oversample) / fs_hi - t0 / FS
    x = np.zeros(t.size)
    dt = 1 / fs_hi
    force_t = np.arange(-tc / 2, tc / 2, dt / 4) + dt / 8
    force = np.sin(np.pi * (force_t + tc / 2) / tc)
    force /= force.sum()
    for (f, tau), a in zip(modes, amps):
        lam = complex(-1 / tau, 2 * np.pi * f)
        for s, w in zip(force_t, force):
            u = t - s
            x += np.where(u > 0, a * w * np.exp(-u / tau) * np.sin(2 * np.pi * f * u), 0.0)
    sos = signal.butter(2, mic, "bandpass", fs=fs_hi, output="sos")
    return signal.sosfilt(sos, x)[::oversample]


@settings(max_examples=12, deadline=None)
@given(t0=st.floats(40.0, 41.0), scale=st.floats(-3.0, 3.0), seed=st.integers(0, 2**31))
@example(t0=40.670306646738474, scale=1.16, seed=1965609539)  # a free mode of rate -35/sample
def test_ringing_onset_finds_the_force_centroid_whatever_the_amplitude(t0, scale, seed):
    """Clicks struck at a sub-sample instant, modes weighted at random, any amplitude and
    sign: the onset is the force's centroid within 1 us, after the microphone's and the
    zero-phase high-pass's phases are removed; scaling the click moves it by less than a
    thousandth of a sample (the weak modes the pencil fits to the onset's smear)."""
    rng = np.random.default_rng(seed)
    modes = [(3300.0, 4e-3), (5900.0, 2.5e-3), (9700.0, 1.5e-3)]
    amps = (1.0, rng.uniform(0.2, 1.0), rng.uniform(0.1, 0.6))
    mic = (20.0, 20000.0)
    x = _struck(t0, modes, amps, 300, mic=mic)
    x = np.concatenate([np.zeros(200), x])  # (the zero-phase filter's run-in)
    sos = butterworth_sos(FS, 1000.0, None, high_pass_order=2)
    y = signal.sosfiltfilt(sos, x, padtype=None)[200:]
    gain = lambda lam: zero_phase_response(sos, lam) * mic_response(lam * FS, mic)
    g0 = round(t0) + 0.6  # (the search ranges time_impacts gives, at 50 kHz)
    kw = dict(guess=g0, search=4.0, fit_end=140, free_below_hz=1500.0, gain=gain,
              coarse=(g0 - 0.25e-3 * FS, g0 + 0.45e-3 * FS))
    got, _ = ringing_onset(y, FS, **kw)
    assert abs(got - t0) / FS < 1e-6
    if abs(scale) > 1e-3:
        assert abs(ringing_onset(scale * y, FS, **kw)[0] - got) < 1e-3


def _errors(det, truth):
    det = np.sort(det)
    j = np.clip(np.searchsorted(det, truth), 1, det.size - 1)
    j = np.where(np.abs(det[j - 1] - truth) < np.abs(det[j] - truth), j - 1, j)
    e = det[j] - truth
    return e[np.abs(e) < 0.5e-3]


@pytest.mark.parametrize("state", ["period1", "period2"])
def test_timing_against_the_first_models_contact_centres(tmp_path, state):
    """The first model's collision instants (the contact's middle) at 20 dB, 3 draws of
    2 s: bias within 4 us, RMS within 10 us."""
    from beadcol import acoustics
    from beadcol.benchmarks.audio import _render_ours
    e = []
    for k in range(3):
        d = tmp_path / f"r{k}"
        t, _ = _render_ours(d, state, "none", 20.0, 2.0, np.random.default_rng([11, k]))
        e.append(_errors(acoustics.analyse_run(d).impact_times_s, t))
    e = np.concatenate(e)
    assert e.size > 100
    assert abs(e.mean()) < 4e-6 and np.sqrt(np.mean(e ** 2)) < 10e-6, (e.mean(), e.std())


@pytest.mark.parametrize("state", ["period1", "period2"])
def test_timing_against_the_lab_models_contacts(tmp_path, state):
    """The lab model with its microphone's band declared (no undeclared filter) at 20 dB,
    3 draws of 2 s: the impact times are its contacts' middles -- the start it reports
    as the truth plus half its Hertzian contact time -- within 4 us on average, 10 us
    RMS."""
    from beadcol import acoustics
    from beadcol.acoustics import synthetic_lab as lab
    from beadcol.benchmarks.audio import _collisions
    nz = lab.LabNuisances.clean(band_pass=True, recorder_anti_alias=False)
    e = []
    for k in range(3):
        rng = np.random.default_rng([12, k])
        t, pair, v, t0, a_mm, _ = _collisions(state, 2.0, rng, 0.0)
        d = tmp_path / f"r{k}"
        tr = lab.render_lab_trace(d, t, np.where(pair == 0, "plate", "bead"), v, beads=10,
                                  bead_diameter_mm=3.0, frequency_hz=25.0, amplitude_mm=a_mm,
                                  duration_s=2.0, t_start_s=t0, snr_db=20.0, nuisances=nz,
                                  rng=rng)
        tc = (nz.contact_time_us_at_ref * 1e-6
              * (np.maximum(tr.impact_v_rel_m_s, 1e-9) / nz.speed_ref_m_s) ** -0.2)
        e.append(_errors(acoustics.analyse_run(d).impact_times_s,
                         tr.plate_impact_times_s(at="microphone") + tc / 2))
    e = np.concatenate(e)
    assert e.size > 100
    assert abs(e.mean()) < 4e-6 and np.sqrt(np.mean(e ** 2)) < 10e-6, (e.mean(), e.std())


def test_time_impacts_kernels_agree_with_their_references(tmp_path):
    """The same impacts timed by the numba kernels and by their pure-Python references
    (``engine='python'``, every kernel of the template rounds and the ringing fits) on a
    period-2 trace of the first model: the same times to 1e-9 s."""
    from beadcol.acoustics.classify import click_features
    from beadcol.acoustics.condition import learn_band
    from beadcol.acoustics.detect import detect_events
    from beadcol.acoustics.timing import time_impacts
    from beadcol.acoustics.traces import open_trace
    from beadcol.benchmarks.audio import _render_ours
    _render_ours(tmp_path / "r", "period2", "none", 20.0, 1.0, np.random.default_rng(5))
    tr = open_trace(tmp_path / "r" / "mic.wav")
    x, fs = tr.read_channel(0), tr.sample_rate_hz
    band = learn_band(x, fs)
    feat = click_features(x, detect_events(x, fs, band), band)
    coarse = np.sort(feat.onset_sample)[:24]
    a = time_impacts(x, fs, coarse, low_hz=band.low_hz, engine="numba")
    b = time_impacts(x, fs, coarse, low_hz=band.low_hz, engine="python")
    assert a.t_s.size == coarse.size and np.all(np.isfinite(a.t_s))
    np.testing.assert_allclose(a.t_s, b.t_s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.correlation, b.correlation, rtol=0, atol=1e-9)
