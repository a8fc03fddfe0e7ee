"""The lab forward model (beadcol.acoustics.synthetic_lab): its truth is right by construction.

References: closed forms checked by quadrature and by direct click-by-click sums (the
kernels), the sample grid (onsets), brute-force impact grouping and the simulation's own
flight times (T_fl), noise statistics (SNR), analytic filter and sinusoid responses, and
the file formats read back by independent readers (stdlib wave, scipy.io.wavfile, pandas).
"""
from __future__ import annotations

import math
import tempfile
import wave
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy import integrate, signal
from scipy.io import wavfile

from beadcol.acoustics import _lab_kernels as K
from beadcol.acoustics.synthetic_lab import (CSV_LAYOUTS, LAB_CASES, SPEED_OF_SOUND_M_S,
                                             LabNuisances, lab_case, read_lab_truth,
                                             render_lab_trace)
from beadcol.common.errors import ParameterError
from beadcol.common.impacts import ImpactGrouping
from beadcol.common.runfolder import read_experiment

F_HZ = 15.0
COMMON = dict(beads=10, bead_diameter_mm=2.99, frequency_hz=F_HZ, amplitude_mm=3.86)


def _gen(seed=7):
    return np.random.default_rng(seed)


@pytest.fixture(scope="module")
def sim_log():
    """A condensed aluminium-like column (eps = 0.6) at Gamma = 3.5, 15 Hz: period-1 landings."""
    from beadcol.sim import Observables, SimParams, simulate
    p = SimParams.from_gamma(3.5, frequency_hz=F_HZ, beads=10, eps=0.6, eps_plate=0.8)
    return simulate(p, periods=30, seed=1,
                    observables=Observables(collisions=True, flight_times=True))


def _render(folder, t, kind, v, **kw):
    args = dict(COMMON, duration_s=0.2, snr_db=None, fmt="wav", bits="float",
                nuisances=LabNuisances.clean(), rng=_gen())
    args.update(kw)
    return render_lab_trace(folder, t, kind, v, **args)


def _wav_volts(truth):
    """A float WAV's samples in volts (scipy.io.wavfile)."""
    assert truth.bits == "float"
    rate, x = wavfile.read(truth.trace_path)
    return rate, x.reshape(len(x), -1).astype(np.float64) * truth.full_scale_v


# ----------------------------------------------------------------------------- kernels
def test_pulse_integral_matches_quadrature():
    lam = -1 / 1.3e-3 + 2j * np.pi * 4100.0
    tc = 17e-6
    for u in (0.0, 1e-9, 3e-6, 11e-6, tc):
        def f(s, part):
            z = (np.pi / (2 * tc)) * np.sin(np.pi * s / tc) * np.exp(-lam * s)
            return z.real if part == 0 else z.imag
        ref = integrate.quad(f, 0, u, args=(0,), epsabs=0, epsrel=1e-12)[0] \
            + 1j * integrate.quad(f, 0, u, args=(1,), epsabs=0, epsrel=1e-12)[0]
        got = K.pulse_integral(lam, tc, u)
        assert abs(got - ref) <= 1e-10 * max(abs(ref), 1e-30) + 1e-25
        assert abs(K.pulse_integral_py(lam, tc, u) - got) <= 1e-12 * max(abs(got), 1e-30)
    # unit area: a pulse much shorter than the mode's period is an impulse
    assert abs(K.pulse_integral(lam, 1e-9, 1e-9) - 1.0) < 1e-4


@settings(max_examples=30, deadline=None)
@given(n_clicks=st.integers(1, 25), n_modes=st.integers(1, 4), seed=st.integers(0, 10_000))
def test_render_modes_agrees_with_click_by_click_sum(n_clicks, n_modes, seed):
    g = np.random.default_rng(seed)
    onset = np.sort(g.uniform(-40.0, 260.0, n_clicks))
    if n_clicks > 2:
        onset[1] = onset[0]                       # coincident clicks (a cascade)
        onset[2] = np.floor(onset[2])             # an onset on the grid
    tc = g.uniform(0.3, 6.0, n_clicks)
    amp = g.normal(size=(n_clicks, n_modes))
    amp[g.random(amp.shape) < 0.2] = 0.0          # silent modes
    lam = -1.0 / g.uniform(3.0, 80.0, n_modes) + 2j * np.pi * g.uniform(0.005, 0.3, n_modes)
    out = np.zeros(300)
    K.render_modes(onset, tc, amp, lam, out)
    ref = K.render_modes_py(onset, tc, amp, lam, 300)
    assert np.max(np.abs(out - ref)) <= 1e-10 * max(1.0, np.abs(ref).max())


