"""Summary vectors of a recording or a simulation, and their block-estimated covariance.

A fit compares the recording with the simulation through a short vector of summaries per
run, computed by the *same* function from the recording's per-frame heights (or per-flight
times) and from the simulation's sampled trajectory (or flights):

* video (``kind='video'``): ``h_cm_mm`` (the centre of mass above the plate's mean surface)
  and the mean number of beads in ``K`` height bins (the density profile rho(z) integrated
  over each bin); the top bin is left out because the counts add up to N;
* audio (``kind='audio'``): the mean and the standard deviation of ``T_fl`` in drive periods
  (the standard deviation measures the spread of the branches of a period-n state).

Frames and flights are correlated in time (the column's motion decorrelates over tens of
frames), so the covariance of a time average is estimated from the means of contiguous
blocks longer than that correlation (:func:`block_covariance`), never from the per-frame
scatter divided by the number of frames.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from beadcol.common.errors import InputError, ParameterError

__all__ = ["VideoSummaryDef", "AudioSummaryDef", "video_frame_summaries",
           "audio_flight_summaries", "block_covariance", "integrated_time", "video_bins"]

#: Bins of the video summary: at most this many; fewer when the recording is short.
MAX_VIDEO_BINS = 6
#: Blocks of a block estimate: at least this many (else the summary has fewer components).
MIN_BLOCKS = 8


@dataclass(frozen=True)
class VideoSummaryDef:
    """How a video's per-frame heights become a summary vector.

    Attributes
    ----------
    edges_mm : tuple of float
        Inner bin edges (mm above the plate's mean surface); the bins are
        ``(-inf, e0], (e0, e1], ..., (e_last, inf)`` and the top one is left out.
    """

    edges_mm: tuple

    @property
    def labels(self) -> list[str]:
        e = self.edges_mm
        lab = ["h_cm_mm"]
        lo = "-inf"
        for x in e:
            lab.append(f"beads_z_{lo}_{x:.4g}_mm")
            lo = f"{x:.4g}"
        return lab

    @property
    def size(self) -> int:
        return 1 + len(self.edges_mm)


@dataclass(frozen=True)
class AudioSummaryDef:
    """The audio summary: mean and standard deviation of ``T_fl`` (drive periods)."""

    labels: tuple = ("t_fl_mean_periods", "t_fl_std_periods")

    @property
    def size(self) -> int:
        return 2


def video_bins(heights_mm: np.ndarray, n_bins: int) -> tuple:
    """Inner bin edges holding about equal shares of the beads (quantiles of all heights).

    Parameters
    ----------
    heights_mm : ndarray, shape (T, N)
        Per-frame bead heights (mm); NaN rows are ignored.
    n_bins : int
        Number of bins (>= 1); ``n_bins - 1`` inner edges are returned.
    """
    z = np.asarray(heights_mm, float)
    z = z[np.isfinite(z)]
    if z.size == 0:
        raise InputError("no finite bead heights to place the profile's bins")
    if n_bins <= 1:
        return ()
    q = np.quantile(z, np.arange(1, n_bins) / n_bins)
    q = np.unique(np.round(q, 3))
    return tuple(float(x) for x in q)


def video_frame_summaries(heights_mm: np.ndarray, sdef: VideoSummaryDef) -> np.ndarray:
    """Per-frame summaries: ``h`` (mean bead height) and the bead counts per bin.

    Parameters
    ----------
    heights_mm : ndarray, shape (T, N)
        Bead heights per frame (mm); frames with a NaN are dropped.
    sdef : VideoSummaryDef

    Returns
    -------
    ndarray, shape (T_ok, 1 + len(edges))
    """
    z = np.asarray(heights_mm, float)
    ok = np.all(np.isfinite(z), axis=1)
    z = z[ok]
    out = np.empty((z.shape[0], sdef.size))
    out[:, 0] = z.mean(axis=1)
    idx = np.searchsorted(np.asarray(sdef.edges_mm, float), z, side="left")  # bin of each bead
    for k in range(len(sdef.edges_mm)):
        out[:, 1 + k] = (idx == k).sum(axis=1)
    return out


def audio_flight_summaries(flight_times_s: np.ndarray, frequency_hz: float) -> np.ndarray:
    """Per-flight values ``x = T_fl f`` and ``x**2`` (the block means give mean and spread)."""
    x = np.asarray(flight_times_s, float) * frequency_hz
    x = x[np.isfinite(x)]
    return np.column_stack([x, x * x])


def integrated_time(x: np.ndarray, c: float = 5.0) -> float:
    """Integrated autocorrelation time of a series (in samples; Sokal's automatic window).

    ``tau = 1 + 2 sum_{t=1}^{W} rho(t)`` with the smallest window ``W >= c tau(W)``; 1 for
    uncorrelated samples.  A constant series has tau = 1.
    """
    x = np.asarray(x, float)
    n = x.size
    if n < 4:
        return 1.0
    x = x - x.mean()
    v = float(x @ x) / n
    if v <= 0:
        return 1.0
    m = 1 << int(math.ceil(math.log2(2 * n)))
    f = np.fft.rfft(x, m)
    acf = np.fft.irfft(f * np.conj(f), m)[:n] / (n * v)
    tau = 1.0
    for w in range(1, n):
        tau = 1.0 + 2.0 * float(acf[1:w + 1].sum())
        if w >= c * tau:
            break
    return max(tau, 1.0)


def block_covariance(per_sample: np.ndarray, *, block: int | None = None,
                     reduce: str = "mean") -> tuple[np.ndarray, np.ndarray, int]:
    """The time average of per-sample summaries and its covariance, from block means.

    The series is cut into contiguous blocks of ``block`` samples (default: 4 integrated
    autocorrelation times of the slowest component, at least 5 samples, and at most a
    ``1/MIN_BLOCKS`` of the series); the covariance of the mean is the covariance of the
    block values divided by the number of blocks.  Blocks much longer than the correlation
    time are nearly independent, which is what makes the estimate unbiased for correlated
    frames.

    Parameters
    ----------
    per_sample : ndarray, shape (T, K)
    block : int, optional
    reduce : {'mean', 'audio'}
        ``'mean'``: the summary is the mean of each column.  ``'audio'``: columns are
        ``x, x**2`` and the summary is ``(mean x, std x)`` (each block's value computed
        from its own moments, the whole series' from all samples).

    Returns
    -------
    value : ndarray, shape (K,)
    cov : ndarray, shape (K, K)
    n_blocks : int
    """
    s = np.asarray(per_sample, float)
    n = s.shape[0]
    if n < 2 * MIN_BLOCKS:
        raise InputError(f"{n} samples: too few for a block estimate (need >= {2 * MIN_BLOCKS})")
    if block is None:
        tau = max(integrated_time(s[:, j]) for j in range(min(s.shape[1], 2)))
        block = int(min(max(5, math.ceil(4 * tau)), n // MIN_BLOCKS))
    block = max(1, int(block))
    nb = n // block
    if nb < 2:
        raise ParameterError(f"block: {block} samples leaves {nb} block(s); need >= 2")
    b = s[:nb * block].reshape(nb, block, -1).mean(axis=1)

    def finish(m):
        if reduce == "mean":
            return m
        mean = m[..., 0]
        var = np.maximum(m[..., 1] - mean ** 2, 0.0)
        return np.stack([mean, np.sqrt(var)], axis=-1)

    if reduce not in ("mean", "audio"):
        raise ParameterError(f"reduce: expected 'mean' or 'audio', got {reduce!r}")
    value = finish(s.mean(axis=0))
    bv = finish(b)
    cov = np.atleast_2d(np.cov(bv, rowvar=False, ddof=1)) / nb
    return value, cov, nb
