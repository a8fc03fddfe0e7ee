"""Stage 1, conditioning: the band where the trace's clicks stand above its noise.

Nothing about the clicks is assumed but that they are short and sparse.  The
trace is cut into blocks of contiguous short segments (about 5 ms each,
Hann-windowed; 8 segments make a block of about 40 ms), the blocks spread evenly
over the recording.  Within a block, for each frequency bin, the *lower quartile* of
the periodogram over its segments (scaled to the mean of exponentially distributed
noise) is the part that lasts longer than a click -- white noise, the shaker's hum
at f and its harmonics, mains lines, drift, and a background sound (speech, a door,
a passing vehicle) that fills most of the block -- and the block's *mean* minus that
floor is what the clicks add: sound standing out of a few segments of the block, a
landing's clicks with their ringing and echoes.  A background burst of tens to
hundreds of milliseconds lifts the floor of the blocks it covers and adds excess
only at its edges; clicks add excess in every block they occur in.  Averaged over
the blocks, these give the floor and excess of the band's choice.  The detection band
``[low_hz, high_hz]`` is the contiguous run of bins that maximises an energy
detector's deflection, ``sum(excess) / sqrt(sum(floor**2))``: bins holding a strong
line or a long background sound add to the floor's square sum and stay out, bins
where clicks add power come in.

The band is realised as a 4th-order Butterworth high-pass at
``low_hz`` (the hum, its harmonics and DC fall by 80 dB a decade below it) and,
unless ``high_hz`` reaches 0.4 of the sample rate, a 2nd-order Butterworth low-pass
at ``high_hz``.

The lower corner is never below ``min_low_hz`` (default 300 Hz: above the drive's
low harmonics and the mains fundamental whatever the training finds).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from beadcol.common.errors import ParameterError

__all__ = ["Band", "learn_band", "butterworth_sos", "noise_statistics"]

SEGMENTS, SEGMENT_S, BLOCK = 384, 5e-3, 8
"""Training segments (in blocks spread evenly over the trace; fewer if it is short), their
length (s; rounded to a power of two of samples, 64-2048), segments per block: sound
lasting more than about three quarters of a block (30 ms) counts as floor, not clicks."""
N_IMPULSE = 4096
"""Samples of the impulse response whose autocorrelation :func:`noise_statistics` takes."""


def _section(kind: str, fc_hz: float, fs_hz: float, q: float) -> np.ndarray:
    """One bilinear-transformed (pre-warped) 2nd-order section, scipy's sos layout."""
    k = math.tan(math.pi * fc_hz / fs_hz)
    norm = 1.0 / (1.0 + k / q + k * k)
    a1, a2 = 2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm
    if kind == "hp":
        return np.array([norm, -2.0 * norm, norm, 1.0, a1, a2])
    b0 = k * k * norm
    return np.array([b0, 2.0 * b0, b0, 1.0, a1, a2])


def butterworth_sos(sample_rate_hz: float, low_hz: float | None, high_hz: float | None,
                    *, high_pass_order: int = 4) -> np.ndarray:
    """Second-order sections of a Butterworth high-pass at ``low_hz`` (order 2 or 4)
    followed by a 2nd-order low-pass at ``high_hz``; either may be None.

    Returns an array of shape (m, 6) in ``scipy.signal.sosfilt``'s layout; its
    response equals ``scipy.signal.butter``'s of the same order and corner
    (bilinear transform with pre-warping), tested.
    """
    qs = {2: (math.sqrt(0.5),), 4: (1.0 / (2 * math.cos(math.pi / 8)),
                                     1.0 / (2 * math.cos(3 * math.pi / 8)))}
    rows = []
    for kind, fc, order in (("hp", low_hz, high_pass_order), ("lp", high_hz, 2)):
        if fc is None:
            continue
        if order not in qs:
            raise ParameterError(f"{kind} order: expected 2 or 4, got {order!r}")
        if not 0 < fc < 0.5 * sample_rate_hz:
            raise ParameterError(f"corner {fc!r} Hz: expected 0 < corner < "
                                 f"{0.5 * sample_rate_hz:g} Hz (half the sample rate)")
        rows += [_section(kind, fc, sample_rate_hz, q) for q in qs[order]]
    if not rows:
        raise ParameterError("butterworth_sos: give low_hz, high_hz or both")
    return np.array(rows)