def test_click_peaks_agrees_with_full_grid():
    g = np.random.default_rng(3)
    lam = -1.0 / np.array([1.8e-3, 0.6e-3, 0.3e-3]) + 2j * np.pi * np.array([2400., 5300., 7900.])
    tc = g.uniform(8e-6, 60e-6, 40)
    amp = g.normal(size=(40, 3))
    amp[5] = 0.0
    got = K.click_peaks(tc, amp, lam, 1e-6, 20e-3)
    ref = K.click_peaks_py(tc, amp, lam, 1e-6, 20e-3)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-300)
    assert got[5] == 0.0


# ----------------------------------------------------------------------------- onsets
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rate=st.sampled_from([20_000, 44_100, 50_000, 96_000, 200_000]),
       t0=st.floats(0.01, 0.04), delay=st.booleans(), clock=st.booleans())
def test_lone_click_starts_at_its_truth_onset(rate, t0, delay, clock):
    nz = LabNuisances.clean(acoustic_delay=delay, clock_error=clock)
    with tempfile.TemporaryDirectory() as d:
        tr = _render(Path(d) / "run", [t0], ["plate"], [0.3], duration_s=0.05,
                     sample_rate_hz=rate, nuisances=nz)
        _, x = _wav_volts(tr)
    u0 = tr.t_onset_s[0] * rate
    nonzero = np.flatnonzero(x[:, 0] != 0)
    assert 0 < nonzero[0] - u0 <= 1 + 1e-9
    expect = t0 * (1 + tr.clock_error_ppm * 1e-6)
    assert tr.t_collision_s[0] == pytest.approx(expect, rel=1e-12)
    if delay:
        assert tr.t_onset_s[0] - tr.t_collision_s[0] == pytest.approx(
            50e-3 / SPEED_OF_SOUND_M_S * (1 + tr.clock_error_ppm * 1e-6), rel=1e-9)
    assert tr.clock_error_ppm == (40.0 if clock else 0.0)


def test_band_pass_is_causal(tmp_path):
    tr = _render(tmp_path / "run", [0.021], ["plate"], [0.3], duration_s=0.05,
                 nuisances=LabNuisances.clean(band_pass=True))
    _, x = _wav_volts(tr)
    n0 = int(math.floor(tr.t_onset_s[0] * tr.sample_rate_hz))
    assert np.all(x[:n0 + 1, 0] == 0) and np.any(x[n0 + 1:n0 + 3, 0] != 0)


def test_lone_click_peak_is_its_truth_amplitude(tmp_path):
    nz = LabNuisances.clean()
    tr = _render(tmp_path / "run", [0.0103], ["plate"], [nz.speed_ref_m_s], duration_s=0.05,
                 sample_rate_hz=200_000)
    _, x = _wav_volts(tr)
    # the click at speed_ref peaks at plate_peak_pa_at_ref (the kernel's grid step is
    # 1/32 of the highest mode's period: peak error <= 1 - cos(pi/32))
    grid = 1 - math.cos(math.pi / 32)
    assert tr.peak_pa[0] == pytest.approx(nz.plate_peak_pa_at_ref, rel=grid)
    assert tr.reference_peak_v == pytest.approx(tr.peak_v[0], rel=1e-12)
    # the samples miss the peak by at most 1 - cos(pi f_max / rate) of it
    sampling = 1 - math.cos(math.pi * max(nz.plate_modes_hz) / 200_000)
    assert np.abs(x[:, 0]).max() <= tr.peak_v[0] * (1 + grid)
    assert np.abs(x[:, 0]).max() >= tr.peak_v[0] * (1 - grid - sampling)
    assert tr.full_scale_v == pytest.approx(1.25 * np.abs(x[:, 0]).max(), rel=1e-6)


def test_click_amplitude_follows_the_speed_law(tmp_path):
    # a contact of 0.1 us at speed_ref (<= 0.14 us at these speeds) is an impulse for modes
    # below 15 kHz: it alters a mode's amplitude by ~ (omega tc)^2 / 50 < 1e-5, so every click
    # of a kind has one shape and the peaks scale exactly as the amplitude law
    nz = LabNuisances.clean(bead_clicks=True, contact_time_us_at_ref=0.1)
    v = np.array([0.05, 0.1, 0.3, 0.9])
    t = 0.01 + 0.02 * np.arange(4)
    tr = _render(tmp_path / "p", np.r_[t, t + 0.008], ["plate"] * 4 + ["bead"] * 4,
                 np.r_[v, v], duration_s=0.1, nuisances=nz)
    plate = tr.peak_pa[tr.kind == "plate"]
    bead = tr.peak_pa[tr.kind == "bead"]
    np.testing.assert_allclose(plate / plate[2], (v / 0.3) ** nz.plate_speed_exponent, rtol=1e-5)
    np.testing.assert_allclose(bead / bead[2], (v / 0.3) ** nz.bead_speed_exponent, rtol=1e-5)
    assert bead[2] == pytest.approx(nz.bead_peak_pa_at_ref, rel=1 - math.cos(math.pi / 32))


