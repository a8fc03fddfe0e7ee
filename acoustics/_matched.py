"""A whitened matched filter for the drive-locked search (:func:`.locked.locked_search`).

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

A branch of landings gets its own filter with the same whitening
(:meth:`MatchedFilter.restack`); its windows are judged together
(:func:`landing_posterior`: each window's chance of holding no landing, from the
mixture over the branch's cycles, with the window maximum's tail over noise from
:func:`window_max_sf`) and taken within a false-landing budget (:func:`take_within`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["MatchedFilter", "matched_filter", "correlate_windows", "window_max_sf",
           "landing_posterior", "take_within"]

_LEAD_S = 0.2e-3
"""The template starts this long (s) before a landing's onset."""
_MAX_LANDINGS = 64
"""The loudest this many landings by whitened energy (among the twice as many loudest in
the band-passed trace) make the template."""
_ROUNDS = 2
"""Alignment rounds: each landing shifted (up to :data:`_MAX_SHIFT_S`) to its best
correlation with the mean of the landings, then averaged again."""
_MAX_SHIFT_S = 0.3e-3
_FIR_SEGMENTS = 4
"""The whitening FIR's length in noise segments (:func:`_segment`)."""
_SPREAD_SEGMENTS = 128
"""The output's spread is measured on this many segments at most, spread evenly over
the quiet (or given noise) segments."""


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
    whitening : ndarray, optional
        The whitening FIR (centre at ``kernel_lead``), for :meth:`restack`.
    template : ndarray, optional
        The unit-norm template in the whitened trace.
    quiet_starts : ndarray of int, optional
        Starts (samples) of the quiet segments the FIR was learned on.
    """

    y: np.ndarray = field(repr=False)
    kernel: np.ndarray = field(repr=False)
    kernel_lead: int
    sigma: float
    size: int
    lead_samples: int
    landings: int
    whitening: np.ndarray | None = field(default=None, repr=False)
    template: np.ndarray | None = field(default=None, repr=False)
    quiet_starts: np.ndarray | None = field(default=None, repr=False)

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

    def peak_values(self, onsets: np.ndarray, half_width_samples: int
                    ) -> tuple[np.ndarray, np.ndarray]:
        """The onset (samples) at the output's peak within ``half_width_samples`` of each
        of ``onsets``, and that peak's output (-inf where no lag lies inside the trace)."""
        return self.nested_peaks(onsets, half_width_samples, half_width_samples)[:2]

    def nested_peaks(self, onsets: np.ndarray, half_width_samples: int, inner_samples: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`peak_values` within ``half_width_samples`` and within ``inner_samples``
        (at most as wide) of each of ``onsets``, from one evaluation of the output:
        ``(onset, peak, inner onset, inner peak)``."""
        o = np.asarray(onsets, np.int64).reshape(-1)
        h, k = int(half_width_samples), min(int(inner_samples), int(half_width_samples))
        if o.size == 0:
            return o.copy(), np.zeros(0), o.copy(), np.zeros(0)
        lo = o - self.lead_samples - h
        z = self.z_windows(lo, 2 * h + 1)
        lag = lo[:, None] + np.arange(2 * h + 1)[None, :]
        z[(lag < 0) | (lag >= self.size)] = -np.inf
        rows = np.arange(o.size)
        j = np.argmax(z, axis=1)
        i = h - k + np.argmax(z[:, h - k:h + k + 1], axis=1)
        return (lo + j + self.lead_samples, z[rows, j], lo + i + self.lead_samples, z[rows, i])

    def peaks(self, onsets: np.ndarray, half_width_samples: int, min_z: float
              ) -> tuple[np.ndarray, np.ndarray]:
        """The onset (samples) at the output's peak within ``half_width_samples`` of each
        of ``onsets``, and whether that peak exceeds ``min_z`` (where not, the onset is
        left).  Lags outside the trace are not searched."""
        o = np.asarray(onsets, np.int64).copy().reshape(-1)
        at, top = self.peak_values(o, half_width_samples)
        ok = top > min_z
        o[ok] = at[ok]
        return o, ok

    @property
    def rate_per_lag(self) -> float:
        """Expected up-crossings of the level 0 per lag by the output over white noise,
        ``sqrt(lambda_2) / (2 pi)`` (Rice), ``lambda_2 = 2 (1 - rho_1)`` from the
        template's autocorrelation at one lag (the output's, in the whitened trace)."""
        if self.template is None:
            return 0.5  # (the lags counted over two)
        t = self.template
        rho1 = float(np.dot(t[:-1], t[1:]) / max(np.dot(t, t), np.finfo(float).tiny))
        return float(np.sqrt(max(2.0 * (1.0 - rho1), 0.0)) / (2.0 * np.pi))

    def restack(self, onsets: np.ndarray, *, length_s: float, sample_rate_hz: float,
                outside: tuple[np.ndarray, np.ndarray] | None = None
                ) -> "MatchedFilter | None":
        """The filter of the landings at ``onsets`` (samples, the onset convention of
        this filter's) with this filter's whitening: their own coherent stack as the
        template (a branch's waveform).  Its output is scaled by its spread over the
        segments that overlap none of the sample ranges ``outside = (lo, hi)`` (the
        noise wherever no click was detected; default: over the quiet segments, the
        least energetic 30 %, whose spread is the lower).  None with fewer than 5
        landings inside the trace or no whitening kept."""
        if self.whitening is None or self.quiet_starts is None:
            return None
        fs = float(sample_rate_hz)
        noise = None
        if outside is not None:
            seg = _segment(length_s, fs)
            n_seg = self.size // seg
            d = np.zeros(n_seg + 1, np.int64)
            lo = np.clip(np.asarray(outside[0], np.int64) // seg, 0, n_seg)
            hi = np.clip((np.asarray(outside[1], np.int64) + seg - 1) // seg, 0, n_seg)
            np.add.at(d, lo, 1)
            np.add.at(d, hi, -1)
            noise = np.flatnonzero(np.cumsum(d)[:n_seg] == 0) * seg
            if noise.size < 8:
                noise = None
        return _stack(self.y, fs, np.asarray(onsets, np.int64), self.whitening,
                      self.quiet_starts, length_s=length_s, noise_starts=noise)


def window_max_sf(u: np.ndarray | float, lags: np.ndarray | int, rate_per_lag: float
                  ) -> np.ndarray:
    """Chance that the output over noise alone (unit normal at each lag, smooth between
    lags) exceeds ``u`` somewhere in a window of ``lags`` lags: its first lag's tail
    plus the expected up-crossings of ``u`` over the rest (Rice's formula,
    ``(lags - 1) rate exp(-u**2 / 2)``), at most 1."""
    u = np.asarray(u, float)
    q = 0.5 * _erfc(u / np.sqrt(2.0))
    up = (np.asarray(lags, float) - 1.0) * float(rate_per_lag) * np.exp(-0.5 * u * u)
    return np.minimum(1.0, q + up)


_erfc = np.vectorize(math.erfc, otypes=[float])


def landing_posterior(z_windows: np.ndarray, lags: np.ndarray, z_landings: np.ndarray,
                      rate_per_lag: float, *, iterations: int = 30) -> np.ndarray:
    """Chance that each searched window of one branch holds no landing, from the whole
    branch (a two-class mixture over its cycles).

    A branch's cycles each hold a landing (chance ``p``), whose output peaks near
    ``N(mu, s)`` -- the branch's amplitude law, ``mu`` and ``s`` the median and the
    1.4826 MAD of the output over every cycle (``z_landings``, the landings already
    found, and ``z_windows``; ``s`` at least 1, the noise's own spread) -- or none,
    the window's largest output over noise alone (density from
    :func:`window_max_sf`).  ``p`` is fitted over the cycles by expectation-maximisation
    (the landings found counted as holding one; Laplace's rule, one cycle of each kind
    added), and each window's chance of holding none is its posterior,
    ``(1 - p) f0(z) / ((1 - p) f0(z) + p f1(z))``.

    Parameters
    ----------
    z_windows : ndarray, shape (K,)
        Largest output within each searched window.
    lags : ndarray of int, shape (K,)
        Lags each window searched.
    z_landings : ndarray
        The output at the branch's landings already found.
    rate_per_lag : float
        :attr:`MatchedFilter.rate_per_lag`.

    Returns
    -------
    ndarray, shape (K,)
        Each window's chance of holding no landing.
    """
    zw = np.asarray(z_windows, float)
    zl = np.asarray(z_landings, float)
    zl = zl[np.isfinite(zl)]
    if zw.size == 0:
        return np.zeros(0)
    ok = np.isfinite(zw)
    allz = np.concatenate([zl, zw[ok]])
    mu = float(np.median(allz))
    s = max(1.0, 1.4826 * float(np.median(np.abs(allz - mu))))
    z = np.where(ok, zw, -10.0)
    f1 = np.exp(-0.5 * ((z - mu) / s) ** 2) / (s * np.sqrt(2 * np.pi))
    m = np.asarray(lags, float)
    # the window maximum's density: -d/du of window_max_sf
    f0 = (np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)
          + (m - 1.0) * float(rate_per_lag) * np.maximum(z, 0.0) * np.exp(-0.5 * z * z))
    f0 = np.maximum(f0, 1e-300)
    p = 0.5
    for _ in range(int(iterations)):
        r = p * f1 / (p * f1 + (1 - p) * f0)
        p = (zl.size + float(np.sum(r)) + 1.0) / (zl.size + zw.size + 2.0)
    return (1 - p) * f0 / ((1 - p) * f0 + p * f1)


def _segment(length_s: float, fs: float) -> int:
    """A noise segment (samples): twice the template's length, rounded up to a power of
    two (64 at least)."""
    lt = max(8, int(round(length_s * fs)))
    return 1 << int(np.ceil(np.log2(max(64, 2 * lt))))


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
                   length_s: float) -> MatchedFilter | None:
    """The whitened matched filter of the landings at ``onsets`` (samples) over ``y``.

    Parameters
    ----------
    y : ndarray, shape (n,)
        The band-passed trace.
    sample_rate_hz : float
    onsets : ndarray of int
        Detected onsets (samples) of the landings found; the loudest
        :data:`_MAX_LANDINGS` make the template, aligned in :data:`_ROUNDS` rounds.
    length_s : float
        Template length (s) from :data:`_LEAD_S` before the onset.

    Returns
    -------
    MatchedFilter or None
        None with fewer than 5 landings inside the trace.
    """
    fs = float(sample_rate_hz)
    y = np.ascontiguousarray(y, dtype=np.float64)
    n = y.size
    lt = max(8, int(round(length_s * fs)))
    lead = int(round(_LEAD_S * fs))
    sh = max(1, int(round(_MAX_SHIFT_S * fs)))
    seg = _segment(length_s, fs)
    if n < 8 * seg:
        return None
    o = np.asarray(onsets, np.int64) - lead
    o = o[(o - sh >= 0) & (o + lt + sh <= n)]
    if o.size < 5:
        return None
    ys = y[: n // seg * seg].reshape(-1, seg)
    en = np.einsum("ij,ij->i", ys, ys)
    quiet = np.flatnonzero(en <= np.quantile(en, 0.3)) * seg  # (starts of the quiet segments)
    hw = _whitening_fir(y, quiet, seg, _FIR_SEGMENTS * seg)
    return _stack(y, fs, np.asarray(onsets, np.int64), hw, quiet, length_s=length_s)


def _stack(y: np.ndarray, fs: float, onsets: np.ndarray, hw: np.ndarray, quiet: np.ndarray,
           *, length_s: float, noise_starts: np.ndarray | None = None
           ) -> MatchedFilter | None:
    """The filter of the landings at ``onsets`` with the whitening FIR ``hw`` (learned on
    the segments starting at ``quiet``): :func:`matched_filter` past its FIR."""
    n = y.size
    lt = max(8, int(round(length_s * fs)))
    lead = int(round(_LEAD_S * fs))
    sh = max(1, int(round(_MAX_SHIFT_S * fs)))
    seg = _segment(length_s, fs)
    o = np.asarray(onsets, np.int64) - lead
    o = o[(o - sh >= 0) & (o + lt + sh <= n)]
    if o.size < 5:
        return None
    h = hw.size // 2
    # the loudest landings by their whitened energy, among the loudest twice as many
    # by their band-passed energy; the whitened trace about each, far enough for the
    # alignment's shifts
    max_landings, rounds = _MAX_LANDINGS, _ROUNDS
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
    spread_at = quiet if noise_starts is None else np.asarray(noise_starts, np.int64)
    if spread_at.size > _SPREAD_SEGMENTS:
        spread_at = spread_at[np.linspace(0, spread_at.size - 1, _SPREAD_SEGMENTS).round()
                              .astype(np.int64)]
    q = correlate_windows(y, spread_at - h, seg, kernel).reshape(-1)
    sigma = 1.4826 * float(np.median(np.abs(q - np.median(q))))
    shift = int(np.median(pos - pad))
    return MatchedFilter(y=y, kernel=kernel, kernel_lead=h,
                         sigma=max(sigma, np.finfo(float).tiny), size=n,
                         lead_samples=lead - shift, landings=int(o.size), whitening=hw,
                         template=tpl, quiet_starts=quiet)


def take_within(p_none: np.ndarray, alpha: float) -> np.ndarray:
    """Which windows to take as holding a landing: in order of their chance of holding
    none (``p_none``), as long as the sum of those chances -- the expected number of
    false landings among the windows taken -- stays within ``alpha``."""
    p = np.asarray(p_none, float)
    order = np.argsort(p, kind="stable")
    out = np.zeros(p.size, bool)
    out[order[np.cumsum(p[order]) <= alpha]] = True
    return out
