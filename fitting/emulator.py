"""A smooth emulator of the simulation's summaries over the restitution coefficient(s).

Why an emulator.  The column is chaotic: two runs at the same eps from different seeds
give different time averages, and a run's average at eps and at eps + 0.001 differ by that
noise rather than by the response (``beadcol bench fit`` shows h_cm against eps jumping by
more than its trend over 0.01).  Finite differences of single runs, and least squares
over ``simulate`` calls, therefore fail.  What is smooth is the *mean* of a summary over
seeds, mu(eps), and its covariance over seeds.  Both are estimated from a design of eps
values, each simulated with several seeds, by local regression:

* the mean: local quadratic regression in ``u = -log(1 - eps)`` (and in eps_plate's u)
  (the response h_cm - h_cm0 ~ 1/X ~ 1/(1 - eps) is smooth in u), Gaussian kernel weights
  with a bandwidth adapted to the design's local spacing (a multiple of the distance to the
  k-th nearest design point, the multiple chosen by leave-one-out cross-validation), each
  design point weighted by its number of replicates;
* the covariance of one run, C(eps): the replicates' sample covariances, kernel-averaged;
* the emulator's own error: it is a linear smoother, mu(eps) = sum_j l_j(eps) ybar_j, so
  ``Var mu(eps) = sum_j l_j^2 C(eps_j) / R_j`` exactly -- the Sigma_sim of the synthetic
  likelihood; and a lack-of-fit variance from the leave-one-out residuals beyond what the
  replicate noise explains (where the response has a kink, as where the column locks into
  a periodic state, the smoother cannot follow and says so through this term).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from beadcol.common.errors import ParameterError

__all__ = ["Emulator", "to_u", "from_u"]

_FACTORS = (0.5, 0.7, 1.0, 1.5, 2.2)
#: Degrees of freedom (replicates - 1, summed over design points) per summary component
#: that the run-to-run covariance's window must hold (:meth:`Emulator._run_cov`).
COV_DOF_PER_COMPONENT = 6


def to_u(theta: np.ndarray) -> np.ndarray:
    """The emulator's coordinate ``u = -log(1 - theta)`` (theta in [0, 1))."""
    return -np.log1p(-np.asarray(theta, float))


def from_u(u: np.ndarray) -> np.ndarray:
    return -np.expm1(-np.asarray(u, float))


def _basis(du: np.ndarray) -> np.ndarray:
    """Local polynomial basis; du shape (..., d)."""
    d = du.shape[-1]
    one = np.ones(du.shape[:-1] + (1,))
    if d == 1:
        return np.concatenate([one, du, du ** 2], axis=-1)
    cross = du[..., :1] * du[..., 1:2]
    return np.concatenate([one, du, du ** 2, cross], axis=-1)


@dataclass
class _Fit:
    factor: float
    k: int