# ----------------------------------------------------------------------------- impacts
def _brute_impacts(tr):
    """Group the truth's plate collisions by the gap rule, written out, and keep those in
    the recording."""
    gap = ImpactGrouping.for_drive(tr.frequency_hz).gap_s
    plate = np.flatnonzero(tr.kind == "plate")
    firsts, prev = [], -np.inf
    for i in plate:
        if tr.t_collision_s[i] - prev >= gap:
            firsts.append(i)
        prev = tr.t_collision_s[i]
    firsts = [i for i in firsts if 0 <= tr.t_onset_s[i] < tr.duration_s]
    return tr.t_collision_s[firsts]


def test_flight_times_follow_the_grouping_rule_and_the_simulation(tmp_path, sim_log):
    c = sim_log.collisions
    t_start = 0.6
    tr = _render(tmp_path / "run", c.t_s, c.pair, c.v_rel_m_s, duration_s=1.2,
                 t_start_s=t_start, sample_rate_hz=20_000,
                 nuisances=LabNuisances.clean(clock_error=True, acoustic_delay=True))
    brute = _brute_impacts(tr)
    assert brute.size >= 10
    np.testing.assert_array_equal(tr.plate_impact_times_s(), brute)
    np.testing.assert_array_equal(tr.flight_times_s(), np.diff(brute))
    # the simulation's own impacts of the lowest bead, in the same window, stretched by the
    # recorder's clock
    imp = sim_log.impacts
    t_sim = imp.t_s[imp.impact].to_numpy()
    stretch = 1 + tr.clock_error_ppm * 1e-6
    on = (t_sim - t_start + tr.acoustic_delay_s) * stretch
    t_sim = t_sim[(on >= 0) & (on < tr.duration_s)]
    np.testing.assert_allclose(tr.impact_t_s, (t_sim - t_start) * stretch, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.t_fl_s, np.diff(t_sim) * stretch, rtol=0, atol=1e-12)
    # acoustic_delay_s is in true seconds, the truth's times in the recording's
    np.testing.assert_allclose(tr.plate_impact_times_s("microphone") - tr.impact_t_s,
                               tr.acoustic_delay_s * stretch, rtol=1e-9)
    # every plate collision in the recording belongs to exactly one impact
    members = tr.impact_index[(tr.kind == "plate") & (tr.t_onset_s >= tr.impact_onset_s[0])
                              & tr.in_recording]
    assert np.all(members >= 0)
    assert np.bincount(members).tolist() == tr.impact_collisions.tolist()


def test_reference_is_the_median_landing_of_its_own_plate_sound(tmp_path):
    # two landings, each a burst of plate collisions, and a loud bead click in between
    t = [0.010, 0.010, 0.0102, 0.050, 0.0505, 0.03]
    kind = ["plate", "plate", "plate", "plate", "plate", "bead"]
    v = [0.4, 0.2, 0.05, 0.3, 0.1, 2.0]
    tr = _render(tmp_path / "run", t, kind, v, duration_s=0.1, sample_rate_hz=200_000,
                 nuisances=LabNuisances.clean(bead_clicks=True), keep_components=True)
    assert tr.impact_collisions.tolist() == [3, 2]
    plate_only = tr.components_v["plate_clicks"]
    for k, (a, b) in enumerate(((0.0, 0.045), (0.045, 0.1))):
        n = np.arange(tr.n_samples) / tr.sample_rate_hz
        seg = plate_only[(n >= a) & (n < b)]
        sampling = 1 - math.cos(math.pi * 7100 / 200_000)
        assert np.abs(seg).max() <= tr.impact_peak_v[k] * (1 + 1e-3)
        assert np.abs(seg).max() >= tr.impact_peak_v[k] * (1 - 5e-3 - sampling)
    assert tr.reference_peak_v == pytest.approx(np.median(tr.impact_peak_v), rel=1e-12)
    assert tr.peak_v[tr.kind == "bead"][0] > tr.impact_peak_v.min()


# ----------------------------------------------------------------------------- noise, SNR
def test_stated_snr_matches_the_noise_of_a_click_free_stretch(tmp_path, sim_log):
    c = sim_log.collisions
    nz = LabNuisances.clean()
    tr = _render(tmp_path / "run", c.t_s, c.pair, c.v_rel_m_s, duration_s=1.0, t_start_s=0.6,
                 snr_db=20.0, sample_rate_hz=50_000)
    _, x = _wav_volts(tr)
    t = np.arange(tr.n_samples) / tr.sample_rate_hz
    loud = tr.t_onset_s[tr.peak_pa > 0]
    last = np.searchsorted(loud, t, side="right") - 1
    quiet_for = np.where(last >= 0, t - loud[np.maximum(last, 0)], np.inf)
    free = quiet_for > 25 * max(nz.plate_decays_ms) * 1e-3
    n = int(free.sum())
    assert n > 10_000
    rms = np.sqrt(np.mean(x[free, 0] ** 2))
    # the RMS of n Gaussian samples scatters by sigma / sqrt(2 n)
    assert abs(rms / tr.noise_rms_v - 1) < 5 / math.sqrt(2 * n)
    assert tr.noise_rms_v == pytest.approx(tr.reference_peak_v / 10, rel=1e-12)
    assert 20 * math.log10(tr.reference_peak_v / rms) == pytest.approx(20.0, abs=0.1)
    loud = tr.peak_v > 0                                   # bead-bead clicks are silent here
    np.testing.assert_allclose(tr.snr_collision_db[loud],
                               20 * np.log10(tr.peak_v[loud] / tr.noise_rms_v), rtol=1e-12)
    assert np.all(tr.snr_collision_db[~loud] == -np.inf)


