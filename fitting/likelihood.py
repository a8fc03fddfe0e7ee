"""The Gaussian synthetic likelihood of recordings given emulated simulations.

For each recording, with its summary vector ``s`` and covariance ``Sigma_obs`` (block
estimate of the time average), and the emulator's mean ``mu(theta)`` and covariance of that
mean ``Sigma_sim(theta)``::

    r = s - mu(theta),   chi2(theta) = r^T (Sigma_obs + Sigma_sim(theta))^-1 r

summed over recordings.  Because ``Sigma_sim`` depends on theta the log-likelihood also has
``-1/2 log det(Sigma_obs + Sigma_sim)``; the posterior (flat prior over the design range)
is ``exp(-(chi2 + log det) / 2)`` -- with the covariance's estimation error taken into
account, see :func:`deviance_terms` -- normalised on a dense grid, and eps is read off it: the
median and the central 68 % and 95 % intervals (the 1-sigma error is half the 68 % width).
"""
from __future__ import annotations

import numpy as np

__all__ = ["chi2_terms", "deviance_terms", "posterior_1d", "posterior_2d", "profile_interval"]


def chi2_terms(value: np.ndarray, cov_obs: np.ndarray, mean: np.ndarray,
               sigma_sim: np.ndarray, logdet_cov: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """chi2 and log det of one recording on a grid.

    Parameters
    ----------
    value : (K,), cov_obs : (K, K)
    mean : (G, K), sigma_sim : (G, K, K)
    logdet_cov : (G, K, K), optional
        The covariance whose log det is returned (default ``cov_obs + sigma_sim``, the one
        in chi2).

    Returns
    -------
    chi2 : (G,), logdet : (G,)
    """
    S = cov_obs[None, :, :] + sigma_sim
    r = value[None, :] - mean
    L = np.linalg.cholesky(S + 1e-300 * np.eye(S.shape[-1]))
    y = np.linalg.solve(L, r[..., None])[..., 0]
    chi2 = np.einsum("gk,gk->g", y, y)
    if logdet_cov is not None:
        L = np.linalg.cholesky(logdet_cov + 1e-300 * np.eye(S.shape[-1]))
    logdet = 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
    return chi2, logdet


def deviance_terms(chi2: np.ndarray, logdet: np.ndarray, n_blocks: int | None) -> np.ndarray:
    """-2 log L of one recording, its covariance estimated from ``n_blocks`` blocks.

    Sigma_obs is itself an estimate, from the scatter of a handful of block means; plugging
    it into a Gaussian treats it as exact.  Marginalising the unknown covariance over its
    Wishart sampling distribution (Sellentin & Heavens, MNRAS 456, L132, 2016) turns the
    Gaussian into a multivariate t (the fit's ``likelihood='t'``; its default is the
    Gaussian, see :class:`beadcol.fitting.fit.FitSettings` for the measured coverage)::

        -2 log L = n log(1 + chi2 / (n - 1)) + log det Sigma

    with ``n`` the number of blocks; ``None`` (or n > 10^6) gives the Gaussian,
    ``chi2 + log det Sigma``.
    """
    if n_blocks is None or n_blocks > 1e6:
        return chi2 + logdet
    n = float(max(n_blocks, 2))
    return n * np.log1p(chi2 / (n - 1.0)) + logdet


def _quantiles(x: np.ndarray, p: np.ndarray, qs) -> list[float]:
    c = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(x))])
    c /= c[-1]
    return [float(np.interp(q, c, x)) for q in qs]


def posterior_1d(grid: np.ndarray, deviance: np.ndarray) -> dict:
    """The normalised posterior on a 1-D grid and what is read off it.

    Parameters
    ----------
    grid : (G,) increasing
    deviance : (G,) chi2 + log det (any offset)

    Returns
    -------
    dict: ``posterior`` (G,) density, ``median``, ``map``, ``lo68``, ``hi68``, ``lo95``,
    ``hi95`` (central intervals), ``err`` (half the central 68 % width), ``mean``, ``sd``,
    ``hpd_lo68``, ``hpd_hi68``, ``hpd_lo95``, ``hpd_hi95`` (the highest-density regions'
    extent).
    """
    d = deviance - np.nanmin(deviance)
    p = np.exp(-0.5 * np.where(np.isfinite(d), d, np.inf))
    norm = np.trapezoid(p, grid) if hasattr(np, "trapezoid") else np.trapz(p, grid)
    p = p / norm
    lo95, lo68, med, hi68, hi95 = _quantiles(grid, p, (0.025, 0.16, 0.5, 0.84, 0.975))
    w = p * np.gradient(grid)
    w = w / w.sum()
    hpd = {}
    order = np.argsort(p)[::-1]
    csum = np.cumsum(w[order])
    for mass, name in ((0.68, "68"), (0.95, "95")):
        sel = order[:int(np.searchsorted(csum, mass)) + 1]
        hpd["hpd_lo" + name], hpd["hpd_hi" + name] = float(grid[sel].min()), float(grid[sel].max())
    mean = float((w * grid).sum())
    sd = float(np.sqrt((w * (grid - mean) ** 2).sum()))
    return {"posterior": p, "median": med, "map": float(grid[np.argmin(d)]), "lo68": lo68,
            "hi68": hi68, "lo95": lo95, "hi95": hi95, "err": 0.5 * (hi68 - lo68),
            "mean": mean, "sd": sd, **hpd}


def posterior_2d(g1: np.ndarray, g2: np.ndarray, deviance: np.ndarray) -> dict:
    """The posterior on a 2-D grid (deviance shape (len(g1), len(g2))): both marginals
    (as :func:`posterior_1d`) and the correlation of the two parameters."""
    d = deviance - np.nanmin(deviance)
    p = np.exp(-0.5 * np.where(np.isfinite(d), d, np.inf))
    w = p * np.gradient(g1)[:, None] * np.gradient(g2)[None, :]
    w = w / w.sum()
    m1 = w.sum(axis=1) / np.gradient(g1)
    m2 = w.sum(axis=0) / np.gradient(g2)
    a = posterior_1d(g1, -2 * np.log(np.maximum(m1, 1e-300)))
    b = posterior_1d(g2, -2 * np.log(np.maximum(m2, 1e-300)))
    x1, x2 = np.meshgrid(g1, g2, indexing="ij")
    mu1, mu2 = (w * x1).sum(), (w * x2).sum()
    c11 = (w * (x1 - mu1) ** 2).sum()
    c22 = (w * (x2 - mu2) ** 2).sum()
    c12 = (w * (x1 - mu1) * (x2 - mu2)).sum()
    corr = float(c12 / np.sqrt(c11 * c22)) if c11 > 0 and c22 > 0 else float("nan")
    return {"first": a, "second": b, "correlation": corr, "posterior": p / p.sum()}


def profile_interval(g2: np.ndarray, deviance: np.ndarray, delta: float) -> tuple[float, float]:
    """The profile-likelihood interval of the second parameter of a 2-D grid.

    The profile deviance ``min over the first parameter of deviance(., g2)`` is the
    deviance along the ridge's crest; the interval is the extent of the ``g2`` where it is
    within ``delta`` of its minimum (1 for 68 %, 3.84 for 95 %, one parameter).  Unlike the
    marginal, it does not depend on how long the ridge runs inside the prior box.

    Parameters
    ----------
    g2 : (G2,) increasing
    deviance : (G1, G2)
    delta : float

    Returns
    -------
    (low, high) : float
    """
    prof = np.nanmin(deviance, axis=0)
    keep = prof - np.nanmin(prof) <= delta
    return float(g2[keep].min()), float(g2[keep].max())
