"""beadcol.acoustics.synthetic: the forward model's ground truth is right by construction."""
from __future__ import annotations

import math

import numpy as np
import pytest

from beadcol.acoustics.synthetic import block_collisions, inelastic_block_landings, synthesize_trace
from beadcol.common.errors import ParameterError
from beadcol.common.impacts import group_impacts

from .conftest import A_MM, F_HZ, GAMMA


@pytest.mark.parametrize("gamma, sticks", [(1.5, True), (2.5, True), (3.3, False)])
def test_inelastic_block_period_one(gamma, sticks):
    """Below the first bifurcation every flight lasts one period.

    For small Gamma the block lands before the take-off phase arcsin(1/Gamma) and
    rests on the plate; near Gamma = 3.3 it lands after it and leaves at once.
    """
    a_mm = gamma * 9.81 / (2 * math.pi * F_HZ) ** 2 * 1e3
    t, v = inelastic_block_landings(F_HZ, a_mm, 1.0)
    np.testing.assert_allclose(np.diff(t), 1 / F_HZ, rtol=1e-9)
    ph = (2 * math.pi * F_HZ * t) % (2 * math.pi)
    assert np.all(np.sin(ph) <= 1 / gamma) == sticks
    assert np.all(v > 0)


def test_inelastic_block_period_two_and_energy():
    t, v = inelastic_block_landings(F_HZ, A_MM, 2.0)
    tf = np.diff(t)
    assert np.allclose(tf[2:], tf[:-2], atol=1e-9) and not np.allclose(tf[1:], tf[:-1], atol=1e-4)
    assert tf[0] + tf[1] == pytest.approx(2 / F_HZ, rel=1e-9)  # a period-2 cycle spans 2 periods


def test_truth_impacts_follow_the_shared_rule(period2_trace):
    tr = period2_trace
    tt = tr.truth
    plate = tt["pair"].to_numpy() == 0
    starts = np.flatnonzero(plate)[group_impacts(tt["t_s"].to_numpy()[plate], 0.1 / F_HZ)]
    assert np.array_equal(np.flatnonzero(tt["impact"].to_numpy()), starts)


def test_snr_and_quantisation(period2_trace):
    tr = period2_trace
    resid = tr.samples[:, 0] - tr.clean_v - tr.hum_v - tr.dc_offset_v
    lsb = tr.full_scale_v / 128
    assert np.std(resid) == pytest.approx(np.hypot(tr.noise_rms_v, lsb / math.sqrt(12)), rel=0.03)
    ref = np.median(tr.truth.loc[tr.truth["impact"], "peak_v"])
    assert 20 * np.log10(ref / tr.noise_rms_v) == pytest.approx(20.0, abs=1e-9)
    codes = tr.samples[:, 0] / lsb
    np.testing.assert_allclose(codes, np.round(codes), atol=1e-9)


def test_seeded_and_louder_when_faster():
    def make(seed, jitter=0.1):
        rng = np.random.default_rng(seed)
        log = block_collisions(F_HZ, A_MM, 0.3, rng=rng)
        return synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=F_HZ,
                                amplitude_mm=A_MM, mode_jitter=jitter, rng=rng)
    a, b = make(4), make(4)
    np.testing.assert_array_equal(a.samples, b.samples)
    # isolated plate collisions without mode jitter: peaks scale as v**1.2 (Hertz),
    # up to the (weak, v**-0.2) shortening of the contact
    v = np.array([0.05, 0.1, 0.2, 0.4, 0.8, 1.6])
    t = 0.01 + 0.03 * np.arange(v.size)
    c = synthesize_trace(t, np.zeros(v.size, int), v, frequency_hz=F_HZ, amplitude_mm=A_MM,
                         mode_jitter=0.0, rng=np.random.default_rng(0))
    slope = np.polyfit(np.log(v), np.log(c.truth["peak_v"]), 1)[0]
    assert slope == pytest.approx(1.2, abs=0.05)


def test_clipping_option():
    rng = np.random.default_rng(2)
    log = block_collisions(F_HZ, A_MM, 0.3, rng=rng)
    tr = synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=F_HZ,
                          amplitude_mm=A_MM, clip_rel=0.5, rng=rng)
    assert tr.clipped_fraction > 0
    assert np.max(np.abs(tr.samples[:, 0])) <= tr.full_scale_v


@pytest.mark.parametrize("kw, match", [
    (dict(t_s=[0.1, 0.0], pair=[0, 0], v_rel_m_s=[1, 1]), "non-decreasing"),
    (dict(t_s=[0.1], pair=[0, 1], v_rel_m_s=[1]), "equal lengths"),
    (dict(t_s=[0.1], pair=[0], v_rel_m_s=[-1]), "approach speeds >= 0"),
    (dict(t_s=[], pair=[], v_rel_m_s=[]), "empty"),
])
def test_bad_logs(kw, match, rng):
    with pytest.raises(ParameterError, match=match):
        synthesize_trace(frequency_hz=F_HZ, amplitude_mm=A_MM, rng=rng, **kw)


