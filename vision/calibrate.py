"""Calibration: pixels to millimetres, and where z = 0 (the plate's mean surface) is.

Scale
    ``mm_per_px`` from ``experiment.toml`` when given.  Otherwise from the bead
    diameter: touching beads are exactly ``d`` apart and no two beads are ever
    closer, so the distribution of centre-to-centre distances of neighbours
    starts at ``d``.  :func:`scale_from_distances` fits its lower edge by maximum
    likelihood with a mixture of a contact peak (beads touching: ``N(d, s)``) and
    a continuum above ``d`` (beads apart: flat, or linear in the distance when
    that fits significantly better, as the gaps of a fluidised column, whose
    density rises above the edge, need) smeared by the same localisation noise ``s``,
    on the lowest quarter of the distances.  And, independently, from gravity: in free
    flight a bead's second difference of height over three consecutive frames is
    ``-g / fps^2`` (:func:`gravity_from_heights`), so ``mm_per_px = g / g_px``.  The two are
    combined by inverse-variance weighting unless they disagree (then the more precise is
    used, with a warning); far apart (:data:`SCALES_IMPOSSIBLE_SIGMA`), an error.

Zero
    With a fiducial (a mark fixed on the vibrating cell ``fiducial_offset_mm``
    below the plate's surface), the plate's surface is the fiducial plus the
    offset in every frame; :func:`fit_plate` fits ``c + A sin(2 pi f t + phi)``
    to it, ``c`` is the mean surface and ``A``, ``f`` are checked against
    ``experiment.toml``.  Without one (the fallback), the lowest position the
    bottom bead's centre ever takes is taken as the plate at its lowest,
    ``-A``, plus ``d/2``: ``z0 = min(s_1) - d/2 + A`` (A from
    ``experiment.toml``).  This assumes the bottom bead rests on the plate at
    the bottom of the stroke at least once in the recording; if it never does
    the zero is too high and every height too low by the smallest gap seen.
    The lowest position is the fitted lower edge of the distribution of the
    bottom bead's positions (the estimator of :func:`scale_from_distances`),
    not the noisy minimum.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from beadcol.common.constants import G_M_S2
from beadcol.common.errors import InputError, ParameterError, check_finite


@dataclass(frozen=True)
class ScaleFit:
    """Result of :func:`scale_from_distances` (px unless stated)."""

    diameter_px: float
    diameter_err_px: float
    noise_px: float
    contact_fraction: float
    n_used: int
    n_total: int
    success: bool
    message: str = ""
    fit_err_px: float = float("nan")
    """The curvature (Fisher) error of the edge, which treats every distance as independent."""
    jackknife_groups: int = 0
    """Groups of frames of the delete-one-group jackknife behind ``diameter_err_px`` (0: none;
    it is then the curvature error ``fit_err_px``)."""


@dataclass(frozen=True)
class GravityFit:
    """Result of :func:`gravity_from_heights`: free fall along the column's axis, in px."""

    g_px_s2: float
    """The acceleration of free fall along the axis (px/s^2): ``-second_difference_px fps^2``."""
    g_px_s2_err: float
    """Its statistical error: the delete-one-group jackknife over blocks of frames, at least
    the peak's width over the root of the triples in it."""
    second_difference_px: float
    """The free-flight peak of ``z[k+1] - 2 z[k] + z[k-1]`` (px; negative)."""
    noise_px: float
    """The peak's fitted width: the noise of one second difference (px)."""
    free_triples: float
    """Frame triples in the peak (the fitted weight times the triples in the window)."""
    n_window: int
    n_triples: int
    """Triples of consecutive frames with every bead found (all beads counted)."""
    success: bool
    message: str = ""
    fit_err_px_s2: float = float("nan")
    """The peak's width over the root of its triples (every triple independent), in px/s^2."""
    jackknife_groups: int = 0


@dataclass(frozen=True)
class PlateFit:
    """Result of :func:`fit_plate`: ``s(t) = mean_px + amplitude_px sin(2 pi f t + phase)``."""

    mean_px: float
    mean_err_px: float
    amplitude_px: float
    frequency_hz: float
    phase_rad: float
    rms_px: float
    n_frames: int
    success: bool
    message: str = ""


@dataclass(frozen=True)
class Calibration:
    """Everything inferred to turn axis heights in px into z in mm (z up from the plate's mean surface).

    ``z_mm = (s_px - zero_px) * mm_per_px``.  ``*_source`` say where each came
    from; ``warnings`` lists disagreements with ``experiment.toml``.
    """

    mm_per_px: float
    mm_per_px_err: float
    scale_source: str
    zero_px: float
    zero_err_px: float
    zero_source: str
    plate_amplitude_mm: float | None = None
    plate_frequency_hz: float | None = None
    plate_rms_mm: float | None = None
    scale_fit: ScaleFit | None = None
    warnings: tuple = field(default_factory=tuple)
    scale_pivot_mm: float = 0.0
    """The height whose z does not depend on the scale: the zero is placed a fixed length in mm
    from a point seen in px (the fiducial, ``-fiducial_offset_mm``; the fallback's lowest bead
    position, ``d/2 - A``), so a scale error ``e`` moves ``z`` by ``(z - pivot) e / scale``."""
    gravity_fit: GravityFit | None = None
    mm_per_px_diameter: float | None = None
    mm_per_px_diameter_err: float | None = None
    mm_per_px_gravity: float | None = None
    mm_per_px_gravity_err: float | None = None
    """The two independent scales (None when not measured) and their errors; the gravity's
    includes the error of ``gravity_m_s2`` itself when that is the default."""
    gravity_m_s2: float | None = None
    gravity_source: str | None = None
    """The acceleration of free fall used (m/s^2) and where it came from."""

    def z_mm(self, s_px):
        """Heights in mm above the plate's mean surface of axis heights ``s_px``."""
        return (np.asarray(s_px, float) - self.zero_px) * self.mm_per_px

    @property
    def zero_err_mm(self) -> float:
        return float(self.zero_err_px * self.mm_per_px)

    def z_err_mm(self, z_mm):
        """Calibration error (mm) of a height ``z_mm`` (or of a mean of heights, e.g. h_cm): the
        zero's error and the scale's, ``(z - scale_pivot_mm) mm_per_px_err / mm_per_px``, in
        quadrature (independent).  Every height shares it: it does not shrink with frames."""
        z = np.asarray(z_mm, float)
        rel = self.mm_per_px_err / self.mm_per_px if np.isfinite(self.mm_per_px_err) else 0.0
        return np.hypot(self.zero_err_mm, (z - self.scale_pivot_mm) * rel)

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("mm_per_px", "mm_per_px_err", "scale_source",
                                            "zero_px", "zero_err_px", "zero_source",
                                            "plate_amplitude_mm", "plate_frequency_hz",
                                            "plate_rms_mm", "scale_pivot_mm",
                                            "mm_per_px_diameter", "mm_per_px_diameter_err",
                                            "mm_per_px_gravity", "mm_per_px_gravity_err",
                                            "gravity_m_s2", "gravity_source")}
        d["warnings"] = list(self.warnings)
        if self.scale_fit is not None:
            d["scale_fit"] = self.scale_fit.__dict__.copy()
        if self.gravity_fit is not None:
            d["gravity_fit"] = self.gravity_fit.__dict__.copy()
        return d