def test_coloured_noise_has_a_one_over_f_spectrum(tmp_path):
    nz = LabNuisances.clean(coloured_noise=True, pink_fraction=1.0, pink_low_hz=1.0)
    tr = _render(tmp_path / "run", [0.001], ["plate"], [1e-6], duration_s=4.0,
                 sample_rate_hz=20_000, snr_db=0.0, nuisances=nz, keep_components=True)
    noise = tr.components_v["noise"]
    assert np.sqrt(np.mean(noise ** 2)) == pytest.approx(tr.noise_rms_v, rel=1e-12)
    f, p = signal.welch(noise, fs=20_000, nperseg=4096)
    sel = (f > 20) & (f < 5000)
    slope = np.polyfit(np.log(f[sel]), np.log(p[sel]), 1)[0]
    assert slope == pytest.approx(-1.0, abs=0.1)


# ----------------------------------------------------------------------------- nuisances
def _fit_sines(x, t, freqs):
    cols = [np.ones_like(t)]
    for f in freqs:
        cols += [np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)]
    coef = np.linalg.lstsq(np.column_stack(cols), x, rcond=None)[0]
    a, b = coef[1::2], coef[2::2]
    return np.hypot(a, b), np.arctan2(b, a)


def test_shaker_hum_is_locked_to_the_drive_and_the_band_pass_is_butterworth(tmp_path):
    nz = LabNuisances.clean(shaker_hum=True)
    tr = _render(tmp_path / "a", [0.001], ["plate"], [0.3], duration_s=1.0, t_start_s=0.37,
                 nuisances=nz, keep_components=True, drive_channel=True)
    t = np.arange(tr.n_samples) / tr.sample_rate_hz
    amp, ph = _fit_sines(tr.components_v["shaker_hum"], t, [F_HZ, 2 * F_HZ, 3 * F_HZ])
    np.testing.assert_allclose(amp, np.array(nz.shaker_hum_x_landing) * tr.reference_peak_v,
                               rtol=1e-9)
    want = (np.arange(1, 4) * tr.drive_phase_rad + np.array(nz.shaker_hum_phases_rad))
    np.testing.assert_allclose(np.angle(np.exp(1j * (ph - want))), 0, atol=1e-9)
    assert tr.drive_phase_rad == pytest.approx((2 * np.pi * F_HZ * 0.37) % (2 * np.pi))
    _, x = _wav_volts(tr)
    amp_d, ph_d = _fit_sines(x[:, 1], t, [F_HZ])
    assert np.angle(np.exp(1j * (ph_d[0] - tr.drive_channel_phase_rad))) == pytest.approx(
        0, abs=1e-6)
    # a hum at the high-pass corner passes at 1/sqrt(2) (2nd-order Butterworth, -3 dB)
    nz2 = LabNuisances.clean(shaker_hum=True, band_pass=True, mic_high_pass_hz=40.0,
                             shaker_hum_x_landing=(3.0,), shaker_hum_phases_rad=(0.0,))
    tr2 = _render(tmp_path / "b", [0.001], ["plate"], [0.3], duration_s=1.0,
                  nuisances=nz2, keep_components=True, frequency_hz=40.0)
    t2 = np.arange(tr2.n_samples) / tr2.sample_rate_hz
    amp2, _ = _fit_sines(tr2.components_v["shaker_hum"], t2, [40.0])
    assert amp2[0] / (3.0 * tr2.reference_peak_v) == pytest.approx(1 / math.sqrt(2), rel=2e-3)


def test_drive_lag_and_clock_error_show_on_the_drive_channel(tmp_path):
    nz = LabNuisances.clean(drive_lag=True, clock_error=True, clock_error_ppm=500.0)
    tr = _render(tmp_path / "run", [0.001], ["plate"], [0.3], duration_s=2.0, t_start_s=0.1,
                 nuisances=nz, drive_channel=True, sample_rate_hz=20_000)
    _, x = _wav_volts(tr)
    t = np.arange(tr.n_samples) / tr.sample_rate_hz
    f_seen = F_HZ / (1 + 500e-6)       # in the recording's time base
    amp, ph = _fit_sines(x[:, 1], t, [f_seen])
    assert amp[0] == pytest.approx(0.5 * tr.full_scale_v, rel=1e-6)
    lead = np.angle(np.exp(1j * (ph[0] - tr.drive_phase_rad)))
    assert lead == pytest.approx(math.radians(nz.drive_lag_deg), abs=1e-6)
    assert tr.drive_channel_phase_rad == pytest.approx(
        (tr.drive_phase_rad + math.radians(nz.drive_lag_deg)) % (2 * np.pi))