def test_gamma_below_one():
    with pytest.raises(ParameterError, match="Gamma = A omega\\^2/g = 0.5"):
        inelastic_block_landings(F_HZ, 0.5 * 9.81 / (2 * math.pi * F_HZ) ** 2 * 1e3, 1.0)


def test_impact_snr_db_is_each_landings_peak_over_the_measured_noise(period2_trace):
    """Brute force from the recorded samples: each landing's peak |clean| in the ms after
    its onset over the RMS of what the recording adds to the clean signal and the hum
    (noise and 8-bit steps; at 10 dB the steps are a small part) -- and the trace's SNR
    is the median landing's (the weak branch of this period-2 state lies below it)."""
    for snr in (10.0, 20.0):
        tr = period2_trace.with_snr(snr, rng=np.random.default_rng(3))
        fs = tr.sample_rate_hz
        resid = tr.samples[:, 0] - tr.clean_v - tr.hum_v - tr.dc_offset_v
        sigma = float(np.sqrt(np.mean((resid - resid.mean()) ** 2)))
        idx = np.round(tr.impact_onsets_s * fs).astype(int)
        peaks = np.array([np.abs(tr.clean_v[i:i + int(1e-3 * fs)]).max() for i in idx])
        own = tr.impact_snr_db()
        assert own.shape == idx.shape
        np.testing.assert_allclose(own, 20 * np.log10(peaks / sigma), atol=0.15)
        assert np.median(own) == pytest.approx(snr, abs=0.15)
        assert own.min() < snr - 1.0 < snr + 1.0 < own.max()  # (two branches)


def test_oracle_z_is_the_known_waveform_matched_filter_snr(period2_trace):
    """Brute force: over fresh noise draws, the statistic of the observer who knows each
    landing's waveform ``s`` and time, ``T = <x - hum - offset, s> / ||s||`` on the
    recorded (noisy, quantised) samples, has mean ``||s||`` and spread ``sigma``; their
    ratio is ``oracle_z`` -- at 10 dB, where the 8-bit steps matter little, and at 40 dB,
    where they are a good part of sigma (a z without them is 12 % high there)."""
    from beadcol.acoustics.synthetic import oracle_missed, oracle_threshold
    tr0 = period2_trace

    def sigma_of(tr):  # (white noise and 8-bit steps: what the statistic is normalised by)
        step = tr.full_scale_v / 2 ** 7
        return math.sqrt(tr.noise_rms_v ** 2 + step ** 2 / 12.0)
    fs = tr0.sample_rate_hz
    pre, post = int(round(0.5e-3 * fs)), int(round(4e-3 * fs))
    idx = np.round(tr0.impact_onsets_s * fs).astype(int)[:6]
    for j, snr in enumerate((10.0, 40.0)):
        stats, zs = [], []
        for k in range(400):
            tr = tr0.with_snr(snr, rng=np.random.default_rng(1000 * j + k))
            r = tr.samples[:, 0] - tr.hum_v - tr.dc_offset_v
            row = []
            for i in idx:
                s = tr.clean_v[i - pre:i + post]
                row.append(float(r[i - pre:i + post] @ s) / float(np.linalg.norm(s)))
            stats.append(row)
            if k < 3:  # (the method computes this very statistic)
                np.testing.assert_allclose(tr.oracle_statistic()[:6], np.array(row) / sigma_of(tr),
                                           rtol=1e-9)
            zs.append(tr.oracle_z()[:6])
        stats = np.asarray(stats)
        ratio = stats.mean(axis=0) / stats.std(axis=0) / np.mean(zs, axis=0)
        # (400 draws: a spread's relative error is 1 / sqrt(800) = 3.5 %, the mean of six
        # independent windows' 1.4 %)
        np.testing.assert_allclose(ratio, 1.0, atol=0.15)
        assert np.mean(ratio) == pytest.approx(1.0, abs=0.05)
    # the oracle's expected misses against a Monte-Carlo count of its decisions
    rng = np.random.default_rng(5)
    z = np.array([2.0, 3.5, 4.0, 5.0, 8.0] * 20)
    from statistics import NormalDist
    t = NormalDist().inv_cdf(1 - 0.01 / z.size)
    draws = z[None, :] + rng.standard_normal((4000, z.size))
    assert oracle_missed(z) == pytest.approx(np.mean(np.sum(draws < t, axis=1)), rel=0.02)
    # its threshold: noise alone passes it somewhere in the trace in alpha = 1 % of traces
    noise = rng.standard_normal((20000, z.size))
    assert np.mean((noise >= oracle_threshold(z.size)).any(axis=1)) == pytest.approx(0.01, abs=0.004)
    assert oracle_missed(np.zeros(0)) == 0.0
    assert oracle_missed(np.full(10, 20.0)) < 1e-6
