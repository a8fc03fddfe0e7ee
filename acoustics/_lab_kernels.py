"""Kernels of the lab forward model (:mod:`beadcol.acoustics.synthetic_lab`).

A click is the response of a set of damped modes to a Hertzian contact force.  The force
of one collision is a half-sine pulse of duration ``tc`` and unit area,

    F(s) = (pi / (2 tc)) sin(pi s / tc)   for 0 <= s <= tc, zero elsewhere,

and mode k (complex rate ``lam_k = -1/tau_k + i omega_k``) answers an impulse with
``h_k(t) = Im exp(lam_k t)`` (a decaying sine, zero at the onset).  The convolution has the
closed form

    y_k(t) = Im[ exp(lam_k t) I_k(min(t, tc)) ],
    I_k(u) = int_0^u F(s) exp(-lam_k s) ds                            (pulse_integral)

so clicks are evaluated exactly at any time, whatever the onset's position on the sample
grid.  Once a pulse has ended, a mode's sum over all finished clicks evolves as one complex
number multiplied by ``exp(lam_k)`` per sample: rendering costs O(samples x modes), not
O(samples x clicks).

Each kernel has a pure-Python reference (``*_py``) beside it that evaluates the closed form
directly, click by click; the tests check that the two agree.  Nothing here validates,
draws random numbers or does I/O.  Time is in units of the grid step (samples) for
:func:`render_modes`, in seconds for :func:`click_peaks` (the units only have to agree
between ``lam``, ``tc`` and the onsets).
"""
from __future__ import annotations

import math

import numpy as np

from beadcol.common.jit import jit

_SERIES_BELOW = 1e-3  # |z| below which (exp(z) - 1) / z is summed as a series


@jit
def _expm1_over(z):
    """(exp(z) - 1) / z for complex z, accurate near z = 0."""
    if abs(z) < _SERIES_BELOW:
        return 1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0))
    return (np.exp(z) - 1.0) / z


@jit
def pulse_integral(lam, tc, u):
    """I(u) = int_0^u F(s) exp(-lam s) ds for the unit-area half-sine pulse of duration tc.

    Parameters
    ----------
    lam : complex
        The mode's complex rate (-1/tau + i omega), per time unit.
    tc : float
        Contact (pulse) duration, same time unit, > 0.
    u : float
        Upper limit, 0 <= u <= tc.
    """
    om = math.pi / tc
    a = 1j * om - lam
    b = -1j * om - lam
    return (om * u / 4j) * (_expm1_over(a * u) - _expm1_over(b * u))


def pulse_integral_py(lam: complex, tc: float, u):
    """Reference of :func:`pulse_integral` (numpy, vectorised over ``u``)."""
    u = np.asarray(u, dtype=float)
    om = math.pi / tc
    a = 1j * om - lam
    b = -1j * om - lam
    with np.errstate(invalid="ignore", divide="ignore"):
        ea = np.where(np.abs(a * u) < _SERIES_BELOW,
                      1.0 + a * u * (0.5 + a * u * (1.0 / 6.0 + a * u / 24.0)),
                      np.expm1(0j + a * u) / np.where(u == 0, 1.0, a * u))
        eb = np.where(np.abs(b * u) < _SERIES_BELOW,
                      1.0 + b * u * (0.5 + b * u * (1.0 / 6.0 + b * u / 24.0)),
                      np.expm1(0j + b * u) / np.where(u == 0, 1.0, b * u))
    return (om * u / 4j) * (ea - eb)