_SQ2PI = math.sqrt(2.0 * math.pi)


def _ndtr(z, engine: str = "numba") -> np.ndarray:
    """The normal CDF of an array (a kernel: scipy.special costs a fresh process ~30 ms)."""
    from beadcol.vision._kernels import kernel
    z = np.ascontiguousarray(z, float)
    out = np.empty(z.size)
    kernel("ndtr", engine)(z.ravel(), out)
    return out.reshape(z.shape)


def scale_from_distances(distances_px, *, quantile: float = 0.25, min_count: int = 30,
                         noise_px_max: float | None = None, noise_px: float | None = None,
                         window_quantile: float = 0.1, groups=None,
                         engine: str = "numba") -> ScaleFit:
    """The bead diameter in px: the lower edge of the neighbour-distance distribution.

    Two stages.  A coarse binned grid fit of a contact peak plus a flat continuum
    on the lowest ``quantile`` of the distances places the edge to within the
    noise.  Then an unbinned maximum-likelihood fit on a narrow window -- from
    below the smallest distance to the ``window_quantile`` quantile, widened to
    hold the whole contact peak -- of a contact peak ``N(d, s)`` plus a continuum
    that starts at ``d`` and is linear in the distance there, both smeared by the
    localisation noise ``s``.  The narrow window matters: a fluidised column's
    gap density rises and falls within a few tenths of a pixel of contact, which
    no simple continuum follows over a wide window, and the edge then reads high.

    Parameters
    ----------
    distances_px : array_like
        Centre-to-centre distances of neighbouring beads (px), from many frames.
    quantile : float
        Fraction of the smallest distances the coarse fit uses.
    min_count : int
        Fewest distances in a window for a fit.
    noise_px_max : float, optional
        Upper bound of the smearing ``s`` (px) when it is fitted.
    noise_px : float, optional
        The smearing ``s`` (px), the noise of one distance, when it is known (the
        pipeline passes its estimate): ``s`` is then not fitted, which removes its
        trade-off against the edge when few beads touch.
    window_quantile : float
        Fraction of the smallest distances the fine fit's window reaches at least.
    groups : array_like of int, optional
        A label per distance (the pipeline passes blocks of consecutive frames).  With at
        least 5 groups, ``diameter_err_px`` is the delete-one-group jackknife error of the
        edge: distances of one frame, and of the frames of one contact, are correlated, so
        the curvature error (``fit_err_px``, every distance independent) understates the
        spread 2-3x.  Each jackknife fit is on the same window and starts from the full fit.
    engine : {'numba', 'python'}
        The fit's kernels (:mod:`vision._kernels`).

    Returns
    -------
    ScaleFit
        ``success=False`` with a message when there are too few distances.

    Examples
    --------
    Beads always touching, no noise: the edge is the common distance.

    >>> round(scale_from_distances(np.full(100, 20.0)).diameter_px, 6)
    20.0
    """
    x = np.asarray(distances_px, float).ravel()
    lab = None if groups is None else np.asarray(groups).ravel()
    if lab is not None and lab.shape != x.shape:
        raise ParameterError(f"groups: expected one label per distance ({x.size}), got {lab.size}")
    keep = np.isfinite(x) & (x > 0)
    o = np.argsort(x[keep], kind="stable")
    x = x[keep][o]
    if lab is not None:
        lab = lab[keep][o]
    check_finite("quantile", quantile, lo=0, hi=1, lo_open=True)
    check_finite("window_quantile", window_quantile, lo=0, hi=1, lo_open=True)
    if noise_px is not None:
        check_finite("noise_px", noise_px, lo=0, lo_open=True)
    n_tot = x.size
    if n_tot == 0:
        return ScaleFit(np.nan, np.nan, np.nan, np.nan, 0, 0, False, "no distances")
    m = max(int(math.ceil(quantile * n_tot)), min(min_count, n_tot))
    lowest = x[:m]
    if np.ptp(lowest) < 1e-9:
        return ScaleFit(float(lowest[0]), 0.0, 0.0, 1.0, m, n_tot, True, "all equal")
    if m < min(min_count, 10):
        return ScaleFit(float(lowest[0]), np.nan, np.nan, np.nan, m, n_tot, False,
                        f"only {m} distances: the edge is the smallest one, not fitted")
    upper = float(lowest[-1])
    lo = float(lowest[0])
    span = upper - lo
    s_max = 2 * span if noise_px_max is None else min(2 * span, float(noise_px_max))
    if noise_px is not None:
        s_max = max(s_max, float(noise_px))
    # 1. coarse: binned grid of (edge, smearing, peak weight), flat continuum
    nbins = int(np.clip(m // 8, 10, 60))
    edges = np.linspace(lo, upper, nbins + 1)
    counts = np.histogram(lowest, edges)[0].astype(float)
    s_grid = np.array([float(noise_px)]) if noise_px is not None else \
        np.exp(np.linspace(math.log(min(span, s_max) / 300), math.log(min(span, s_max)), 12))
    w_grid = np.linspace(0.0, 1.0, 11)
    dg = np.linspace(lo - 0.2 * span, upper + 0.2 * span, 61)
    e = edges[:, None, None]
    z = (e - dg[None, :, None]) / s_grid[None, None, :]          # (bins+1, d, s)
    cdf = _ndtr(z, engine)
    pdf = np.exp(-0.5 * z * z) / _SQ2PI
    pk = np.diff(cdf, axis=0) / np.maximum(cdf[-1] - cdf[0], 1e-300)
    ct = np.maximum(np.diff(s_grid * (z * cdf + pdf), axis=0), 0.0)
    ct = ct / np.maximum(ct.sum(axis=0), 1e-300)
    pr = w_grid[:, None, None, None] * pk[None] + (1 - w_grid[:, None, None, None]) * ct[None]
    ll = np.einsum("b,wbds->wds", counts, np.log(np.maximum(pr, 1e-300)))
    iw, idd, js = np.unravel_index(np.argmax(ll), ll.shape)
    d1, s1, w1 = float(dg[idd]), float(s_grid[js]), float(w_grid[iw])
    # 2. fine: unbinned fit on a narrow window above the smallest distance
    sg0 = float(noise_px) if noise_px is not None else s1
    w_lo = min(lo, d1 - 5 * sg0)
    k_hi = max(int(math.ceil(window_quantile * n_tot)), min(min_count, n_tot))
    w_hi = max(float(x[k_hi - 1]), d1 + 6 * sg0)
    win = (x >= w_lo) & (x <= w_hi)
    xs = x[win]
    fixed_s = noise_px is not None

    def unpack(par):
        d = par[0]
        sg = sg0 if fixed_s else math.exp(min(par[1], 50.0))
        k = 1 if fixed_s else 2
        w = math.sin(par[k]) ** 2  # bounded, without the plateaus of a saturated logistic
        a = par[k + 1]
        return d, sg, w, a

    from beadcol.vision._kernels import kernel
    obj, nm = kernel("edge_obj", engine), kernel("edge_fit", engine)
    bounds = (w_lo, w_hi, sg0, fixed_s, w_lo - 5 * sg0, w_hi, 1e-5 * span, s_max * 1.0001, -1.0)

    def nll(par, xs=xs):
        return obj(np.asarray(par, float), xs, *bounds)

    def nelder_mead(xs, simplex, xatol, fatol, maxiter):
        out = np.empty(simplex.shape[1])
        fv = nm(xs, *bounds, simplex, xatol, fatol, maxiter, out)
        return out, fv

    wstart = float(np.clip(w1, 0.02, 0.98))
    p0 = np.array([d1] + ([] if fixed_s else [math.log(s1)]) + [math.asin(math.sqrt(wstart)), 0.0])
    # scipy's default start: each non-zero coordinate moved by 5 %, zeros by 0.00025
    simplex = np.vstack([p0] + [p0 + np.eye(p0.size)[j] * (0.05 * p0[j] if p0[j] != 0 else 0.00025)
                                for j in range(p0.size)])
    par, fbest = nelder_mead(xs, simplex, 2e-5, 1e-5, 4000)
    ok = fbest < 1e29
    d, s, w, a = unpack(par)
    h = max(1e-5, 0.05 * s)
    pl, pm = par.copy(), par.copy()
    pl[0] += h
    pm[0] -= h
    f3 = [nll(pl), nll(par), nll(pm)]
    curv = (f3[0] - 2 * f3[1] + f3[2]) / h ** 2
    err = 1.0 / math.sqrt(curv) if curv > 0 and max(f3) < 1e29 else np.nan
    fit_err = err
    n_groups = 0
    if lab is not None and np.isfinite(fit_err):
        # delete-one-group jackknife: each fit on the same window, from the full fit
        lw = lab[win]
        ug = np.unique(lw)
        if ug.size >= 5:
            steps = np.diag([max(0.3 * sg0, 1e-3)] + ([] if fixed_s else [0.2]) +
                            [0.15, 0.3 / max(w_hi - w_lo, 1e-6)])
            jsim = np.vstack([par, par + steps])
            subs = [np.ascontiguousarray(xs[lw != gi]) for gi in ug]
            subs = [sub for sub in subs if sub.size >= 10]

            def fit(sub):
                return nelder_mead(sub, jsim, 1e-3, 1e-3, 1000)

            if engine != "python" and (os.cpu_count() or 1) > 1 and len(subs) > 1:
                # the fits are independent and the kernel releases the GIL: two at a time
                from concurrent.futures import ThreadPoolExecutor
                with ThreadPoolExecutor(max_workers=2) as ex:
                    fits = list(ex.map(fit, subs))
            else:
                fits = [fit(sub) for sub in subs]
            dj = [pj[0] for pj, fj in fits if fj < 1e29]
            if len(dj) >= 5:
                dj = np.asarray(dj)
                g = dj.size
                err = float(math.sqrt((g - 1) / g * np.sum((dj - dj.mean()) ** 2)))
                n_groups = int(g)
    return ScaleFit(float(d), float(err), float(s), float(w), int(xs.size), n_tot,
                    bool(ok), "" if ok else "the edge fit did not converge",
                    fit_err_px=float(fit_err), jackknife_groups=n_groups)


def fit_plate(s_px, t_s, frequency_hz: float, *, rel_span: float = 0.08) -> PlateFit:
    """Fit ``s(t) = c + a cos(2 pi f t) + b sin(2 pi f t)`` to the plate's positions.

    Parameters
    ----------
    s_px : array_like, shape (M,)
        Plate-surface height in each frame (px); NaN for frames without a fiducial.
    t_s : array_like, shape (M,)
        Frame times (s), from the frame index and the frame rate.
    frequency_hz : float
        The nominal drive frequency (``experiment.toml``); ``f`` is searched within
        ``+-rel_span`` of it (frames sample the motion stroboscopically, so only
        the alias nearest the nominal value is meaningful).

    Returns
    -------
    PlateFit
        ``success=False`` with a message when there are too few frames or the
        motion is not a sinusoid sampled at the frame rate (dropped frames,
        wrong fps); ``mean_px`` then falls back to the mid-range of the positions.
    """
    s = np.asarray(s_px, float)
    t = np.asarray(t_s, float)
    ok = np.isfinite(s)
    s, t = s[ok], t[ok]
    f0 = check_finite("frequency_hz", frequency_hz, lo=0, lo_open=True)
    if s.size < 8:
        return PlateFit(float(np.mean(s)) if s.size else np.nan, np.nan, np.nan, np.nan, np.nan,
                        np.nan, int(s.size), False, f"only {s.size} frames with a fiducial")
    def sinusoid_fit(t, s):
        """Grid over f (batched normal equations), then Gauss--Newton on (c, a, b, f)."""
        span = max(t.max() - t.min(), 1e-9)
        fs = np.arange(f0 * (1 - rel_span), f0 * (1 + rel_span), 0.2 / span)
        ph = 2 * np.pi * fs[:, None] * t[None, :]
        cs, sn = np.cos(ph), np.sin(ph)
        M = np.empty((fs.size, 3, 3))
        M[:, 0, 0] = float(s.size)
        M[:, 0, 1] = M[:, 1, 0] = cs.sum(1)
        M[:, 0, 2] = M[:, 2, 0] = sn.sum(1)
        M[:, 1, 1] = (cs * cs).sum(1)
        M[:, 2, 2] = (sn * sn).sum(1)
        M[:, 1, 2] = M[:, 2, 1] = (cs * sn).sum(1)
        rhs = np.stack([np.full(fs.size, s.sum()), cs @ s, sn @ s], axis=1)
        try:
            coef = np.linalg.solve(M, rhs[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:  # a degenerate trial frequency: least squares one by one
            coef = np.stack([np.linalg.lstsq(np.stack([np.ones_like(t), cs[i], sn[i]], 1), s,
                                             rcond=None)[0] for i in range(fs.size)])
        rss = float(s @ s) - np.einsum("ij,ij->i", coef, rhs)  # any least-squares solution
        j = int(np.argmin(rss))
        return newton(np.array([*coef[j], fs[j]], float), t, s)

    def resid(p, t, s):
        return p[0] + p[1] * np.cos(2 * np.pi * p[3] * t) + p[2] * np.sin(2 * np.pi * p[3] * t) - s

    def jac(p, t):
        w = 2 * np.pi * p[3] * t
        cw, sw = np.cos(w), np.sin(w)
        return np.stack([np.ones_like(t), cw, sw, 2 * np.pi * t * (p[2] * cw - p[1] * sw)], axis=1)

    def newton(par, t, s):
        """Gauss--Newton on (c, a, b, f) from ``par`` (a few steps: it starts close)."""
        cost = float(np.sum(resid(par, t, s) ** 2))
        for _ in range(20):
            try:
                step = np.linalg.lstsq(jac(par, t), -resid(par, t, s), rcond=None)[0]
            except np.linalg.LinAlgError:
                break
            trial = par + step
            tc = float(np.sum(resid(trial, t, s) ** 2))
            if not tc <= cost:
                break
            par, done = trial, cost - tc <= 1e-12 * max(cost, 1e-300)
            cost = tc
            if done:
                break
        return par

    # long videos: the frequency grid (its step ~ 1 / span) on the first 400 frames, then
    # Gauss--Newton over longer and longer stretches (each starts well inside its peak)
    k = min(s.size, 400)
    par = sinusoid_fit(t[:k], s[:k])
    while k < s.size:
        k = min(s.size, 4 * k)
        par = newton(par, t[:k], s[:k])
    c, a, b, f = (float(v) for v in par)
    res = resid(par, t, s)
    rms = float(np.sqrt(np.mean(res ** 2)))
    J = jac(par, t)
    try:
        cov = np.linalg.inv(J.T @ J) * rms ** 2 * s.size / max(s.size - 4, 1)
        cerr = float(math.sqrt(max(cov[0, 0], 0)))
    except np.linalg.LinAlgError:
        cerr = np.nan
    amp = float(math.hypot(a, b))
    phase = float(math.atan2(a, b))
    if rms > max(1.0, 0.15 * amp):
        lo, hi = np.quantile(s, [0.01, 0.99])
        return PlateFit(float((lo + hi) / 2), float(rms), float((hi - lo) / 2), float(f), phase, rms,
                        int(s.size), False,
                        f"plate motion is not a sinusoid sampled at the frame rate (rms residual "
                        f"{rms:.2f} px for amplitude {amp:.2f} px: dropped frames or a wrong fps?); "
                        f"mean surface from the mid-range instead")
    return PlateFit(float(c), cerr, amp, float(f), phase, rms, int(s.size), True)


JACKKNIFE_GROUPS = 10
"""Blocks of consecutive frames of the edge fits' jackknife errors (scale and fallback zero)."""

EDGE_SYSTEMATIC_NOISE = 1.0
"""Systematic error of the diameter from the edge, in units of one distance's localisation noise,
added in quadrature to its jackknife error.  With finite exposures a bead pair's exposure-mean
distance reaches d only when the beads touch for the whole exposure: pairs that chatter in and
out of contact sit a few hundredths of a pixel above d, which the noise cannot tell from contact,
so the edge reads high by up to about the noise.  Measured on forward-model videos of simulated
columns (1 ms exposures, 300 frames): the reference column (N = 10, 80 videos) read +0.03 px
high on average, a 4-bead column (eps = 0.7, 20 videos) +0.06 px, against a noise of 0.07 px;
with this term the error covers about 68 % / 95 % of them (see ``beadcol bench vision``)."""

EDGE_SYSTEMATIC_REL = 0.01
"""Relative systematic error of the scale from the bead diameter, added in quadrature to its
jackknife and noise terms.  The edge of the neighbour distances reads long wherever the beads'
exposure-mean distances seldom come down to d (pairs colliding within an exposure, sparse or
flying columns, streaks).  Measured on the robustness matrix's videos without ``mm_per_px``
(both forward models, 150 frames, 148 videos): the diameter's scale was off by an RMS of 1.5 %
at N = 6 and 0.4-0.9 % at N = 10, mostly low, against a median quoted error (without this
term) of 0.3-0.8 %.  With it, the scale from gravity, where it is found, dominates the
combination, as its precision (0.00-0.26 % off there) deserves."""


def _frame_groups(a) -> np.ndarray | None:
    """Labels of ``JACKKNIFE_GROUPS`` blocks of consecutive rows (frames) for every element."""
    a = np.asarray(a)
    if a.ndim == 0 or a.shape[0] < 2 * JACKKNIFE_GROUPS:
        return None
    g = (np.arange(a.shape[0]) * JACKKNIFE_GROUPS) // a.shape[0]
    return np.repeat(g, int(np.prod(a.shape[1:], dtype=int))) if a.ndim > 1 else g


GRAVITY_M_S2 = G_M_S2
"""The default acceleration of free fall (m/s^2): the simulation's (:data:`beadcol.common.constants.G_M_S2`).
``[site] gravity_m_s2`` in ``experiment.toml`` gives the lab's."""
GRAVITY_DEFAULT_REL_ERR = 0.0015
"""Relative error of the default ``GRAVITY_M_S2`` as the lab's gravity: on the Earth's surface
g runs from 9.780 (equator) to 9.832 m/s^2 (poles), +-0.26 % about 9.81; as a uniform
spread, 0.15 % standard deviation.  Not applied when ``[site] gravity_m_s2`` is given."""
MIN_FREE_TRIPLES = 20
"""Fewest frame triples in the free-flight peak for a scale from gravity.  With this and
:data:`GRAVITY_MAX_WIDTH`, measured on forward-model videos of simulated columns: the reference
column (N = 10, eps = 0.92, 300 frames, 80 videos) has 93-135 triples in a peak 0.74-1.47
noises wide, every one accepted; a denser 4-bead column (eps = 0.7, 160 frames, 48 videos) has
almost no free flight (4-13 truly free triples a video), and the 6 peaks the fit found there
(25-33 triples, 1.50-2.38 noises wide, the scale 0.3-1.0 % off) are all rejected."""
MIN_FREE_FRAMES = 20
"""Fewest distinct frames among the free-flight peak's triples: the beads of a column riding
the plate share one second difference per frame (the plate's), whose sampled sinusoid piles up
at its extremes into a sharp peak of many beads' triples but few frames."""
GRAVITY_WINDOW = 10.0
"""Half-width of the free-flight fit's window, in widths of the peak."""
GRAVITY_NEAR_WIDTHS = 3.0
"""A bead's triple is left out of the free-flight fit when, in one of its frames, the bead is
closer to a neighbour than contact plus this many peak widths (plus three distance noises): a
collision inside the triple shifts its second difference by the velocity change times the time
from the frame before it, while the pair was the relative velocity times that time from contact,
so the triples a collision spoils slightly -- those that would blend into the peak and widen or
shift it -- are the ones near contact.  Triples spoilt by more lie in the fit's continua."""
GRAVITY_MIN_NOISE_PAIRS = 10
"""Fewest pairs of consecutive free-flight triples of one bead (third differences) for the
measured localisation noise that sets the widest peak accepted (else the nominal noise)."""
GRAVITY_MAX_WIDTH = 1.6
"""Widest free-flight peak accepted, in units of the second difference's localisation noise
``sqrt(6) sigma``: a wider peak is a blend of triples a collision spoiled slightly, not free
flight."""
SCALES_DISAGREE_SIGMA = 3.0
"""The diameter's and the gravity's scales disagree when further apart than this many combined
standard deviations (then the more precise is used, with a warning)."""
SCALES_IMPOSSIBLE_SIGMA = 20.0
SCALES_IMPOSSIBLE_REL = 1.0
"""Two scales (diameter and gravity, or ``camera.mm_per_px`` and gravity) further apart than
:data:`SCALES_IMPOSSIBLE_SIGMA` combined standard deviations *and* than this fraction of the
smaller (a factor two) cannot both describe the recording: one of the fields they rest on is
wrong, and the analysis stops with an error naming them (no result is better than a wrong
one).  Closer, a measurement may be at fault (the diameter, the lower edge of the neighbour
distances, reads up to a third long in a sparse column where beads seldom touch): the more
precise scale is used, with a warning."""


def _impossible_scales(a: float, a_err: float, a_name: str, s_g: float, e_g: float,
                       a_fields: str, bead_diameter_mm: float, fps: float) -> None:
    """Raise :class:`InputError` when scale ``a`` (mm/px) and the gravity scale ``s_g`` are
    impossibly far apart (see :data:`SCALES_IMPOSSIBLE_SIGMA`); the message names the fields
    and the values that would reconcile them."""
    sig = math.hypot(a_err if np.isfinite(a_err) else 0.0, e_g)
    if not (sig > 0 and abs(a - s_g) > SCALES_IMPOSSIBLE_SIGMA * sig
            and abs(a - s_g) > SCALES_IMPOSSIBLE_REL * min(a, s_g)):
        return
    r = s_g / a
    raise InputError(
        f"impossible calibration: the scale from {a_name} ({a:.5g} +- {a_err:.2g} mm/px) and "
        f"the scale from free fall ({s_g:.5g} +- {e_g:.2g} mm/px) differ by a factor "
        f"{max(r, 1 / r):.3g}, {abs(a - s_g) / sig:.0f} sigma: one of {a_fields}, camera.fps "
        f"or [site] gravity_m_s2 in experiment.toml is wrong (they would agree with "
        f"column.bead_diameter_mm = {bead_diameter_mm * r:.4g} mm, or camera.mm_per_px = "
        f"{s_g:.5g}, or camera.fps = {fps * math.sqrt(r):.4g})")


def gravity_from_heights(heights_px, fps, *, noise_px: float | None = None,
                         contact_px: float | None = None, engine: str = "numba") -> GravityFit:
    """The acceleration of free fall along the column's axis (px/s^2) from the beads' heights.

    For a bead in free flight over frames ``k - 1, k, k + 1`` the second difference
    ``D = z[k+1] - 2 z[k] + z[k-1]`` is ``-g_px / fps^2`` exactly: the exposure-mean position
    of a parabola is its mid-exposure position minus the constant ``g T^2 / 24``, so motion
    blur cancels.  A collision or the plate inside a triple, a frame with a wrong dot count
    or a dropped frame spoil it.  So the second differences of every bead are pooled, the
    densest narrow window of them below ``-max(8 sqrt(6) noise, 1 px)`` (a column at rest has
    ``D = 0``) places the free-flight peak, and an EM fit of a Gaussian peak over the spoilt
    triples on a window of ``GRAVITY_WINDOW`` peak widths about it gives its centre.  The
    spoilt triples are modelled as two flat continua that start at the peak, one on each side
    (a collision at a uniform time inside a triple shifts it by the velocity change times a
    uniform fraction of a frame; kicks from below shift it up, from above down), smeared by
    the noise: on a 4-bead column (eps = 0.8) this halved the bias of a flat continuum.  Its error is the delete-one-group jackknife over
    :data:`JACKKNIFE_GROUPS` blocks of frames (triples of one flight are correlated), at least
    the peak's width over the root of its triples.

    Parameters
    ----------
    heights_px : array_like, shape (M, N)
        Each bead's height along the axis (px, up) in every frame, NaN where the frame is
        not good; frame ``k`` at time ``k / fps`` (no frame missing from the sequence).
    fps : float
        Frame rate (frames/s).
    noise_px : float, optional
        Localisation noise of one height (px): sets the peak's expected width
        ``sqrt(6) noise_px`` (default 0.1 px).
    contact_px : float, optional
        The distance of touching beads (px).  A bead within three distance noises of contact
        with the bead below in all three frames of a triple moves with it (a column riding
        the plate, a block of beads in flight), so its triple is left out: the beads of a
        column riding the plate share the plate's second difference, whose sampled sinusoid
        piles up into sharp peaks at its extremes.
    engine : {'numba', 'python'}

    Returns
    -------
    GravityFit
        ``success=False`` with a message saying why when no free flight is found: fewer than
        :data:`MIN_FREE_TRIPLES` triples in the peak, or a peak wider than
        :data:`GRAVITY_MAX_WIDTH` noises.
    """
    from beadcol.vision._kernels import kernel
    nan = float("nan")
    z = np.asarray(heights_px, float)
    if z.ndim == 1:
        z = z[:, None]
    if z.ndim != 2:
        raise ParameterError(f"heights_px: expected shape (frames, beads), got {z.shape}")
    f = check_finite("fps", fps, lo=0, lo_open=True)
    s0 = math.sqrt(6.0) * (float(noise_px) if noise_px is not None else 0.1)
    if noise_px is not None:
        check_finite("noise_px", noise_px, lo=0, lo_open=True)

    def fail(msg, n_tr=0, n_win=0):
        return GravityFit(nan, nan, nan, nan, 0.0, n_win, n_tr, False, msg)

    if z.shape[0] < 3:
        return fail("fewer than 3 frames")
    D = z[2:] - 2.0 * z[1:-1] + z[:-2]
    n_all = int(np.isfinite(D).sum())
    if contact_px is not None and z.shape[1] > 1 and np.isfinite(contact_px):
        gap = np.diff(z, axis=1) - float(contact_px)
        with np.errstate(invalid="ignore"):
            touch = gap < 3.0 * math.sqrt(2.0) * s0 / math.sqrt(6.0)
            # a collision spoils D by less than delta only if, in a frame of the triple, the
            # pair is within about delta of contact (a collision a time tau after a frame
            # shifts D by the velocity change times tau, and the pair was v_rel tau from
            # contact then); so no triple spoilt by a bead within the fit's window is kept
            near = gap < GRAVITY_NEAR_WIDTHS * s0 + 3.0 * math.sqrt(2.0) * s0 / math.sqrt(6.0)
        D[:, 1:][touch[2:] & touch[1:-1] & touch[:-2]] = np.nan
        near3 = near[2:] | near[1:-1] | near[:-2]  # (triples, N - 1): pair j, j + 1
        D[:, 1:][near3] = np.nan   # the upper bead of a pair near contact
        D[:, :-1][near3] = np.nan  # and the lower one
    kc = np.repeat(np.arange(1, z.shape[0] - 1), z.shape[1])
    x = D.ravel()
    good = np.isfinite(x)
    x, kc = x[good], kc[good]
    n_tr = int(x.size)
    if n_tr < MIN_FREE_TRIPLES:
        if n_all >= MIN_FREE_TRIPLES:
            return fail(f"only {n_tr} of {n_all} bead triples of consecutive frames have the "
                        f"bead clear of contact with its neighbours (beads moving together or "
                        f"colliding: no free flight)", n_tr)
        return fail(f"only {n_tr} triples of consecutive frames with every bead found", n_tr)
    cut = -max(8.0 * s0, 1.0)
    xs = np.sort(x[x < cut])
    if xs.size < MIN_FREE_TRIPLES:
        return fail(f"only {xs.size} of {n_tr} frame triples show a bead falling (second "
                    f"difference below {cut:.2f} px)", n_tr)
    ends = np.searchsorted(xs, xs + 4.0 * s0, side="right")
    cnt = ends - np.arange(xs.size)
    i = int(np.argmax(cnt))
    if cnt[i] < MIN_FREE_TRIPLES:
        return fail(f"no free-flight peak: at most {int(cnt[i])} of {n_tr} frame triples within "
                    f"{4 * s0:.2f} px of each other (needs {MIN_FREE_TRIPLES})", n_tr)
    m = float(np.median(xs[i:ends[i]]))
    em = kernel("peak_em", engine)
    half = GRAVITY_WINDOW * s0
    par = np.array([m, s0, 0.5, 0.25])
    for _ in range(5):
        sel = np.abs(x - m) <= half
        xw = np.ascontiguousarray(x[sel])
        par = np.array([m, max(par[1], 1e-3 * s0), 0.5, 0.25])
        it = em(xw, m - half, m + half, par, 1e-7, 500, np.empty(xw.size))
        if it < 0:
            return fail("the free-flight fit collapsed (no peak)", n_tr, int(xw.size))
        settled = GRAVITY_WINDOW * par[1] <= 1.25 * half and abs(par[0] - m) <= 0.1 * half
        if settled:
            break
        m, half = float(par[0]), GRAVITY_WINDOW * max(float(par[1]), s0)
    else:
        return fail("the free-flight fit's window did not settle", n_tr, int(xw.size))
    mu, sg, w = (float(v) for v in par[:3])
    n_free = w * xw.size
    if n_free < MIN_FREE_TRIPLES:
        return fail(f"only {n_free:.0f} frame triples in free flight (needs {MIN_FREE_TRIPLES})",
                    n_tr, int(xw.size))
    n_frames_peak = int(np.unique(kc[sel][np.abs(xw - mu) <= 2.0 * sg]).size)
    if n_frames_peak < MIN_FREE_FRAMES:
        return fail(f"the second differences' peak at {mu:.2f} px holds triples of only "
                    f"{n_frames_peak} distinct frames (needs {MIN_FREE_FRAMES}): beads moving "
                    f"together (riding the plate), not free flight", n_tr, int(xw.size))
    # the localisation noise of these heights, measured: consecutive triples of one bead in the
    # window give third differences z[k+2] - 3 z[k+1] + 3 z[k] - z[k-1], zero for a parabola and
    # sqrt(20) sigma of noise (streaks, defocus and textured backgrounds localise worse than the
    # round dot the nominal noise describes)
    Dw = np.where(np.abs(D - mu) <= half, D, np.nan)
    t3 = (Dw[1:] - Dw[:-1]).ravel()
    t3 = t3[np.isfinite(t3)]
    s_ref = s0
    noise_meas = nan
    if t3.size >= GRAVITY_MIN_NOISE_PAIRS:
        noise_meas = 1.4826 * float(np.median(np.abs(t3 - np.median(t3)))) / math.sqrt(20.0)
        s_ref = max(s0, math.sqrt(6.0) * noise_meas)
    if sg > GRAVITY_MAX_WIDTH * s_ref:
        return fail(f"the second differences' peak is {sg:.3f} px wide, more than "
                    f"{GRAVITY_MAX_WIDTH:g}x the {s_ref:.3f} px the localisation noise gives: a "
                    f"blend of triples spoilt by collisions, not free flight", n_tr, int(xw.size))
    fit_err = sg / math.sqrt(n_free)
    err = fit_err
    n_groups = 0
    grp = _frame_groups(np.arange(z.shape[0]))
    if grp is not None:
        gw = grp[kc[sel]]
        mus = []
        for g in np.unique(gw):
            sub = np.ascontiguousarray(xw[gw != g])
            pj = par.copy()
            if sub.size >= MIN_FREE_TRIPLES and em(sub, m - half, m + half, pj, 1e-7, 500,
                                                    np.empty(sub.size)) > 0:
                mus.append(pj[0])
        if len(mus) >= 5:
            mus = np.asarray(mus)
            G = mus.size
            err = max(fit_err, float(math.sqrt((G - 1) / G * np.sum((mus - mus.mean()) ** 2))))
            n_groups = int(G)
    f2 = f * f
    return GravityFit(float(-mu * f2), float(err * f2), mu, sg, float(n_free), int(xw.size), n_tr,
                      True, "", fit_err_px_s2=float(fit_err * f2), jackknife_groups=n_groups)


def _contact_edge(b, wt, a_px, noise):
    """Lower edge of ``b - a_px sin(wt + phi)`` over the phase ``phi`` that raises it most.

    Returns ``(edge, phi, spacing)``: the edge (px), the phase (rad) and the spacing of the
    two lowest values (px).  The phase maximises a low order statistic (the ``M/200``-th
    smallest) on a grid of 240, refined on a grid 40x finer.  The edge is the lowest value:
    the bottom bead's gap to the plate is never negative and is zero at each contact, and a
    video samples a contact's neighbourhood sparsely (the bead arrives and leaves at the
    relative speed of the impact), so the values above the edge spread out from it rather
    than pile up into a peak whose centre could be fitted: a fitted peak reads 0.2-0.4 px
    high on the first forward model's columns, and far more where the bead seldom rests.
    The spacing of the two lowest values measures how closely a contact was caught.
    """
    j = max(2, b.size // 200)

    def low_at(phis):
        R = b[None, :] - a_px * np.sin(wt[None, :] + phis[:, None])
        return np.partition(R, j, axis=1)[:, j]

    phis = np.linspace(0, 2 * math.pi, 240, endpoint=False)
    i = int(np.argmax(low_at(phis)))
    fine = phis[i] + np.linspace(-1, 1, 41) * (phis[1] - phis[0])
    phi = float(fine[int(np.argmax(low_at(fine)))])
    r = np.sort(b - a_px * np.sin(wt + phi))
    return float(r[0]), phi, float(r[1] - r[0]) if r.size > 1 else float(noise)


def calibrate(*, bead_diameter_mm: float, amplitude_mm: float, frequency_hz: float,
              fps: float | None, mm_per_px: float | None, distances_px=None,
              bottom_s_px=None, fiducial_s_px=None, fiducial_offset_mm: float | None = None,
              localisation_px: float = 0.1, heights_px=None,
              gravity_m_s2: float | None = None) -> Calibration:
    """Combine the scale and the zero into a :class:`Calibration`.

    Parameters
    ----------
    bead_diameter_mm, amplitude_mm, frequency_hz : float
        From ``experiment.toml``.
    fps : float or None
        Frame rate (frames/s), needed for the plate fit.
    mm_per_px : float or None
        Known scale; None to calibrate from ``distances_px``.
    distances_px : array_like, optional
        Neighbour distances (px) for the scale, shape (frames, N - 1) in frame order (the
        jackknife error groups consecutive frames); a 1-D array is taken as one per frame.
    bottom_s_px : array_like, shape (M,)
        Height of the bottom bead in every frame (px, NaN where the frame is not good), for
        the fallback zero; frame k is at time k / fps.
    fiducial_s_px : array_like, shape (M,), optional
        Height of the fiducial per frame (px, NaN where missing).
    fiducial_offset_mm : float, optional
        How far below the plate's surface the fiducial is (mm).
    localisation_px : float
        Localisation error of one dot (px), the fallback zero's uncertainty.
    heights_px : array_like, shape (M, N), optional
        Every bead's height (px, up) per frame, NaN where the frame is not good, for the scale
        from gravity (:func:`gravity_from_heights`; needs ``fps``).  Without ``mm_per_px`` it
        is combined with the diameter's scale by inverse-variance weighting, unless the two
        disagree by more than :data:`SCALES_DISAGREE_SIGMA` combined standard deviations (a
        wrong frame rate or bead diameter): then the more precise one is used (gravity's when
        few beads touch), with a warning.  With
        ``mm_per_px`` it is only a check (a warning when it disagrees).
    gravity_m_s2 : float, optional
        The lab's acceleration of free fall (``[site] gravity_m_s2``); default
        :data:`GRAVITY_M_S2`, whose error as the lab's, :data:`GRAVITY_DEFAULT_REL_ERR`, is
        then part of the gravity scale's error.

    Raises
    ------
    InputError
        Two scales impossibly far apart (:data:`SCALES_IMPOSSIBLE_SIGMA`; the message names
        the fields they rest on); no scale can be had (no ``mm_per_px``, too few distances and
        no free flight), or no zero (no fiducial positions and no bottom-bead positions).
    """
    d_mm = check_finite("bead_diameter_mm", bead_diameter_mm, lo=0, lo_open=True)
    warnings: list[str] = []
    fit = None
    # the scale from gravity (free flight), independent of the bead diameter
    g_given = gravity_m_s2 is not None
    g_used = check_finite("gravity_m_s2", gravity_m_s2, lo=0, lo_open=True) if g_given \
        else GRAVITY_M_S2
    g_src = ("experiment.toml ([site] gravity_m_s2)" if g_given else
             f"default {GRAVITY_M_S2:g} m/s^2 (set [site] gravity_m_s2 for the lab's; its "
             f"+-{100 * GRAVITY_DEFAULT_REL_ERR:.2f} % is in the gravity scale's error)")
    gfit = None
    s_d = e_d = s_g = e_g = None
    if mm_per_px is None:
        dist = np.asarray(distances_px if distances_px is not None else [], float)
        # a distance's noise: two localisations; frames (rows) in JACKKNIFE_GROUPS blocks
        fit = scale_from_distances(dist.ravel(), noise_px=math.sqrt(2) * localisation_px,
                                   groups=_frame_groups(dist))
    if heights_px is not None:
        if fps:
            contact = None  # the distance of touching beads, to leave out beads moving together
            if mm_per_px is not None:
                contact = d_mm / check_finite("mm_per_px", mm_per_px, lo=0, lo_open=True)
            elif np.isfinite(fit.diameter_px):
                contact = float(fit.diameter_px)
            gfit = gravity_from_heights(heights_px, fps, noise_px=max(localisation_px, 1e-3),
                                        contact_px=contact)
        else:
            nan = float("nan")
            gfit = GravityFit(nan, nan, nan, nan, 0.0, 0, 0, False, "no frame rate")
        if gfit.success and gfit.g_px_s2 > 0:
            s_g = g_used * 1e3 / gfit.g_px_s2
            e_g = s_g * math.hypot(gfit.g_px_s2_err / gfit.g_px_s2,
                                   0.0 if g_given else GRAVITY_DEFAULT_REL_ERR)
    g_why = "" if gfit is None or s_g is not None else gfit.message
    if mm_per_px is not None:
        scale = check_finite("mm_per_px", mm_per_px, lo=0, lo_open=True)
        scale_err = 0.0
        source = "experiment.toml"
        if s_g is not None:
            _impossible_scales(scale, 0.0, "camera.mm_per_px", s_g, e_g, "camera.mm_per_px",
                               d_mm, fps)
        if s_g is not None and abs(s_g - scale) > SCALES_DISAGREE_SIGMA * e_g:
            warnings.append(f"the scale from gravity, {s_g:.5g} +- {e_g:.2g} mm/px, disagrees with "
                            f"camera.mm_per_px = {scale:g} by {abs(s_g - scale) / e_g:.1f} sigma "
                            f"(a wrong camera.fps, mm_per_px or [site] gravity_m_s2?); "
                            f"camera.mm_per_px is used")
    else:
        if np.isfinite(fit.diameter_px) and fit.diameter_px > 0:
            if not fit.success:
                warnings.append(f"scale from the bead diameter is rough: {fit.message}")
            s_d = d_mm / fit.diameter_px
            sys_px = EDGE_SYSTEMATIC_NOISE * math.sqrt(2) * localisation_px
            e_d = s_d * math.hypot(math.hypot(fit.diameter_err_px, sys_px) / fit.diameter_px,
                                   EDGE_SYSTEMATIC_REL) if np.isfinite(
                fit.diameter_err_px) else np.nan
            few_contacts = fit.contact_fraction < 0.05 and fit.n_used < 100
            if few_contacts:
                warnings.append("few touching beads seen: the diameter (lower edge of the "
                                "distance distribution) may be overestimated")
        elif s_g is None:
            raise InputError("camera.mm_per_px is not given and neither the bead diameter nor "
                             "free fall can be measured (no frames with all beads detected"
                             + (f"; gravity: {g_why}" if g_why else "") + "); add "
                             "[camera] mm_per_px to experiment.toml")
        if s_d is not None and s_g is not None:
            _impossible_scales(s_d, e_d, "the bead diameter", s_g, e_g,
                               "column.bead_diameter_mm", d_mm, fps)
        if s_d is not None and s_g is not None and np.isfinite(e_d) and e_d > 0:
            sig = math.hypot(e_d, e_g)
            if abs(s_d - s_g) > SCALES_DISAGREE_SIGMA * sig:
                # the more precise one is used; with few beads touching, gravity's (the
                # diameter is the lower edge of the neighbour distances and reads long)
                use_g = few_contacts or e_g < e_d
                warnings.append(f"the scales from the bead diameter ({s_d:.5g} +- {e_d:.2g} "
                                f"mm/px) and from gravity ({s_g:.5g} +- {e_g:.2g} mm/px) disagree "
                                f"by {abs(s_d - s_g) / sig:.1f} sigma: a wrong camera.fps (the "
                                f"gravity scale goes with its square), column.bead_diameter_mm "
                                f"or [site] gravity_m_s2?  " + (
                                    "The scale from gravity is used (the more precise, or few "
                                    "beads touch)" if use_g else
                                    "The bead diameter's is used (the more precise)"))
                scale, scale_err, source = (s_g, e_g, "gravity") if use_g else (
                    s_d, e_d, "bead diameter")
            else:
                wd, wg = 1.0 / e_d ** 2, 1.0 / e_g ** 2
                scale = (wd * s_d + wg * s_g) / (wd + wg)
                scale_err = 1.0 / math.sqrt(wd + wg)
                source = "bead diameter + gravity"
        elif s_g is None:
            scale, scale_err, source = s_d, e_d, "bead diameter"
            warnings.append("scale from the bead diameter alone: no scale from gravity ("
                            + (g_why or "no heights") + ")")
        else:  # gravity alone: the diameter failed or has no error
            scale, scale_err, source = s_g, e_g, "gravity"
            warnings.append("scale from gravity alone: the bead diameter "
                            + ("has no error estimate" if s_d is not None else
                               "cannot be measured"))
    amp_mm = float(amplitude_mm)
    plate_amp = plate_f = plate_rms = None
    if fiducial_s_px is not None and fiducial_offset_mm is not None and np.isfinite(
            np.asarray(fiducial_s_px, float)).sum() >= 8 and fps:
        fs = np.asarray(fiducial_s_px, float)
        t = np.arange(fs.size) / fps
        pf = fit_plate(fs, t, frequency_hz)
        zero = pf.mean_px + fiducial_offset_mm / scale
        zero_err = pf.mean_err_px if np.isfinite(pf.mean_err_px) else localisation_px
        zsrc = "fiducial"
        pivot = -float(fiducial_offset_mm)
        plate_amp = pf.amplitude_px * scale
        plate_f = pf.frequency_hz
        plate_rms = pf.rms_px * scale
        if not pf.success:
            warnings.append(pf.message)
        elif amp_mm > 0 and plate_amp < 0.1 * amp_mm + 2 * localisation_px * scale:
            warnings.append(f"the fiducial does not move ({plate_amp:.3f} mm of amplitude against "
                            f"drive.amplitude_mm = {amp_mm:g}): a mark on the cell, not on the "
                            f"plate; it gives the plate's mean surface only")
        else:
            if amp_mm > 0 and abs(plate_amp - amp_mm) > 0.1 * amp_mm + 2 * localisation_px * scale:
                warnings.append(f"plate amplitude from the fiducial {plate_amp:.3f} mm differs from "
                                f"drive.amplitude_mm = {amp_mm:g} by more than 10 %")
            if abs(plate_f - frequency_hz) > 0.01 * frequency_hz:
                warnings.append(f"plate frequency from the fiducial {plate_f:.3f} Hz differs from "
                                f"drive.frequency_hz = {frequency_hz:g} by more than 1 %")
    else:
        b_all = np.asarray(bottom_s_px if bottom_s_px is not None else [], float).ravel()
        kk = np.flatnonzero(np.isfinite(b_all))
        b = b_all[kk]
        if b.size == 0:
            raise InputError("no fiducial and no frame with all beads detected: the plate's "
                             "surface (z = 0) cannot be placed")
        a_px = amp_mm / scale
        pivot = 0.5 * d_mm - amp_mm
        zsrc = "lowest bead (fallback: bottom bead on the plate at the bottom of the stroke)"
        noise = max(localisation_px, 1e-3)
        # the lowest position is the plate's lowest, -A, plus d/2 (when the bottom bead rests
        # on the plate at the bottom of the stroke at least once)
        shift = float(b.min()) - 10.0
        edge = scale_from_distances(b - shift, noise_px=noise, groups=_frame_groups(b)) \
            if b.size >= 10 else None
        low = edge.diameter_px + shift if edge is not None and np.isfinite(edge.diameter_px) \
            else float(b.min())
        zero = low - 0.5 * d_mm / scale + a_px
        zero_err = float(edge.diameter_err_px) if edge is not None and np.isfinite(
            edge.diameter_err_px) else float(localisation_px)
        if fps and frequency_hz > 0 and a_px > 3 * localisation_px and b.size >= 30:
            # better: the bottom bead rests on the plate at many phases, not only at the bottom
            # of the stroke, so its height minus the plate's motion A sin(w t + phi) has its
            # lower edge at zero + d/2; the plate's phase is the one that raises that edge most
            wt = 2 * math.pi * float(frequency_hz) * kk / float(fps)
            low_c, phi, spacing = _contact_edge(b, wt, a_px, noise)
            plate = a_px * np.sin(wt + phi)
            r = b - plate
            # the contacts line up (a wrong frequency smears them out): many more frames near
            # the edge (within d/20) than without the plate's motion
            tol = 0.05 * d_mm / scale
            n_near_c = int(np.sum(r < low_c + tol))
            n_near = int(np.sum(b < low + tol))
            lined_up = n_near_c >= max(10, 2 * n_near)
            groups = _frame_groups(b)
            lows = []
            if groups is not None:  # jackknife of the whole estimate (phase and edge)
                for g in range(JACKKNIFE_GROUPS):
                    keep = groups != g
                    lows.append(_contact_edge(b[keep], wt[keep], a_px, noise)[0])
            lows = np.asarray([v for v in lows if np.isfinite(v)])
            G = lows.size
            e_jk = float(math.sqrt((G - 1) / G * np.sum((lows - lows.mean()) ** 2))) \
                if G >= 5 else spacing
            # the bead's lowest gap is the plate's surface plus d/2 to within how closely a
            # contact was caught: the spacing of the two lowest values (a bead that seldom
            # rests on the plate leaves it wide) with the jackknife's spread
            zero_low = zero
            zero = low_c - 0.5 * d_mm / scale
            zero_err = float(math.sqrt(e_jk ** 2 + spacing ** 2 + noise ** 2))
            # heights at contact are fixed in mm from the plate: the scale's pivot
            near = r <= max(low_c + 2 * max(noise, zero_err), np.partition(r, 4)[4])
            pivot = 0.5 * d_mm + float(np.mean(plate[near])) * scale
            zsrc = ("bottom bead on the plate (fallback: the lowest height of the bottom bead "
                    "minus the plate's motion at the drive's frequency and amplitude)")
            if not lined_up:
                # few contacts caught (a column that seldom rests on the plate), or a wrong
                # frequency: both the lowest height less the plate's motion and the lowest
                # height at the bottom of the stroke bound the surface from above; the error
                # spans half their difference
                zero_err = max(zero_err, 0.5 * abs(zero_low - zero))
                warnings.append(
                    f"no fiducial: few frames catch the bottom bead on the plate ({n_near_c} "
                    f"within d/20 of its lowest height less the plate's motion at "
                    f"drive.frequency_hz; a wrong frequency or fps would do that too): z = 0 "
                    f"from that lowest height, its error widened to "
                    f"{zero_err * scale:.3f} mm; a fiducial places z = 0 better")
        if fiducial_offset_mm is not None:
            warnings.append("camera.fiducial_offset_mm is set but too few frames showed the "
                            "fiducial; z = 0 from the fallback")
    return Calibration(mm_per_px=float(scale), mm_per_px_err=float(scale_err), scale_source=source,
                       zero_px=float(zero), zero_err_px=float(zero_err), zero_source=zsrc,
                       plate_amplitude_mm=plate_amp, plate_frequency_hz=plate_f,
                       plate_rms_mm=plate_rms, scale_fit=fit, warnings=tuple(warnings),
                       scale_pivot_mm=float(pivot), gravity_fit=gfit,
                       mm_per_px_diameter=_opt(s_d), mm_per_px_diameter_err=_opt(e_d),
                       mm_per_px_gravity=_opt(s_g), mm_per_px_gravity_err=_opt(e_g),
                       gravity_m_s2=float(g_used), gravity_source=g_src)


def _opt(v) -> float | None:
    return None if v is None else float(v)
