"""Fit the restitution coefficient(s) of recorded runs: :func:`fit_restitution`.

The method (why each step is there):

1. *Observe.* Each run folder's recordings are reduced to summary vectors with a
   covariance estimated from the recording itself (:mod:`beadcol.fitting.observed`; block
   means, because frames and flights are correlated in time).
2. *Design.* The simulation is chaotic: a single run's time average is a noisy function of
   eps (runs a few 1e-3 apart in eps differ by their noise, not by the trend), so neither
   finite differences nor least squares over single runs converge.  Instead each run's
   conditions are simulated at a design of eps values (and eps_plate), each with several
   seeds, through an executor (local processes or Dask).
3. *Emulate.* The mean over seeds and the run-to-run covariance are smooth in eps; a local
   regression (:class:`beadcol.fitting.emulator.Emulator`) estimates them between design
   points, with the covariance of its own estimate.
4. *Score.* A Gaussian synthetic likelihood (:mod:`beadcol.fitting.likelihood`):
   ``chi2(eps) = r^T (Sigma_obs + Sigma_sim(eps))^-1 r`` summed over the recordings;
   Sigma also holds the part of a short recording's covariance that its own block estimate
   misses, measured on the design's simulations (:func:`_short_record_cov`).
5. *Refine.* New design points are placed where the posterior is not negligible (a
   deviance within :data:`REFINE_DELTA` of its minimum), with more replicates, and the
   emulator is refitted on all points; repeated ``stages`` times.
6. *Read off.* eps is the posterior median on a dense grid; its 1-sigma error half the
   central 68 % interval (the 95 % interval is reported too).
7. *Check.* The best eps is simulated again (fresh seeds) and its observables are reported
   beside the measured ones; chi2/dof is computed with those simulations.

With ``params=('eps', 'eps_plate')`` the design and the emulator are 2-D.  In the fluidized
regime h_cm depends on eps and eps_plate almost only through X (paper Eq. 13), so the
posterior is a ridge: the result reports the correlation and says when the data cannot
separate them.
"""
from __future__ import annotations

import hashlib
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from beadcol.common.errors import InputError, ParameterError, check_finite
from beadcol.fitting.design import SimCache, SimTask, run_tasks
from beadcol.fitting.emulator import Emulator, from_u, to_u
from beadcol.fitting.likelihood import (chi2_terms, deviance_terms, posterior_1d,
                                        posterior_2d, profile_interval)
from beadcol.fitting.observed import ObservedRun, observe_run

__all__ = ["fit_restitution", "fit_observed", "FitResult", "FitSettings", "bound_kind"]

log = logging.getLogger(__name__)

#: Deviance above its minimum beyond which the design is not refined.
REFINE_DELTA = 30.0
#: Share of eps_plate's prior range its 95 % interval must stay under for it to count as
#: identified by the recordings (else the marginal mostly follows the prior box).
IDENTIFIED_SHARE = 0.5
#: eps_plate's range when it is not fitted and nothing else is said: the paper assumes 1
#: for its glass plate without an error; the range reaches down to the steel beads' own
#: rebound value (0.90, paper Sec. II), so that a plate as lossy as a bead is allowed for.
DEFAULT_EPS_PLATE_PRIOR = (0.9, 1.0)
#: Points of eps_plate's prior over which the marginal posterior is averaged, and the
#: posterior quantiles taken of each.
PLATE_PRIOR_POINTS = 41
PLATE_QUANTILES = 2001
#: A side of eps's posterior is flat when the posterior density at the prior range's end
#: is within this factor of its peak: the likelihood ratio of the end to the best value is
#: above the 95 % level (exp(-3.84 / 2), one parameter), so the recordings do not exclude the
#: range's end and the interval's end on that side is the prior's, not the data's.
FLAT_END_RATIO = math.exp(-3.84 / 2.0)
#: The one-sided 95 % bound's likelihood ratio to the best value: exp(-2.706 / 2)
#: (Delta chi2 = 2.706, chi2 with one degree of freedom at 90 %, i.e. 95 % on one side).
ONE_SIDED_RATIO = math.exp(-2.706 / 2.0)
#: Bisection steps that place a one-sided bound's design edge between the last simulated
#: eps the recordings agree with and the first they exclude (:func:`_design_edge`); each
#: halves the bracket in u = -log(1 - eps) at ``refine_replicates`` simulations per run.
EDGE_STEPS = 5
#: A design point is excluded by the recordings when their chi2 against its simulations'
#: mean exceeds chi2's quantile at this level (strict, so that walking along many agreeing
#: points does not stop at one by chance: the bound errs high, the safe side).
EDGE_EXCLUDE_LEVEL = 0.999
#: The share of the grid averaged at each end (and in the peak) for that comparison.
FLAT_END_SHARE = 0.01
#: Points of the dense grid (1-D), per axis (2-D).
GRID_1D = 2001
GRID_2D = 121


@dataclass(frozen=True)
class FitSettings:
    """How much simulation a fit spends, and where.

    Attributes
    ----------
    eps_range : (float, float)
        The prior range of eps (flat prior in eps).
    eps_plate_range : (float, float)
        The prior range of eps_plate (only with ``eps_plate`` fitted).
    eps_plate : float
        eps_plate of the design's simulations when it is not fitted (the paper assumes 1).
    eps_plate_prior : (float, float) or None
        When eps_plate is not fitted: the range it is only known to lie in (a uniform
        prior, holding ``eps_plate``); eps's posterior is marginalised over it
        (:func:`_marginalise_plate`), so that the error bar carries what is not known of
        eps_plate.  Default :data:`DEFAULT_EPS_PLATE_PRIOR`.  ``None`` holds eps_plate at
        ``eps_plate`` exactly.
    periods : float
        Periods averaged per simulation (after ``transient_periods``).
    transient_periods : float
    points : int
        Design points of the first stage (per axis in 2-D: ``ceil(sqrt(points))`` ... see
        :func:`_design`); each later stage adds ``refine_points``.
    replicates, refine_replicates : int
        Seeds per design point in the first and in later stages.
    stages : int
        Refinement stages after the first.
    check_replicates : int
        Fresh simulations at the best eps (for the report and chi2/dof).
    seed : int
        Base of every simulation's seed.
    likelihood : {'gauss', 't'}
        ``'gauss'``: the Gaussian synthetic likelihood.  ``'t'``: Sigma_obs's sampling error
        (it comes from a few blocks) marginalised, a multivariate t
        (:func:`beadcol.fitting.likelihood.deviance_terms`).  Measured on 200 recordings
        (``beadcol bench fit``'s): 'gauss' 68 % / 95 % intervals cover 64.5 % / 98.5 %
        (SBC KS p = 0.59); 't' 70.0 % / 99.5 %; on 200 others 68.5 % / 97.0 % against
        70.0 % / 98.0 %: once the short-record covariance is added, the t's heavier tails
        over-cover.
    emulator_logdet : bool
        Whether the log det of the likelihood's covariance includes the emulator's own
        error Sigma_sim (True, the Gaussian synthetic likelihood with the emulator's
        uncertainty marginalised) or only Sigma_obs and the short-record term (False).
        Measured on the 200 recordings above: False gives 64.0 % / 97.0 % but SBC KS
        p = 0.001 and a bias of -0.0021 (True: -0.0008): chi2 alone is drawn to where the
        emulator is least certain (the locking transition, below the truth), and the log
        det balances that.
    """

    eps_range: tuple = (0.5, 0.99)
    eps_plate_range: tuple = (0.5, 0.99)
    eps_plate: float = 1.0
    eps_plate_prior: tuple | None = DEFAULT_EPS_PLATE_PRIOR
    periods: float = 1000.0
    transient_periods: float = 200.0
    points: int = 12
    replicates: int = 3
    refine_points: int = 10
    refine_replicates: int = 4
    stages: int = 2
    check_replicates: int = 4
    seed: int = 0
    likelihood: str = "gauss"
    emulator_logdet: bool = True

    def __post_init__(self):
        for name in ("eps_range", "eps_plate_range"):
            lo, hi = getattr(self, name)
            check_finite(f"{name}[0]", lo, lo=0, hi=0.999)
            check_finite(f"{name}[1]", hi, lo=0, hi=0.999)
            if not lo < hi:
                raise ParameterError(f"{name}: expected low < high, got {lo}, {hi}")
        check_finite("eps_plate", self.eps_plate, lo=0, hi=1)
        if self.eps_plate_prior is not None:
            try:
                lo, hi = (float(x) for x in self.eps_plate_prior)
            except (TypeError, ValueError):
                raise ParameterError(f"eps_plate_prior: expected (low, high) or None, got "
                                     f"{self.eps_plate_prior!r}") from None
            check_finite("eps_plate_prior[0]", lo, lo=0, hi=1)
            check_finite("eps_plate_prior[1]", hi, lo=0, hi=1)
            if not lo <= self.eps_plate <= hi:
                raise ParameterError(
                    f"eps_plate_prior: ({lo:g}, {hi:g}) must hold eps_plate = "
                    f"{self.eps_plate:g} (the design's value); give eps_plate_prior=None to "
                    "hold eps_plate fixed")
        check_finite("periods", self.periods, lo=10)
        check_finite("transient_periods", self.transient_periods, lo=0)
        for name in ("points", "replicates", "refine_points", "refine_replicates",
                     "check_replicates"):
            v = getattr(self, name)
            least = 2 if name in ("replicates", "refine_replicates") else 1
            if isinstance(v, bool) or not isinstance(v, int) or v < least:
                raise ParameterError(f"{name}: expected an integer >= {least}, got {v!r}")
        if not isinstance(self.emulator_logdet, bool):
            raise ParameterError(f"emulator_logdet: expected True or False, got "
                                 f"{self.emulator_logdet!r}")
        if self.likelihood not in ("gauss", "t"):
            raise ParameterError(f"likelihood: expected 'gauss' or 't', got {self.likelihood!r}")
        if not isinstance(self.stages, int) or self.stages < 0:
            raise ParameterError(f"stages: expected an integer >= 0, got {self.stages!r}")


