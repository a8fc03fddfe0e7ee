"""A whitened matched filter for the drive-locked search (:func:`.detect.locked_search`).

The band-passed trace's noise is coloured (the band's filter, the microphone's
response, a hum's residue): its spectrum is learned once from the trace's quiet
segments (the 30 % of least energy, which clicks seldom reach) and the trace is divided
by its root -- an FIR of four segments' length, the inverse root's impulse response cut
under a Hann taper (:func:`_whitening_fir`).  In the whitened trace the landings' mean
waveform (their template: the loudest landings already found, aligned on one another)
is the matched filter; its output over the noise alone is close to a unit normal,
scaled by the output's own spread over some of the quiet segments.

Nothing is computed over the whole trace: the whitened landings, the spread and the
output are evaluated over the windows they need (:meth:`MatchedFilter.z_windows`), by
batched transforms of a few thousand samples (:func:`correlate_windows`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["MatchedFilter", "matched_filter", "correlate_windows"]


def _fast_length(n: int) -> int:
    """The smallest ``2**k`` or ``3 * 2**k`` not below ``n`` (a fast transform length)."""
    p = 1 << int(np.ceil(np.log2(max(n, 1))))
    return 3 * p // 4 if 3 * p // 4 >= n else p


def correlate_windows(y: np.ndarray, starts: np.ndarray, width: int, kernel: np.ndarray
                      ) -> np.ndarray:
    """``out[j, i] = sum_q y[starts[j] + i + q] * kernel[q]`` for ``i < width``, with ``y``
    zero outside its samples: the correlation of ``y`` with ``kernel`` over the windows
    of ``width`` lags from each of ``starts``.

    Computed by one batched real FFT of the windows' samples (``width + len(kernel) - 1``
    of them, rounded up to a power of two or three times one);
    ``tests/acoustics/test_matched.py`` checks it against ``numpy.correlate`` window by
    window.

    Returns
    -------
    ndarray, shape (len(starts), width)
    """
    y = np.asarray(y, dtype=np.float64)
    k = np.asarray(kernel, dtype=np.float64)
    s = np.asarray(starts, dtype=np.int64).reshape(-1)
    width = int(width)
    if s.size == 0 or width <= 0:
        return np.zeros((s.size, max(width, 0)))
    need = width + k.size - 1
    nfft = _fast_length(need)
    lo, hi = int(s.min()), int(s.max()) + need
    if lo >= 0 and hi <= y.size:
        part, lo = y, 0
    else:  # (only the stretch the windows span, zero-padded)
        part = np.zeros(hi - lo)
        a, b = max(lo, 0), min(hi, y.size)
        if b > a:
            part[a - lo:b - lo] = y[a:b]
    seg = np.zeros((s.size, nfft))
    seg[:, :need] = np.lib.stride_tricks.sliding_window_view(part, need)[s - lo]
    spec = np.fft.rfft(seg, axis=1)
    spec *= np.conj(np.fft.rfft(k, nfft))
    return np.fft.irfft(spec, nfft, axis=1)[:, :width]


@dataclass
class MatchedFilter:
    """The whitened matched filter of a trace's landings (:func:`matched_filter`).

    Attributes
    ----------
    y : ndarray
        The band-passed trace the filter reads.
    kernel : ndarray
        The whitening FIR convolved with the unit-norm template: the output at lag ``i``
        is ``sum_q y[i - kernel_lead + q] kernel[q] / sigma``.
    kernel_lead : int
        Samples of the whitening FIR before its centre.
    sigma : float
        Spread of the unscaled output over quiet segments (1.4826 MAD).
    size : int
        Samples of the trace (lags ``0 .. size - 1``).
    lead_samples : int
        Samples from the template's start to a landing's onset, in the convention of
        the onsets it was built from (the output's peak at ``i``: a landing at
        ``i + lead_samples``).
    landings : int
        Landings averaged into the template.
    """

    y: np.ndarray = field(repr=False)
    kernel: np.ndarray = field(repr=False)
    kernel_lead: int
    sigma: float
    size: int
    lead_samples: int
    landings: int

    def z_windows(self, starts: np.ndarray, width: int) -> np.ndarray:
        """The output (noise spread 1) over ``width`` lags from each of ``starts``: shape
        (len(starts), width) (the trace read as zero past its ends)."""
        s = np.asarray(starts, np.int64).reshape(-1)
        return correlate_windows(self.y, s - self.kernel_lead, width, self.kernel) / self.sigma

    @property
    def z(self) -> np.ndarray:
        """The output at every lag, shape (size,) (computed whole on each access: for
        tests and figures; the analysis asks for windows)."""
        chunk = 1 << 14
        starts = np.arange(0, self.size, chunk)
        return self.z_windows(starts, chunk).reshape(-1)[: self.size]

    def peaks(self, onsets: np.ndarray, half_width_samples: int, min_z: float
              ) -> tuple[np.ndarray, np.ndarray]:
        """The onset (samples) at the output's peak within ``half_width_samples`` of each
        of ``onsets``, and whether that peak exceeds ``min_z`` (where not, the onset is
        left).  Lags outside the trace are not searched."""
        o = np.asarray(onsets, np.int64).copy().reshape(-1)
        ok = np.zeros(o.size, bool)
        h = int(half_width_samples)
        if o.size == 0:
            return o, ok
        lo = o - self.lead_samples - h
        z = self.z_windows(lo, 2 * h + 1)
        lag = lo[:, None] + np.arange(2 * h + 1)[None, :]
        z[(lag < 0) | (lag >= self.size)] = -np.inf
        j = np.argmax(z, axis=1)
        top = z[np.arange(o.size), j]
        ok = top > min_z
        o[ok] = lo[ok] + j[ok] + self.lead_samples
        return o, ok


def _whitening_fir(y: np.ndarray, quiet: np.ndarray, seg: int, taps: int,
                   resolution: int = 32) -> np.ndarray:
    """The whitening FIR (``taps`` samples, centre at ``taps // 2``): the inverse root of
    the quiet segments' mean Hann power spectrum, interpolated linearly onto
    ``resolution * seg`` frequencies and floored at 1e-4 of its peak, whose impulse
    response is cut to ``taps`` about its centre under a Hann taper.  (The spectrum
    spans many decades between the band and its stop bands; the response is long, and
    the taper keeps the cut's ripple out of the band.)"""
    ys = y[quiet[:, None] + np.arange(seg)[None, :]]
    psd = np.mean(np.abs(np.fft.rfft(ys * np.hanning(seg), axis=1)) ** 2, axis=0)
    fine = resolution * seg
    psd = np.interp(np.fft.rfftfreq(fine), np.fft.rfftfreq(seg), psd)
    psd = np.maximum(psd, 1e-4 * psd.max())
    h = np.roll(np.fft.irfft(1.0 / np.sqrt(psd), fine), fine // 2)
    taps = min(int(taps), fine)
    return h[fine // 2 - taps // 2: fine // 2 - taps // 2 + taps] * np.hanning(taps + 2)[1:-1]


def matched_filter(y: np.ndarray, sample_rate_hz: float, onsets: np.ndarray, *,
                   length_s: float, lead_s: float = 0.2e-3, max_landings: int = 64,
                   rounds: int = 2, max_shift_s: float = 0.3e-3, fir_segments: int = 4,
                   spread_segments: int | None = 128) -> MatchedFilter | None:
    """The whitened matched filter of the landings at ``onsets`` (samples) over ``y``.

    Parameters
    ----------
    y : ndarray, shape (n,)
        The band-passed trace.
    sample_rate_hz : float
    onsets : ndarray of int
        Detected onsets (samples) of the landings found; the loudest ``max_landings``
        by whitened energy (among the ``2 * max_landings`` loudest in ``y``) make the
        template.
    length_s : float
        Template length (s) from ``lead_s`` before the onset.
    rounds : int
        Alignment rounds: each landing shifted (up to ``max_shift_s``) to its best
        correlation with the mean of the landings, then averaged again.
    fir_segments : int
        The whitening FIR's length in noise segments (a segment: twice the template's
        length, rounded up to a power of two of samples).
    spread_segments : int, optional
        Quiet segments (at most, spread evenly over them) the output's spread is
        measured on; None: all.

    Returns
    -------
    MatchedFilter or None
        None with fewer than 5 landings inside the trace.
    """
    fs = float(sample_rate_hz)
    y = np.ascontiguousarray(y, dtype=np.float64)
    n = y.size
    lt = max(8, int(round(length_s * fs)))
    lead = int(round(lead_s * fs))
    sh = max(1, int(round(max_shift_s * fs)))
    seg = 1 << int(np.ceil(np.log2(max(64, 2 * lt))))
    if n < 8 * seg:
        return None
    o = np.asarray(onsets, np.int64) - lead
    o = o[(o - sh >= 0) & (o + lt + sh <= n)]
    if o.size < 5:
        return None
    ys = y[: n // seg * seg].reshape(-1, seg)
    en = np.einsum("ij,ij->i", ys, ys)
    quiet = np.flatnonzero(en <= np.quantile(en, 0.3)) * seg  # (starts of the quiet segments)
    hw = _whitening_fir(y, quiet, seg, fir_segments * seg)
    h = hw.size // 2
    # the loudest landings by their whitened energy, among the loudest twice as many
    # by their band-passed energy; the whitened trace about each, far enough for the
    # alignment's shifts
    if o.size > 2 * max_landings:
        w = np.lib.stride_tricks.sliding_window_view(y, lt)[o]
        raw = np.einsum("ij,ij->i", w, w)
        o = o[np.sort(np.argsort(raw)[::-1][:2 * max_landings])]
    pad = rounds * sh
    yw = correlate_windows(y, o - pad - h, lt + 2 * pad, hw)
    energy = np.einsum("ij,ij->i", yw[:, pad:pad + lt], yw[:, pad:pad + lt])
    pick = np.argsort(energy)[::-1][:max_landings]
    o, yw = o[pick], yw[pick]
    pos = np.full(o.size, pad)
    rows = np.arange(o.size)[:, None]
    lags = np.arange(-sh, sh + 1)
    nfft = _fast_length(yw.shape[1])
    spec = np.fft.rfft(yw, nfft, axis=1)
    for _ in range(rounds):
        tpl = np.mean(yw[rows, pos[:, None] + np.arange(lt)], axis=0)
        # (every row's correlation with the template at every lag, then the lags allowed)
        c = np.fft.irfft(spec * np.conj(np.fft.rfft(tpl, nfft)), nfft, axis=1)
        pos = pos + lags[np.argmax(c[rows, pos[:, None] + lags], axis=1)]
    tpl = np.mean(yw[rows, pos[:, None] + np.arange(lt)], axis=0)
    tpl = tpl / np.sqrt(np.sum(tpl ** 2))
    kernel = np.convolve(hw, tpl)
    if spread_segments is not None and quiet.size > spread_segments:
        quiet = quiet[np.linspace(0, quiet.size - 1, spread_segments).round().astype(np.int64)]
    q = correlate_windows(y, quiet - h, seg, kernel).reshape(-1)
    sigma = 1.4826 * float(np.median(np.abs(q - np.median(q))))
    shift = int(np.median(pos - pad))
    return MatchedFilter(y=y, kernel=kernel, kernel_lead=h,
                         sigma=max(sigma, np.finfo(float).tiny), size=n,
                         lead_samples=lead - shift, landings=int(o.size))
