"""The covariances the likelihood inverts hold enough degrees of freedom for their size.

Two estimates enter chi2 = r^T (Sigma_obs + Sigma_sim)^-1 r: the recording's block
estimate Sigma_obs and the emulator's Sigma_sim, built from the replicates' run-to-run
covariance.  A K x K sample covariance from few degrees of freedom has its small
eigenvalues biased low and an inverse that blows up chi2 in the directions where the
summaries are nearly dependent; on a refined design (points clustered where the posterior
is) both made the fit far too confident.  These tests fail when either estimate is
allowed too few degrees of freedom.
"""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.fitting.emulator import Emulator
from beadcol.fitting.observed import summarise_video_heights, thin_edges
from beadcol.fitting.summaries import video_bins


def _ar_heights(rng, n_frames, phi=0.9, beads=10):
    """Per-frame heights (mm): fixed bead levels + a common and a per-bead AR(1) motion
    (correlation time ~ (1 + phi) / (1 - phi) = 19 frames, as a column's)."""
    base = 3.0 * np.arange(beads) + 1.5
    x = np.zeros((n_frames, beads + 1))
    e = rng.normal(size=(n_frames, beads + 1)) * np.sqrt(1 - phi ** 2)
    x[0] = rng.normal(size=beads + 1)
    for t in range(1, n_frames):
        x[t] = phi * x[t - 1] + e[t]
    return base + 4.0 * x[:, :1] + 1.5 * x[:, 1:]


def test_thin_edges_keeps_the_coarser_quantiles():
    e = (1.0, 2.0, 3.0, 4.0, 5.0)            # 6 bins
    assert thin_edges(e, 6) == e
    assert thin_edges(e, 2) == (3.0,)
    assert thin_edges(e, 3) == (2.0, 4.0)
    assert thin_edges(e, 1) == ()


def test_given_edges_are_thinned_to_what_the_blocks_support():
    rng = np.random.default_rng(4)
    long = _ar_heights(rng, 20000)
    edges = video_bins(long, 6)
    assert len(edges) == 5
    s = summarise_video_heights(_ar_heights(rng, 300), edges_mm=edges)
    own = summarise_video_heights(_ar_heights(np.random.default_rng(5), 300))
    # 300 frames with a 19-frame correlation time: 8 blocks, 2 bins by the recording's rule
    assert s.n_blocks < 12
    assert len(s.value) == len(own.value) <= max(2, s.n_blocks // 4 + 1)
    assert s.details["edges_given_mm"] == list(edges)


def test_chi2_against_the_recordings_own_covariance_is_calibrated():
    # chi2 of a recording's summaries against the true mean, with the covariance the
    # recording estimates for itself, must average about K (the block estimate's own
    # small-sample bias of a few tens of per cent aside), not several times K
    rng = np.random.default_rng(11)
    long = _ar_heights(rng, 100_000)
    edges = video_bins(long, 6)
    truth = {}
    chi2, ks = [], set()  # chi2 per component
    for _ in range(150):
        s = summarise_video_heights(_ar_heights(rng, 300), edges_mm=edges)
        if s.edges_mm not in truth:
            truth[s.edges_mm] = summarise_video_heights(long, edges_mm=s.edges_mm,
                                                        max_bins=len(s.edges_mm) + 1).value
        r = s.value - truth[s.edges_mm]
        chi2.append(float(r @ np.linalg.solve(s.cov, r)) / len(r))
        ks.add(len(r))
    assert np.mean(chi2) < 2.5, (np.mean(chi2), ks)
    assert np.median(chi2) < 1.5, (np.median(chi2), ks)
    assert max(ks) < 6, ks  # 300 frames of this motion do not support 6 components


def test_run_covariance_is_well_conditioned_on_a_clustered_design():
    # a refined design: 12 points over the range and 20 clustered within +-0.003 of the
    # posterior, 3 and 4 replicates; six summaries with one nearly degenerate direction (as
    # h_cm is nearly a linear combination of the bin counts).  The run-to-run covariance the
    # likelihood inverts must not shrink that direction: whitened by the true covariance,
    # its eigenvalues stay near 1 (a window of a few neighbours, ~10 degrees of freedom
    # for 6 components, put the smallest near 0.1 -- chi2 ten times too large there)
    rng = np.random.default_rng(7)
    K = 6
    Q, _ = np.linalg.qr(rng.normal(size=(K, K)))
    L = Q * np.array([1.0, 0.5, 0.3, 0.2, 0.1, 0.003])
    W = np.linalg.inv(L)  # whitening: W C W^T = 1 for the true C
    design = np.concatenate([np.linspace(0.85, 0.99, 12), 0.93 + np.linspace(-0.003, 0.003, 20)])
    reps = np.concatenate([np.full(12, 3), np.full(20, 4)])
    at = np.array([0.9285, 0.9301, 0.932])
    low = []
    for _ in range(20):
        data = [20.0 + 150 * t + rng.normal(size=(r, K)) @ L.T for t, r in zip(design, reps)]
        C = Emulator(design[:, None], data).predict(at)["run_cov"]
        low += [np.linalg.eigvalsh(W @ c @ W.T).min() for c in C]
    assert np.median(low) > 0.4, np.median(low)