@dataclass
class FitResult:
    """The result of :func:`fit_restitution`.  Every attribute is always present.

    Attributes
    ----------
    params : tuple of str
        The fitted parameters (``('eps',)`` or ``('eps', 'eps_plate')``).
    eps, eps_err : float
        Posterior median and 1-sigma error (half the central 68 % interval).
    eps_interval_68, eps_interval_95 : (float, float)
        Central intervals.  When ``eps_bound_kind`` is set, the end on the flat side is
        the prior range's, not the recordings'.
    eps_bound_kind : {'upper', 'lower'} or None
        ``'upper'``: the likelihood is flat down to the prior range's lower end (the
        recordings exclude high eps only), so they bound eps from above and the result is
        ``eps <= eps_upper_95``; ``'lower'`` the mirror; ``None``: both ends are excluded
        (a two-sided interval), or neither (``constrained`` is then False).  Detected from
        the posterior (:func:`bound_kind`).
    eps_upper_95, eps_lower_95 : float or None
        The one-sided 95 % bound when ``eps_bound_kind`` is ``'upper'`` or ``'lower'``:
        the likelihood-ratio bound (Delta chi2 = 2.71 from the best value, :func:`_one_sided`),
        moved out to the first design point the recordings exclude where the design's own
        simulations still agree with them beyond it (:func:`_design_edge`).
    eps_end_ratio : (float, float)
        Posterior density at the prior range's lower and upper ends over its peak (what
        ``eps_bound_kind`` is decided by: a side is flat above :data:`FLAT_END_RATIO`).
    eps_plate, eps_plate_err : float or None
        When fitted (else ``eps_plate_fixed`` holds the assumed value).
    eps_plate_fixed : float or None
        eps_plate of the design's simulations when it is not fitted.
    eps_plate_prior : (float, float) or None
        When eps_plate is not fitted and not held exactly: the range eps is marginalised
        over (``eps``, ``eps_err`` and the intervals are the marginal's).
    eps_plate_shift : dict or None
        The move of eps's posterior median from the design's eps_plate to each end of
        the prior (keys: that end's eps_plate).
    eps_err_at_eps_plate : float or None
        eps's error with eps_plate held at ``eps_plate_fixed`` (the marginal's less
        what eps_plate adds).
    eps_interval_68_any_plate, eps_interval_95_any_plate : (float, float) or None
        When marginalised: the union over eps_plate's prior of eps's central intervals at
        fixed eps_plate (spanned by the prior's ends).  The marginal's intervals cover at
        their rates averaged over the prior only; these cover at least at their rates
        whatever eps_plate is in the prior, and over-cover in its middle (docs/fitting.md,
        "At the ends of eps_plate's prior").
    correlation : float or None
        Posterior correlation of eps and eps_plate (2-D fits).
    eps_plate_identified : bool or None
        2-D fits: False when eps_plate's 95 % interval spans more than
        :data:`IDENTIFIED_SHARE` of its prior range -- the recordings constrain the
        dissipation X (the ridge), not eps_plate, and its marginal follows the prior.
    eps_plate_profile_68, eps_plate_profile_95 : (float, float) or None
        2-D fits: the profile-likelihood intervals of eps_plate along the ridge
        (:func:`beadcol.fitting.likelihood.profile_interval`).
    chi2, dof, chi2_dof : float, int, float
        chi2 at the best value against the emulator (dof: summary components minus fitted
        parameters), and chi2/dof.
    chi2_check : float
        chi2 of the recordings against fresh simulations at the best value.
    runs : list of dict
        Per run: name, conditions, which observables were used, measured and simulated
        (at the best value) summaries with errors, what was left out and why.
    grid : DataFrame
        The dense grid: ``eps`` (and ``eps_plate``), ``chi2``, ``deviance``, ``posterior``.
    design : DataFrame
        Every simulation: run, stage, eps, eps_plate, seed, the summaries, wall_s, events.
    emulated : dict
        run name -> kind -> DataFrame of the emulator on the 1-D grid (mean and error of
        each summary), for the report.
    best_sims : dict
        run name -> the check simulations' profiles and flights.
    constrained : bool
        False when the 68 % interval covers more than half the prior range.
    success : bool
    message : str
    warnings : list of str
    settings : FitSettings
    timings_s : dict
        ``observe`` (analysis of the recordings), ``simulate``, ``emulate``, ``total``.
    report : str or None
        The report's ``index.html`` once written.
    """

    params: tuple
    eps: float
    eps_err: float
    eps_interval_68: tuple
    eps_interval_95: tuple
    eps_plate: float | None
    eps_plate_err: float | None
    eps_plate_fixed: float | None
    correlation: float | None
    chi2: float
    dof: int
    chi2_dof: float
    chi2_check: float
    runs: list
    grid: pd.DataFrame
    design: pd.DataFrame
    emulated: dict
    best_sims: dict
    constrained: bool
    success: bool
    message: str
    warnings: list
    settings: FitSettings
    timings_s: dict
    observed: list = field(default_factory=list, repr=False)
    report: str | None = None
    eps_plate_identified: bool | None = None
    eps_plate_profile_68: tuple | None = None
    eps_plate_profile_95: tuple | None = None
    eps_plate_prior: tuple | None = None
    eps_plate_shift: dict | None = None
    eps_err_at_eps_plate: float | None = None
    eps_interval_68_any_plate: tuple | None = None
    eps_interval_95_any_plate: tuple | None = None
    eps_bound_kind: str | None = None
    eps_upper_95: float | None = None
    eps_lower_95: float | None = None
    eps_end_ratio: tuple = (float("nan"), float("nan"))

    def bound_text(self) -> str | None:
        """The one-sided result in words (``'eps <= 0.701 (95 %, one-sided)'``), or None."""
        if self.eps_bound_kind == "upper":
            return f"eps <= {self.eps_upper_95:.4f} (95 %, one-sided)"
        if self.eps_bound_kind == "lower":
            return f"eps >= {self.eps_lower_95:.4f} (95 %, one-sided)"
        return None

    def __repr__(self) -> str:
        if self.eps_bound_kind is not None:
            s = f"<FitResult {self.bound_text().replace(' (95 %, one-sided)', ' (95%)')}"
        else:
            s = f"<FitResult eps={self.eps:.4f}+-{self.eps_err:.4f}"
        if self.eps_plate is not None:
            s += f" eps_plate={self.eps_plate:.4f}+-{self.eps_plate_err:.4f}"
        return s + f" chi2/dof={self.chi2_dof:.3g} runs={len(self.runs)}>"

    def to_dict(self) -> dict:
        """The ``--json`` payload (units in the keys; restitution coefficients are pure numbers)."""
        d = {"eps": self.eps, "eps_err": self.eps_err,
             "eps_interval_68": list(self.eps_interval_68),
             "eps_interval_95": list(self.eps_interval_95),
             "eps_bound_kind": self.eps_bound_kind, "eps_upper_95": self.eps_upper_95,
             "eps_lower_95": self.eps_lower_95, "eps_end_ratio": list(self.eps_end_ratio),
             "chi2": self.chi2, "dof": self.dof, "chi2_dof": self.chi2_dof,
             "chi2_check": self.chi2_check, "params": list(self.params),
             "constrained": self.constrained, "success": self.success,
             "message": self.message, "warnings": list(self.warnings),
             "runs": self.runs, "report": self.report,
             "simulations": int(len(self.design)), "timings_s": dict(self.timings_s)}
        if self.eps_plate is not None:
            d.update(eps_plate=self.eps_plate, eps_plate_err=self.eps_plate_err,
                     correlation=self.correlation,
                     eps_plate_identified=self.eps_plate_identified,
                     eps_plate_interval_68=[self._plate_intervals.get("lo68"),
                                            self._plate_intervals.get("hi68")],
                     eps_plate_interval_95=[self._plate_intervals.get("lo95"),
                                            self._plate_intervals.get("hi95")],
                     eps_plate_profile_68=list(self.eps_plate_profile_68 or ()),
                     eps_plate_profile_95=list(self.eps_plate_profile_95 or ()))
        else:
            d["eps_plate_fixed"] = self.eps_plate_fixed
            d["eps_plate_prior"] = (None if self.eps_plate_prior is None
                                    else list(self.eps_plate_prior))
            d["eps_plate_shift"] = self.eps_plate_shift
            d["eps_err_at_eps_plate"] = self.eps_err_at_eps_plate
            d["eps_interval_68_any_plate"] = (None if self.eps_interval_68_any_plate is None
                                              else list(self.eps_interval_68_any_plate))
            d["eps_interval_95_any_plate"] = (None if self.eps_interval_95_any_plate is None
                                              else list(self.eps_interval_95_any_plate))
        return d

    def to_frame(self) -> pd.DataFrame:
        """One row per fitted parameter: ``name``, ``value``, ``stderr``, ``lo68``, ``hi68``,
        ``lo95``, ``hi95`` (as lmfit's parameter table), and for eps ``bound_kind``,
        ``upper95``, ``lower95`` (the one-sided bound, when the likelihood is flat on one
        side)."""
        rows = [{"name": "eps", "value": self.eps, "stderr": self.eps_err,
                 "lo68": self.eps_interval_68[0], "hi68": self.eps_interval_68[1],
                 "lo95": self.eps_interval_95[0], "hi95": self.eps_interval_95[1],
                 "bound_kind": self.eps_bound_kind, "upper95": self.eps_upper_95,
                 "lower95": self.eps_lower_95}]
        if self.eps_plate is not None:
            rows.append({"name": "eps_plate", "value": self.eps_plate,
                         "stderr": self.eps_plate_err, **self._plate_intervals})
        return pd.DataFrame(rows)

    _plate_intervals: dict = field(default_factory=dict, repr=False)

    def summary(self) -> str:
        """A fixed-section text report (fit statistics, variables, runs, warnings)."""
        lines = ["[[Fit]]",
                 f"    parameters       {', '.join(self.params)}"
                 + ("" if self.eps_plate is not None else
                    f" (eps_plate fixed at {self.eps_plate_fixed:g})"
                    if self.eps_plate_prior is None else
                    f" (eps_plate not fitted: marginalised over [{self.eps_plate_prior[0]:g}, "
                    f"{self.eps_plate_prior[1]:g}], uniform; the design at "
                    f"{self.eps_plate_fixed:g})"),
                 f"    simulations      {len(self.design)} ({self.settings.periods:g} periods each, "
                 f"{self.settings.stages} refinement stages)",
                 f"    chi-square       {self.chi2:.4g} ({self.dof} degrees of freedom; "
                 f"chi2/dof = {self.chi2_dof:.3g}; against fresh simulations at the best value "
                 f"{self.chi2_check:.4g})",
                 "[[Variables]]"]
        if self.eps_bound_kind is None:
            lines.append(f"    eps:        {self.eps:.4f} +/- {self.eps_err:.4f}   68 %: "
                         f"[{self.eps_interval_68[0]:.4f}, {self.eps_interval_68[1]:.4f}]   "
                         f"95 %: [{self.eps_interval_95[0]:.4f}, {self.eps_interval_95[1]:.4f}]")
        else:
            lo, hi = self.settings.eps_range
            side, end = (("below", lo) if self.eps_bound_kind == "upper" else ("above", hi))
            lines.append(f"    eps:        {self.bound_text()}; the likelihood is flat {side} "
                         f"it to the prior range's end ({end:g}), so the recordings bound eps "
                         "rather than measure it")
            lines.append(f"                (posterior median {self.eps:.4f} +/- {self.eps_err:.4f}, "
                         f"95 % [{self.eps_interval_95[0]:.4f}, {self.eps_interval_95[1]:.4f}]: "
                         f"set by the prior range [{lo:g}, {hi:g}])")
        if self.eps_interval_68_any_plate is not None and self.eps_bound_kind is None:
            a, b = self.eps_interval_68_any_plate
            c, e = self.eps_interval_95_any_plate
            lines.append(f"    eps for any eps_plate in [{self.eps_plate_prior[0]:g}, "
                         f"{self.eps_plate_prior[1]:g}]:   68 %: [{a:.4f}, {b:.4f}]   95 %: "
                         f"[{c:.4f}, {e:.4f}]")
        if self.eps_plate is not None:
            pi = self._plate_intervals
            lines.append(f"    eps_plate:  {self.eps_plate:.4f} +/- {self.eps_plate_err:.4f}   "
                         f"68 %: [{pi['lo68']:.4f}, {pi['hi68']:.4f}]   95 %: "
                         f"[{pi['lo95']:.4f}, {pi['hi95']:.4f}]"
                         + ("" if self.eps_plate_identified else "   (not identified)"))
            if self.eps_plate_profile_95 is not None:
                a, b = self.eps_plate_profile_68
                c, e = self.eps_plate_profile_95
                lines.append(f"    eps_plate profile likelihood along the ridge: 68 %: "
                             f"[{a:.4f}, {b:.4f}]   95 %: [{c:.4f}, {e:.4f}]")
            lines.append("[[Correlations]]")
            lines.append(f"    C(eps, eps_plate) = {self.correlation:+.3f}")
        lines.append("[[Runs]]")
        for r in self.runs:
            used = ", ".join(r["used"]) or "nothing"
            lines.append(f"    {r['name']}: N={r['beads']}, f={r['frequency_hz']:g} Hz, "
                         f"Gamma={r['gamma']:.3g}; used {used}")
            for kind, o in r["observables"].items():
                for lab, m, e, s, se in zip(o["labels"], o["measured"], o["measured_err"],
                                            o["simulated"], o["simulated_err"]):
                    lines.append(f"        {lab:<28s} measured {m:9.4g} +- {e:<8.2g} "
                                 f"simulated {s:9.4g} +- {se:.2g}")
            for kind, why in r["skipped"]:
                lines.append(f"        left out ({kind}): {why}")
        for w in self.warnings:
            lines.append(f"[warning] {w}")
        if self.report:
            lines.append(f"[report]  {self.report}")
        return "\n".join(lines)

    def plot(self, ax=None):
        """chi2(eps) and the posterior (1-D), or the posterior's contours (2-D); returns the axes."""
        import matplotlib
        if ax is None:
            import matplotlib.pyplot as plt
            _, ax = plt.subplots(figsize=(6, 4))
        g = self.grid
        if self.eps_plate is None:
            ax.plot(g["eps"], g["chi2"] - g["chi2"].min(), color="C0", label="chi2 - min")
            ax.set_ylim(0, max(10, min(50, float(np.nanpercentile(g["chi2"] - g["chi2"].min(), 30)))))
            ax.set_xlabel("eps")
            ax.set_ylabel("chi2 - min", color="C0")
            ax2 = ax.twinx()
            ax2.plot(g["eps"], g["posterior"], color="C1", label="posterior")
            ax2.set_ylabel("posterior density", color="C1")
            for x in self.eps_interval_68:
                ax.axvline(x, color="C1", ls="--", lw=0.8)
            ax.axvline(self.eps, color="k", lw=0.8)
            pad = 3 * (self.eps_interval_95[1] - self.eps_interval_95[0])
            ax.set_xlim(max(float(g["eps"].min()), self.eps_interval_95[0] - pad),
                        min(float(g["eps"].max()), self.eps_interval_95[1] + pad))
            ax.set_title(self.bound_text() or f"eps = {self.eps:.4f} +- {self.eps_err:.4f}")
            b = self.eps_upper_95 if self.eps_upper_95 is not None else self.eps_lower_95
            if b is not None:
                ax.axvline(b, color="C3", lw=1.2, label="one-sided 95 % bound")
        else:
            e1 = np.unique(g["eps"])
            e2 = np.unique(g["eps_plate"])
            P = g["posterior"].to_numpy().reshape(e1.size, e2.size)
            ax.contour(e1, e2, P.T, levels=_hpd_levels(P, (0.95, 0.68)), colors=["C1", "C0"])
            ax.plot([self.eps], [self.eps_plate], "k+")
            ax.set_xlabel("eps")
            ax.set_ylabel("eps_plate")
            ax.set_title(f"68 % / 95 % regions; correlation {self.correlation:+.2f}")
        matplotlib.pyplot.tight_layout()
        return ax


