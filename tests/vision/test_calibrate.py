"""Scale from the bead diameter, plate fit from the fiducial."""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.common.errors import InputError
from beadcol.vision import calibrate, fit_plate, scale_from_distances


@pytest.mark.parametrize("contact", [0.05, 0.35, 0.9, 1.0])
@pytest.mark.parametrize("noise", [0.05, 0.2])
def test_diameter_from_the_lower_edge(rng, contact, noise):
    n = 3000
    c = rng.random(n) < contact
    x = np.where(c, 20.0, 20.0 + rng.exponential(10.0, n)) + rng.normal(0, noise, n)
    fit = scale_from_distances(x)
    assert fit.diameter_px == pytest.approx(20.0, abs=max(0.25 * noise, 4 * fit.diameter_err_px))


def test_diameter_without_contacts_is_biased_high_but_close(rng):
    x = 20.0 + rng.exponential(10.0, 3000) + rng.normal(0, 0.1, 3000)
    fit = scale_from_distances(x)
    assert 20.0 <= fit.diameter_px < 20.5  # documented limitation: no contact peak


def test_plate_fit_recovers_sinusoid(rng):
    t = np.arange(300) / 50.0
    s = 100.0 + 13.0 * np.sin(2 * np.pi * 21.0 * t + 0.4) + rng.normal(0, 0.1, t.size)
    s[::17] = np.nan
    pf = fit_plate(s, t, 21.3)
    assert pf.success
    assert pf.mean_px == pytest.approx(100.0, abs=0.03)
    assert pf.amplitude_px == pytest.approx(13.0, abs=0.05)
    assert pf.frequency_hz == pytest.approx(21.0, abs=1e-3)


def test_plate_fit_flags_dropped_frames(rng):
    k = np.arange(300)
    k = np.concatenate([k[:100], k[103:200] , k[210:]])  # two bursts of dropped frames
    s = 100.0 + 13.0 * np.sin(2 * np.pi * 21.0 * k / 50.0) + rng.normal(0, 0.1, k.size)
    pf = fit_plate(s, np.arange(k.size) / 50.0, 21.0)
    assert not pf.success and "dropped frames" in pf.message
    assert pf.mean_px == pytest.approx(100.0, abs=0.5)


def test_calibrate_fallback_zero_and_errors():
    cal = calibrate(bead_diameter_mm=3.0, amplitude_mm=0.0, frequency_hz=20.0, fps=50.0,
                    mm_per_px=0.2, bottom_s_px=np.array([57.5, 60.0, 58.0]))  # too few: the min
    assert cal.zero_px == pytest.approx(57.5 - 7.5)
    assert cal.zero_source.startswith("lowest bead")
    with pytest.raises(InputError, match="mm_per_px is not given"):
        calibrate(bead_diameter_mm=3.0, amplitude_mm=1.0, frequency_hz=20.0, fps=50.0,
                  mm_per_px=None, distances_px=[], bottom_s_px=[1.0])
    with pytest.raises(InputError, match="z = 0"):
        calibrate(bead_diameter_mm=3.0, amplitude_mm=1.0, frequency_hz=20.0, fps=50.0,
                  mm_per_px=0.2, bottom_s_px=[])


def test_edge_when_the_gap_density_vanishes_at_contact(rng):
    """Like a fluidised column filmed with finite exposures: the density of gaps rises from zero
    at contact (here ~ sqrt(gap)) and then falls; the edge is still 20 px.  The narrow-window fit
    with the noise held at its known value reads within one noise sigma (the previous wide binned
    fit read 0.12-0.2 px high on such data)."""
    n = 2700
    gap = np.where(rng.random(n) < 0.4, rng.gamma(1.5, 0.4, n), rng.exponential(8.0, n))
    x = 20.0 + gap + rng.normal(0, 0.07, n)
    fit = scale_from_distances(x, noise_px=0.07)
    assert abs(fit.diameter_px - 20.0) < 0.07


def _correlated_distances(rng, frames=300, pairs=9, d=20.0, noise=0.07):
    """Distances like a filmed column's: a pair's gap persists over ~10 frames (contacts and
    flights last several frames), so distances of neighbouring frames are not independent."""
    hold = 10
    n_state = frames // hold + 1
    touching = rng.random((n_state, pairs)) < 0.15
    gap = np.where(touching, 0.0, rng.exponential(4.0, (n_state, pairs)))
    gap = np.repeat(gap, hold, axis=0)[:frames]
    return d + gap + rng.normal(0, noise, gap.shape)


def test_diameter_error_is_a_jackknife_over_frames(rng):
    """The edge's error covers its scatter over independent videos (68 % / 95 %), where the
    curvature error, which takes every distance as independent, is too small."""
    from beadcol.vision.calibrate import _frame_groups
    pulls, pulls_fit = [], []
    for _ in range(40):
        x = _correlated_distances(rng)
        fit = scale_from_distances(x.ravel(), noise_px=0.07, groups=_frame_groups(x))
        assert fit.jackknife_groups == 10
        pulls.append((fit.diameter_px - 20.0) / fit.diameter_err_px)
        pulls_fit.append((fit.diameter_px - 20.0) / fit.fit_err_px)
    a, b = np.abs(pulls), np.abs(pulls_fit)
    assert 0.55 <= np.mean(a < 1) <= 0.85 and np.mean(a < 2) >= 0.88, np.round(pulls, 2)
    # the old error fails the same check: the distances of one contact count many times
    assert np.mean(b < 2) < 0.88 and np.median(b / a) > 1.3


def test_jackknife_on_two_threads_equals_one(rng, monkeypatch):
    """The jackknife's fits run two at a time; the result is the serial one, exactly."""
    import sys
    C = sys.modules["beadcol.vision.calibrate"]
    x = _correlated_distances(rng)
    fit2 = scale_from_distances(x.ravel(), noise_px=0.07, groups=C._frame_groups(x))
    monkeypatch.setattr(C.os, "cpu_count", lambda: 1)
    fit1 = scale_from_distances(x.ravel(), noise_px=0.07, groups=C._frame_groups(x))
    assert fit2.jackknife_groups == fit1.jackknife_groups == 10
    assert fit2.diameter_err_px == fit1.diameter_err_px
    assert fit2.diameter_px == fit1.diameter_px
