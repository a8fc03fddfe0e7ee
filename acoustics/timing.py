"""Stage 4, timing: sub-sample impact times from the impacts' common waveform.

The landings of a run ring alike. Each impact's window (from 0.3 ms before its coarse
onset to 0.6 ms after) is high-passed at the band's lower corner with zero phase
(forwards and backwards: no delay, the onset not smeared one way); the windows' mean
is the *template*; every window is matched to the template by correlation over +-2
samples and the peak placed to a fraction of a sample by a
parabola through the three best lags; the template is averaged again with the windows
so shifted (by Fourier phase), twice.

The template's own onset assumes no click model: any structure struck from rest starts
to ring as ``a (t - t0)**p`` to leading order (one mode: ``p = 1``; modes whose first
slopes cancel, or a smooth contact force: higher ``p``), so ``t0`` is where that rise,
with ``p`` in {1, 1.5, 2, 3} and a constant and a slope for what the hum leaves, fits
best the samples up to the first to reach a quarter of the peak. It is taken on the
same windows, aligned by the template's shifts, high-passed with zero phase at only
half the band's corner and 2nd order: the filter's two-sided smear of the onset scales
as one over its corner. On both forward models this places the onset within about 25
us (``beadcol bench audio``, the ``bias`` column); the shifts between impacts, which
``T_fl`` rests on, are much finer.

The microphone's own low-pass delays every onset by its group delay, ``sqrt(2) / (2 pi
f_high)`` for the 2nd-order Butterworth of a data sheet's upper corner (default 20
kHz: 11.3 us); it is subtracted when ``mic_high_hz`` is given.

Each window is first placed to a ringing cycle by its energy envelope (a boxcar of 0.2
ms over the squared samples) against the louder half's mean envelope, within +-0.5 ms
-- a ringing's waveform correlation peaks at every cycle, its envelope only once --
then the template rounds search +-2 samples. An impact time is ``(window start +
template onset + shift) / fs``. Impacts that match the template at less than 0.7 of
the median correlation (5 % of them at least, and 5 or more) -- another branch of a
period-n state, whose landing rings otherwise -- get a template of their own (up to
three templates).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from beadcol.acoustics._kernels import kernels
from beadcol.acoustics.condition import butterworth_sos

__all__ = ["ImpactTiming", "time_impacts", "template_onset", "zero_phase_windows"]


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
        The microphone group delay subtracted (s).
    """

    t_s: np.ndarray
    shift_samples: np.ndarray
    correlation: np.ndarray
    template: np.ndarray = field(repr=False)
    template_onset_samples: float = float("nan")
    mic_delay_s: float = 0.0


def zero_phase_windows(x: np.ndarray, sos: np.ndarray, starts: np.ndarray, length: int,
                       pad: int, *, engine: str = "auto") -> np.ndarray:
    """Windows ``x[s : s + length]`` filtered forwards and backwards by ``sos``,
    shape (K, length) (see :func:`beadcol.acoustics._kernels._filtfilt_rows`)."""
    out = np.empty((len(starts), int(length)))
    kernels(engine).filtfilt_rows(np.ascontiguousarray(sos), np.ascontiguousarray(x),
                                  np.asarray(starts, dtype=np.int64), int(pad), out)
    return out