def bound_kind(grid: np.ndarray, density: np.ndarray) -> tuple:
    """Whether a 1-D posterior bounds its parameter from one side only.

    The posterior density, averaged over :data:`FLAT_END_SHARE` of the grid at each end, is
    compared with its peak (averaged the same way): a ratio above :data:`FLAT_END_RATIO`
    means the recordings do not exclude that end of the prior range at 95 % (for a flat
    prior, the ratio is the likelihood ratio of the end to the best value).

    Parameters
    ----------
    grid : ndarray, shape (G,)
        Increasing, evenly spaced (the prior range's ends at its ends).
    density : ndarray, shape (G,)
        The posterior density on it (any normalisation).

    Returns
    -------
    kind : {'upper', 'lower'} or None
        ``'upper'``: only the lower end is not excluded (the parameter is bounded from
        above); ``'lower'``: only the upper end; ``None``: both ends excluded or neither.
    ratios : (float, float)
        The lower end's and the upper end's ratio to the peak.

    Examples
    --------
    >>> g = np.linspace(0.3, 0.95, 651)
    >>> bound_kind(g, np.exp(-0.5 * ((g - 0.6) / 0.02) ** 2))[0] is None
    True
    >>> bound_kind(g, np.where(g < 0.7, 1.0, np.exp(-0.5 * ((g - 0.7) / 0.02) ** 2)))[0]
    'upper'
    """
    g = np.asarray(grid, float)
    p = np.nan_to_num(np.asarray(density, float), nan=0.0)
    w = max(1, int(round(FLAT_END_SHARE * g.size)))
    smooth = np.convolve(p, np.ones(w) / w, mode="valid")
    peak = float(smooth.max())
    if not peak > 0:
        return None, (float("nan"), float("nan"))
    r_lo, r_hi = float(smooth[0] / peak), float(smooth[-1] / peak)
    flat_lo, flat_hi = r_lo >= FLAT_END_RATIO, r_hi >= FLAT_END_RATIO
    kind = "upper" if flat_lo and not flat_hi else "lower" if flat_hi and not flat_lo else None
    return kind, (r_lo, r_hi)