@dataclass(frozen=True)
class Band:
    """The detection band learned from a trace (:func:`learn_band`).

    Attributes
    ----------
    low_hz, high_hz : float
        Corners (Hz); ``high_hz`` is None when no low-pass is applied.
    sos : ndarray, shape (m, 6)
        The band-pass as second-order sections.
    sample_rate_hz : float
    freqs_hz : ndarray, shape (B,)
        Bin centres of the training spectra.
    floor_psd : ndarray, shape (B,)
        The trace's noise per bin: the median periodogram over all segments / ln 2
        (the mean of exponentially distributed noise).
    excess_psd : ndarray, shape (B,)
        Power the sparse sounds add per bin (mean periodogram minus ``floor_psd``).
        The band itself is chosen on the block-local floor and excess (module
        docstring), which leave long background sounds out.
    segments : int
        Training segments used (a whole number of blocks).
    min_low_hz : float
        The lowest lower corner the training allowed (Hz): the bottom of the range
        where the clicks' own spectra are read (:func:`.classify.click_features`).
    learned : bool
        False when the training found no excess power (a trace without clicks): the
        band is then the default ``[max(min_low_hz, 1 kHz), 0.4 fs]``.
    """

    low_hz: float
    high_hz: float | None
    sos: np.ndarray = field(repr=False)
    sample_rate_hz: float
    freqs_hz: np.ndarray = field(repr=False)
    floor_psd: np.ndarray = field(repr=False)
    excess_psd: np.ndarray = field(repr=False)
    segments: int
    learned: bool
    min_low_hz: float = 300.0

    def summary(self) -> str:
        hi = f"{self.high_hz:.0f}" if self.high_hz is not None else "-"
        return (f"band {self.low_hz:.0f}-{hi} Hz ({'learned from' if self.learned else 'default, no excess in'}"
                f" {self.segments} segments)")


def _expected_order_statistic(n: int, r: int) -> float:
    """Expected ``r``-th smallest of ``n`` iid unit-mean exponential variables,
    ``sum_{i=n-r+1}^{n} 1/i`` (Renyi's representation)."""
    return sum(1.0 / i for i in range(n - r + 1, n + 1))


def _rth_smallest(a: np.ndarray, r: int) -> np.ndarray:
    """The ``r``-th smallest of ``a`` along its axis 1 (shape (n, K, B) -> (n, B)): the
    ``r`` smallest kept in order while the ``K`` slices are merged in, elementwise
    (``numpy.partition(a, r - 1, axis=1)[:, r - 1]`` without its per-row cost)."""
    low = [np.full(a[:, 0].shape, np.inf) for _ in range(r)]
    for k in range(a.shape[1]):
        v = a[:, k]
        for i in range(r):
            lo = np.minimum(low[i], v)
            v = np.maximum(low[i], v)
            low[i] = lo
    return low[r - 1]


