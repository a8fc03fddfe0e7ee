"""Stage 4, timing: sub-sample impact times from the impacts' common waveform.

The landings of a run ring alike.  Each impact's window (from 0.3 ms before its coarse
onset to 0.6 ms after) is high-passed at the band's lower corner with zero phase
(forwards and backwards: no delay, the onset not smeared one way); the windows' mean
is the *template*; every window is matched to the template by correlation over +-2
samples and the peak placed to a fraction of a sample by a parabola through the three
best lags; the template is averaged again with the windows so shifted (by Fourier
phase), twice.  Each window is first placed to a ringing cycle by its energy envelope
(a boxcar of 0.2 ms over the squared samples) against the louder half's mean envelope,
within +-0.5 ms -- a ringing's waveform correlation peaks at every cycle, its envelope
only once -- and once the template is made, a window whose correlation over that whole
range peaks higher elsewhere is moved there (a faint impact's envelope may mislead it
by a cycle).  Impacts that match the template at less than 0.7 of the median
correlation (5 % of them at least, and 5 or more) -- another branch of a period-n
state, whose landing rings otherwise -- get a template of their own when they match it
(up to three templates).

*The template's onset* rests on one property of a structure struck
from rest by a short force, whatever its modes: each mode rings as ``A exp(lam (t -
t0))`` with ``A`` real, all from the same instant ``t0`` -- the force's centroid, to
second order in the contact's duration times the mode's frequency; so the mode's phase
at any later time tells ``t0`` and the amplitude does not enter.  The template is
re-cut from the same windows 2 ms long; its modes (complex rates ``lam``) come from the
matrix pencil of its ringing; the ringing cycle is found first by fitting the whole
window with silence before a candidate ``t0`` and those modes after it
(:func:`struck_onset`: a cycle late leaves ringing unexplained, a cycle early puts
ringing in the silence); then ``t0`` is the
instant, within 80 us of it, whose phases fit the ringing best, by least squares over
real amplitudes (:func:`phase_onsets`), after the modes are estimated again from the
ringing right after it.  Every filter between the click and the template is removed
mode by mode at its complex rate, exactly: the zero-phase high-pass (``H(z) H(1/z)``)
and the microphone's declared band (``[microphone] band_low_hz``/``band_high_hz``, 2nd-
order Butterworth corners; default 20 Hz-20 kHz).  Modes below 0.8 of the band's corner
(the hum's residue, the high-pass's own transient) are fitted with free phases.  An
impact time is ``(window start + template onset + shift) / fs``.  A filter the
experiment does not declare (a recorder's anti-alias low-pass) delays every impact by
its phase delay.  Where the ringing gives no onset, the template is placed where a
power-law rise from rest ``a (t - t0)**p`` fits its start best (:func:`template_onset`),
less the microphone's low-frequency group delay ``sqrt(2) / (2 pi f_high)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from beadcol.acoustics._kernels import ROW_LANES, kernels
from beadcol.acoustics.condition import butterworth_sos

__all__ = ["ImpactTiming", "time_impacts", "ringing_onset", "phase_onsets", "struck_onset",
           "struck_residuals", "pencil_rates", "mic_response", "zero_phase_response",
           "template_onset", "zero_phase_windows"]


WIDE_GAIN = 0.05
"""Correlation a window must gain to be moved by the wide search (:func:`time_impacts`)."""
TEMPLATE_ROWS = 64
"""Windows averaged into a template at most: those matching it best."""
PRE_S, POST_S = 0.3e-3, 0.6e-3
"""The template's extent before and after the coarse onset (s)."""
RING_S = 2.0e-3
"""Length of the ringing after the onset whose modes place the template (s)."""
ITERATIONS, MAX_TEMPLATES = 2, 3
"""Template rounds after the first; templates at most (branches that ring otherwise)."""


def _template_rows(rho: np.ndarray) -> np.ndarray:
    """Indices of the windows a template is averaged from: those correlating above 0.3
    (all, when fewer than 3 do), at most :data:`TEMPLATE_ROWS` of the best."""
    idx = np.flatnonzero(rho > 0.3) if np.count_nonzero(rho > 0.3) >= 3 else np.arange(rho.size)
    if idx.size > TEMPLATE_ROWS:
        idx = idx[np.argsort(-rho[idx], kind="stable")[:TEMPLATE_ROWS]]
    return np.sort(idx)