def _one_sided(grid: np.ndarray, density: np.ndarray, kind: str | None) -> tuple:
    """(upper 95 %, lower 95 %): the one-sided 95 % likelihood-ratio bound on the side
    ``kind`` names (the other None).

    With ``kind='upper'`` it is the largest eps whose posterior density (averaged as in
    :func:`bound_kind`) is within :data:`ONE_SIDED_RATIO` of the peak: the likelihood ratio
    test's one-sided 95 % bound (Delta chi2 = 2.71; for a flat prior the posterior density
    is the likelihood).  It does not depend on how far the prior range runs into the flat
    side, unlike the posterior's 95 % quantile, which moves down as the range is widened
    there and missed truths near the flat region's edge (measured: recordings at eps =
    0.42-0.63 on the aluminium demo's conditions gave a 95 % quantile of 0.601 for each).
    """
    if kind is None:
        return None, None
    g = np.asarray(grid, float)
    p = np.nan_to_num(np.asarray(density, float), nan=0.0)
    w = max(1, int(round(FLAT_END_SHARE * g.size)))
    sm = np.convolve(p, np.ones(w) / w, mode="same")
    r = sm / sm.max()
    inside = np.flatnonzero(r >= ONE_SIDED_RATIO)
    if kind == "upper":
        k = int(inside.max())
        if k + 1 >= g.size:
            return float(g[-1]), None
        # the crossing between k and k + 1, linear in log density
        a, b = np.log(max(r[k], 1e-300)), np.log(max(r[k + 1], 1e-300))
        x = g[k] + (g[k + 1] - g[k]) * (a - np.log(ONE_SIDED_RATIO)) / (a - b) if a > b else g[k]
        return float(x), None
    k = int(inside.min())
    if k == 0:
        return None, float(g[0])
    a, b = np.log(max(r[k], 1e-300)), np.log(max(r[k - 1], 1e-300))
    x = g[k] - (g[k] - g[k - 1]) * (a - np.log(ONE_SIDED_RATIO)) / (a - b) if a > b else g[k]
    return None, float(x)


def _agrees(runs, members) -> bool:
    """Whether the recordings agree with one design point's simulations ``members`` (run
    index, TaskResult): chi2 of each summary against the simulations' mean, with the
    recording's covariance, the mean's (run-to-run / R) and, for video, the short-record
    term (:func:`_short_record_cov`), summed over the runs, below chi2's
    :data:`EDGE_EXCLUDE_LEVEL` quantile.  A trace's short-record term is left out here:
    where a locked column's edge is multistable (the aluminium demo's conditions at eps
    0.76-0.84: seeds land in different states), its segments scatter by tenths of a period,
    and with that term every point of the multistable region agreed with a locked trace (the
    bound of observable-level traces at 0.35-0.72 moved from below 0.76 to 0.83)."""
    from scipy.stats import chi2 as chi2_dist
    total, k = 0.0, 0
    for ri, r in enumerate(runs):
        mine = [o for rj, o in members if rj == ri]
        for s in r.summaries:
            v = np.array([getattr(o, s.kind) for o in mine if getattr(o, s.kind) is not None],
                         float)
            if v.size == 0 or not np.all(np.isfinite(v)):
                return False
            n = v.shape[0]
            C = np.atleast_2d(np.cov(v, rowvar=False, ddof=1)) if n > 1 else np.zeros_like(s.cov)
            S = s.cov + C / n
            if s.kind == "video":
                segs = ([x for o in mine for x in (o.video_segments or [])],
                        [x for o in mine for x in (o.video_segment_cov or [])])
                if segs[0]:
                    S = S + _short_record_cov([0], {0: segs}, len(s.value))[0]
            rr = s.value - v.mean(axis=0)
            try:
                total += float(rr @ np.linalg.solve(S, rr))
            except np.linalg.LinAlgError:
                return False
            k += len(s.value)
    return bool(k > 0 and total <= chi2_dist.ppf(EDGE_EXCLUDE_LEVEL, k))


def _design_edge(runs, results_all, kind, settings, fit_plate, executor, cache,
                 progress) -> tuple:
    """The one-sided bound the simulations themselves support: walking from the flat
    end of the prior range over the design's eps values (at each eps_plate simulated),
    the first the recordings exclude (:func:`_agrees`), after :data:`EDGE_STEPS` bisection
    steps between it and the last agreeing one; the largest over eps_plate for ``'upper'``
    (the smallest for ``'lower'``), or None when no design has both an agreeing and an
    excluded point; and the bisection's simulations (as ``results_all``'s entries).

    Why.  Where the column locks into a periodic state the summaries are constant in eps
    up to a sharp edge (the aluminium demo's T_fl: exactly the same flights for eps up to
    0.72, a jump between 0.74 and 0.76), and the emulator, a smoother, bends away from the
    constant before the edge: its likelihood put the bound at 0.60 for recordings made at
    0.42-0.68.  The design's own simulations show where the edge is.
    """
    from dataclasses import replace
    groups: dict = {}
    for ri, th, _, o in results_all:
        key = round(float(o.eps_plate), 9) if not fit_plate else None
        groups.setdefault(key, {}).setdefault(round(float(o.eps), 12), []).append((ri, o))
    edges, extra = [], []
    for ep, pts in groups.items():
        order = sorted(pts) if kind == "upper" else sorted(pts, reverse=True)
        last = first_ex = None
        for e in order:
            if _agrees(runs, pts[e]):
                last = e
            else:
                first_ex = e
                break
        if last is None or first_ex is None:
            # nothing agrees, or nothing is excluded within this design's range (the repeated
            # fits at the ends of eps_plate's prior cover part of the range only): no edge
            continue
        side = replace(settings, eps_plate=ep if ep is not None else settings.eps_plate)
        for step in range(EDGE_STEPS):
            mid = float(from_u(0.5 * (to_u(last) + to_u(first_ex))))
            tasks, index = _tasks_for(runs, [[mid]], settings.refine_replicates, 300 + step,
                                      side, False)
            out = run_tasks(tasks, executor, cache=cache, progress=progress,
                            desc=f"bound's edge {step + 1}/{EDGE_STEPS}")
            extra += [(i[0], i[1], i[2], o) for i, o in zip(index, out)]
            if _agrees(runs, [(i[0], o) for i, o in zip(index, out)]):
                last = mid
            else:
                first_ex = mid
        edges.append(first_ex)
    if not edges:
        return None, extra
    return float(max(edges) if kind == "upper" else min(edges)), extra