def _shift(rows: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Rows delayed by ``d`` samples each (Fourier phase; circular, windows are padded)."""
    n = rows.shape[1]
    f = np.fft.rfftfreq(n)
    return np.fft.irfft(np.fft.rfft(rows, axis=1) * np.exp(-2j * np.pi * f * d[:, None]), n,
                        axis=1)


def _match(rows: np.ndarray, tmpl: np.ndarray, a: int, r: int):
    """Shift (samples, sub-sample) of each row against ``tmpl`` placed at ``a``, lags
    +-r, and the normalised correlation there."""
    L = tmpl.size
    lags = np.arange(-r, r + 1)
    c = np.stack([rows[:, a + g: a + g + L] @ tmpl for g in lags], axis=1)
    j = np.clip(np.argmax(c, axis=1), 1, 2 * r - 1)
    k = np.arange(rows.shape[0])
    y0, y1, y2 = c[k, j - 1], c[k, j], c[k, j + 1]
    den = y0 - 2 * y1 + y2
    frac = np.where(den < 0, 0.5 * (y0 - y2) / np.where(den < 0, den, -1.0), 0.0)
    shift = lags[j] + np.clip(frac, -1, 1)
    seg = np.stack([rows[i, a + lags[j[i]]: a + lags[j[i]] + L] for i in k]) if k.size \
        else np.zeros((0, L))
    rho = y1 / np.maximum(np.linalg.norm(seg, axis=1) * np.linalg.norm(tmpl), 1e-300)
    return shift, rho


def template_onset(template: np.ndarray, *, upsample: int = 8, rise: float = 0.25,
                   powers: tuple = (1.0, 1.5, 2.0, 3.0),
                   search: tuple[float, float] | None = None) -> float:
    """Onset of a click waveform (samples): where a power-law rise from rest,
    ``a (t - t0)**p`` for ``t > t0`` and 0 before, fits its start best (least squares
    over ``t0`` on the template interpolated ``upsample`` times and ``p`` in
    ``powers``), the fit spanning the samples up to the first to reach ``rise`` of the
    template's peak.  Any structure struck from rest starts so to leading order: a
    single mode as ``p = 1``, modes whose first slopes cancel, or a smooth contact
    force, with higher ``p``.  ``search`` bounds ``t0`` (samples).  NaN when the
    template is zero."""
    n = template.size
    up = np.fft.irfft(np.fft.rfft(template), n * upsample) * upsample
    mag = np.abs(up)
    peak = float(mag.max())
    if not peak > 0:
        return float("nan")
    end = int(np.flatnonzero(mag >= rise * peak)[0]) + 1
    if end < 4:
        return 0.0
    i = np.arange(end, dtype=float)
    # a constant and a slope (what the hum leaves in so short a window) projected out
    q, _ = np.linalg.qr(np.vstack([np.ones(end), i / end]).T)
    proj = lambda v: v - q @ (q.T @ v)
    u = proj(up[:end])
    uu = float(u @ u)
    best, arg = np.inf, 0.0
    k_lo, k_hi = 0, end - 2
    if search is not None:
        k_lo = int(np.clip(math.floor(search[0] * upsample), 0, end - 3))
        k_hi = int(np.clip(math.ceil(search[1] * upsample), k_lo + 1, end - 2))
    for p in powers:
        b = np.maximum(i[:, None] - i[None, k_lo:k_hi], 0.0) ** p  # column k: onset at k_lo + k
        b = b - q @ (q.T @ b)
        bb = np.einsum("ij,ij->j", b, b)
        ub = u @ b
        rss = uu - ub ** 2 / np.maximum(bb, 1e-300)
        k = int(np.argmin(rss))
        if rss[k] < best:
            best, arg = float(rss[k]), float(k_lo + k)
    return arg / upsample


def _envelope_lag(segs, loud, pad_w, L, r, smooth):
    """Integer lag of each window's energy envelope (boxcar of ``smooth`` samples)
    against the louder windows' mean envelope, within +-r: a ringing's waveform
    correlation has a peak at every cycle, its envelope's only one."""
    kern = np.ones(smooth) / smooth
    env = np.apply_along_axis(lambda v: np.convolve(v, kern, "same"), 1, segs ** 2)
    ref = env[loud, pad_w: pad_w + L].mean(axis=0)
    ref = ref - ref.mean()
    lags = np.arange(-r, r + 1)
    c = np.stack([(env[:, pad_w + g: pad_w + g + L]
                   - env[:, pad_w + g: pad_w + g + L].mean(axis=1, keepdims=True)) @ ref
                  for g in lags], axis=1)
    return lags[np.argmax(c, axis=1)]


def _rounds(rows, pick, base, pre, L, span, fs, iterations, rows_wide):
    """The template rounds on one group of windows: times (s, before the microphone
    delay), shifts, correlations, template and its onset."""
    wide = max(2, int(round(0.5e-3 * fs)))
    pad_w = wide + 2
    cut = lambda p: np.take_along_axis(
        rows, np.clip(p[:, None] - pre - pad_w + np.arange(L + 2 * pad_w), 0, span - 1), axis=1)
    segs = cut(pick)
    # the first template from the louder half: a faint impact's coarse onset may be off
    energy = np.sum(segs[:, pad_w: pad_w + L] ** 2, axis=1)
    loud = energy >= np.median(energy)
    tmpl = segs[loud, pad_w: pad_w + L].mean(axis=0)
    for it in range(iterations + 1):
        if it == 0:  # the energy envelopes place each window to a ringing cycle first
            g = _envelope_lag(segs, loud, pad_w, L, wide, max(2, int(round(0.2e-3 * fs))))
            base, pick = base + g, pick + g
            segs = cut(pick)
            tmpl = segs[loud, pad_w: pad_w + L].mean(axis=0)
        shift, rho = _match(segs, tmpl, pad_w, 2)
        aligned = _shift(segs, -shift)[:, pad_w: pad_w + L]
        good = rho > 0.3 if np.count_nonzero(rho > 0.3) >= 3 else np.ones(rho.size, bool)
        tmpl = aligned[good].mean(axis=0)
        if it == 0:  # re-cut the windows about the new shifts
            step = np.round(shift).astype(np.int64)
            base, pick = base + step, pick + step
            segs = cut(pick)
    shift, rho = _match(segs, tmpl, pad_w, 2)
    wide_segs = np.take_along_axis(
        rows_wide, np.clip(pick[:, None] - pre - pad_w + np.arange(L + 2 * pad_w), 0, span - 1),
        axis=1)
    wide_t = _shift(wide_segs, -shift)[:, pad_w: pad_w + L]
    near = max(2, int(round(0.15e-3 * fs)))  # (the windows' coarse onsets sit at ``pre``)
    on = template_onset(wide_t[rho > 0.3].mean(axis=0) if np.count_nonzero(rho > 0.3) >= 3
                        else wide_t.mean(axis=0), search=(pre - near, pre + 3 * near))
    if not math.isfinite(on):
        on = float(pre)
    return (base - pre + on + shift) / fs, shift, rho, tmpl, on


def time_impacts(x: np.ndarray, sample_rate_hz: float, coarse_onsets: np.ndarray, *,
                 low_hz: float, mic_high_hz: float | None = None, pre_s: float = 0.3e-3,
                 post_s: float = 0.6e-3, iterations: int = 2, max_templates: int = 3,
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
    mic_high_hz : float, optional
        The microphone's upper band corner (Hz) whose group delay is subtracted.
    pre_s, post_s : float
        Template extent before and after the onset (s).
    iterations : int
        Template rounds after the first.
    """
    fs = float(sample_rate_hz)
    c = np.asarray(coarse_onsets, dtype=np.int64)
    pre, post = int(round(pre_s * fs)), int(round(post_s * fs))
    L = pre + post
    sos = butterworth_sos(fs, low_hz, None)
    mic_delay = math.sqrt(2.0) / (2 * math.pi * mic_high_hz) if mic_high_hz else 0.0
    if c.size == 0:
        return ImpactTiming(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(L), float("nan"),
                            mic_delay)
    # zero-phase windows from 1 ms before the coarse onset
    lead, search = int(round(1e-3 * fs)), int(round(0.4e-3 * fs))
    span = lead + search + post + 2 * pre
    rows = zero_phase_windows(x, sos, c - lead, span, lead, engine=engine)
    sos_w = butterworth_sos(fs, 0.5 * low_hz, None, high_pass_order=2)
    rows_w = zero_phase_windows(x, sos_w, c - lead, span, lead, engine=engine)
    pick = np.full(c.size, lead, dtype=np.int64)
    base = c - lead + pick  # integer onsets
    t = np.zeros(c.size)
    shift, rho = np.zeros(c.size), np.zeros(c.size)
    groups = [np.arange(c.size)]
    templates, onsets = [], []
    while groups:
        g = groups.pop()
        tg, sg, rg, tmpl, on = _rounds(rows[g], pick[g], base[g], pre, L, span, fs, iterations,
                                       rows_w[g])
        # impacts that ring otherwise (another branch of a period-n state): their own template
        odd = rg < 0.7 * np.median(rg)
        if (len(templates) < max_templates - 1 and odd.sum() >= max(5, 0.05 * g.size)
                and (~odd).sum() >= 5):
            groups += [g[odd], g[~odd]]
            continue
        t[g], shift[g], rho[g] = tg, sg, rg
        templates.append(tmpl)
        onsets.append(on)
    t = t - mic_delay
    tmpl, on = templates[-1], onsets[-1]
    return ImpactTiming(t_s=t, shift_samples=shift, correlation=rho, template=tmpl,
                        template_onset_samples=on, mic_delay_s=mic_delay)