def _median_rows(a: np.ndarray) -> np.ndarray:
    """``numpy.median(a, axis=1)`` from a sort of each row (numpy's sort is vectorised;
    its selection, per row, is several times slower here); the same values."""
    s = np.sort(a, axis=1)
    n = s.shape[1]
    return s[:, n // 2] if n % 2 else (s[:, n // 2 - 1] + s[:, n // 2]) / 2


def learn_band(x: np.ndarray, sample_rate_hz: float, *, min_low_hz: float = 300.0) -> Band:
    """Learn the detection band of a microphone trace (see the module docstring).

    Parameters
    ----------
    x : ndarray, shape (n,)
        Microphone samples (any unit).
    sample_rate_hz : float
    min_low_hz : float
        Lowest allowed lower corner (Hz).

    Returns
    -------
    Band
    """
    fs = float(sample_rate_hz)
    if not 0 < min_low_hz < 0.3 * fs:
        raise ParameterError(f"min_low_hz: expected 0 < min_low_hz < {0.3 * fs:g} Hz, got "
                             f"{min_low_hz!r}")
    x = np.asarray(x, dtype=np.float64)
    L = int(2 ** np.clip(round(math.log2(max(SEGMENT_S * fs, 2.0))), 6, 11))
    n_seg = int(min(SEGMENTS, x.size // L))
    if n_seg < 8:
        raise ParameterError(f"x: {x.size} samples hold fewer than 8 training segments of {L}")
    K = int(min(BLOCK, n_seg))
    n_blk = n_seg // K
    n_seg = n_blk * K
    first = np.linspace(0, x.size - K * L, n_blk).astype(np.int64)
    # each block's K segments are contiguous: one slice copied per block
    seg = np.concatenate([x[a: a + K * L] for a in first]).reshape(n_seg, L)
    seg -= seg.mean(axis=1, keepdims=True)
    win = np.hanning(L)
    p = np.abs(np.fft.rfft(seg * win, axis=1)) ** 2 / (fs * np.sum(win ** 2))
    freqs = np.fft.rfftfreq(L, 1.0 / fs)
    B = freqs.size
    # per block and bin: the lower quartile over the block's K segments -> rows (n_blk * B, K)
    r = max(1, K // 4)  # the lower quartile
    q = _rth_smallest(p.reshape(n_blk, K, B), r)
    short_floor = (q / _expected_order_statistic(K, r)).mean(axis=0)
    mean_p = p.mean(axis=0)
    short_excess = np.maximum(mean_p - short_floor, 0.0)
    # the whole trace's noise per bin (what the click features subtract): the median
    floor = _median_rows(p.T) / math.log(2.0)
    excess = np.maximum(mean_p - floor, 0.0)
    k_lo = int(np.searchsorted(freqs, min_low_hz))
    k_hi = int(np.searchsorted(freqs, 0.45 * fs, side="right"))
    e, f2 = short_excess[k_lo:k_hi], short_floor[k_lo:k_hi] ** 2
    ce, cf = np.concatenate([[0.0], np.cumsum(e)]), np.concatenate([[0.0], np.cumsum(f2)])
    # deflection of every contiguous band [i, j): sum(e) / sqrt(sum(floor^2))
    i, j = np.triu_indices(e.size + 1, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        score = (ce[j] - ce[i]) / np.sqrt(cf[j] - cf[i])
    score = np.where(np.isfinite(score), score, -np.inf)
    best = int(np.argmax(score))
    # no excess worth the name: a trace without clicks, or a white one
    learned = bool(score[best] > 0 and ce[-1] > 1e-3 * cf[-1] ** 0.5)
    df = freqs[1] - freqs[0]
    if learned:
        lo = max(min_low_hz, (freqs[k_lo + i[best]] - 0.5 * df) / 1.25)
        hi = (freqs[k_lo + j[best] - 1] + 0.5 * df) * 1.25
    else:
        lo, hi = max(min_low_hz, 1000.0), 0.4 * fs
    high = hi if hi < 0.4 * fs else None
    return Band(low_hz=float(lo), high_hz=None if high is None else float(high),
                sos=butterworth_sos(fs, lo, high), sample_rate_hz=fs, freqs_hz=freqs,
                floor_psd=floor, excess_psd=excess, segments=n_seg, learned=learned,
                min_low_hz=float(min_low_hz))


def noise_statistics(sos: np.ndarray, window_samples: int, *, engine: str = "auto"
                     ) -> tuple[float, float]:
    """White noise through ``sos``: its power gain and the shape of its window energy.

    Returns ``(gain, k)``: the filtered noise has ``gain`` times the input's variance,
    and the sum of ``window_samples`` squared filtered samples is close to a Gamma
    variable of shape ``k = N**2 / (2 sum_{|m|<N} (N-|m|) rho(m)**2)`` (its exact
    mean and variance; ``rho`` the filter's normalised autocorrelation), e.g. ``N/2``
    for unfiltered white noise.  The filter's autocorrelation is computed once per
    filter (the detection asks for two windows of one band).
    """
    sos = np.ascontiguousarray(sos, dtype=np.float64)
    gain, r = _autocorrelation(sos.tobytes(), sos.shape[0], N_IMPULSE, engine)
    N = int(window_samples)
    m = np.arange(1, min(N, N_IMPULSE))
    s = N * r[0] ** 2 + 2.0 * np.sum((N - m) * r[m] ** 2)
    return gain, float(N * N / (2.0 * s))


@functools.lru_cache(maxsize=16)
def _autocorrelation(sos_bytes: bytes, sections: int, n_impulse: int, engine: str
                     ) -> tuple[float, np.ndarray]:
    """Power gain of the sections (``sos_bytes``, float64, ``sections`` x 6) and their
    impulse response's normalised autocorrelation ``rho(m)``, ``m = 0 .. n_impulse - 1``
    (read-only)."""
    from beadcol.acoustics._kernels import kernels
    sos = np.frombuffer(sos_bytes, dtype=np.float64).reshape(sections, 6)
    imp = np.zeros(n_impulse)
    imp[0] = 1.0
    h, h2 = np.empty(n_impulse), np.empty(n_impulse)
    kernels(engine).band_energy(np.ascontiguousarray(sos), imp, 0.0, 0, 1, h, h2)
    gain = float(h @ h)
    spec = np.fft.rfft(h, 2 * n_impulse)
    r = np.fft.irfft(np.abs(spec) ** 2)[:n_impulse] / gain  # rho(m), m >= 0
    r.flags.writeable = False
    return gain, r
