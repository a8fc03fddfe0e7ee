"""A whitened matched filter for the drive-locked search (:func:`.detect.locked_search`).

The band-passed trace's noise is coloured (the band's filter, the microphone's
response, a hum's residue): its spectrum is learned from the trace's quiet stretches
(the segments of least energy, which clicks seldom reach) and the trace divided by its
root.  In the whitened trace the landings' mean waveform (their template, from the
landings already found, aligned on one another) is the matched filter; its output
over the noise alone is close to a unit normal, scaled by the output's own spread over
the quiet stretches.
"""
from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

__all__ = ["MatchedFilter", "matched_filter"]


@dataclass
class MatchedFilter:
    """The whitened matched filter's output over a trace (:func:`matched_filter`).

    Attributes
    ----------
    z : ndarray, shape (n,)
        Output in units of its noise spread: ``z[i]`` tests a landing whose template
        starts at sample ``i``.
    template_samples : int
        Length of the template (samples).
    lead_samples : int
        Samples from the template's start to a landing's onset, in the convention of
        the onsets it was built from (``z``'s peak at ``i``: a landing at
        ``i + lead_samples``).
    landings : int
        Landings averaged into the template.
    """

    z: np.ndarray
    template_samples: int
    lead_samples: int
    landings: int

    def threshold(self, alpha: float, trials: float) -> float:
        """The output a noise maximum exceeds with probability ``alpha`` over ``trials``
        independent lags (one-sided normal tail, Bonferroni)."""
        return float(NormalDist().inv_cdf(1.0 - alpha / max(trials, 1.0)))

    def peaks(self, onsets: np.ndarray, half_width_samples: int, min_z: float
              ) -> tuple[np.ndarray, np.ndarray]:
        """The onset (samples) at the output's peak within ``half_width_samples`` of each
        of ``onsets``, and whether that peak exceeds ``min_z`` (where not, the onset is
        left)."""
        o = np.asarray(onsets, np.int64).copy()
        ok = np.zeros(o.size, bool)
        h = int(half_width_samples)
        for i, u in enumerate(o):
            lo, hi = max(0, u - self.lead_samples - h), min(self.z.size, u - self.lead_samples + h + 1)
            if hi > lo:
                j = lo + int(np.argmax(self.z[lo:hi]))
                if self.z[j] > min_z:
                    o[i], ok[i] = j + self.lead_samples, True
        return o, ok

    def refine(self, onsets: np.ndarray, half_width_samples: int, min_z: float) -> np.ndarray:
        """Each onset (samples) moved to the output's peak within ``half_width_samples``
        of it where that peak exceeds ``min_z``; else left."""
        return self.peaks(onsets, half_width_samples, min_z)[0]


def _noise_psd(y: np.ndarray, seg: int) -> tuple[np.ndarray, np.ndarray]:
    """Power spectrum (Hann, ``seg`` samples) of the quieter half of the trace's
    segments, and the mask of those segments' samples."""
    n_seg = y.size // seg
    ys = y[: n_seg * seg].reshape(n_seg, seg)
    en = np.sum(ys ** 2, axis=1)
    quiet = en <= np.quantile(en, 0.3)
    win = np.hanning(seg)
    psd = np.mean(np.abs(np.fft.rfft(ys[quiet] * win, axis=1)) ** 2, axis=0)
    mask = np.zeros(y.size, bool)
    mask[: n_seg * seg] = np.repeat(quiet, seg)
    return psd, mask


def matched_filter(y: np.ndarray, sample_rate_hz: float, onsets: np.ndarray, *,
                   length_s: float, lead_s: float = 0.2e-3, max_landings: int = 64,
                   rounds: int = 2, max_shift_s: float = 0.3e-3) -> MatchedFilter | None:
    """The whitened matched filter of the landings at ``onsets`` (samples) over ``y``.

    Parameters
    ----------
    y : ndarray, shape (n,)
        The band-passed trace.
    sample_rate_hz : float
    onsets : ndarray of int
        Detected onsets (samples) of the landings found; the loudest ``max_landings``
        make the template.
    length_s : float
        Template length (s) from ``lead_s`` before the onset.
    rounds : int
        Alignment rounds: each landing shifted (up to ``max_shift_s``) to its best
        correlation with the mean of the others, then averaged again.

    Returns
    -------
    MatchedFilter or None
        None with fewer than 5 landings inside the trace.
    """
    fs = float(sample_rate_hz)
    n = y.size
    lt = max(8, int(round(length_s * fs)))
    lead = int(round(lead_s * fs))
    sh = max(1, int(round(max_shift_s * fs)))
    seg = 1 << int(np.ceil(np.log2(max(64, 2 * lt))))
    if n < 8 * seg:
        return None
    psd, quiet = _noise_psd(y, seg)
    nfft = 1 << int(np.ceil(np.log2(n + lt)))
    f_seg = np.fft.rfftfreq(seg)
    f_all = np.fft.rfftfreq(nfft)
    p = np.interp(f_all, f_seg, psd)
    p = np.maximum(p, 1e-4 * p.max())
    yw_f = np.fft.rfft(y, nfft) / np.sqrt(p)
    yw = np.fft.irfft(yw_f, nfft)[:n]
    o = np.asarray(onsets, np.int64) - lead
    o = o[(o - sh >= 0) & (o + lt + sh <= n)]
    if o.size < 5:
        return None
    energy = np.array([np.sum(yw[i:i + lt] ** 2) for i in o])
    o = o[np.argsort(energy)[::-1][:max_landings]]
    o_start = o.copy()
    for _ in range(rounds):
        tpl = np.mean([yw[i:i + lt] for i in o], axis=0)
        new = []
        for i in o:
            seg_i = yw[i - sh:i + lt + sh]
            c = np.correlate(seg_i, tpl, mode="valid")
            new.append(i - sh + int(np.argmax(c)))
        o = np.asarray(new)
    tpl = np.mean([yw[i:i + lt] for i in o], axis=0)
    tpl = tpl / np.sqrt(np.sum(tpl ** 2))
    # output at every start sample: correlation of the whitened trace with the template
    c = np.fft.irfft(yw_f * np.conj(np.fft.rfft(tpl, nfft)), nfft)[:n]
    q = c[quiet]
    sigma = 1.4826 * float(np.median(np.abs(q - np.median(q)))) if q.size else float(np.std(c))
    shift = int(np.median(o - o_start))
    return MatchedFilter(z=c / max(sigma, np.finfo(float).tiny), template_samples=lt,
                         lead_samples=lead - shift, landings=int(o.size))