def _hpd_levels(P: np.ndarray, masses) -> list:
    flat = np.sort(P.ravel())[::-1]
    c = np.cumsum(flat) / flat.sum()
    return sorted(float(flat[min(np.searchsorted(c, m), flat.size - 1)]) for m in masses)


# ----------------------------------------------------------------------------- helpers
def _seed(base: int, run: str, theta, rep: int, stage: int) -> int:
    h = hashlib.sha1(f"{base}|{run}|{np.round(theta, 9).tolist()}|{rep}|{stage}".encode())
    return int.from_bytes(h.digest()[:4], "little")


def _axis(lo: float, hi: float, n: int) -> np.ndarray:
    """n points uniform in u = -log(1 - eps) between lo and hi."""
    return from_u(np.linspace(to_u(lo), to_u(hi), n))


def _design(ranges: list, n: int) -> np.ndarray:
    if len(ranges) == 1:
        return _axis(*ranges[0], n)[:, None]
    m = max(3, int(math.ceil(math.sqrt(n))))
    a, b = (_axis(lo, hi, m) for lo, hi in ranges)
    return np.array([(x, y) for x in a for y in b])


def _grid(ranges: list):
    if len(ranges) == 1:
        g = np.linspace(*ranges[0], GRID_1D)
        return [g], g[:, None]
    g1 = np.linspace(*ranges[0], GRID_2D)
    g2 = np.linspace(*ranges[1], GRID_2D)
    x1, x2 = np.meshgrid(g1, g2, indexing="ij")
    return [g1, g2], np.column_stack([x1.ravel(), x2.ravel()])


def _check_runs(runs: list[ObservedRun], mixed_materials: bool) -> None:
    mats = {r.material for r in runs}
    if len(mats) > 1 and not mixed_materials:
        names = ", ".join(f"{r.name} ({r.experiment.material or 'no material given'})"
                          for r in runs)
        raise InputError(f"runs of different materials: {names}; one eps is fitted to all "
                         "of them -- fit each material on its own, or pass "
                         "mixed_materials=True (--mixed-materials) if they are one material")
    if not any(r.summaries for r in runs):
        why = "; ".join(f"{r.name}: {reason}" for r in runs for _, reason in r.skipped)
        raise InputError(f"no usable recording in any run ({why or 'nothing to fit'})")


# ----------------------------------------------------------------------------- the fit
def fit_restitution(run_dirs, *, params=("eps",), settings: FitSettings | None = None,
                    executor=None, cache_dir=None, mixed_materials: bool = False,
                    progress: bool = False, kinds=("video", "audio")) -> FitResult:
    """Fit eps (and optionally eps_plate) to one or several recorded runs.

    Parameters
    ----------
    run_dirs : path or list of paths
        Run folders (``experiment.toml`` + recordings).
    params : ('eps',) or ('eps', 'eps_plate')
    settings : FitSettings, optional
    executor : concurrent.futures.Executor, optional
        Where the simulations run (:func:`beadcol.fitting.executor.make_executor`); ``None``
        runs them in this process.
    cache_dir : path, optional
        Analyses and finished simulations are kept there and reused.
    mixed_materials : bool
        Allow runs whose ``column.material`` differ.
    progress : bool
    kinds : tuple
        Which recordings to use.

    Returns
    -------
    FitResult

    Raises
    ------
    InputError
        A run folder without recordings, runs of different materials, no usable recording.
    ParameterError
        Bad ``params`` or settings.
    KeyboardInterrupt
        Finished simulations are kept in ``cache_dir``.
    """
    if isinstance(run_dirs, (str, Path)):
        run_dirs = [run_dirs]
    if not run_dirs:
        raise ParameterError("run_dirs: expected at least one run folder")
    t0 = time.perf_counter()
    from beadcol.common.runfolder import read_experiment
    exps = [read_experiment(d) for d in run_dirs]  # bad folders and mixed materials: before any work
    mats = {(e.material or "").strip().lower() or None for e in exps}
    if len(mats) > 1 and not mixed_materials:
        names = ", ".join(f"{e.folder} ({e.material or 'no material given'})" for e in exps)
        raise InputError(f"runs of different materials: {names}; one eps is fitted to all "
                         "of them -- fit each material on its own, or pass "
                         "mixed_materials=True (--mixed-materials) if they are one material")
    observed = [observe_run(d, cache_dir=cache_dir, kinds=kinds, progress=progress)
                for d in run_dirs]
    t_obs = time.perf_counter() - t0
    res = fit_observed(observed, params=params, settings=settings, executor=executor,
                       cache_dir=cache_dir, mixed_materials=mixed_materials, progress=progress)
    res.timings_s["observe"] = t_obs
    res.timings_s["total"] = time.perf_counter() - t0
    return res


def _tasks_for(runs, thetas, reps, stage, settings, fit_plate, profile=False):
    tasks, index = [], []
    for ri, r in enumerate(runs):
        if not r.summaries:
            continue
        sv = r.summary("video")
        edges = sv.edges_mm if sv is not None else ()
        fps = sv.details.get("fps") if sv is not None else None
        seg = int(sv.details.get("frames_used", 0)) if sv is not None and fps else 0
        sa = r.summary("audio")
        # the trace's length to the second (its flights span it less part of a flight), so
        # that traces of one length share the design's simulations
        seg_s = (float(max(1, round(np.sum(sa.details.get("t_fl_periods", [])) /
                                    r.conditions.frequency_hz))) if sa is not None else 0.0)
        for th in thetas:
            th = np.atleast_1d(th)
            for rep in range(reps):
                eps_p = float(th[1]) if fit_plate else settings.eps_plate
                tasks.append(SimTask(conditions=r.conditions, eps=float(th[0]), eps_plate=eps_p,
                                     seed=_seed(settings.seed, r.name, th, rep, stage),
                                     periods=float(settings.periods),
                                     transient_periods=float(settings.transient_periods),
                                     kinds=r.kinds, edges_mm=tuple(edges), profile=profile,
                                     frame_rate_hz=float(fps) if fps else None,
                                     segment_frames=seg, segment_s=seg_s))
                index.append((ri, tuple(float(x) for x in th), stage))
    return tasks, index


