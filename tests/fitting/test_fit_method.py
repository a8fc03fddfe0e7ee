"""The fit's parts against answers known by construction (no simulation here).

* block estimates of the covariance of a time average against the AR(1) process's exact
  variance of the mean;
* the emulator: a known smooth response with known noise is recovered, and its stated
  error of the mean matches the scatter over independent noise draws;
* the synthetic likelihood and posterior on a Gaussian toy problem whose posterior is
  known in closed form, and the coverage of its intervals.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.common.errors import InputError
from beadcol.fitting.emulator import Emulator
from beadcol.fitting.likelihood import chi2_terms, posterior_1d, posterior_2d, profile_interval
from beadcol.fitting.summaries import (VideoSummaryDef, block_covariance, integrated_time,
                                       video_frame_summaries)


def _ar1(rng, n, phi, k=1):
    x = np.zeros((n, k))
    e = rng.normal(size=(n, k))
    for t in range(1, n):
        x[t] = phi * x[t - 1] + e[t]
    return x


def test_integrated_time_of_ar1(rng):
    phi = 0.8
    x = _ar1(rng, 200_000, phi)[:, 0]
    tau = integrated_time(x)
    assert tau == pytest.approx((1 + phi) / (1 - phi), rel=0.08)


def test_block_covariance_matches_ar1_variance_of_the_mean(rng):
    # the exact variance of the mean of n AR(1) samples with unit innovations, large n
    phi, n = 0.9, 3000
    var_x = 1 / (1 - phi ** 2)
    exact = var_x * (1 + phi) / (1 - phi) / n
    est, means = [], []
    for _ in range(200):
        x = _ar1(rng, n, phi)
        m, c, nb = block_covariance(x)
        est.append(c[0, 0])
        means.append(m[0])
    # the block estimate is unbiased within its scatter; the actual scatter of the means agrees
    assert np.mean(est) == pytest.approx(exact, rel=0.15)
    assert np.var(means) == pytest.approx(exact, rel=0.25)
    # naive (uncorrelated) error would be var_x / n: 19 times too small
    assert np.mean(est) > 10 * var_x / n


def test_block_covariance_refuses_short_series(rng):
    with pytest.raises(InputError, match="too few"):
        block_covariance(rng.normal(size=(10, 2)))


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 12), st.integers(1, 5), st.integers(0, 2**31 - 1))
def test_video_frame_summaries_invariants(n_beads, n_edges, seed):
    rng = np.random.default_rng(seed)
    z = rng.uniform(0, 50, size=(30, n_beads))
    edges = tuple(np.sort(rng.uniform(0, 50, n_edges)))
    s = video_frame_summaries(z, VideoSummaryDef(edges))
    assert np.allclose(s[:, 0], z.mean(axis=1))
    assert np.all(s[:, 1:].sum(axis=1) <= n_beads)
    # the counts are cumulative-consistent: beads below the k-th edge
    below = (z[:, :, None] <= np.asarray(edges)[None, None, :]).sum(axis=1)
    assert np.array_equal(np.cumsum(s[:, 1:], axis=1), below)
    # bead order does not matter
    s2 = video_frame_summaries(z[:, ::-1], VideoSummaryDef(edges))
    assert np.allclose(s, s2)


def _toy(theta):  # a smooth response, two components, in eps
    return np.column_stack([10 + 40 * theta ** 3, np.sin(6 * theta)])


def test_emulator_recovers_a_known_mean_and_its_error(rng):
    design = np.linspace(0.6, 0.97, 14)
    sd = np.array([0.5, 0.05])
    grid = np.linspace(0.65, 0.95, 7)
    preds, errs = [], []
    for _ in range(60):
        reps = [_toy(np.full(4, t)) + rng.normal(size=(4, 2)) * sd for t in design]
        emu = Emulator(design[:, None], reps)
        p = emu.predict(grid)
        preds.append(p["mean"])
        errs.append(np.sqrt(np.diagonal(p["sigma_sim"], axis1=1, axis2=2)))
    preds = np.array(preds)
    truth = _toy(grid)
    bias = preds.mean(axis=0) - truth
    scatter = preds.std(axis=0)
    stated = np.mean(errs, axis=0)
    # the stated error covers the actual error (scatter and the smoother's bias), without
    # being many times larger than it
    actual = np.sqrt(bias ** 2 + scatter ** 2)
    assert np.all(stated > 0.75 * actual), (stated, actual)
    assert np.all(stated < 2.5 * actual), (stated, actual)
    assert np.all(np.abs(bias) < 1.5 * stated)
    # the run-to-run covariance is the noise's
    run_sd = np.sqrt(np.diagonal(emu.predict(grid)["run_cov"], axis1=1, axis2=2))
    assert np.allclose(run_sd, sd, rtol=0.35)


def test_posterior_of_a_gaussian_problem(rng):
    # s ~ N(a + b theta, sigma^2): the posterior (flat prior) is N(theta_hat, (sigma/b)^2)
    a, b, sigma = 1.0, 20.0, 0.1
    grid = np.linspace(0.5, 0.99, 4001)
    covered68 = covered95 = 0
    n = 400
    for _ in range(n):
        theta = rng.uniform(0.7, 0.8)
        s = np.array([a + b * theta + sigma * rng.normal()])
        mean = (a + b * grid)[:, None]
        c2, ld = chi2_terms(s, np.array([[sigma ** 2]]), mean, np.zeros((grid.size, 1, 1)))
        p = posterior_1d(grid, c2 + ld)
        assert p["err"] == pytest.approx(sigma / b, rel=0.01)
        assert p["median"] == pytest.approx((s[0] - a) / b, abs=1e-4)
        covered68 += p["lo68"] <= theta <= p["hi68"]
        covered95 += p["lo95"] <= theta <= p["hi95"]
    assert covered68 / n == pytest.approx(0.68, abs=0.05)
    assert covered95 / n == pytest.approx(0.95, abs=0.03)


def test_audio_summary_of_a_period_two_sequence(rng):
    # T_fl alternating 0.8 and 1.2 periods with timing jitter: mean 1, spread 0.2 (periods)
    from beadcol.fitting.observed import AUDIO_FLOOR_PERIODS, summarise_flights
    f = 25.0
    x = np.tile([0.8, 1.2], 200) + rng.normal(0, 1e-3, 400)
    s = summarise_flights(x / f, f)
    assert s.labels == ["t_fl_mean_periods", "t_fl_std_periods"]
    assert s.value[0] == pytest.approx(1.0, abs=5 * s.err[0])
    assert s.value[1] == pytest.approx(0.2, abs=1e-3)
    assert np.all(s.err >= AUDIO_FLOOR_PERIODS)
    with pytest.raises(InputError, match="flights"):
        summarise_flights(x[:10] / f, f)


def test_video_summary_calibration_term_is_the_shift_response(rng):
    from beadcol.fitting.observed import summarise_video_heights
    z = np.sort(rng.uniform(0, 40, size=(400, 6)), axis=1)
    a = summarise_video_heights(z, edges_mm=(10.0, 20.0))
    b = summarise_video_heights(z, edges_mm=(10.0, 20.0), cal_err_mm=0.5)
    extra = b.cov - a.cov
    # a common shift of every height by 0.5 mm moves h by exactly 0.5 mm
    assert extra[0, 0] == pytest.approx(0.25, rel=1e-9)
    assert np.all(np.linalg.eigvalsh(extra) > -1e-12)  # rank one, positive
    assert np.linalg.matrix_rank(extra, tol=1e-9) == 1


@settings(max_examples=15, deadline=None)
@given(y0=st.floats(0.3, 0.7), t=st.floats(0.02, 0.1), slope=st.floats(-3.0, 3.0),
       s=st.floats(0.05, 0.2))
def test_profile_interval_of_a_gaussian_ridge(y0, t, slope, s):
    # a ridge x = slope * y, narrow across (s) and wide along y (t): profiling x out leaves
    # (y - y0)^2 / t^2, whose Delta = 1 and 3.84 intervals are y0 +- t and y0 +- 1.96 t --
    # whatever the ridge's tilt, and so whatever length of it the box holds
    g1 = np.linspace(-4.0, 4.0, 1601)   # fine against s: the grid's own minimum is exact
    g2 = np.linspace(0.0, 1.0, 501)
    x, y = np.meshgrid(g1, g2, indexing="ij")
    dev = (x - slope * y) ** 2 / s ** 2 + (y - y0) ** 2 / t ** 2
    step = g2[1] - g2[0]
    for delta, k in ((1.0, 1.0), (3.84, 1.96)):
        lo, hi = profile_interval(g2, dev, delta)
        assert abs(lo - (y0 - k * t)) < 2 * step + 0.01 * t
        assert abs(hi - (y0 + k * t)) < 2 * step + 0.01 * t
    # the marginal of the same Gaussian is the same here (a Gaussian's marginal and profile
    # agree); the two part ways only when the box cuts the ridge
    p = posterior_2d(g1, g2, dev)["second"]
    assert abs(p["median"] - y0) < 3 * step