@jit
def render_modes(onset, tc, amp, lam, out):
    """Add the clicks' modal responses to ``out`` (in place).

    Parameters
    ----------
    onset : ndarray, shape (C,)
        Onset of each click in samples of ``out`` (float, non-decreasing; may be negative:
        a click that started before the first sample rings into it).
    tc : ndarray, shape (C,)
        Contact duration of each click in samples (> 0).
    amp : ndarray, shape (C, K)
        Amplitude of each click in each mode (signed; 0 for a silent mode).
    lam : ndarray of complex, shape (K,)
        Complex rate of each mode per sample, -1/tau + i omega (tau and 1/omega in samples).
    out : ndarray, shape (M,)
        Accumulator; sample m is at time m.
    """
    n_clicks = onset.shape[0]
    n_modes = lam.shape[0]
    n = out.shape[0]
    done = np.zeros(n_clicks, dtype=np.bool_)
    for k in range(n_modes):
        lk = lam[k]
        z = np.exp(lk)
        s = 0.0 + 0.0j
        for c in range(n_clicks):
            done[c] = False
        lo = 0
        hi = 0
        for m in range(n):
            s = s * z
            while hi < n_clicks and onset[hi] < m:
                hi += 1
            direct = 0.0
            for c in range(lo, hi):
                if done[c]:
                    continue
                a = amp[c, k]
                u = m - onset[c]
                if a == 0.0:
                    if u >= tc[c]:
                        done[c] = True
                    continue
                if u >= tc[c]:
                    s += a * np.exp(lk * u) * pulse_integral(lk, tc[c], tc[c])
                    done[c] = True
                else:
                    direct += a * (np.exp(lk * u) * pulse_integral(lk, tc[c], u)).imag
            while lo < hi and done[lo]:
                lo += 1
            if s.real * s.real + s.imag * s.imag < 1e-280:
                s = 0.0 + 0.0j  # keeps long silences out of subnormal arithmetic
            out[m] += s.imag + direct


def render_modes_py(onset, tc, amp, lam, n: int) -> np.ndarray:
    """Reference of :func:`render_modes`: each click's closed form on every sample after it."""
    out = np.zeros(n)
    m = np.arange(n, dtype=float)
    for c in range(len(onset)):
        u = m - onset[c]
        after = u > 0
        uu = u[after]
        for k in range(len(lam)):
            if amp[c, k] == 0.0:
                continue
            i_u = pulse_integral_py(lam[k], tc[c], np.minimum(uu, tc[c]))
            out[after] += amp[c, k] * (np.exp(lam[k] * uu) * i_u).imag
    return out


@jit
def click_peaks(tc, amp, lam, step, t_max):
    """Peak |pressure| of each click alone, on a grid of ``step`` from its onset.

    The scan of click c stops once its pulse is over and the modes' envelope bound
    sum_k |amp_k I_k(tc)| exp(Re(lam_k) t) has fallen to the largest value seen, or at
    ``t_max`` -- past that point no later value can exceed the peak found.

    Parameters
    ----------
    tc : ndarray, shape (C,)
        Contact durations (s, > 0).
    amp : ndarray, shape (C, K)
        Amplitude of each click in each mode.
    lam : ndarray of complex, shape (K,)
        Complex rates (1/s).
    step : float
        Grid step (s).
    t_max : float
        Longest scan (s).

    Returns
    -------
    ndarray, shape (C,)
    """
    n_clicks = amp.shape[0]
    n_modes = lam.shape[0]
    peaks = np.zeros(n_clicks)
    state = np.zeros(n_modes, dtype=np.complex128)
    zstep = np.exp(lam * step)
    j_max = int(t_max / step) + 1
    for c in range(n_clicks):
        best = 0.0
        j = 0
        # during the pulse: the closed form at each grid point
        while j <= j_max and j * step < tc[c]:
            t = j * step
            v = 0.0
            for k in range(n_modes):
                if amp[c, k] != 0.0:
                    v += amp[c, k] * (np.exp(lam[k] * t) * pulse_integral(lam[k], tc[c], t)).imag
            if abs(v) > best:
                best = abs(v)
            j += 1
        # after it: each mode is one complex number, advanced by exp(lam step) per step
        t = j * step
        for k in range(n_modes):
            state[k] = amp[c, k] * np.exp(lam[k] * t) * pulse_integral(lam[k], tc[c], tc[c])
        while j <= j_max:
            v = 0.0
            bound = 0.0
            for k in range(n_modes):
                v += state[k].imag
                bound += abs(state[k])
                state[k] = state[k] * zstep[k]
            if abs(v) > best:
                best = abs(v)
            if bound <= best:
                break
            j += 1
        peaks[c] = best
    return peaks


def click_peaks_py(tc, amp, lam, step: float, t_max: float) -> np.ndarray:
    """Reference of :func:`click_peaks`: the closed form on the whole grid up to ``t_max``."""
    t = np.arange(int(t_max / step) + 2) * step  # grid points j = 0 .. j_max, as the kernel
    peaks = np.zeros(len(tc))
    for c in range(len(tc)):
        v = np.zeros(t.size)
        for k in range(len(lam)):
            if amp[c, k] != 0.0:
                v += amp[c, k] * (np.exp(lam[k] * t) *
                                  pulse_integral_py(lam[k], tc[c], np.minimum(t, tc[c]))).imag
        peaks[c] = np.abs(v).max()
    return peaks