def fit_observed(runs: list[ObservedRun], *, params=("eps",), settings: FitSettings | None = None,
                 executor=None, cache_dir=None, mixed_materials: bool = False,
                 progress: bool = False, sim_cache: SimCache | None = None) -> FitResult:
    """:func:`fit_restitution` on runs already reduced to summaries (:func:`observe_run`).

    The calibration (:mod:`beadcol.fitting.calibration`) calls it directly with summaries
    of simulated recordings, sharing one in-memory ``sim_cache`` between fits.
    """
    params = tuple(params)
    if params not in (("eps",), ("eps", "eps_plate")):
        raise ParameterError(f"params: expected ('eps',) or ('eps', 'eps_plate'), got {params!r}")
    settings = settings or FitSettings()
    fit_plate = len(params) == 2
    _check_runs(runs, mixed_materials)
    warnings = [f"{r.name}: {kind} left out: {why}" for r in runs for kind, why in r.skipped]
    cache = sim_cache if sim_cache is not None else SimCache(cache_dir)
    ranges = [tuple(settings.eps_range)] + ([tuple(settings.eps_plate_range)] if fit_plate else [])
    axes, grid = _grid(ranges)
    t_sim = t_emu = 0.0

    results_all, dev, chi2, emus, post, ts, dev_own = _run_design(
        runs, axes, grid, ranges, _design(ranges, settings.points), settings, fit_plate,
        executor, cache, progress)
    t_sim, t_emu = t_sim + ts[0], t_emu + ts[1]
    plate = None
    if not fit_plate and settings.eps_plate_prior is not None:
        plate = _marginalise_plate(runs, axes, grid, ranges, dev, dev_own, post, settings,
                                   executor, cache, progress)
        t_sim, t_emu = t_sim + plate["timings"][0], t_emu + plate["timings"][1]
        results_all = results_all + plate["results"]

    # best value and its checks (at the design's eps_plate: the best eps there)
    best = np.array([post["median"]] if not fit_plate else
                    [post["first"]["median"], post["second"]["median"]])
    ibest = int(np.argmin(((grid - best[None, :]) ** 2).sum(axis=1)))
    chi2_best = float(chi2[ibest])
    dof = sum(len(s.value) for r in runs for s in r.summaries) - len(params)
    tasks, index = _tasks_for(runs, [best], settings.check_replicates, -1, settings, fit_plate,
                              profile=True)
    t = time.perf_counter()
    checks = run_tasks(tasks, executor, cache=cache, progress=progress, desc="check at best")
    t_sim += time.perf_counter() - t
    run_rows, chi2_check, best_sims = _compare(runs, index, checks, emus, ibest)

    width = ranges[0][1] - ranges[0][0]
    p1 = post if not fit_plate else post["first"]
    if plate is not None:
        p1 = plate["posterior"]
        if plate["message"]:
            warnings.append(plate["message"])
    constrained = (p1["hi68"] - p1["lo68"]) < 0.5 * width
    msg = "fit converged"
    if not constrained:
        msg = ("the recordings do not constrain eps: its 68 % interval covers more than half "
               f"of the prior range [{ranges[0][0]:g}, {ranges[0][1]:g}]")
        warnings.append(msg)
    bkind, end_ratio = bound_kind(axes[0], p1["posterior"])
    upper95, lower95 = _one_sided(axes[0], p1["posterior"], bkind)
    if bkind is not None and not fit_plate:
        t = time.perf_counter()
        edge, extra = _design_edge(runs, results_all, bkind, settings, fit_plate, executor,
                                   cache, progress)
        results_all = results_all + extra
        t_sim += time.perf_counter() - t
        if edge is not None and bkind == "upper":
            upper95 = max(upper95, edge)
        elif edge is not None:
            lower95 = min(lower95, edge)
    if bkind is not None:
        side, end = ("below", ranges[0][0]) if bkind == "upper" else ("above", ranges[0][1])
        bound = upper95 if bkind == "upper" else lower95
        warnings.append(
            f"the recordings bound eps from {'above' if bkind == 'upper' else 'below'} only: "
            f"eps {'<=' if bkind == 'upper' else '>='} {bound:.4f} (95 %, one-sided); the "
            f"likelihood is flat {side} it to the prior range's end ({end:g}; posterior "
            f"density there {end_ratio[0 if bkind == 'upper' else 1]:.2f} of its peak), so "
            f"eps +- eps_err and the two-sided intervals are set by that end, not by the data")
    elif not fit_plate:
        flat = float(np.mean(dev - dev.min() < 1.0))
        if constrained and flat > 0.25:
            warnings.append(f"the likelihood is flat (within 1 of its best) over {100 * flat:.0f} % "
                            "of the prior range: the recordings bound eps rather than measure "
                            "it, and the interval reflects the prior range")
    for lim, name in ((ranges[0][0], "lower"), (ranges[0][1], "upper")):
        if (bkind, name) in (("upper", "lower"), ("lower", "upper")):
            continue  # the flat side: widening the range moves the interval, not the bound
        if abs(p1["median"] - lim) < 2 * max(p1["err"], 1e-4):
            warnings.append(f"eps lies within 2 sigma of the prior range's {name} end ({lim:g}); "
                            "widen --eps-range")
    if dof > 0 and np.isfinite(chi2_check):
        from scipy.stats import chi2 as chi2_dist
        p_check = float(chi2_dist.sf(chi2_check, dof + len(params)))
        if p_check < 1e-3:
            msg = (f"poor fit: the recordings differ from simulations at the best value by chi2 = "
                   f"{chi2_check:.3g} over {dof + len(params)} summaries (p = {p_check:.2g})")
            warnings.append(msg + "; the model (or a recording) does not describe the data")
    corr = None
    plate_iv = {}
    identified = prof68 = prof95 = None
    if fit_plate:
        corr = post["correlation"]
        p2 = post["second"]
        plate_iv = {"lo68": p2["lo68"], "hi68": p2["hi68"], "lo95": p2["lo95"], "hi95": p2["hi95"]}
        if abs(corr) > 0.8:
            warnings.append(f"the data cannot separate eps and eps_plate (posterior correlation "
                            f"{corr:+.2f}): they constrain mainly the dissipation X (Eq. 13)")
        d2 = dev.reshape(axes[0].size, axes[1].size)
        prof68 = profile_interval(axes[1], d2, 1.0)
        prof95 = profile_interval(axes[1], d2, 3.84)
        lo, hi = ranges[1]
        share = (p2["hi95"] - p2["lo95"]) / (hi - lo)
        identified = bool(share <= IDENTIFIED_SHARE)
        if not identified:
            warnings.append(
                f"eps_plate is not identified by these recordings: its 95 % interval "
                f"[{p2['lo95']:.3f}, {p2['hi95']:.3f}] spans {100 * share:.0f} % of the prior "
                f"range [{lo:g}, {hi:g}], so its value and error follow the prior box (the "
                f"profile likelihood along the ridge gives 95 % [{prof95[0]:.3f}, "
                f"{prof95[1]:.3f}]); read the contour, hold eps_plate fixed (--eps-plate), or "
                "add runs across Gamma or N")

    grid_df = pd.DataFrame({"eps": grid[:, 0], "chi2": chi2, "deviance": dev})
    if fit_plate:
        grid_df["eps_plate"] = grid[:, 1]
        grid_df["posterior"] = post["posterior"].ravel()
    else:
        grid_df["posterior"] = p1["posterior"]
        if plate is not None:
            grid_df["posterior_at_eps_plate"] = post["posterior"]
    design_df = _design_frame(runs, results_all)
    emulated = {}
    if not fit_plate:
        for (ri, kind), (emu, pred) in emus.items():
            sel = slice(None, None, 10)
            df = pd.DataFrame({"eps": grid[sel, 0]})
            lab = runs[ri].summary(kind).labels
            for k, name in enumerate(lab):
                df[name] = pred["mean"][sel, k]
                df[name + "_err"] = np.sqrt(pred["sigma_sim"][sel, k, k])
                df[name + "_run_sd"] = np.sqrt(pred["run_cov"][sel, k, k])
            emulated.setdefault(runs[ri].name, {})[kind] = df
    chi2_dof = chi2_best / dof if dof > 0 else float("nan")
    if dof <= 0:
        warnings.append(f"{dof + len(params)} summaries for {len(params)} parameters: no degree "
                        "of freedom is left, chi2/dof is undefined (add runs or recordings)")
    return FitResult(params=params, eps=float(p1["median"]), eps_err=float(p1["err"]),
                     eps_interval_68=(p1["lo68"], p1["hi68"]),
                     eps_interval_95=(p1["lo95"], p1["hi95"]),
                     eps_plate=float(post["second"]["median"]) if fit_plate else None,
                     eps_plate_err=float(post["second"]["err"]) if fit_plate else None,
                     eps_plate_fixed=None if fit_plate else settings.eps_plate,
                     correlation=corr, chi2=chi2_best, dof=dof, chi2_dof=chi2_dof,
                     chi2_check=chi2_check, runs=run_rows, grid=grid_df, design=design_df,
                     emulated=emulated, best_sims=best_sims, constrained=bool(constrained),
                     success=True, message=msg, warnings=warnings, settings=settings,
                     timings_s={"simulate": t_sim, "emulate": t_emu}, observed=runs,
                     _plate_intervals=plate_iv, eps_plate_identified=identified,
                     eps_plate_profile_68=prof68, eps_plate_profile_95=prof95,
                     eps_plate_prior=None if plate is None else plate["prior"],
                     eps_plate_shift=None if plate is None else plate["shift"],
                     eps_err_at_eps_plate=None if plate is None else float(post["err"]),
                     eps_interval_68_any_plate=None if plate is None else plate["any68"],
                     eps_interval_95_any_plate=None if plate is None else plate["any95"],
                     eps_bound_kind=bkind, eps_upper_95=upper95, eps_lower_95=lower95,
                     eps_end_ratio=end_ratio)