@dataclass
class ImpactTiming:
    """Refined impact times (:func:`time_impacts`).

    Attributes
    ----------
    t_s : ndarray, shape (K,)
        Impact times (s from the first sample).
    shift_samples : ndarray, shape (K,)
        Each window's offset from its coarse onset found by the template match.
    correlation : ndarray, shape (K,)
        Normalised correlation of each window with the template at its shift.
    template : ndarray, shape (L,)
        The mean impact waveform (zero-phase high-passed trace unit).
    template_onset_samples : float
        The template's onset within it (samples).
    mic_delay_s : float
        The microphone's low-frequency group delay subtracted (s) where the last
        template's onset came from its rise; 0 where from its ringing, which removes the
        microphone's phase mode by mode.
    modes_hz : tuple of tuples of float
        Per template, the frequencies of the modes whose phases placed it (Hz).
    correlation_in_place : ndarray, shape (K,)
        Each window's correlation with the template where its envelope put it, before the
        wide search moved it (a click unlike the landings gains there by chance).
    """

    t_s: np.ndarray
    shift_samples: np.ndarray
    correlation: np.ndarray
    template: np.ndarray = field(repr=False)
    template_onset_samples: float = float("nan")
    mic_delay_s: float = 0.0
    modes_hz: tuple = ()
    correlation_in_place: np.ndarray | None = field(default=None, repr=False)


def zero_phase_windows(x: np.ndarray, sos: np.ndarray, starts: np.ndarray, length: int,
                       pad: int, *, engine: str = "auto") -> np.ndarray:
    """Windows ``x[s : s + length]`` filtered forwards and backwards by ``sos``,
    shape (K, length) (see :func:`beadcol.acoustics._kernels._filtfilt_rows`)."""
    out = np.empty((len(starts), int(length)))
    kernels(engine).filtfilt_rows(np.ascontiguousarray(sos), np.ascontiguousarray(x),
                                  np.asarray(starts, dtype=np.int64), int(pad), out, ROW_LANES)
    return out