def test_mains_hum_at_its_harmonics(tmp_path):
    nz = LabNuisances.clean(mains_hum=True)
    tr = _render(tmp_path / "run", [0.001], ["plate"], [0.3], duration_s=1.0,
                 nuisances=nz, keep_components=True)
    t = np.arange(tr.n_samples) / tr.sample_rate_hz
    amp, ph = _fit_sines(tr.components_v["mains_hum"], t, [50.0 * h for h in nz.mains_harmonics])
    np.testing.assert_allclose(amp, np.array(nz.mains_hum_x_landing) * tr.reference_peak_v,
                               rtol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (ph - tr.mains_phases_rad))), 0, atol=1e-9)


def test_echo_is_delayed_attenuated_copies(tmp_path):
    nz = LabNuisances.clean(echo=True)
    tr = _render(tmp_path / "run", [0.0037], ["plate"], [0.3], duration_s=0.06,
                 nuisances=nz, keep_components=True, sample_rate_hz=50_000)
    direct = tr.components_v["plate_clicks"]
    want = np.zeros_like(direct)
    for d_ms, g in zip(nz.echo_delays_ms, nz.echo_gains):
        k = int(round(d_ms * 1e-3 * 50_000))       # the delays fall on the 50 kHz grid
        want[k:] += g * direct[:-k]
    np.testing.assert_allclose(tr.components_v["echo"], want, rtol=0,
                               atol=1e-9 * np.abs(direct).max())


def test_dc_drift_offset_and_slowness(tmp_path):
    nz = LabNuisances.clean(dc_drift=True)
    tr = _render(tmp_path / "run", [0.001], ["plate"], [0.3], duration_s=4.0,
                 sample_rate_hz=5_000, nuisances=nz, keep_components=True)
    dc = tr.components_v["dc_drift"]
    p = tr.reference_peak_v
    assert dc.mean() == pytest.approx(nz.dc_offset_x_landing * p, rel=1e-9)
    assert dc.std() == pytest.approx(nz.drift_rms_x_landing * p, rel=1e-9)
    spec = np.abs(np.fft.rfft(dc - dc.mean())) ** 2
    f = np.fft.rfftfreq(dc.size, 1 / 5_000)
    assert spec[f > 4 * nz.drift_corner_hz].sum() < 1e-3 * spec.sum()


def test_bursts_lie_in_their_truth_windows(tmp_path):
    nz = LabNuisances.clean(bursts=True, burst_min_count=3)
    tr = _render(tmp_path / "run", [0.001], ["plate"], [0.3], duration_s=3.0,
                 sample_rate_hz=20_000, nuisances=nz, keep_components=True)
    b = tr.components_v["bursts"]
    assert len(tr.bursts) >= 3
    inside = np.zeros(b.size, bool)
    n = np.arange(b.size) / tr.sample_rate_hz
    for row in tr.bursts.itertuples():
        assert 0.05 - 1e-9 <= row.duration_s <= 0.3 + 1e-9
        w = (n >= row.start_s - 1e-9) & (n < row.start_s + row.duration_s + 1e-9)
        inside |= w
        assert np.abs(b[w]).max() <= row.peak_v * (1 + 1e-12)
    assert np.all(b[~inside] == 0)
    assert np.abs(b).max() == pytest.approx(tr.bursts.peak_v.max(), rel=1e-12)
    assert set(tr.bursts.kind) <= {"door", "speech"}


def test_click_scatter_is_log_normal(tmp_path, sim_log):
    c = sim_log.collisions
    kw = dict(duration_s=1.0, t_start_s=0.6, sample_rate_hz=20_000)
    base = _render(tmp_path / "a", c.t_s, c.pair, c.v_rel_m_s, **kw)
    nz = LabNuisances.clean(click_scatter=True, click_mode_scatter=0.0)
    sc = _render(tmp_path / "b", c.t_s, c.pair, c.v_rel_m_s, nuisances=nz, **kw)
    plate = base.kind == "plate"
    r = np.log(sc.peak_pa[plate] / base.peak_pa[plate])
    n = r.size
    assert n > 1000
    assert abs(r.mean()) < 5 * 0.25 / math.sqrt(n)
    assert abs(r.std() / 0.25 - 1) < 5 / math.sqrt(2 * n)