def _run_design(runs, axes, grid, ranges, first, settings, fit_plate, executor, cache,
                progress, stage0=0, label="design"):
    """The design's stages: simulate ``first`` (then ``settings.stages`` refinements),
    emulate, score.  Returns (results, deviance, chi2, emulators, posterior, (t_sim,
    t_emu), the deviance with the recordings' own covariance in the log det)."""
    results_all = []  # (run index, theta tuple, stage, TaskResult)
    stage_plan = [(first, settings.replicates)]
    t_sim = t_emu = 0.0
    stage = 0
    while True:
        thetas, reps = stage_plan[-1]
        tasks, index = _tasks_for(runs, thetas, reps, stage0 + stage, settings, fit_plate)
        t = time.perf_counter()
        out = run_tasks(tasks, executor, cache=cache, progress=progress,
                        desc=f"{label} stage {stage}")
        t_sim += time.perf_counter() - t
        results_all += [(i[0], i[1], i[2], o) for i, o in zip(index, out)]
        t = time.perf_counter()
        dev, chi2, emus, dev_own = _score(runs, results_all, grid, settings.likelihood,
                                          settings.emulator_logdet)
        t_emu += time.perf_counter() - t
        post = _posterior(axes, dev, fit_plate)
        if stage >= settings.stages:
            break
        stage += 1
        region = _region(axes, grid, dev, ranges)
        stage_plan.append((_design(region, settings.refine_points), settings.refine_replicates))
    return results_all, dev, chi2, emus, post, (t_sim, t_emu), dev_own


def _marginalise_plate(runs, axes, grid, ranges, dev, dev_own, post, settings, executor,
                       cache, progress) -> dict:
    """eps's posterior with eps_plate unknown within ``settings.eps_plate_prior``.

    Why.  With eps_plate held at a value it does not have, the fit moves eps along the
    ridge of equal dissipation X (paper Eq. 13; rebuilt, X ~ (N - 1)(1 - eps) + (1 -
    eps_p)), and the error bar at fixed eps_plate has no room for that: recordings made
    with eps_p = 0.95 came out 0.006-0.010 low, 2 to 4 error bars.  The recordings cannot
    tell eps_plate from eps (one run fixes X), so what is not known of eps_plate has to
    enter as a prior and be integrated out.

    How.  The posterior at the design's eps_plate p_0 is known; the fit is repeated at each
    end of the prior that differs from p_0 (a design over the region where the first
    posterior lives, moved along the ridge, one refinement), which gives the posterior
    there.  In between, the posterior is the displacement interpolation of the two (their
    quantile functions interpolated linearly in eps_plate: exact at the ends, a shift along
    the ridge in between, the ridge being close to straight over 0.1 in eps_plate), and the
    marginal is their average over the prior weighted by the recordings' likelihood of each
    eps_plate, ``Z(eps_p) = integral of exp(-deviance / 2) over eps`` (log Z interpolated
    linearly in eps_plate between the ends), read off the pooled, weighted quantiles.
    One run at one Gamma constrains only X, Z is about flat and the marginal about the
    prior's average; several runs across Gamma or N can tell eps_plate apart, and Z says so
    (the three steel demo videos: chi2 6.6 at eps_plate 1 against 17.8 at 0.9 for 9 degrees
    of freedom).  Z's log det holds only the recordings' own covariance, not the
    emulator's, whose size follows how densely each design was simulated.
    """
    from dataclasses import replace
    lo, hi = (float(x) for x in settings.eps_plate_prior)
    p0 = float(settings.eps_plate)
    g = axes[0]
    u = (np.arange(PLATE_QUANTILES) + 0.5) / PLATE_QUANTILES
    q0 = _quantile_fn(g, post["posterior"], u)
    ends, logz, results, t_sim, t_emu = {}, {}, [], 0.0, 0.0
    inv_n1 = max(1.0 / max(r.conditions.beads - 1, 1) for r in runs if r.summaries)
    keep = dev - dev.min() < REFINE_DELTA
    a, b = float(grid[keep, 0].min()), float(grid[keep, 0].max())
    for k, e in enumerate((lo, hi)):
        if abs(e - p0) < 1e-9:
            continue
        # the ridge moves eps by about (p0 - e) / (N - 1) (Eq. 13); search twice as far
        move = 2.0 * (p0 - e) * inv_n1
        ra = (max(ranges[0][0], a + min(0.0, move)), min(ranges[0][1], b + max(0.0, move)))
        pad = 0.15 * (ra[1] - ra[0])
        ra = (max(ranges[0][0], ra[0] - pad), min(ranges[0][1], ra[1] + pad))
        side = replace(settings, eps_plate=e, eps_plate_prior=None,
                       replicates=settings.refine_replicates, stages=min(settings.stages, 1))
        res, dev_s, _, _, sp, ts, dev_e = _run_design(
            runs, axes, grid, [ra], _design([ra], settings.refine_points), side, False,
            executor, cache, progress, stage0=100 + 10 * k, label=f"eps_plate {e:g}")
        # the repeated fit's emulator knows only its design's range: outside it, it
        # extrapolates, and a spurious minimum there took a posterior to eps = 0.70 for a
        # recording at 0.947; the posterior and the evidence are read inside that range only
        outside = (g < ra[0]) | (g > ra[1])
        dev_s, dev_e = np.where(outside, np.inf, dev_s), np.where(outside, np.inf, dev_e)
        sp = posterior_1d(g, dev_s)
        t_sim, t_emu = t_sim + ts[0], t_emu + ts[1]
        results += res
        ends[e] = _quantile_fn(g, sp["posterior"], u)
        logz[e] = _log_evidence(g, dev_e)
    qlo, qhi = ends.get(lo, q0), ends.get(hi, q0)
    z0 = _log_evidence(g, dev_own)
    zlo, zhi = logz.get(lo, z0), logz.get(hi, z0)
    ps = np.linspace(lo, hi, PLATE_PRIOR_POINTS)
    pooled, logw = [], []
    for x in ps:
        if x <= p0 and p0 > lo:
            t = (p0 - x) / (p0 - lo)
            pooled.append((1 - t) * q0 + t * qlo)
            logw.append((1 - t) * z0 + t * zlo)
        elif x > p0:
            t = (x - p0) / (hi - p0)
            pooled.append((1 - t) * q0 + t * qhi)
            logw.append((1 - t) * z0 + t * zhi)
        else:
            pooled.append(q0)
            logw.append(z0)
    logw = np.array(logw)
    w = np.exp(logw - logw.max())
    w = np.repeat(w / w.sum(), PLATE_QUANTILES) / PLATE_QUANTILES
    pooled = np.concatenate(pooled)
    order = np.argsort(pooled)
    pooled, w = pooled[order], w[order]
    cw = np.cumsum(w) - 0.5 * w
    lo95, lo68, med, hi68, hi95 = np.interp((0.025, 0.16, 0.5, 0.84, 0.975), cw, pooled)
    # whatever eps_plate is in the prior: the conditional posterior at each eps_plate is the
    # interpolation of the ends' quantile functions, so the union of its central intervals
    # over the prior is spanned by the ends'
    qs = [q0] + list(ends.values())
    k = {p: int(round(p * PLATE_QUANTILES - 0.5)) for p in (0.025, 0.16, 0.84, 0.975)}
    any68 = (float(min(q[k[0.16]] for q in qs)), float(max(q[k[0.84]] for q in qs)))
    any95 = (float(min(q[k[0.025]] for q in qs)), float(max(q[k[0.975]] for q in qs)))
    dens, _ = np.histogram(pooled, weights=w,
                           bins=np.concatenate([[g[0] - 0.5 * (g[1] - g[0])],
                                                0.5 * (g[1:] + g[:-1]),
                                                [g[-1] + 0.5 * (g[-1] - g[-2])]]),
                           density=True)
    shift = {f"{e:g}": float(np.median(q) - np.median(q0)) for e, q in ends.items()}
    weight = {f"{e:g}": float(np.exp(np.clip(z - z0, -700.0, 700.0))) for e, z in logz.items()}
    marg = {"posterior": dens, "median": float(med), "lo68": float(lo68), "hi68": float(hi68),
            "lo95": float(lo95), "hi95": float(hi95), "err": 0.5 * float(hi68 - lo68),
            "map": float(post["map"]), "mean": float(np.sum(w * pooled)),
            "sd": float(np.sqrt(np.sum(w * (pooled - np.sum(w * pooled)) ** 2)))}
    msg = ""
    if shift:
        moved = ", ".join(f"{v:+.4f} at eps_plate {k}" for k, v in shift.items())
        rel = ", ".join(f"{v:.3g} at eps_plate {k}" for k, v in weight.items())
        msg = (f"eps_plate is not fitted: eps is marginalised over eps_plate in "
               f"[{lo:g}, {hi:g}] (uniform prior; the design's simulations at {p0:g}); eps's "
               f"posterior median moves {moved}, the recordings' likelihood relative to "
               f"eps_plate = {p0:g} is {rel}, and the error bar holds that "
               f"({post['err']:.4f} at eps_plate = {p0:g} alone)")
    return {"posterior": marg, "prior": (lo, hi), "shift": shift, "evidence_ratio": weight,
            "any68": any68, "any95": any95,
            "results": results, "timings": (t_sim, t_emu), "message": msg}


