"""beadcol.acoustics.drive: the stated drive checked against the impacts and the channel."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.acoustics.drive import check_drive, fit_drive_channel, rayleigh_z
from beadcol.acoustics.synthetic import inelastic_block_landings
from beadcol.common.errors import InputError

F, G = 25.0, 4.1
A_MM = G * 9.81 / (2 * math.pi * F) ** 2 * 1e3


@pytest.fixture(scope="module")
def landings():
    return inelastic_block_landings(F, A_MM, 8.0)[0]


def test_true_drive_passes(landings):
    check_drive(landings, frequency_hz=F, gamma=G)


def test_wrong_frequency_is_caught(landings):
    with pytest.raises(InputError, match=r"frequency_hz = 20, but the \d+ impacts do not recur"):
        check_drive(landings, frequency_hz=20.0, gamma=G)
    with pytest.raises(InputError, match="not rad/s"):
        check_drive(landings, frequency_hz=2 * math.pi * F, gamma=G)


def test_amplitude_in_metres_is_caught(landings):
    gam = (A_MM * 1e-3) * 1e-3 * (2 * math.pi * F) ** 2 / 9.81
    with pytest.raises(InputError, match="Gamma = 0.0041 <= 1"):
        check_drive(landings, frequency_hz=F, gamma=gam)


def test_gamma_too_small_for_the_flights(landings):
    """Gamma stated too small for the flights: a warning (missed faint landings could
    lengthen flights too); far too small for the flights' frequency: an error."""
    got = check_drive(landings, frequency_hz=F, gamma=1.05)
    assert len(got) == 1 and "allows flights of at most" in got[0]
    assert check_drive(landings, frequency_hz=F, gamma=G) == []
    sparse = landings * 3.0  # still locked to F, flights 3x longer
    with pytest.raises(InputError, match="x.toml: drive.amplitude_mm .* allows flights of at most"):
        check_drive(sparse, frequency_hz=F, gamma=1.05, experiment="x.toml")


def test_drive_channel_fit_and_check(rng):
    fs = 50_000.0
    t = np.arange(int(3 * fs)) / fs
    d = 0.8 * np.sin(2 * np.pi * 25.013 * t + 0.7) + 0.01 * rng.standard_normal(t.size)
    fit = fit_drive_channel(d, fs)
    assert fit.frequency_hz == pytest.approx(25.013, abs=1e-3)
    assert fit.phase_rad == pytest.approx(0.7, abs=5e-3)
    with pytest.raises(InputError, match="the drive channel runs at 25.01 Hz"):
        check_drive(np.arange(20) / 25.013, frequency_hz=20.0, gamma=None, drive=fit)


def test_rayleigh_z_of_locked_and_random_times(rng):
    t = np.arange(200) / 25.0 + 1e-4 * rng.standard_normal(200)
    assert rayleigh_z(t, 25.0)[0] > 190
    assert rayleigh_z(np.sort(rng.uniform(0, 8, 200)), 25.0)[0] < 10


@pytest.mark.parametrize("gamma", [3.0, 4.1])
def test_inelastic_phase_recovers_the_drive_phase(gamma):
    """Landings rendered with drive phase phi at t = 0 give phi back; shifting every
    landing by dt shifts it by -2 pi f dt."""
    from beadcol.acoustics.drive import fit_inelastic_phase
    a_mm = gamma * 9.81 / (2 * math.pi * F) ** 2 * 1e3
    t = inelastic_block_landings(F, a_mm, 3.0, drive_phase_rad=1.1)[0]
    phi, rms = fit_inelastic_phase(t, F, gamma)
    assert abs(np.angle(np.exp(1j * (phi - 1.1)))) < 1e-3 and rms < 1e-6
    phi2, _ = fit_inelastic_phase(t + 2e-3, F, gamma)
    assert abs(np.angle(np.exp(1j * (phi2 - phi + 2 * math.pi * F * 2e-3)))) < 1e-3


@settings(max_examples=25, deadline=None)
@given(gamma=st.floats(1.2, 7.0), seed=st.integers(0, 2**31))
def test_landing_delay_table_agrees_with_the_kernel(gamma, seed):
    """The phase-only delay table of the inelastic fit predicts each next landing as the
    landing kernel does (1 us), over every drive phase, with a cycle-jumping flight or not."""
    from beadcol.acoustics._kernels import kernels
    from beadcol.acoustics.drive import _LandingDelay
    from beadcol.common.constants import G_M_S2
    w = 2 * math.pi * F
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 1.0, 60))
    phi = rng.uniform(0, 2 * math.pi, 3)
    exact = np.empty((3, t.size))
    kernels("numba").inelastic_next(t, w, gamma, G_M_S2, phi, exact)
    got = t[None, :] + _LandingDelay(w, gamma, kernels("numba"))(w * t[None, :] + phi[:, None])
    assert np.max(np.abs(got - exact)) < 1e-6


@given(n=st.integers(2, 60), scale=st.floats(1e-3, 1e3), offset=st.floats(-10.0, 10.0),
       seed=st.integers(0, 2 ** 31))
@settings(max_examples=50, deadline=None)
def test_fit_line_is_least_squares(n, scale, offset, seed):
    """The drift line against the exact least-squares line (rational arithmetic on the
    same points) and against numpy's polynomial fit, to rounding; exact on a line."""
    from fractions import Fraction
    from beadcol.acoustics.drive import fit_line
    rng = np.random.default_rng(seed)
    t = scale * (offset + np.sort(rng.uniform(0.0, 1.0, n)))
    if np.ptp(t) < 1e-3 * scale:
        return
    y = 1e-4 * rng.standard_normal(n) + 3e-5 * t / scale
    slope, icpt = fit_line(t, y)
    tf, yf = [Fraction(v) for v in t], [Fraction(v) for v in y]
    tm, ym = sum(tf) / n, sum(yf) / n
    s_ex = sum((a - tm) * (b - ym) for a, b in zip(tf, yf)) / sum((a - tm) ** 2 for a in tf)
    i_ex = ym - s_ex * tm
    span = float(np.abs(y).max())
    for fit in ((slope, icpt), tuple(np.polyfit(t, y, 1))):
        line = fit[1] + fit[0] * t
        exact = np.array([float(i_ex + s_ex * a) for a in tf])
        np.testing.assert_allclose(line, exact, rtol=0, atol=1e-10 * span)
    s2, i2 = fit_line(t, 2.5 - 0.75 * t)
    assert s2 == pytest.approx(-0.75, rel=1e-9) and i2 == pytest.approx(2.5, rel=1e-9)