def test_clipping_and_quantisation(tmp_path, sim_log):
    c = sim_log.collisions
    nz = LabNuisances.clean(clipping=True, quantisation=True, adc_bits=8)
    tr = _render(tmp_path / "run", c.t_s, c.pair, c.v_rel_m_s, duration_s=1.0, t_start_s=0.6,
                 nuisances=nz, bits=16, snr_db=30.0)
    with wave.open(str(tr.trace_path)) as w:
        codes = np.frombuffer(w.readframes(w.getnframes()), "<i2").astype(np.int64)
    assert np.all(codes % 2 ** 8 == 0)                # 8 ADC bits in a 16-bit file
    at_scale = np.mean((codes == -32768) | (codes == 32767 - 255))
    # the range is set so that clip_fraction of the samples exceed it
    assert tr.clipped_fraction == pytest.approx(nz.clip_fraction, abs=2 / tr.n_samples)
    assert at_scale >= tr.clipped_fraction


# ----------------------------------------------------------------------------- files
@pytest.mark.parametrize("bits", [8, 16, 24, 32, "float"])
def test_wav_round_trip(tmp_path, bits):
    t = np.array([0.003, 0.011, 0.0111, 0.02])
    tr = _render(tmp_path / "run", t, ["plate", "bead", "bead", "plate"], [0.3, 0.5, 0.2, 0.1],
                 bits=bits, snr_db=25.0, drive_channel=True,
                 nuisances=LabNuisances.clean(bead_clicks=True))
    if bits == "float":
        rate, x = wavfile.read(tr.trace_path)
        assert x.dtype == np.float32
        np.testing.assert_array_equal(x.astype(np.float64) * tr.full_scale_v, tr.samples_v)
    else:
        with wave.open(str(tr.trace_path)) as w:
            assert (w.getsampwidth(), w.getnchannels()) == (bits // 8, 2)
            rate = w.getframerate()
            raw = np.frombuffer(w.readframes(w.getnframes()), np.uint8)
        if bits == 8:
            codes = raw.astype(np.int64) - 128
        elif bits == 24:
            b = raw.reshape(-1, 3).astype(np.int64)
            codes = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
            codes = np.where(codes >= 2 ** 23, codes - 2 ** 24, codes)
        else:
            codes = raw.view({16: "<i2", 32: "<i4"}[bits]).astype(np.int64)
        volts = codes.reshape(-1, 2) * tr.full_scale_v / 2 ** (bits - 1)
        np.testing.assert_array_equal(volts, tr.samples_v)
    assert rate == 50_000 and tr.samples_v.shape == (tr.n_samples, 2)
    step = tr.full_scale_v / 2 ** (bits - 1) if bits != "float" else 0.0
    assert np.abs(tr.samples_v[:, 1]).max() == pytest.approx(0.5 * tr.full_scale_v,
                                                            abs=step + 1e-6 * tr.full_scale_v)


def _read_csv(tr):
    p = tr.trace_path
    lines = p.read_text().splitlines()
    if tr.csv_layout == "time_s":
        df = pd.read_csv(p)
        return df["time_s"].to_numpy(), df[["volts", "drive_volts"]].to_numpy()
    if tr.csv_layout == "t_V":
        df = pd.read_csv(p)
        return df["t (s)"].to_numpy(), df[["V", "V drive"]].to_numpy()
    if tr.csv_layout == "tektronix":
        head = next(i for i, s in enumerate(lines) if s.startswith("TIME,"))
        pre = dict(s.split(",", 1) for s in lines[:head] if s)
        assert int(pre["Record Length"]) == tr.n_samples
        df = pd.read_csv(p, skiprows=range(head))
        return df["TIME"].to_numpy(), df[["CH1", "CH2"]].to_numpy()
    if tr.csv_layout == "rigol":
        start, inc = (float(s) for s in lines[1].split(",")[3:5])
        df = pd.read_csv(p, skiprows=[1], usecols=[0, 1, 2])
        return start + df["X"].to_numpy() * inc, df[["CH1", "CH2"]].to_numpy()
    if tr.csv_layout == "semicolon":
        df = pd.read_csv(p, sep=";", decimal=",")
        return df.iloc[:, 0].to_numpy(), df.iloc[:, 1:3].to_numpy()
    df = pd.read_csv(p)
    assert list(df.columns) == ["volts", "drive_volts"]
    return None, df.to_numpy()


@pytest.mark.parametrize("layout", CSV_LAYOUTS)
@pytest.mark.parametrize("bits", [8, 16, 24, "float"])
def test_csv_layouts_read_back(tmp_path, layout, bits):
    tr = _render(tmp_path / "run", [0.003, 0.02], ["plate", "plate"], [0.3, 0.1], fmt="csv",
                 bits=bits, csv_layout=layout, snr_db=25.0, drive_channel=True,
                 sample_rate_hz=20_000, duration_s=0.05)
    t, x = _read_csv(tr)
    digits = 9 if bits == "float" else math.ceil(bits * math.log10(2)) + 2
    # the values are printed with `digits` decimals of mantissa: half a unit of the last
    np.testing.assert_allclose(x, tr.samples_v, rtol=0.5 * 10.0 ** -digits + 1e-15, atol=0)
    if t is not None:
        want = tr.file_time_origin_s + np.arange(tr.n_samples) / 20_000
        np.testing.assert_allclose(t, want, rtol=0, atol=1e-9 * tr.duration_s)
    if layout in ("tektronix", "rigol"):
        assert tr.file_time_origin_s == pytest.approx(-0.5 * tr.duration_s)
    else:
        assert tr.file_time_origin_s == 0.0
    if bits != "float":
        q = x[:, 0] / (tr.full_scale_v / 2 ** (bits - 1))      # codes, up to the printing
        assert np.all(np.abs(q - np.round(q)) <= np.abs(q) * 0.5 * 10.0 ** -digits + 1e-9)


def test_experiment_toml_parses_and_describes_the_trace(tmp_path):
    tr = _render(tmp_path / "wav", [0.003], ["plate"], [0.3], drive_channel=True,
                 nuisances=LabNuisances.clean(band_pass=True), material="aluminium")
    ex = read_experiment(tmp_path / "wav")
    assert (ex.beads, ex.bead_diameter_mm, ex.frequency_hz, ex.amplitude_mm) == (10, 2.99, F_HZ,
                                                                                 3.86)
    assert (ex.sample_rate_hz, ex.channel, ex.drive_channel) == (50_000, 0, 1)
    assert (ex.mic_band_low_hz, ex.mic_band_high_hz) == (40.0, 16000.0)
    assert ex.mic_path == tr.trace_path and ex.material == "aluminium"
    tr2 = _render(tmp_path / "csv", [0.003], ["plate"], [0.3], fmt="csv", csv_layout="no_time",
                  sample_rate_hz=31_250.5, duration_s=0.01)
    ex2 = read_experiment(tmp_path / "csv")
    assert ex2.sample_rate_hz == 31_250.5 and ex2.drive_channel is None
    assert ex2.mic_band_low_hz is None and ex2.mic_path == tr2.trace_path


def test_truth_reads_back(tmp_path, sim_log):
    c = sim_log.collisions
    tr = _render(tmp_path / "run", c.t_s, c.pair, c.v_rel_m_s, duration_s=0.4, t_start_s=0.6,
                 snr_db=30.0, nuisances=lab_case("all"), sample_rate_hz=20_000, bits=16)
    back = read_lab_truth(tmp_path / "run")
    for name in ("t_collision_s", "t_onset_s", "v_rel_m_s", "peak_pa", "peak_v",
                 "snr_collision_db", "impact_t_s", "impact_onset_s", "impact_peak_v", "t_fl_s"):
        np.testing.assert_allclose(getattr(back, name), getattr(tr, name), rtol=1e-15)
    for name in ("kind", "pair", "impact_index", "in_recording", "impact_collisions"):
        np.testing.assert_array_equal(getattr(back, name), getattr(tr, name))
    assert back.nuisances == tr.nuisances
    pd.testing.assert_frame_equal(back.bursts, tr.bursts, check_dtype=False)
    assert (back.snr_db, back.full_scale_v, back.drive_phase_rad) == (
        tr.snr_db, tr.full_scale_v, tr.drive_phase_rad)
    assert "impacts" in tr.summary() and "LabTraceTruth" in repr(tr)
    assert len(tr.impacts_frame()) == tr.impact_t_s.size


def test_every_lab_case_renders_and_each_nuisance_changes_the_trace(tmp_path, sim_log):
    c = sim_log.collisions
    kw = dict(duration_s=0.25, t_start_s=0.6, snr_db=30.0, sample_rate_hz=20_000,
              drive_channel=True, bits=24)
    ref = None
    for name in LAB_CASES:
        tr = _render(tmp_path / name, c.t_s, c.pair, c.v_rel_m_s, nuisances=lab_case(name),
                     rng=_gen(11), **kw)
        assert tr.nuisances == lab_case(name)
        assert np.all(np.isfinite(tr.samples_v)) and tr.impact_t_s.size >= 3
        assert read_experiment(tmp_path / name).mic_path == tr.trace_path
        if name == "clean":
            ref = tr.samples_v
            assert tr.nuisances.switched_on == ()
        else:
            assert not np.array_equal(tr.samples_v, ref), name
    assert lab_case("all") == LabNuisances() == LabNuisances.all()
    assert set(lab_case("all").switched_on) == set(LAB_CASES) - {"clean", "all"}


# ----------------------------------------------------------------------------- errors
def test_bad_input_is_named(tmp_path):
    with pytest.raises(ParameterError, match=r"kind\[1\]"):
        _render(tmp_path / "a", [0.01, 0.02], ["plate", "wall"], [0.1, 0.1])
    with pytest.raises(ParameterError, match=r"kind\[0\].*beads = 10"):
        _render(tmp_path / "a", [0.01], [10], [0.1])
    with pytest.raises(ParameterError, match=r"v_rel_m_s\[0\]"):
        _render(tmp_path / "a", [0.01], ["plate"], [-0.1])
    with pytest.raises(ParameterError, match="rng"):
        _render(tmp_path / "a", [0.01], ["plate"], [0.1], rng=1)
    with pytest.raises(ParameterError, match="sample_rate_hz"):
        _render(tmp_path / "a", [0.01], ["plate"], [0.1], sample_rate_hz=44_100.5)
    with pytest.raises(ParameterError, match="csv_layout"):
        _render(tmp_path / "a", [0.01], ["plate"], [0.1], fmt="csv", csv_layout="excel")
    with pytest.raises(ParameterError, match="echo_gains: expected equal lengths"):
        LabNuisances(echo_gains=(0.1, 0.2))
    with pytest.raises(ParameterError, match="LabNuisances.adc_bits"):
        LabNuisances(adc_bits=30)
    with pytest.raises(ParameterError, match="lab_case"):
        lab_case("thunder")


def test_a_recording_is_never_overwritten(tmp_path):
    folder = tmp_path / "lab"
    folder.mkdir()
    (folder / "mic.wav").write_bytes(b"RIFF a user's recording")
    with pytest.raises(ParameterError, match="never overwritten"):
        _render(folder, [0.01], ["plate"], [0.1])
    assert (folder / "mic.wav").read_bytes() == b"RIFF a user's recording"
    assert sorted(p.name for p in folder.iterdir()) == ["mic.wav"]
    # a rendered folder may be rendered again, but not into the other format
    _render(tmp_path / "r", [0.01], ["plate"], [0.1])
    _render(tmp_path / "r", [0.01], ["plate"], [0.2])
    with pytest.raises(ParameterError, match="other format"):
        _render(tmp_path / "r", [0.01], ["plate"], [0.1], fmt="csv")


# ----------------------------------------------------------------------------- invariants
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n_a=st.integers(1, 6), n_b=st.integers(1, 6),
       band=st.booleans())