def _log_evidence(grid: np.ndarray, deviance: np.ndarray) -> float:
    """log of the integral over eps of exp(-deviance / 2) (flat prior on the grid)."""
    m = float(np.nanmin(deviance))
    f = np.exp(-0.5 * (deviance - m))
    area = np.trapezoid(f, grid) if hasattr(np, "trapezoid") else np.trapz(f, grid)
    return float(np.log(max(area, 1e-300)) - 0.5 * m)


def _quantile_fn(grid: np.ndarray, density: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The quantiles ``u`` of a density on a grid (trapezoid CDF, linear interpolation)."""
    c = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(grid))])
    c = c / c[-1]
    keep = np.concatenate([[True], np.diff(c) > 0])
    return np.interp(u, c[keep], grid[keep])


def _score(runs, results_all, grid, likelihood="gauss", emulator_logdet=True):
    """Deviance, chi2 and the deviance with the recordings' own covariance in the log det,
    on the grid, summed over every run's summaries; and the emulators."""
    dev = np.zeros(grid.shape[0])
    chi2 = np.zeros(grid.shape[0])
    dev_own = np.zeros(grid.shape[0])
    emus = {}
    for ri, r in enumerate(runs):
        for s in r.summaries:
            pts: dict = {}
            segs: dict = {}
            for rj, th, _, o in results_all:
                if rj != ri:
                    continue
                v = getattr(o, s.kind)
                if v is None:
                    continue
                pts.setdefault(th, []).append(v)
                if getattr(o, f"{s.kind}_segments"):
                    sg = segs.setdefault(th, ([], []))
                    sg[0].extend(getattr(o, f"{s.kind}_segments"))
                    sg[1].extend(getattr(o, f"{s.kind}_segment_cov"))
            thetas = list(pts)
            extra = _short_record_cov(thetas, segs, len(s.value)) if segs else None
            emu = Emulator(np.array(thetas), [np.array(pts[t]) for t in thetas], extra=extra)
            pred = emu.predict(grid)
            sig = pred["sigma_sim"] + pred["extra"] if extra is not None else pred["sigma_sim"]
            phys = None
            if not emulator_logdet:
                phys = np.broadcast_to(s.cov, sig.shape) + (
                    pred["extra"] if extra is not None else 0.0)
            c, ld = chi2_terms(s.value, s.cov, pred["mean"], sig, phys)
            chi2 += c
            dev += deviance_terms(c, ld, s.n_blocks if likelihood == "t" else None)
            # the deviance with only the recording's own covariance in the log det (its
            # emulator's share depends on how dense the design is, not on the parameters):
            # what designs at different eps_plate are compared by (_marginalise_plate)
            own = np.broadcast_to(s.cov, sig.shape) + (pred["extra"] if extra is not None
                                                        else 0.0)
            L = np.linalg.cholesky(own + 1e-300 * np.eye(own.shape[-1]))
            dev_own += c + 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
            emus[(ri, s.kind)] = (emu, pred)
    return dev, chi2, emus, dev_own


def _short_record_cov(thetas, segs, K):
    """Per design point: the covariance a recording's own block estimate misses.

    A recording of a few hundred frames cannot see correlations longer than its blocks:
    near the transition where the column locks into a periodic state it switches between
    states over seconds, and the block estimate of Sigma_obs comes out several times too
    small (measured: 0.30 mm stated against 0.86 mm actual scatter of h_cm over 300-frame
    recordings at eps = 0.915).  The design's simulations, cut into segments as long as the
    recording and sampled at its frame rate, measure both the actual scatter of a
    recording's summaries and the mean of their block estimates; the difference is added
    to the likelihood's covariance.  A microphone trace's flights are cut the same way, in
    segments as long as the recording (s): in a fluidized column of 5 beads at Gamma 3.6 the
    mean flight of 8-s recordings scatters by 0.029 and 0.053 periods (16 seeds, eps = 0.89
    and 0.92) against block estimates of 0.021 and 0.025.  Returns a list of (K, K) arrays
    (zeros where too few segments).
    """
    out = []
    for th in thetas:
        m, c = segs.get(th, ([], []))
        if len(m) < 4:
            out.append(np.zeros((K, K)))
            continue
        m = np.asarray(m, float)
        actual = np.atleast_2d(np.cov(m, rowvar=False, ddof=1))
        out.append(actual - np.mean(np.asarray(c, float), axis=0))
    return out


def _posterior(axes, dev, fit_plate):
    if not fit_plate:
        return posterior_1d(axes[0], dev)
    return posterior_2d(axes[0], axes[1], dev.reshape(axes[0].size, axes[1].size))


def _region(axes, grid, dev, ranges):
    """The box where the deviance is within REFINE_DELTA of its minimum, widened a little."""
    keep = dev - dev.min() < REFINE_DELTA
    out = []
    for k, (lo, hi) in enumerate(ranges):
        a, b = grid[keep, k].min(), grid[keep, k].max()
        pad = max(0.15 * (b - a), 0.01 * (hi - lo))
        out.append((max(lo, a - pad), min(hi, b + pad)))
    return out


def _compare(runs, index, checks, emus, ibest):
    """Per-run measured vs simulated-at-best summaries; chi2 against the check runs."""
    rows, chi2_check, best_sims = [], 0.0, {}
    for ri, r in enumerate(runs):
        row = {"name": r.name, "folder": str(r.folder), "beads": r.conditions.beads,
               "bead_diameter_mm": r.conditions.diameter_m * 1e3,
               "frequency_hz": r.conditions.frequency_hz,
               "amplitude_mm": r.conditions.amplitude_m * 1e3, "gamma": r.conditions.gamma,
               "material": r.experiment.material, "used": list(r.kinds),
               "skipped": [list(x) for x in r.skipped], "observables": {}}
        mine = [o for (rj, _, _), o in zip(index, checks) if rj == ri]
        best_sims[r.name] = mine
        for s in r.summaries:
            sims = np.array([getattr(o, s.kind) for o in mine], float)
            emu, pred = emus[(ri, s.kind)]
            sim_mean = np.nanmean(sims, axis=0) if sims.size else np.full(len(s.value), np.nan)
            run_cov = pred["run_cov"][ibest]
            n = max(len(sims), 1)
            S = s.cov + run_cov / n
            rr = s.value - sim_mean
            try:
                chi2_check += float(rr @ np.linalg.solve(S, rr))
            except np.linalg.LinAlgError:
                chi2_check = float("nan")
            row["observables"][s.kind] = {
                "labels": list(s.labels), "measured": s.value.tolist(),
                "measured_err": s.err.tolist(), "simulated": sim_mean.tolist(),
                "simulated_err": np.sqrt(np.diag(run_cov) / n).tolist(),
                "emulated": pred["mean"][ibest].tolist(),
                "emulated_err": np.sqrt(np.diag(pred["sigma_sim"][ibest])).tolist(),
                "blocks": s.n_blocks, "block_samples": s.block_samples,
                "reused_analysis": bool(s.details.get("reused", False))}
        rows.append(row)
    return rows, chi2_check, best_sims


def _design_frame(runs, results_all) -> pd.DataFrame:
    rows = []
    for ri, th, stage, o in results_all:
        row = {"run": runs[ri].name, "stage": stage, "eps": o.eps, "eps_plate": o.eps_plate,
               "seed": o.seed, "wall_s": o.wall_s, "events": o.events}
        for s in runs[ri].summaries:
            v = getattr(o, s.kind)
            if v is not None:
                for lab, x in zip(s.labels, v):
                    row[f"{s.kind}:{lab}"] = x
        rows.append(row)
    return pd.DataFrame(rows)