def _shifted_mean(rows: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Mean of the rows each delayed by ``d`` samples (Fourier phase; circular, windows
    are padded): one transform of the rows, one back."""
    n = rows.shape[1]
    f = np.fft.rfftfreq(n)
    spec = np.fft.rfft(rows, axis=1) * np.exp(-2j * np.pi * f * d[:, None])
    return np.fft.irfft(spec.mean(axis=0), n)


def _lagged(rows: np.ndarray, tmpl: np.ndarray, a: int, r: int, kern) -> tuple:
    """``(c, e)``: ``c[k, g + r] = rows[k, a + g : a + g + L] @ tmpl`` for lags ``g`` in
    ``-r..r`` (``L = tmpl.size``) and ``e[k, g + r]`` the energy of that stretch, shapes
    (K, 2r + 1) (``kern.lagged_products``)."""
    rows = np.ascontiguousarray(rows, dtype=float)
    c = np.empty((rows.shape[0], 2 * r + 1))
    e = np.empty_like(c)
    kern.lagged_products(rows, np.ascontiguousarray(tmpl, dtype=float), int(a), int(r), c, e)
    return c, e


def _match(rows: np.ndarray, tmpl: np.ndarray, a: int, r: int, kern):
    """Shift (samples, sub-sample) of each row against ``tmpl`` placed at ``a``, lags
    +-r, and the normalised correlation there (``kern.match_rows``)."""
    shift, rho = np.empty(rows.shape[0]), np.empty(rows.shape[0])
    kern.match_rows(np.ascontiguousarray(rows, dtype=float),
                    np.ascontiguousarray(tmpl, dtype=float), int(a), int(r), shift, rho)
    return shift, rho


def template_onset(template: np.ndarray, *, search: tuple[float, float]) -> float:
    """Onset of a click waveform (samples): where a power-law rise from rest,
    ``a (t - t0)**p`` for ``t > t0`` and 0 before, fits its start best (least squares
    over ``t0`` on the template interpolated 8 times and ``p`` in 1, 1.5, 2, 3), the fit
    spanning the samples up to the first to reach a quarter of the template's peak.  Any structure struck from rest starts so to leading order: a
    single mode as ``p = 1``, modes whose first slopes cancel, or a smooth contact
    force, with higher ``p``.  ``search`` bounds ``t0`` (samples).  NaN when the
    template is zero."""
    n, upsample = template.size, 8
    up = np.fft.irfft(np.fft.rfft(template), n * upsample) * upsample
    mag = np.abs(up)
    peak = float(mag.max())
    if not peak > 0:
        return float("nan")
    end = int(np.flatnonzero(mag >= 0.25 * peak)[0]) + 1
    if end < 4:
        return 0.0
    i = np.arange(end, dtype=float)
    # a constant and a slope (what the hum leaves in so short a window) projected out
    q, _ = np.linalg.qr(np.vstack([np.ones(end), i / end]).T)
    u = up[:end] - q @ (q.T @ up[:end])
    uu = float(u @ u)
    best, arg = np.inf, 0.0
    k_lo = int(np.clip(math.floor(search[0] * upsample), 0, end - 3))
    k_hi = int(np.clip(math.ceil(search[1] * upsample), k_lo + 1, end - 2))
    for p in (1.0, 1.5, 2.0, 3.0):
        b = np.maximum(i[:, None] - i[None, k_lo:k_hi], 0.0) ** p  # column k: onset at k_lo + k
        b = b - q @ (q.T @ b)
        bb = np.einsum("ij,ij->j", b, b)
        ub = u @ b
        rss = uu - ub ** 2 / np.maximum(bb, 1e-300)
        k = int(np.argmin(rss))
        if rss[k] < best:
            best, arg = float(rss[k]), float(k_lo + k)
    return arg / upsample


def mic_response(s_per_s: np.ndarray, band_hz: tuple[float, float]) -> np.ndarray:
    """Complex gain at the complex rates ``s_per_s`` (1/s) of a microphone whose band
    ``(low, high)`` (Hz, its data sheet's corners) is a 2nd-order Butterworth high-pass
    at ``low`` and a 2nd-order Butterworth low-pass at ``high`` (analogue, causal).  At
    ``s = i omega`` it is the frequency response; at a damped mode's ``s = -1/tau + i
    omega`` it is the complex gain of that mode's ringing once the filter's own transient
    is over."""
    s = np.asarray(s_per_s, dtype=complex)
    wl, wh = 2 * math.pi * band_hz[0], 2 * math.pi * band_hz[1]
    q = math.sqrt(2.0)
    return (s * s / (s * s + q * wl * s + wl * wl)) * (wh * wh / (s * s + q * wh * s + wh * wh))


def zero_phase_response(sos: np.ndarray, lam_per_sample: np.ndarray) -> np.ndarray:
    """Complex gain of ``sos`` run forwards and backwards on a mode ``exp(lam n)``:
    ``H(z) H(1/z)`` at ``z = exp(lam)`` (real on the unit circle: no delay; for a damped
    mode nearly so)."""
    def h(z):
        out = np.ones_like(z)
        for b0, b1, b2, a0, a1, a2 in np.asarray(sos, float):
            out = out * (b0 + b1 / z + b2 / z ** 2) / (a0 + a1 / z + a2 / z ** 2)
        return out
    z = np.exp(np.asarray(lam_per_sample, dtype=complex))
    return h(z) * h(1.0 / z)


def pencil_rates(y: np.ndarray) -> np.ndarray:
    """Complex rates ``lam`` (per sample, ``Im lam > -1e-9``) of the damped exponentials
    that make up ``y``: the matrix pencil of Hua and Sarkar on the Hankel matrix of ``y``
    (pencil parameter half its length), keeping the singular vectors above 3 times the
    noise's singular values (the median of the smaller half), at most 16."""
    y = np.asarray(y, float)
    n = y.size
    lp = int(np.clip(round(0.5 * n), 2, n - 2))
    hank = y[np.arange(n - lp)[:, None] + np.arange(lp + 1)[None, :]]
    _, sv, vh = np.linalg.svd(hank, full_matrices=False)
    floor = float(np.median(sv[sv.size // 2:])) if sv.size >= 4 else 0.0
    m = int(min(16, np.count_nonzero(sv > 3.0 * floor), lp - 1))
    if m < 1:
        return np.zeros(0, complex)
    v = vh[:m].T
    # the pencil's m x m matrix pinv(v[:-1]) @ v[1:]: v's columns are orthonormal, so
    # v[:-1]^T v[:-1] = I - u u^T (u its last row), inverted by Sherman and Morrison
    u = v[-1]
    a = v[:-1].T @ v[1:]
    z = np.linalg.eigvals(a + np.outer(u, u @ a) / (1.0 - u @ u))
    lam = np.log(z.astype(complex))
    return lam[lam.imag > -1e-9]


def phase_onsets(rows: np.ndarray, guesses: np.ndarray, lam: np.ndarray, *, search: float,
                 length: int, click: np.ndarray, gain_of_modes: np.ndarray,
                 step: float, engine: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """Onsets (samples into each row) of clicks ringing in the modes ``lam`` struck from
    rest (see :func:`ringing_onset`), one per row of ``rows`` within ``guesses +-
    search``, each fitted on ``length`` samples of its row from ``guess + search + 2``
    on.  ``click`` marks the modes whose phase the onset sets (gains ``gain_of_modes``);
    the others are fitted with free phases.  Returns the onsets and each fit's residual
    as a fraction of the row's energy in the fitted samples."""
    rows = np.atleast_2d(np.asarray(rows, float))
    g0 = np.asarray(guesses, float).reshape(-1)
    a = np.ceil(g0 + search).astype(np.int64) + 2
    n = np.arange(length)
    y = np.take_along_axis(rows, np.clip(a[:, None] + n, 0, rows.shape[1] - 1), axis=1)
    u = np.arange(-search, search + 1e-9, step)
    t0s = g0[:, None] + u[None, :]  # (I, T)
    # mode m at segment sample n: Im(c_m exp(lam_m n)), c_m = g_m exp(lam_m (a - t0)):
    # least squares over real amplitudes, every onset of every row (``phase_fit``)
    r = np.empty(t0s.shape)
    kernels(engine).phase_fit(np.ascontiguousarray(y, dtype=float), a,
                              np.ascontiguousarray(lam[~click], dtype=complex),
                              np.ascontiguousarray(lam[click], dtype=complex),
                              np.ascontiguousarray(gain_of_modes, dtype=complex), t0s, r)
    k = np.argmin(r, axis=1)
    idx = np.arange(r.shape[0])
    kk = np.clip(k, 1, u.size - 2)
    r0, r1, r2 = r[idx, kk - 1], r[idx, kk], r[idx, kk + 1]
    den = r0 - 2 * r1 + r2
    frac = np.where((den > 0) & (k == kk), 0.5 * (r0 - r2) / np.where(den > 0, den, 1.0), 0.0)
    t0 = t0s[idx, k] + step * np.clip(frac, -1, 1)
    energy = np.einsum("in,in->i", y, y)
    return t0, r[idx, k] / np.maximum(energy, 1e-300)


def struck_residuals(rows: np.ndarray, t0s: np.ndarray, lam: np.ndarray, *,
                     click: np.ndarray, gain_of_modes: np.ndarray, engine: str = "auto"
                     ) -> np.ndarray:
    """Residual (least squares over the whole row) of each row of ``rows`` fitted by zero
    before each of its candidate onsets ``t0s[i]`` (samples) and the modes ``lam[click]``
    started there with real amplitudes after it (gains ``gain_of_modes``), the other
    modes with free phases throughout.  Shape of ``t0s``: (rows, candidates)."""
    rows = np.atleast_2d(np.asarray(rows, float))
    t0s = np.atleast_2d(np.asarray(t0s, float))
    n = np.arange(rows.shape[1], dtype=float)
    free = []
    for lm in lam[~click]:
        # (from the row's middle; a rate too steep for that, from the end where it is largest)
        ref = n.size / 2 if abs(lm.real) * n.size < 1400 else (n.size - 1) * (lm.real > 0)
        e = np.exp(lm * (n - ref))
        free += [e.real] + ([e.imag] if abs(lm.imag) > 1e-9 else [])
    # (orthonormal: the free exponentials may grow or decay steeply over the row)
    f = np.linalg.qr(np.array(free).T)[0] if free else np.zeros((n.size, 0))
    r = np.empty(t0s.shape)
    kernels(engine).struck_residuals(np.ascontiguousarray(rows), np.ascontiguousarray(t0s),
                                     np.ascontiguousarray(lam[click], dtype=complex),
                                     np.ascontiguousarray(gain_of_modes, dtype=complex),
                                     np.ascontiguousarray(f, dtype=float), r)
    return r


def struck_onset(y: np.ndarray, lam: np.ndarray, *, click: np.ndarray,
                 gain_of_modes: np.ndarray, lo: float, hi: float, after: int,
                 engine: str = "auto") -> float:
    """Onset (samples into ``y``) of a click struck from rest, within ``[lo, hi]``: the
    instant ``t0`` for which ``y`` is best fitted by zero before ``t0`` and the click's
    modes started at ``t0`` (:func:`struck_residuals`), on a grid of whole samples.
    Unlike the ringing's phases alone (:func:`phase_onsets`) it tells a ringing cycle from
    the next: one cycle late leaves a cycle of ringing unexplained, one early puts
    ringing where there is none.  The fit spans ``y`` up to ``after`` samples past
    ``hi``."""
    y = np.asarray(y, float)[: int(math.ceil(hi)) + int(after)]
    t0s = np.arange(lo, hi + 1e-9)
    r = struck_residuals(y[None, :], t0s[None, :], lam, click=click,
                         gain_of_modes=gain_of_modes, engine=engine)[0]
    return float(t0s[int(np.argmin(r))])


def _click_modes(lam: np.ndarray, fs: float, free_below_hz: float) -> np.ndarray:
    """The decaying modes of the rates ``lam`` (per sample) at ``free_below_hz`` or above."""
    return (lam.imag * fs / (2 * math.pi) >= free_below_hz) & (lam.real < 0)


def ringing_onset(template: np.ndarray, sample_rate_hz: float, *, guess: float,
                  search: float, fit_end: int, free_below_hz: float, gain,
                  coarse: tuple[float, float], engine: str = "auto"
                  ) -> tuple[float, np.ndarray]:
    """Onset of a click (samples into ``template``) from the phases of its ringing
    (module docstring: a structure struck from rest rings in every mode from one instant).

    The modes (complex rates ``lam``) are the matrix pencil's (:func:`pencil_rates`) of
    the ringing from ``max(guess, coarse[1]) + search`` to ``fit_end``.  The ringing cycle
    is found first within ``coarse = (lo, hi)`` (:func:`struck_onset`); then ``t0`` is
    the instant within ``search`` of it whose phases, each corrected by ``gain(lam)`` (the
    complex gain of the filters between the click and the template), fit the ringing best
    with real amplitudes (:func:`phase_onsets`), modes below ``free_below_hz`` with free
    phases: on a grid of a quarter sample, then of 1/16 sample within half a sample,
    refined by a parabola; and once more with the modes estimated again from the ringing
    right after ``t0``.  Returns ``(t0, lam)``; ``t0`` NaN when the ringing holds no mode
    above ``free_below_hz``.
    """
    fs = float(sample_rate_hz)
    a = int(math.ceil(max(guess, coarse[1]) + search)) + 2
    b = int(min(fit_end, template.size))
    if b - a < 12:
        return float("nan"), np.zeros(0, complex)
    lam = pencil_rates(np.asarray(template[a:b], float))
    click = _click_modes(lam, fs, free_below_hz)
    if not click.any():
        return float("nan"), lam
    g = gain(lam[click])
    # the ringing cycle first, the phases then
    guess = struck_onset(template[: b], lam, click=click, gain_of_modes=g, lo=coarse[0],
                         hi=coarse[1], after=int(round(0.6e-3 * fs)), engine=engine)
    a = int(math.ceil(guess + search)) + 2
    t0, _ = phase_onsets(template[None, :], np.array([guess]), lam, search=search,
                         length=b - a, click=click, gain_of_modes=g, step=0.25, engine=engine)
    t0, _ = phase_onsets(template[None, :], t0, lam, search=0.5, length=b - a, click=click,
                         gain_of_modes=g, step=1 / 16, engine=engine)
    t0 = float(t0[0])
    # the modes again from the ringing right after the onset
    a = int(math.ceil(t0 + 1.0)) + 2
    lam2 = pencil_rates(np.asarray(template[a:b], float))
    click2 = _click_modes(lam2, fs, free_below_hz)
    if click2.any():
        t1, _ = phase_onsets(template[None, :], np.array([t0]), lam2, search=0.5, length=b - a,
                             click=click2, gain_of_modes=gain(lam2[click2]), step=1 / 16,
                             engine=engine)
        t0, lam = float(t1[0]), lam2
    return t0, lam


def _envelope_lag(segs, loud, pad_w, L, r, smooth, kern):
    """Integer lag of each window's energy envelope (boxcar of ``smooth`` samples)
    against the louder windows' mean envelope, within +-r: a ringing's waveform
    correlation has a peak at every cycle, its envelope's only one."""
    env = np.empty_like(segs)
    kern.box_energy(segs, int(smooth), env)
    ref = env[loud, pad_w: pad_w + L].mean(axis=0)
    ref = ref - ref.mean()  # (so a window's own mean drops out of its correlation)
    lags = np.arange(-r, r + 1)
    return lags[np.argmax(_lagged(env, ref, pad_w, r, kern)[0], axis=1)]


def _rounds(rows, pick, base, pre, L, fs, wide_rows, onset_of, ring, kern):
    """The template rounds on one group of windows: ``place`` (called, the times in s
    with the filters' delays removed and the template's onset), shifts, correlations,
    template and the correlations before the wide search.  ``wide_rows(sel)``: the
    long, gently high-passed windows of the impacts ``sel`` (the template's onset)."""
    wide = max(2, int(round(0.5e-3 * fs)))
    pad_w = wide + 2
    rows = np.ascontiguousarray(rows)

    def cut(p):
        out = np.empty((p.size, L + 2 * pad_w))
        kern.gather_rows(rows, np.ascontiguousarray(p - pre - pad_w, dtype=np.int64), out)
        return out
    segs = cut(pick)
    # the first template from the louder half: a faint impact's coarse onset may be off
    energy = np.sum(segs[:, pad_w: pad_w + L] ** 2, axis=1)
    loud = energy >= np.median(energy)
    tmpl = segs[loud, pad_w: pad_w + L].mean(axis=0)
    for it in range(ITERATIONS + 1):
        if it == 0:  # the energy envelopes place each window to a ringing cycle first
            g = _envelope_lag(segs, loud, pad_w, L, wide, max(2, int(round(0.2e-3 * fs))),
                              kern)
            base, pick = base + g, pick + g
            segs = cut(pick)
            tmpl = segs[loud, pad_w: pad_w + L].mean(axis=0)
        shift, rho = _match(segs, tmpl, pad_w, 2, kern)
        good = _template_rows(rho)
        tmpl = _shifted_mean(segs[good], -shift[good])[pad_w: pad_w + L]
        if it == 0:  # re-cut the windows about the new shifts
            step = np.round(shift).astype(np.int64)
            base, pick = base + step, pick + step
            segs = cut(pick)
    shift, rho = _match(segs, tmpl, pad_w, 2, kern)
    # a window may sit a ringing cycle or more off (its envelope misled by noise or a
    # neighbour): the template searched over the envelope's whole range, moved where its
    # correlation is higher by WIDE_GAIN
    rho_first = rho.copy()
    lags = np.arange(-wide, wide + 1)
    cw, ew = _lagged(segs, tmpl, pad_w, wide, kern)
    norm = np.sqrt(np.maximum(ew, 1e-300))
    rw = cw / (norm * max(float(np.linalg.norm(tmpl)), 1e-300))
    best = np.argmax(rw, axis=1)
    move = rw[np.arange(rho.size), best] > rho + WIDE_GAIN
    if move.any():
        step = np.where(move, lags[best], 0)
        base, pick = base + step, pick + step
        segs = cut(pick)
        shift, rho = _match(segs, tmpl, pad_w, 2, kern)
    good = _template_rows(rho)

    def place():
        """The template's onset (made only for a template kept): the impacts' times,
        the onset and the delay subtracted (s)."""
        long_n = pre + ring
        rw_ = wide_rows(good)
        wide_segs = np.empty((good.size, long_n + 2 * pad_w))
        kern.gather_rows(rw_, np.ascontiguousarray(pick[good] - pre - pad_w, dtype=np.int64),
                         wide_segs)
        wide_t = _shifted_mean(wide_segs, -shift[good])[pad_w: pad_w + long_n]
        near = max(2, int(round(0.15e-3 * fs)))  # (the windows' coarse onsets sit at ``pre``)

        def rise():
            on = template_onset(wide_t[:L], search=(pre - near, pre + 3 * near))
            return on if math.isfinite(on) else float(pre)
        on, delay = onset_of(wide_t, rise)
        return (base - pre + on + shift) / fs - delay, on, delay
    return place, shift, rho, tmpl, rho_first


def time_impacts(x: np.ndarray, sample_rate_hz: float, coarse_onsets: np.ndarray, *,
                 low_hz: float, mic_band_hz: tuple[float, float] | None = None,
                 engine: str = "auto") -> ImpactTiming:
    """Sub-sample impact times (see the module docstring).

    Parameters
    ----------
    x : ndarray, shape (n,)
        Raw microphone samples.
    sample_rate_hz : float
    coarse_onsets : ndarray of int, shape (K,)
        Coarse onsets (samples), e.g. :attr:`.classify.ClickFeatures.onset_sample`
        of the impacts' first clicks.
    low_hz : float
        Corner of the zero-phase high-pass (Hz): the detection band's lower one.
    mic_band_hz : (low, high), optional
        The microphone's band (Hz, data sheet): its phase at each mode is removed.
    """
    fs = float(sample_rate_hz)
    c = np.asarray(coarse_onsets, dtype=np.int64)
    pre, post = int(round(PRE_S * fs)), int(round(POST_S * fs))
    L = pre + post
    sos = butterworth_sos(fs, low_hz, None)
    kern = kernels(engine)
    mic_delay = math.sqrt(2.0) / (2 * math.pi * mic_band_hz[1]) if mic_band_hz else 0.0
    if c.size == 0:
        return ImpactTiming(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(L), float("nan"),
                            mic_delay, correlation_in_place=np.zeros(0))
    # zero-phase windows from 1 ms before the coarse onset
    lead, search = int(round(1e-3 * fs)), int(round(0.4e-3 * fs))
    ring = int(round(RING_S * fs))
    # (a window moves by the envelope's lag and the wide search, each up to 0.5 ms)
    wide = max(2, int(round(0.5e-3 * fs)))
    span = lead + 3 * wide + post + 4
    rows = zero_phase_windows(x, sos, c - lead, span, lead, engine=engine)
    # the template's onset from the ringing, on the same high-pass (the hum's residue
    # biases the phases)
    wide_of = lambda idx: zero_phase_windows(x, sos, c[idx] - lead, lead + 3 * wide + ring + 4,
                                             lead, engine=engine)
    modes = []

    def gain(lam):
        g = zero_phase_response(sos, lam)
        return g * mic_response(lam * fs, mic_band_hz) if mic_band_hz else g

    def onset_of(wide_t, rise):
        search_t = max(2.0, 80e-6 * fs)
        t0, lam = ringing_onset(wide_t, fs, guess=float(pre), search=search_t,
                                fit_end=wide_t.size, free_below_hz=0.8 * low_hz, gain=gain,
                                coarse=(pre - 0.25e-3 * fs, pre + 0.45e-3 * fs), engine=engine)
        if not math.isfinite(t0):
            return rise(), mic_delay
        click = _click_modes(lam, fs, 0.8 * low_hz)
        modes.append(np.sort(lam[click].imag * fs / (2 * math.pi)))
        return t0, 0.0
    pick = np.full(c.size, lead, dtype=np.int64)
    base = c - lead + pick  # integer onsets
    t = np.zeros(c.size)
    shift, rho, rho_first = np.zeros(c.size), np.zeros(c.size), np.zeros(c.size)
    templates, onsets, delays = [], [], []

    def solve(g, budget):
        """The impacts ``g`` matched with at most ``budget`` templates: ``(idx, place,
        shift, rho, template, rho before the wide search)`` per template used."""
        pl, sg, rg, tmpl, r1 = _rounds(rows[g], pick[g], base[g], pre, L, fs,
                                       lambda sel: wide_of(g[sel]), onset_of, ring, kern)
        # impacts that ring otherwise (another branch of a period-n state): their own
        # template -- if they match it: a few windows that match nothing stay with this one
        odd = rg < 0.7 * np.median(rg)
        if budget > 1 and odd.sum() >= max(5, 0.05 * g.size) and (~odd).sum() >= 5:
            own = solve(g[odd], 1)[0]
            if np.median(own[3]) >= max(0.7 * np.median(rg), np.median(rg[odd]) + 0.1):
                return solve(g[~odd], budget - 1) + [own]
        return [(g, pl, sg, rg, tmpl, r1)]
    for g, pl, sg, rg, tmpl, r1 in solve(np.arange(c.size), MAX_TEMPLATES):
        tg, on, delay = pl()
        t[g], shift[g], rho[g], rho_first[g] = tg, sg, rg, r1
        templates.append(tmpl)
        onsets.append(on)
        delays.append(delay)
    tmpl, on = templates[-1], onsets[-1]
    return ImpactTiming(t_s=t, shift_samples=shift, correlation=rho,
                        correlation_in_place=rho_first, template=tmpl,
                        template_onset_samples=on, mic_delay_s=delays[-1],
                        modes_hz=tuple(map(tuple, modes)))