@example(seed=978, n_a=3, n_b=2, band=True)
def test_clicks_superpose(seed, n_a, n_b, band):
    """Sound is linear: the clicks of two logs together are the sum of each log's clicks."""
    g = np.random.default_rng(seed)
    logs = [(np.sort(g.uniform(0.0, 0.04, n)), g.choice(["plate", "bead"], n),
             g.uniform(0.0, 1.0, n)) for n in (n_a, n_b)]
    nz = LabNuisances.clean(bead_clicks=True, echo=True, band_pass=band)
    both = [np.concatenate(parts) for parts in zip(*logs)]
    out = []
    with tempfile.TemporaryDirectory() as d:
        for k, (t, kind, v) in enumerate(logs + [tuple(both)]):
            tr = _render(Path(d) / str(k), t, kind, v, duration_s=0.05, nuisances=nz,
                         keep_components=True)
            out.append(sum(tr.components_v[c] for c in ("plate_clicks", "bead_clicks", "echo")))
    # rounding errors scale with the summands, not with their sum (two clicks can cancel)
    scale = np.abs(out[0]).max() + np.abs(out[1]).max()
    np.testing.assert_allclose(out[0] + out[1], out[2], rtol=0, atol=1e-12 * scale)


def test_same_generator_state_same_files(tmp_path, sim_log):
    c = sim_log.collisions
    for name in ("a", "b"):
        _render(tmp_path / name, c.t_s, c.pair, c.v_rel_m_s, duration_s=0.2, t_start_s=0.6,
                snr_db=20.0, nuisances=LabNuisances.all(), rng=_gen(5), bits=16)
    for f in ("mic.wav", "truth.csv", "truth.json", "experiment.toml"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f


def test_random_cells_stay_in_the_documented_ranges(tmp_path):
    g = np.random.default_rng(2)
    for k in range(5):
        nz = LabNuisances.clean(bead_clicks=True).with_random_cell(g)
        assert all(2000 <= f <= 8000 for f in nz.plate_modes_hz)
        assert all(0.3 <= d <= 2.0 for d in nz.plate_decays_ms)
        assert all(8000 <= f <= 15000 for f in nz.bead_modes_hz)
        assert all(0.15 <= d <= 0.6 for d in nz.bead_decays_ms)
        assert nz.switched_on == ("bead_clicks",)
        tr = _render(tmp_path / str(k), [0.01, 0.02], ["plate", "bead"], [nz.speed_ref_m_s] * 2,
                     duration_s=0.05, nuisances=nz)
        # each cell's nominal click is normalised to its stated peak at speed_ref
        grid = 1 - math.cos(math.pi / 32)
        assert tr.peak_pa[0] == pytest.approx(nz.plate_peak_pa_at_ref, rel=grid)
        assert tr.peak_pa[1] == pytest.approx(nz.bead_peak_pa_at_ref, rel=grid)
