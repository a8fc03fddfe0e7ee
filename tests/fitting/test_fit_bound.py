"""A likelihood flat on one side bounds eps: the fit reports eps <= X, not an interval.

The aluminium demo's conditions (N = 10, f = 25 Hz, Gamma = 4.1): below eps ~ 0.74 the
column locks into the same period-2 flights for every eps (the simulation gives identical
T_fl at 0.42 and 0.72), so a microphone recording made there bounds eps from above only.
Recordings at truths across that flat region must get kind 'upper' with the truth under
the bound; a well-determined fit (a steel video) must still report a two-sided interval.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beadcol.fitting.calibration import simulated_audio_run, simulated_video_run
from beadcol.fitting.design import Conditions, SimCache, SimTask, simulate_task
from beadcol.fitting.fit import FitSettings, _one_sided, bound_kind, fit_observed

AL = Conditions(beads=10, diameter_m=2.99e-3, frequency_hz=25.0,
                amplitude_m=1.6300957309113868e-3)
STEEL = Conditions(beads=10, diameter_m=2.99e-3, frequency_hz=21.0, amplitude_m=1.97e-3)
AL_SET = FitSettings(eps_range=(0.3, 0.95), points=12, replicates=3, stages=1, refine_points=8,
                     periods=500, eps_plate_prior=None)
G = np.linspace(0.3, 0.95, 2001)


@settings(max_examples=60, deadline=None)
@given(c=st.floats(0.4, 0.85), sigma=st.floats(0.003, 0.03))
def test_a_peak_inside_the_range_is_an_interval(c, sigma):
    if min(c - G[0], G[-1] - c) < 2.5 * sigma:
        return
    kind, (r_lo, r_hi) = bound_kind(G, np.exp(-0.5 * ((G - c) / sigma) ** 2))
    assert kind is None and r_lo < 0.147 and r_hi < 0.147


@settings(max_examples=60, deadline=None)
@given(x0=st.floats(0.35, 0.85), sigma=st.floats(0.003, 0.03), mirror=st.booleans())
def test_a_flat_side_is_a_bound_at_the_likelihood_ratio(x0, sigma, mirror):
    if G[-1] - x0 < 4 * sigma:
        return
    p = np.where(G < x0, 1.0, np.exp(-0.5 * ((G - x0) / sigma) ** 2))
    g = G
    if mirror:  # the same shape flat at the upper end
        g = G[0] + G[-1] - G[::-1]
        p = p[::-1]
    kind, _ = bound_kind(g, p)
    assert kind == ("lower" if mirror else "upper")
    up, lo = _one_sided(g, p, kind)
    # Delta chi2 = 2.706 from the flat top: x0 + 1.645 sigma (smoothing: 1 % of the range)
    want = x0 + np.sqrt(2.706) * sigma
    got = up if not mirror else G[0] + G[-1] - lo
    assert abs(got - want) < 0.2 * sigma + 0.004, (got, want)
    assert kind == "upper" or up is None


def test_a_flat_posterior_on_both_sides_is_neither():
    assert bound_kind(G, np.ones_like(G))[0] is None


@pytest.fixture(scope="module")
def flat_fits():
    rng = np.random.default_rng(16)
    # across the flat region, and one near its edge (where a smoother's likelihood bends
    # away first: the bound read off it alone was 0.60)
    truths = np.concatenate([rng.uniform(0.35, 0.72, 4), [0.71]])
    cache = SimCache(None)
    fits = [fit_observed([simulated_audio_run(AL, float(t), seed=300 + k)], settings=AL_SET,
                         sim_cache=cache) for k, t in enumerate(truths)]
    return truths, fits


def test_recordings_in_the_flat_region_get_an_upper_bound_that_holds_the_truth(flat_fits):
    truths, fits = flat_fits
    for t, r in zip(truths, fits):
        assert r.eps_bound_kind == "upper", r.summary()
        assert r.eps_lower_95 is None
        assert t <= r.eps_upper_95, (t, r.summary())


def test_the_bound_stops_where_the_simulation_leaves_the_flat_region(flat_fits):
    _, fits = flat_fits
    # brute force: at 0.76 the simulated flights differ from the locked state's by 0.2
    # periods (two seeds), far beyond the recordings' error: the bound must lie below
    for seed in (1, 2):
        o = simulate_task(SimTask(AL, 0.76, 1.0, seed, 500, 200, ("audio",)))
        assert abs(o.audio[0] - fits[0].runs[0]["observables"]["audio"]["measured"][0]) > 0.05
    for r in fits:
        assert r.eps_upper_95 < 0.76, r.summary()


def test_a_bound_is_reported_in_every_output(flat_fits, tmp_path):
    from beadcol.fitting.report import write_report
    _, fits = flat_fits
    r = fits[0]
    d = r.to_dict()
    assert d["eps_bound_kind"] == "upper" and d["eps_upper_95"] == r.eps_upper_95
    assert d["eps_lower_95"] is None and "eps" in d and "eps_err" in d
    assert f"eps <= {r.eps_upper_95:.4f} (95 %, one-sided)" in r.summary()
    assert "95 %, one-sided" in repr(r) or "eps <=" in repr(r)
    assert any("bound eps from above only" in w for w in r.warnings)
    row = r.to_frame().iloc[0]
    assert row["bound_kind"] == "upper" and row["upper95"] == r.eps_upper_95
    write_report(r, tmp_path)
    page = (tmp_path / "index.html").read_text()
    assert 'id="eps-bound"' in page and f"&le; {r.eps_upper_95:.4f}" in page


def test_a_well_determined_fit_still_reports_an_interval():
    run = simulated_video_run(STEEL, 0.93, seed=77, cal_err_mm=0.05)
    s = FitSettings(points=8, stages=1, refine_points=6, periods=500, eps_range=(0.85, 0.99),
                    eps_plate_prior=None)
    r = fit_observed([run], settings=s)
    assert r.eps_bound_kind is None and r.eps_upper_95 is None and r.eps_lower_95 is None
    assert max(r.eps_end_ratio) < 1e-3, r.eps_end_ratio
    assert "one-sided" not in r.summary() and "95 %: [" in r.summary()
    assert r.eps_interval_95[0] <= 0.93 + 0.01 and 0.93 - 0.01 <= r.eps_interval_95[1]


@pytest.mark.slow
def test_the_bound_holds_the_truth_at_its_rate_over_40_recordings():
    """Truths uniform over the flat region [0.3, 0.74]: the upper bound holds the truth
    in at least 95 % of them (binomial: 36 of 40 or more)."""
    rng = np.random.default_rng(1600)
    truths = rng.uniform(0.3, 0.74, 40)
    cache = SimCache(None)
    held = kinds = 0
    for k, t in enumerate(truths):
        r = fit_observed([simulated_audio_run(AL, float(t), seed=9000 + k)], settings=AL_SET,
                         sim_cache=cache)
        kinds += r.eps_bound_kind == "upper"
        held += r.eps_bound_kind == "upper" and t <= r.eps_upper_95
    assert kinds == 40 and held >= 36, (kinds, held)