class Emulator:
    """Local-regression emulator of summary means and covariances over parameters.

    Parameters
    ----------
    theta : ndarray, shape (M, d)
        Design points (eps, or eps and eps_plate), each in [0, 1).
    replicates : list of ndarray, shape (R_j, K)
        The summary vectors of each design point's replicate runs (R_j >= 1; design points
        with a NaN summary are dropped).
    extra : list of ndarray, shape (K, K), optional
        A further covariance per design point, kernel-averaged like the run covariance
        and returned by :meth:`predict` as ``extra`` (made positive semi-definite).
    """

    def __init__(self, theta: np.ndarray, replicates: list, extra: list | None = None):
        theta = np.atleast_2d(np.asarray(theta, float))
        if theta.shape[0] != len(replicates):
            raise ParameterError(f"theta: {theta.shape[0]} design points but "
                                 f"{len(replicates)} replicate sets")
        keep = [j for j, r in enumerate(replicates)
                if np.asarray(r).size and np.all(np.isfinite(np.asarray(r, float)))]
        theta = theta[keep]
        reps = [np.atleast_2d(np.asarray(replicates[j], float)) for j in keep]
        self.extra = None if extra is None else np.array([np.asarray(extra[j], float)
                                                          for j in keep])
        self.theta = theta
        self.u = to_u(theta)
        self.d = theta.shape[1]
        self.K = reps[0].shape[1]
        self.R = np.array([r.shape[0] for r in reps], float)
        self.ybar = np.array([r.mean(axis=0) for r in reps])
        self.nbasis = 3 if self.d == 1 else 6
        if theta.shape[0] < self.nbasis + 2:
            raise ParameterError(f"design: {theta.shape[0]} usable points; need >= "
                                 f"{self.nbasis + 2}")
        span = self.u.max(axis=0) - self.u.min(axis=0)
        self.scale = np.where(span > 0, span, 1.0)
        self.z = self.u / self.scale
        # per-point sample covariances (zero with one replicate) and their weights (dof)
        self.S = np.array([np.cov(r, rowvar=False, ddof=1).reshape(self.K, self.K)
                           if r.shape[0] > 1 else np.zeros((self.K, self.K)) for r in reps])
        self.dof = self.R - 1
        if not self.dof.sum() > 0:
            raise ParameterError("design: no design point has two replicates; the run-to-run "
                                 "covariance cannot be estimated")
        self.k = min(self.nbasis + 1, theta.shape[0] - 1)
        self._fit = self._choose_bandwidth()
        self.C_design = self._run_cov(self.z)
        self.lof_design, self.loo_resid = self._lack_of_fit()

    # ------------------------------------------------------------ smoother internals
    def _bandwidth(self, z0: np.ndarray, exclude: int | None = None, factor: float = 1.0):
        dist = np.sqrt(((z0[:, None, :] - self.z[None, :, :]) ** 2).sum(-1))  # (G, M)
        if exclude is not None:
            dist[:, exclude] = np.inf
        kth = np.sort(dist, axis=1)[:, min(self.k, dist.shape[1] - 1)]
        return dist, np.maximum(kth * factor, 1e-9)

    def _weights(self, z0: np.ndarray, exclude: int | None = None, factor: float | None = None):
        """Smoother weights l (G, M): mu(z0) = l @ ybar."""
        f = self._fit.factor if factor is None else factor
        dist, h = self._bandwidth(z0, exclude, f)
        w = np.exp(-0.5 * (dist / h[:, None]) ** 2) * self.R[None, :]
        if exclude is not None:
            w[:, exclude] = 0.0
        du = (self.z[None, :, :] - z0[:, None, :]) / h[:, None, None]  # (G, M, d)
        B = _basis(du)                                                   # (G, M, p)
        BtW = np.swapaxes(B, 1, 2) * w[:, None, :]                       # (G, p, M)
        A = BtW @ B + 1e-10 * np.eye(B.shape[-1])
        e1 = np.zeros(B.shape[-1])
        e1[0] = 1.0
        coef = np.linalg.solve(A, np.broadcast_to(e1, A.shape[:-1])[..., None])[..., 0]
        return np.einsum("gp,gpm->gm", coef, BtW)

    def _run_cov(self, z0: np.ndarray, factor: float | None = None) -> np.ndarray:
        """The run-to-run covariance at z0: the replicates' sample covariances, averaged
        with Gaussian weights over at least :data:`COV_DOF_PER_COMPONENT` x K degrees of
        freedom.

        The likelihood inverts this covariance (through Sigma_sim).  A K x K sample
        covariance with few degrees of freedom has its small eigenvalues biased low, and
        its inverse blows up the directions where the summaries are nearly dependent (h_cm
        is close to a linear combination of the bin counts).  Where a refined design
        clusters its points, a window of a few neighbours held only ~10 degrees of freedom
        for K = 6, Sigma's smallest eigenvalue fell to 3e-5 mm^2 and the fit's error bar
        to 0.0002 (pulls of 4 to 18).  The covariance changes slowly with eps, so
        widening its window until it holds enough degrees of freedom costs little bias.
        """
        f = 1.5 * (self._fit.factor if factor is None else factor)
        dist, h = self._bandwidth(z0, None, f)
        need = COV_DOF_PER_COMPONENT * self.K
        if self.dof.sum() > need:
            order = np.argsort(dist, axis=1)
            cum = np.cumsum(self.dof[order], axis=1)
            at = np.minimum(np.argmax(cum >= need, axis=1), dist.shape[1] - 1)
            reach = np.take_along_axis(dist, order, axis=1)[np.arange(dist.shape[0]), at]
            h = np.maximum(h, reach)
        w = np.exp(-0.5 * (dist / h[:, None]) ** 2) * self.dof[None, :]
        w = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-300)
        return np.einsum("gm,mij->gij", w, self.S)

    def _choose_bandwidth(self) -> _Fit:
        pooled = np.einsum("m,mij->ij", self.dof, self.S) / self.dof.sum()
        var = np.maximum(np.diag(pooled), 1e-30)
        best, best_score = None, np.inf
        for f in _FACTORS:
            score = 0.0
            for j in range(self.z.shape[0]):
                l = self._weights(self.z[j:j + 1], exclude=j, factor=f)
                e = self.ybar[j] - l[0] @ self.ybar
                score += float(np.sum(e ** 2 / (var / self.R[j] + 1e-30 * 0)))
            if score < best_score:
                best, best_score = f, score
        return _Fit(factor=best, k=self.k)

    def _lack_of_fit(self):
        M = self.z.shape[0]
        resid = np.zeros((M, self.K))
        excess = np.zeros((M, self.K))
        for j in range(M):
            l = self._weights(self.z[j:j + 1], exclude=j)[0]
            resid[j] = self.ybar[j] - l @ self.ybar
            expect = np.diag(self.C_design[j]) / self.R[j] + np.einsum(
                "m,mk->k", l ** 2, np.diagonal(self.C_design, axis1=1, axis2=2) / self.R[:, None])
            excess[j] = np.maximum(resid[j] ** 2 - expect, 0.0)
        # a design point on the boundary is extrapolated when left out: its residual measures
        # extrapolation, not the interpolation the grid needs, so it is given the nearest
        # interior point's excess instead
        edge = np.any((self.z == self.z.min(axis=0)) | (self.z == self.z.max(axis=0)), axis=1)
        inner = np.flatnonzero(~edge)
        if inner.size:
            for j in np.flatnonzero(edge):
                near = inner[np.argmin(((self.z[inner] - self.z[j]) ** 2).sum(axis=1))]
                excess[j] = excess[near]
        return excess, resid

    # ------------------------------------------------------------ public
    def predict(self, theta: np.ndarray) -> dict:
        """Mean, its variance and the single-run covariance at parameter points.

        Parameters
        ----------
        theta : ndarray, shape (G, d) or (G,) for d = 1

        Returns
        -------
        dict with ``mean`` (G, K), ``sigma_sim`` (G, K, K): the covariance of the
        emulated mean (replicate noise through the smoother, plus lack of fit on the
        diagonal), ``run_cov`` (G, K, K): the covariance of one simulated run.
        """
        th = np.asarray(theta, float)
        if th.ndim == 1:
            th = th[:, None]
        z0 = to_u(th) / self.scale
        out_mean, out_sig, out_run, out_extra = [], [], [], []
        for s in range(0, z0.shape[0], 512):
            zz = z0[s:s + 512]
            l = self._weights(zz)
            out_mean.append(l @ self.ybar)
            cr = self.C_design / self.R[:, None, None]
            sig = np.einsum("gm,mij->gij", l ** 2, cr)
            # lack of fit, kernel-averaged like the run covariance
            dist, h = self._bandwidth(zz, None, 0.5 * self._fit.factor)
            w = np.exp(-0.5 * (dist / h[:, None]) ** 2)
            w = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-300)
            lof = w @ self.lof_design
            idx = np.arange(self.K)
            sig[:, idx, idx] += lof
            out_sig.append(sig)
            out_run.append(self._run_cov(zz))
            if self.extra is not None:  # as local as the lack of fit: it changes fast in eps
                dist, h = self._bandwidth(zz, None, 0.5 * self._fit.factor)
                w = np.exp(-0.5 * (dist / h[:, None]) ** 2)
                w = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-300)
                e = np.einsum("gm,mij->gij", w, self.extra)
                val, vec = np.linalg.eigh(0.5 * (e + np.swapaxes(e, 1, 2)))
                out_extra.append(np.einsum("gik,gk,gjk->gij", vec, np.maximum(val, 0), vec))
        res = {"mean": np.concatenate(out_mean), "sigma_sim": np.concatenate(out_sig),
               "run_cov": np.concatenate(out_run)}
        if self.extra is not None:
            res["extra"] = np.concatenate(out_extra)
        return res

    @property
    def bandwidth_factor(self) -> float:
        return self._fit.factor
