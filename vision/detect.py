"""Finding the column and the light dots in each frame.

Two steps:

* :func:`find_column` looks at a few frames (the first ``setup_frames``): it
  maps the hot pixels (sharp, static outliers of the temporal median), finds
  candidate dots everywhere with a white top-hat (which keeps step edges such
  as the window's and large glare out), fits the column's axis to them with a
  Hough vote over tilts of +-``max_tilt_deg`` and a least-squares refinement,
  measures the PSF width across the axis (motion blur is along it) and the
  noise of the detection profile.  The result is a :class:`ColumnGeometry`.
* :func:`detect_frame` works only inside the band around the axis: a
  Gaussian-weighted sum across the band minus the background beside it gives
  a profile along the column; runs of the matched-filtered profile above
  ``threshold_sigma`` noise levels are dots (localised by a Gaussian fit on the
  raw pixels, ``method='gauss'``, or by the profile centroid,
  ``method='centroid'``) or motion streaks (the profile centroid: the bead's
  mean position over the exposure), split into equal-mass parts when one run
  holds the light of several beads.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from beadcol.common.errors import InputError, ParameterError, check_finite
from beadcol.vision import _kernels as K

logger = logging.getLogger(__name__)

METHODS = ("gauss", "centroid")


@dataclass(frozen=True)
class ColumnGeometry:
    """Where the column is in the image and how its dots look (pixels).

    The axis is ``x = axis_x_px + axis_slope * (y - y_ref_px)`` (image column
    ``x``, row ``y``); ``tilt_deg`` is its angle from the vertical, positive
    when it leans right going up.  Heights along the axis, ``s_px``, grow
    upwards from the row ``y_ref_px``.  Work is confined to the crop
    ``rows[0]:rows[1], cols[0]:cols[1]`` and within it to ``half_band_px``
    columns either side of the axis.
    """

    shape: tuple
    axis_x_px: float
    axis_slope: float
    y_ref_px: float
    rows: tuple
    cols: tuple
    half_band_px: int
    psf_sigma_px: float
    noise: float
    threshold: float
    threshold_sigma: float
    mass_px: float
    hot_pixels: np.ndarray = field(repr=False)
    axis_rms_px: float = 0.0
    setup_frames: int = 0
    ring_px: tuple = (1, 3)
    baseline: np.ndarray | None = field(default=None, repr=False)
    # precomputed per-row band weights (crop coordinates), see _prepare
    _tables: dict = field(default=None, repr=False, compare=False)

    @property
    def tilt_deg(self) -> float:
        """Tilt of the axis from the image vertical (deg, positive leaning right going up)."""
        return -math.degrees(math.atan(self.axis_slope))

    def axis_x(self, y_px):
        """Image column of the axis at image row(s) ``y_px``."""
        return self.axis_x_px + self.axis_slope * (np.asarray(y_px, float) - self.y_ref_px)

    def s_px(self, x_px, y_px):
        """Height along the axis (px, upwards from ``y_ref_px``) of image points."""
        th = math.atan(self.axis_slope)
        return ((self.y_ref_px - np.asarray(y_px, float)) * math.cos(th)
                - (np.asarray(x_px, float) - self.axis_x_px) * math.sin(th))

    def point(self, s_px):
        """Image (x, y) of the points of the axis at heights ``s_px``."""
        th = math.atan(self.axis_slope)
        s = np.asarray(s_px, float)
        return self.axis_x_px - s * math.sin(th), self.y_ref_px - s * math.cos(th)

    def to_dict(self) -> dict:
        return {"axis_x_px": self.axis_x_px, "axis_slope": self.axis_slope,
                "tilt_deg": self.tilt_deg, "y_ref_px": self.y_ref_px,
                "crop_rows": list(self.rows), "crop_cols": list(self.cols),
                "half_band_px": self.half_band_px, "psf_sigma_px": self.psf_sigma_px,
                "profile_noise": self.noise, "threshold": self.threshold,
                "threshold_sigma": self.threshold_sigma, "dot_mass": self.mass_px,
                "hot_pixels": self.hot_pixels.tolist(), "axis_rms_px": self.axis_rms_px,
                "setup_frames": self.setup_frames, "ring_px": list(self.ring_px)}


@dataclass
class FrameDetections:
    """The dots found in one frame, bottom (largest row) first.

    Attributes
    ----------
    x_px, y_px : ndarray, shape (n,)
        Image position of each dot (px; for a streak, the exposure-mean position).
    s_px : ndarray, shape (n,)
        Height along the axis (px, upwards from ``ColumnGeometry.y_ref_px``).
    mass : ndarray, shape (n,)
        Integrated profile of the dot (arbitrary units, ~constant per dot).
    kind : ndarray of int, shape (n,)
        0 Gaussian fit, 1 centroid, 2 streak, 3 part of a split streak.
    length_px : ndarray, shape (n,)
        Length of the run above threshold (px).
    runs : int
        Runs above threshold (before splitting).
    """

    x_px: np.ndarray
    y_px: np.ndarray
    s_px: np.ndarray
    mass: np.ndarray
    kind: np.ndarray
    length_px: np.ndarray
    runs: int
    _table: np.ndarray = field(default=None, repr=False)
    _profile: np.ndarray = field(default=None, repr=False)

    def __len__(self) -> int:
        return int(self.s_px.size)


# ---------------------------------------------------------------------------------------
def _median(x: np.ndarray) -> float:
    """``np.median`` of a 1-D float array (float64 or float32), exactly, by one partition
    (about 2x faster)."""
    n = x.size
    if n == 0 or np.isnan(x).any():
        return float(np.median(x))
    h = n // 2
    if n % 2:
        return float(np.partition(x, h)[h])
    part = np.partition(x, (h - 1, h))
    return float((part[h - 1] + part[h]) / 2)


def _robust_std(x: np.ndarray) -> float:
    x = np.asarray(x, float).ravel()
    med = _median(x)
    return 1.4826 * _median(np.abs(x - med))


def _image_stats(img: np.ndarray, step: int = 3) -> tuple[float, float]:
    """Median and robust standard deviation of an image from every ``step``-th pixel of every
    ``step``-th row (the statistics of a large, mostly empty image; 9x fewer values to sort)."""
    sub = np.asarray(img[::step, ::step], np.float32).ravel()
    med = _median(sub)
    return med, 1.4826 * _median(np.abs(sub - med))


def _hot_pixels(med: np.ndarray) -> np.ndarray:
    """Static, one-pixel outliers of the temporal median ``med``: (row, col) pairs."""
    import cv2
    med = med.astype(np.float32)
    diff = med - cv2.medianBlur(med, 3)
    noise = max(_robust_std(diff), 0.5)
    cand = np.argwhere(diff > 8 * noise + 3)
    hot = []
    h, w = med.shape
    for r, c in cand:
        if r == 0 or c == 0 or r == h - 1 or c == w - 1:
            hot.append((r, c))
            continue
        nb = med[r - 1:r + 2, c - 1:c + 2].copy()
        nb[1, 1] = np.nan
        base = np.nanmedian(med[max(r - 3, 0):r + 4, max(c - 3, 0):c + 4])
        # sharp: the neighbours carry little of the excess (a PSF-sized dot's carry ~70 %)
        if np.nanmean(nb) - base < 0.35 * (med[r, c] - base):
            hot.append((r, c))
    return np.asarray(hot, dtype=np.int64).reshape(-1, 2)


def _repair_index(hot: np.ndarray, shape) -> tuple | None:
    """Index arrays of :func:`_repair` for the hot pixels ``hot`` in frames of ``shape``."""
    if hot.size == 0:
        return None
    h, w = shape
    r, c = hot[:, 0], hot[:, 1]
    return (r, c, np.clip(r - 1, 0, h - 1), np.clip(r + 1, 0, h - 1), np.clip(c - 1, 0, w - 1),
            np.clip(c + 1, 0, w - 1))


def _repair(frame: np.ndarray, hot: np.ndarray, index: tuple | None = None,
            eng: str = "numba") -> np.ndarray:
    """Replace hot pixels by the mean of their 4 neighbours (returns a copy if any).

    ``index`` is :func:`_repair_index` of ``hot`` for this frame shape (computed if None)."""
    if hot.size == 0:
        return frame
    r, c, rn, rs, cw, ce = index if index is not None else _repair_index(hot, frame.shape)
    out = np.empty(frame.shape, frame.dtype)
    K.kernel("repair", eng)(frame, out, r, c, rn, rs, cw, ce)
    return out


def _tophat_map(frame: np.ndarray, size_px: int) -> np.ndarray:
    """The white top-hat of ``frame`` (an ellipse of ``size_px``), smoothed by a 1 px Gaussian."""
    import cv2
    se = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size_px, size_px))
    th = cv2.morphologyEx(frame, cv2.MORPH_TOPHAT, se).astype(np.float32)
    return cv2.GaussianBlur(th, (0, 0), 1.0)


def _candidates(frame: np.ndarray, size_px: int) -> np.ndarray:
    """Local maxima of the smoothed white top-hat, well above its noise: (x, y, value)."""
    return _maxima(_tophat_map(frame, size_px), size_px)


def _maxima(sm: np.ndarray, size_px: int) -> np.ndarray:
    """Local maxima of the top-hat map ``sm`` well above its noise: (x, y, value) rows."""
    import cv2
    med, noise = _image_stats(sm)
    thr = med + 5.0 * max(noise, 0.3)
    mx = cv2.dilate(sm, np.ones((5, 5), np.uint8))
    keep = (sm >= mx) & (sm > thr)
    m = size_px // 2 + 1  # the top-hat is unreliable at the image border
    keep[:m] = keep[-m:] = False
    keep[:, :m] = keep[:, -m:] = False
    ys, xs = np.nonzero(keep)
    return np.stack([xs.astype(float), ys.astype(float), sm[ys, xs]], axis=1)


def _fit_axis(pts: np.ndarray, shape, max_tilt_deg: float) -> tuple[float, float, float, np.ndarray]:
    """Hough vote for the line x = a + b (y - yc) through most candidates, then LSQ."""
    h, w = shape
    yc = (h - 1) / 2
    x, y = pts[:, 0], pts[:, 1]
    bw = 2.0
    edges = np.arange(-0.5 * w, 1.5 * w + bw, bw)
    nb = edges.size - 1
    slopes = np.linspace(-math.tan(math.radians(max_tilt_deg)), math.tan(math.radians(max_tilt_deg)),
                         121)
    # all tilts at once: one histogram of the intercepts per tilt (a flattened bincount)
    u = x[None, :] - slopes[:, None] * (y - yc)[None, :]
    idx = np.floor((u - edges[0]) / bw).astype(np.int64)
    ok = (idx >= 0) & (idx < nb)
    flat = (idx + nb * np.arange(slopes.size)[:, None])[ok]
    cnt = np.bincount(flat, minlength=nb * slopes.size).reshape(slopes.size, nb)
    c3 = cnt[:, :-2] + cnt[:, 1:-1] + cnt[:, 2:]
    ib, i = np.unravel_index(int(np.argmax(c3)), c3.shape)  # the first best (tilt, intercept)
    best = (int(c3[ib, i]), float(slopes[ib]), edges[i + 1] + bw / 2)
    _, b, a = best
    tol = 3.0
    inl = np.abs(x - a - b * (y - yc)) < tol
    for _ in range(4):
        if inl.sum() < 3:
            break
        A = np.stack([np.ones(inl.sum()), y[inl] - yc], axis=1)
        a, b = np.linalg.lstsq(A, x[inl], rcond=None)[0]
        r = x - a - b * (y - yc)
        rms = float(np.sqrt(np.mean(r[inl] ** 2)))
        inl = np.abs(r) < max(1.5, 3 * rms)
    r = x - a - b * (y - yc)
    return float(a), float(b), float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else 0.0, inl


def _perp_sigma(frames, pts_frames, a, b, yc) -> float:
    """PSF sigma from the stacked profile of the candidates across the axis (at most ~400)."""
    offs, vals = [], []
    n_used = 0
    for f, pts in zip(frames, pts_frames):
        if not len(pts) or n_used > 400:
            continue
        yi = pts[:, 1].astype(np.int64)
        xa = a + b * (yi - yc)
        lo = np.floor(xa).astype(np.int64) - 6
        ok = (lo >= 0) & (lo + 13 <= f.shape[1]) & (yi >= 2) & (yi <= f.shape[0] - 3)
        yi, xa, lo = yi[ok], xa[ok], lo[ok]
        if not yi.size:
            continue
        cols = lo[:, None] + np.arange(13)[None, :]
        prof = (f[yi[:, None] - 1, cols].astype(np.float64) + f[yi[:, None], cols]
                + f[yi[:, None] + 1, cols])
        base = np.median(np.concatenate([prof[:, :3], prof[:, -3:]], axis=1), axis=1)
        offs.append((cols - xa[:, None]).ravel())
        vals.append((prof - base[:, None]).ravel())
        n_used += yi.size
    if not offs:
        return 1.5
    o = np.concatenate(offs)
    v = np.concatenate(vals)
    if o.size < 5 * 13:
        return 1.5

    p = _fit_gauss_1d(o, v, [float(v.max()), 0.0, 1.5, 0.0])
    if p is None:
        return 1.5
    s = abs(float(p[2]))
    return s if 0.4 < s < 10 else 1.5


def _fit_gauss_1d(x, y, p0, n_iter: int = 100):
    """Least squares of ``c + amp exp(-(x - mu)^2 / (2 sg^2))`` by damped Gauss--Newton
    (Levenberg--Marquardt): ``[amp, mu, sg, c]``, or None if it does not converge.

    The setup's PSF width without importing scipy.optimize (which costs a fresh process ~0.1 s).
    """
    p = np.asarray(p0, float).copy()

    def res_jac(p):
        amp, mu, sg, c = p
        d = x - mu
        g = np.exp(-0.5 * d * d / (sg * sg))
        r = c + amp * g - y
        J = np.stack([g, amp * g * d / sg ** 2, amp * g * d * d / sg ** 3, np.ones_like(x)], axis=1)
        return r, J

    r, J = res_jac(p)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(n_iter):
        A = J.T @ J
        gvec = J.T @ r
        try:
            step = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), -gvec)
        except np.linalg.LinAlgError:
            return None
        trial = p + step
        if trial[2] == 0:
            lam *= 10
            continue
        rt, Jt = res_jac(trial)
        ct = float(rt @ rt)
        if ct < cost:
            done = cost - ct <= 1e-10 * max(cost, 1e-300) and np.all(np.abs(step) <= 1e-8 + 1e-6 * np.abs(p))
            p, r, J, cost = trial, rt, Jt, ct
            lam = max(lam / 10, 1e-12)
            if done:
                return p
        else:
            lam *= 10
            if lam > 1e12:
                return p
    return p


def _axis_from_motion(frames, max_tilt_deg: float, smooth_px: float = 1.3):
    """The axis from where light moves: ``(a, b, sigma)`` or None (no line stands out).

    For dots too faint to find in single frames.  Over the (hot-pixel repaired) frames,
    the per-pixel variance in excess of the noise -- a Poisson--Gaussian model
    ``var = c0 mean + c1`` fitted robustly over the image -- relative to that noise is
    large only where dots pass; static structure (brass, glare, the window's edges,
    resting dots) has none.  Summed along lines of every tilt within ``max_tilt_deg``
    (a Radon transform), the column's axis is the strongest line.  The PSF sigma
    across comes from the width of the excess across the axis (variance goes as the
    square of the PSF: sigma = sqrt(2) x its width).
    """
    R = np.stack(frames).astype(np.float32)
    if R.shape[0] < 8:
        return None
    M = R.mean(axis=0)
    V = R.var(axis=0)
    m, v = M.ravel().astype(float), V.ravel().astype(float)
    c = np.polyfit(m, v, 1)
    for _ in range(3):
        r = v - np.polyval(c, m)
        sd = 1.4826 * np.median(np.abs(r - np.median(r))) + 1e-9
        keep = np.abs(r) < 3 * sd
        if keep.sum() < 10:
            break
        c = np.polyfit(m[keep], v[keep], 1)
    model = np.maximum(np.polyval(c, M), 1e-3).astype(np.float32)
    rel = (V - model) / model
    import cv2
    sm = cv2.GaussianBlur(rel, (0, 0), smooth_px)
    h, w = rel.shape
    yc = (h - 1) / 2
    ys = (np.arange(h) - yc)[:, None]
    xs = np.arange(w)[None, :]
    margin = 8
    best = (-np.inf, 0.0, 0)
    for b in np.linspace(-math.tan(math.radians(max_tilt_deg)), math.tan(math.radians(max_tilt_deg)),
                         121):
        idx = np.floor(xs - b * ys + 0.5).astype(np.int64)
        ok = (idx >= 0) & (idx < w)
        prof = np.bincount(idx[ok], weights=sm[ok], minlength=w)
        i = int(np.argmax(prof[margin:w - margin])) + margin
        if prof[i] > best[0]:
            best = (float(prof[i]), float(b), i)
    _, b, i = best
    # is it a line? the peak against the spread of the other intercepts of that tilt
    idx = np.floor(xs - b * ys + 0.5).astype(np.int64)
    ok = (idx >= 0) & (idx < w)
    prof = np.bincount(idx[ok], weights=sm[ok], minlength=w)
    others = np.r_[prof[margin:max(i - 6, margin)], prof[min(i + 7, w - margin):w - margin]]
    if others.size < 5 or prof[i] < np.median(others) + 8 * (_robust_std(others) + 1e-9):
        return None
    # sub-pixel intercept and the width across, from the unsmoothed excess in 0.25 px bins
    u = (xs - b * ys).ravel()
    vv = rel.ravel()
    near = np.abs(u - i) < 6
    ub = np.round((u[near] - i) * 4).astype(np.int64) + 24
    prof_u = np.bincount(ub, weights=vv[near], minlength=49) / np.maximum(
        np.bincount(ub, minlength=49), 1)
    off = (np.arange(49) - 24) / 4.0

    p = _fit_gauss_1d(off, prof_u, [float(prof_u.max()), 0.0, 1.0, 0.0])
    mu, sv = (float(p[1]), abs(float(p[2]))) if p is not None else (0.0, 1.5 / math.sqrt(2))
    sigma = math.sqrt(2.0) * sv
    if not 0.4 < sigma < 10 or abs(mu) > 2:
        sigma, mu = 1.5, 0.0
    return float(i + mu), float(b), float(sigma)


def _groove_edge(med: np.ndarray, a: float, b: float, yc: float, reach: int = 20) -> int | None:
    """Distance (px) from the axis to where the background changes (the groove's edge)."""
    h, w = med.shape
    ys = np.arange(h)
    offs = np.arange(-reach, reach + 1)
    xs = a + b * (ys - yc)
    cols = np.clip(np.floor(xs[:, None] + offs[None, :] + 0.5).astype(int), 0, w - 1)
    cp = np.median(med[ys[:, None], cols], axis=0)
    centre = np.median(cp[reach - 1:reach + 2])
    dev = np.abs(cp - centre)
    noise = max(_robust_std(np.diff(med, axis=0)) / math.sqrt(2), 0.5)
    if dev.max() < 6 * noise:
        return None
    thr = max(0.3 * dev.max(), 4 * noise)
    for k in range(1, reach + 1):
        if dev[reach - k] > thr or dev[reach + k] > thr:
            return k
    return None


def _rows_inside(a: float, b: float, yc: float, h: int, w: int, left: float, right: float
                 ) -> tuple[int, int]:
    """The rows ``[r0, r1)`` of an ``h`` x ``w`` picture where the axis ``x = a + b (y - yc)``
    lies at least ``left`` px from the left edge and ``right`` px from the right one (the
    column of x = floor(x) - left and ceil(x) + right inside the picture)."""
    ys = np.arange(h, dtype=float)
    x = a + b * (ys - yc)
    ok = (np.floor(x) - left >= 0) & (np.ceil(x) + right <= w)
    if not ok.any():
        return 0, 0
    idx = np.flatnonzero(ok)
    return int(idx[0]), int(idx[-1]) + 1


def _prepare(geom: ColumnGeometry) -> dict:
    """Per-row band weights, band start columns, background columns (crop coordinates)."""
    r0, r1 = geom.rows
    c0, c1 = geom.cols
    ys = np.arange(r0, r1, dtype=float)
    xc = geom.axis_x(ys) - c0
    hb = geom.half_band_px
    ic = np.floor(xc + 0.5).astype(np.int64)
    col0 = ic - hb
    m = 2 * hb + 1
    js = col0[:, None] + np.arange(m)[None, :]
    sw = geom.psf_sigma_px
    wts = np.exp(-0.5 * ((js - xc[:, None]) / sw) ** 2)
    wts /= wts.max(axis=1, keepdims=True)  # peak weight 1 per row
    wsum = wts.sum(axis=1)
    r_in, r_out = geom.ring_px
    ring_off = np.concatenate([np.arange(-hb - r_out, -hb - r_in + 1),
                               np.arange(hb + r_in, hb + r_out + 1)])
    ring = ic[:, None] + ring_off[None, :]
    if col0.min() < 0 or ring.min() < 0 or ring.max() >= c1 - c0 or (col0 + m).max() > c1 - c0:
        raise InputError("the column's band leaves the image: the axis is too close to an edge")
    s_eff = math.sqrt(2.0) * sw
    rad = int(math.ceil(3 * s_eff))
    kern = np.exp(-0.5 * (np.arange(-rad, rad + 1) / sw) ** 2)
    kern /= kern.sum()
    hot = geom.hot_pixels
    if hot.size:
        sel = (hot[:, 0] >= r0) & (hot[:, 0] < r1) & (hot[:, 1] >= c0) & (hot[:, 1] < c1)
        hot = hot[sel] - np.array([r0, c0])
    hot_index = _repair_index(hot, (r1 - r0, c1 - c0))
    return {"col0": np.ascontiguousarray(col0), "wts": np.ascontiguousarray(wts),
            "wsum": wsum, "ring": np.ascontiguousarray(ring), "xc": np.ascontiguousarray(xc),
            "kern": kern, "bg_half": 6, "hot": hot, "hot_index": hot_index, "n": r1 - r0,
            "half_fit": int(math.ceil(2.5 * sw)), "sigma_q": sw,
            "base": np.zeros(r1 - r0) if geom.baseline is None else geom.baseline}


def _with_tables(geom: ColumnGeometry) -> ColumnGeometry:
    object.__setattr__(geom, "_tables", _prepare(geom))
    return geom


def _quantisation_noise(tb: dict) -> float:
    """The matched profile's noise from the rounding of 8-bit pixels alone (grey levels).

    Rounding to integers adds independent noise of variance 1/12 to every pixel; through
    the band's weights and the matched kernel (both linear) it becomes
    ``sqrt(mean_y sum_j wts[y, j]^2) * |kern| / sqrt(12)``.  No 8-bit recording is quieter,
    so a noise-free scene (a rendering without sensor noise) does not turn the rounding
    and compression ripples into dots.
    """
    w = math.sqrt(float(np.mean(np.sum(tb["wts"] ** 2, axis=1))))
    return w * float(np.sqrt(np.sum(tb["kern"] ** 2))) / math.sqrt(12.0)


def _profile_noise(qs, kern_size: int, floor: float = 1e-6) -> float:
    """Noise of the background-subtracted profiles ``qs``: robust estimate, then the std of
    the rows away from dots (3 refinements), at least ``floor``."""
    qa = np.stack(qs) if len(qs) else np.zeros((1, 1))
    noise = _robust_std(qa.ravel())
    n = qa.shape[1]
    i = np.arange(n)
    hi_i, lo_i = np.minimum(i + kern_size + 1, n), np.maximum(i - kern_size, 0)
    for _ in range(3):
        above = qa > 5 * noise  # rows within kern_size of a row above 5 sigma are not quiet
        c = np.concatenate([np.zeros((qa.shape[0], 1), np.int64), np.cumsum(above, axis=1)], axis=1)
        keep = (c[:, hi_i] - c[:, lo_i]) == 0
        noise = max(float(np.std(qa[keep])) if keep.sum() > 20 else noise, floor)
    return max(noise, floor)


def find_column(frames, *, expected_dots: int, max_tilt_deg: float = 10.0,
                threshold_sigma: float = 6.0, dot_size_px: int | None = None,
                engine: str = "auto") -> ColumnGeometry:
    """Find the column's axis, band, PSF width and noise level from a few frames.

    Parameters
    ----------
    frames : sequence of ndarray of uint8, shape (H, W)
        The first frames of the video (tens to a couple of hundred).
    expected_dots : int
        Dots expected per frame (beads, plus one for a fiducial).
    max_tilt_deg : float
        Largest tilt of the axis from the image vertical searched (deg).
    threshold_sigma : float
        Detection threshold, in noise standard deviations of the matched profile.
    dot_size_px : int, optional
        Size of the top-hat used to find candidates (odd px); default 11.
    engine : {'auto', 'python', 'numba'}

    Returns
    -------
    ColumnGeometry

    Notes
    -----
    When single frames show no dots along any line (dots too faint for the
    per-frame candidates), the axis is found instead from where light moves over
    the frames (:func:`_axis_from_motion`: the excess temporal variance, summed
    along lines of every tilt), then refined by the sub-pixel fits as usual.

    Raises
    ------
    InputError
        No frames, frames of different sizes, or no dots anywhere (names the frames).
    """
    eng = K.check_engine(engine)
    frames = [np.asarray(f) for f in frames]
    if not frames:
        raise InputError("find_column: no frames to look at")
    shape = frames[0].shape
    if any(f.shape != shape or f.dtype != np.uint8 for f in frames):
        raise InputError("find_column: frames must all be uint8 of one size")
    if isinstance(expected_dots, bool) or not isinstance(expected_dots, (int, np.integer)) \
            or expected_dots < 1:
        raise ParameterError(f"expected_dots: expected a positive integer, got {expected_dots!r}")
    check_finite("max_tilt_deg", max_tilt_deg, lo=0, hi=30)
    check_finite("threshold_sigma", threshold_sigma, lo=2, hi=100)
    size = 11 if dot_size_px is None else int(dot_size_px)
    if size < 3 or size % 2 == 0:
        raise ParameterError(f"dot_size_px: expected an odd integer >= 3, got {dot_size_px!r}")

    try:
        return _find_column(frames, expected_dots, max_tilt_deg, threshold_sigma, size, eng,
                            motion=False)
    except InputError as exc:
        if "no dots found" not in str(exc) or len(frames) < 8:
            raise
        # too faint for single frames: the axis from the light that moves (accumulated frames)
        try:
            geom = _find_column(frames, expected_dots, max_tilt_deg, threshold_sigma, size, eng,
                                motion=True)
        except InputError:
            raise exc from None
        logger.info("column found from the accumulated motion (single frames too faint)")
        return geom


def _find_column(frames, expected_dots, max_tilt_deg, threshold_sigma, size, eng, *, motion):
    """The body of :func:`find_column` (arguments checked); ``motion``: find the axis with
    :func:`_axis_from_motion` instead of per-frame candidates."""
    shape = frames[0].shape
    # the temporal median of at most 50 frames spread over the setup frames (hot pixels and the
    # groove's edges are static; the dots move or, at rest, are not sharp)
    msel = np.unique(np.linspace(0, len(frames) - 1, min(50, len(frames))).round().astype(int))
    stack = np.stack([frames[i] for i in msel])
    if stack.dtype == np.uint8:
        tmed = np.empty(stack.shape[1:])
        K.kernel("temporal_median_u8", eng)(stack, tmed)
    else:
        tmed = np.median(stack, axis=0)
    hot = _hot_pixels(tmed) if len(frames) >= 3 else np.zeros((0, 2), np.int64)
    rix = _repair_index(hot, shape)
    # candidates for the axis from at most 8 frames spread over the setup frames (hot pixels
    # repaired; the band's kernels repair their own crop)
    pick = np.unique(np.linspace(0, len(frames) - 1, min(8, len(frames))).round().astype(int))
    h, w = shape
    yc = (h - 1) / 2
    if motion:
        found = _axis_from_motion([_repair(frames[i], hot, rix, eng) for i in msel], max_tilt_deg)
        if found is None:
            raise InputError(f"no dots found in frames 0..{len(frames) - 1} (no light moves "
                             f"along a line)")
        a, b, sigma = found
        rms = float("nan")
    else:
        rep = [_repair(frames[i], hot, rix, eng) for i in pick]
        cands = [_candidates(f, size) for f in rep]
        # static structures (glare stripes, edges, texture) stand out as much in the temporal
        # median: the axis is fitted to the candidates that move, when there are enough
        if len(frames) >= 8:
            med_th = _tophat_map(np.clip(np.rint(tmed), 0, 255).astype(np.uint8), size)
            moving = [c[med_th[c[:, 1].astype(int), c[:, 0].astype(int)] < 0.5 * c[:, 2]]
                      for c in cands]
            # enough of them: a fifth of all, or, however much static clutter (texture, hot
            # pixels, a stripe's ripples) there is, half the expected dots of these frames
            n_mov = sum(len(c) for c in moving)
            if n_mov >= max(12, min(0.2 * sum(len(c) for c in cands),
                                    0.5 * expected_dots * len(pick))):
                cands = moving
        pts = np.concatenate([c for c in cands if len(c)]) if any(len(c) for c in cands) \
            else np.zeros((0, 3))
        if len(pts) < 3:
            raise InputError(f"no dots found in frames 0..{len(frames) - 1} (nothing stands out "
                             f"of the background)")
        a, b, rms, inl = _fit_axis(pts, shape, max_tilt_deg)
        # keep each frame's inliers for the PSF width
        per = []
        k = 0
        for c in cands:
            n = len(c)
            per.append(c[inl[k:k + n]])
            k += n
        sigma = _perp_sigma(rep, per, a, b, yc)
    hb = int(math.ceil(3.0 * sigma))
    # the background beside the band must come from the groove, not from the brass: find
    # the groove's edges in the temporal median (dots move; static dots are on the axis)
    edge = _groove_edge(tmed, a, b, yc)
    ring = (1, 3)
    if edge is not None:
        if hb + 3 >= edge:
            hb = max(int(math.ceil(2.0 * sigma)), edge - 3)
        ring = (1, max(1, min(3, edge - 1 - hb)))
    # the rows where the band and the background beside it fit in the picture (a tilted
    # column may leave it at the top or the bottom: the rows beyond are not looked at)
    r0, r1, c0, c1 = _window(a, b, yc, h, w, hb)
    if r1 - r0 < min(h, 20):
        raise InputError(f"the column's axis (x = {a:.1f} px at row {yc:.0f}, tilt "
                         f"{-math.degrees(math.atan(b)):.1f} deg) runs too close to the image "
                         f"edge to work beside it")
    if (r0, r1) != (0, h):
        logger.info("column: rows %d..%d only (the band leaves the picture beyond)", r0, r1 - 1)
    geom = ColumnGeometry(shape=shape, axis_x_px=a, axis_slope=b, y_ref_px=yc, rows=(r0, r1),
                          cols=(c0, c1), half_band_px=hb, psf_sigma_px=sigma, noise=1.0,
                          threshold=np.inf, threshold_sigma=float(threshold_sigma), mass_px=0.0,
                          hot_pixels=hot, axis_rms_px=rms, setup_frames=len(frames),
                          ring_px=ring)
    geom = _with_tables(geom)
    # the statistics below (noise, axis refinement, baseline, dot mass) come from at most
    # 30 frames spread over the setup frames: each pass costs a profile or a detection per frame
    use = np.unique(np.linspace(0, len(frames) - 1, min(30, len(frames))).round().astype(int))
    frames = [frames[i] for i in use]
    # the profile's noise, from the rows away from any run
    tb = geom._tables
    q_floor = _quantisation_noise(tb)
    noise = _profile_noise([_profile(f, geom, eng)[1] for f in frames], tb["kern"].size, q_floor)
    geom = _replace(geom, noise=noise, threshold=threshold_sigma * noise)
    # refine the axis with the sub-pixel fits; again while it moves (a window centred on a
    # rough axis pulls faint dots' fits towards it, so a coarse start converges in steps)
    def refine(geom):
        done = False
        for _ in range(4):
            runs = []
            fx, fy = [], []
            for det in _detections_of(*_detect_kernels(frames, geom, "gauss", eng), geom):
                runs.append(det._table[:, [K.DET_START, K.DET_END]].astype(int))
                sel = det.kind == K.KIND_FIT
                fx.append(det.x_px[sel])
                fy.append(det.y_px[sel])
            fx, fy = np.concatenate(fx), np.concatenate(fy)
            if fx.size < 10:
                break
            A = np.stack([np.ones(fx.size), fy - yc], axis=1)
            for _ in range(3):
                coef = np.linalg.lstsq(A, fx, rcond=None)[0]
                r = fx - A @ coef
                keep = np.abs(r) < max(3 * np.std(r), 0.3)
                A, fx, fy = A[keep], fx[keep], fy[keep]
            a_new, b_new = float(coef[0]), float(coef[1])
            ends = np.array([geom.rows[0], geom.rows[1] - 1.0]) - yc
            moved = float(np.max(np.abs((a_new + b_new * ends)
                                        - (geom.axis_x_px + geom.axis_slope * ends))))
            # the band's rows and columns follow the axis (a refined tilt moves its ends by
            # pixels, out of a window cut to the coarse axis)
            r0n, r1n, c0n, c1n = _window(a_new, b_new, yc, h, w, geom.half_band_px)
            if r1n - r0n < min(h, 20):
                break
            geom = _replace(geom, axis_x_px=a_new, axis_slope=b_new, rows=(r0n, r1n),
                            cols=(c0n, c1n), axis_rms_px=float(np.std(r[keep])))
            if moved < 0.1:
                done = True
                break
        return geom, runs, done

    # the static baseline the empty scene leaves in the profile (brass, glare, vignetting):
    # the mean profile of the setup frames over the rows free of dots in each frame (the
    # runs found while refining, padded: the refined axis moves them by a fraction of a pixel)
    pad = int(math.ceil(3 * sigma)) + 2

    def with_baseline(geom, runs):
        geom = _replace(geom, baseline=None)
        n_rows = geom._tables["n"]
        tot = np.zeros(n_rows)
        cnt = np.zeros(n_rows)
        ps = []
        for f, rr in zip(frames, runs):
            p, _ = _profile(f, geom, eng)
            ps.append(p)
            free = np.ones(p.size, bool)
            for st, en in rr:
                free[max(st - pad, 0):en + pad] = False
            tot[free] += p[free]
            cnt[free] += 1
        if not cnt.any():
            return geom
        rows = np.arange(cnt.size)
        have = cnt > 0
        base = np.interp(rows, rows[have], tot[have] / cnt[have])
        geom = _replace(geom, baseline=base)
        # the matched profile with the baseline removed, as the band kernel computes it
        kern = geom._tables["kern"]
        noise = _profile_noise([np.convolve(p - base, kern, mode="same") for p in ps], kern.size,
                               q_floor)
        return _replace(geom, noise=noise, threshold=threshold_sigma * noise)

    geom, runs, refined = refine(geom)
    geom = with_baseline(geom, runs)
    if not refined:  # faint dots only show above the lower noise without the baseline
        geom, runs, _ = refine(geom)
        geom = with_baseline(geom, runs)
    noise = geom.noise
    masses = [det.mass for det in
              _detections_of(*_detect_kernels(frames, geom, "gauss", eng), geom)]
    # one dot's light: the median of each frame's brightest expected_dots spots (not of every
    # spot, nor of the frames whose count is right: a bead's highlight outshines the faint
    # light that comes with it -- the rims of its lit body, reflections, compression ripples
    # -- which can outnumber the dots; a dot's light this low splits streaks into slivers)
    allm = np.concatenate([np.sort(m)[::-1][:max(int(expected_dots), 1)] for m in masses]) \
        if masses else np.zeros(0)
    if allm.size == 0:
        raise InputError(f"no dots found along the column's axis in frames 0..{len(frames) - 1}")
    geom = _replace(geom, mass_px=float(np.median(allm)))
    logger.info("column: axis x=%.2f px at row %.0f, tilt %.2f deg, sigma %.2f px, noise %.3g, "
                "%d hot pixels", geom.axis_x_px, yc, geom.tilt_deg, sigma, noise, len(hot))
    return geom


def _window(a: float, b: float, yc: float, h: int, w: int, hb: int) -> tuple:
    """The rows ``(r0, r1)`` where the band about the axis ``x = a + b (y - yc)`` and the
    background beside it fit in an ``h`` x ``w`` picture, and the columns ``(c0, c1)`` that
    hold them."""
    r0, r1 = _rows_inside(a, b, yc, h, w, hb + 4, hb + 5)
    xs = a + b * (np.array([float(r0), r1 - 1.0]) - yc)
    c0 = max(int(math.floor(xs.min())) - hb - 4, 0)
    c1 = min(int(math.ceil(xs.max())) + hb + 5, w)
    return r0, r1, c0, c1


def _replace(geom: ColumnGeometry, **kw) -> ColumnGeometry:
    from dataclasses import replace
    tables = geom._tables
    g = replace(geom, **kw)
    if any(k in kw for k in ("axis_x_px", "axis_slope", "psf_sigma_px", "half_band_px", "rows",
                             "cols", "hot_pixels", "baseline")):
        return _with_tables(g)
    object.__setattr__(g, "_tables", tables)
    return g


def _profile(frame, geom, eng):
    tb = geom._tables
    r0, r1 = geom.rows
    c0, c1 = geom.cols
    crop = frame[r0:r1, c0:c1]
    if tb["hot"].size:
        crop = _repair(crop, tb["hot"], tb["hot_index"], eng)
    p = np.empty(tb["n"])
    q = np.empty(tb["n"])
    bg = np.empty(tb["n"])
    K.kernel("band_profile", eng)(crop, tb["col0"], tb["wts"], tb["wsum"], tb["ring"],
                                  tb["bg_half"], tb["kern"], tb["base"], p, q, bg)
    return p, q


def detect_frame(frame: np.ndarray, geometry: ColumnGeometry, *, method: str = "gauss",
                 max_dots: int = 64, engine: str = "auto", _checked: bool = False
                 ) -> FrameDetections:
    """Detect the light dots of one frame inside the column's band.

    Parameters
    ----------
    frame : ndarray of uint8, shape ``geometry.shape``
    geometry : ColumnGeometry
        From :func:`find_column`.
    method : {'gauss', 'centroid'}
        Localiser of round dots (streaks always use the profile centroid).
    max_dots : int
        Detections kept per frame (more are dropped and show as extra dots).
    engine : {'auto', 'python', 'numba'}

    Returns
    -------
    FrameDetections
        Bottom dot first.
    """
    if not _checked:
        eng = K.check_engine(engine)
        if method not in METHODS:
            raise ParameterError(f"method: expected one of {', '.join(map(repr, METHODS))}, got "
                                 f"{method!r}")
        frame = np.asarray(frame)
        if frame.shape != tuple(geometry.shape) or frame.dtype != np.uint8:
            raise InputError(f"frame: expected uint8 of shape {tuple(geometry.shape)}, got "
                             f"{frame.dtype} {frame.shape}")
    else:
        eng = engine
    tb = geometry._tables
    r0, r1 = geometry.rows
    c0, c1 = geometry.cols
    crop = frame[r0:r1, c0:c1]
    if tb["hot"].size:
        crop = _repair(crop, tb["hot"], tb["hot_index"], eng)
    n = tb["n"]
    p = np.empty(n)
    q = np.empty(n)
    bg = np.empty(n)
    K.kernel("band_profile", eng)(crop, tb["col0"], tb["wts"], tb["wsum"], tb["ring"],
                                  tb["bg_half"], tb["kern"], tb["base"], p, q, bg)
    starts = np.empty(max_dots, np.int64)
    ends = np.empty(max_dots, np.int64)
    nr = K.kernel("find_runs", eng)(q, geometry.threshold, starts, ends)
    out = np.empty((max_dots, K.DET_COLS))
    nd = K.kernel("process_runs", eng)(crop, p, q, starts, ends, nr, tb["xc"],
                                       geometry.psf_sigma_px, tb["sigma_q"], geometry.threshold,
                                       geometry.mass_px, tb["half_fit"],
                                       0 if method == "gauss" else 1, 8, out)
    return _detections(out[:min(nd, max_dots)], int(nr), p, geometry)


def _detections(t, nr, p, geometry) -> FrameDetections:
    """The :class:`FrameDetections` of one frame's kernel table ``t`` (rows as written),
    ``nr`` runs and profile ``p``."""
    order = np.argsort(-t[:, K.DET_Y], kind="stable")
    t = t[order]
    y = t[:, K.DET_Y] + geometry.rows[0]
    x = t[:, K.DET_X] + geometry.cols[0]
    return FrameDetections(x_px=x, y_px=y, s_px=geometry.s_px(x, y), mass=t[:, K.DET_MASS],
                           kind=t[:, K.DET_KIND].astype(np.int64),
                           length_px=t[:, K.DET_LEN], runs=nr, _table=t, _profile=p)


_NO_HOT = tuple(np.zeros(0, np.int64) for _ in range(6))


def _detect_kernels(frames, geometry: ColumnGeometry, method: str, eng: str, max_dots: int = 64):
    """The kernel part of :func:`detect_frame` for a list of frames, in one kernel call (which
    releases the GIL throughout): ``(P, n_runs, out, n_det)``, turned into detections by
    :func:`_detections`.  Exactly the detections of ``detect_frame`` for each frame."""
    tb = geometry._tables
    r0, r1 = geometry.rows
    c0, c1 = geometry.cols
    st = np.stack(frames)
    nf, n = st.shape[0], tb["n"]
    hot = tb["hot_index"] if tb["hot"].size else _NO_HOT
    work = np.empty((r1 - r0, c1 - c0), np.uint8)
    P, Q, BG = np.empty((nf, n)), np.empty((nf, n)), np.empty((nf, n))
    starts = np.empty((nf, max_dots), np.int64)
    ends = np.empty((nf, max_dots), np.int64)
    n_runs = np.empty(nf, np.int64)
    out = np.empty((nf, max_dots, K.DET_COLS))
    n_det = np.empty(nf, np.int64)
    K.kernel("detect_frames", eng)(st, r0, r1, c0, c1, *hot, tb["col0"], tb["wts"], tb["wsum"],
                                   tb["ring"], tb["bg_half"], tb["kern"], tb["base"], tb["xc"],
                                   geometry.psf_sigma_px, tb["sigma_q"], geometry.threshold,
                                   geometry.mass_px, tb["half_fit"],
                                   0 if method == "gauss" else 1, 8, work, P, Q, BG, starts, ends,
                                   n_runs, out, n_det)
    return P, n_runs, out, np.minimum(n_det, max_dots)


def detect_frames(frames, geometry: ColumnGeometry, *, method: str = "gauss",
                  engine: str = "auto") -> list[FrameDetections]:
    """:func:`detect_frame` of every frame of ``frames`` (a sequence of uint8 frames of
    ``geometry.shape``), with the kernels of all of them in one call.  Identical results."""
    eng = K.check_engine(engine)
    if method not in METHODS:
        raise ParameterError(f"method: expected one of {', '.join(map(repr, METHODS))}, got "
                             f"{method!r}")
    frames = [np.asarray(f) for f in frames]
    for f in frames:
        if f.shape != tuple(geometry.shape) or f.dtype != np.uint8:
            raise InputError(f"frame: expected uint8 of shape {tuple(geometry.shape)}, got "
                             f"{f.dtype} {f.shape}")
    if not frames:
        return []
    return _detections_of(*_detect_kernels(frames, geometry, method, eng), geometry)


def _detections_of(P, n_runs, out, n_det, geometry) -> list[FrameDetections]:
    """The :class:`FrameDetections` of every frame of :func:`_detect_kernels`' output: those of
    :func:`_detections` frame by frame, with the positions of all the frames' dots computed in
    one pass (the same arithmetic element by element)."""
    nf = n_det.size
    tabs = []
    for i in range(nf):
        t = out[i, :n_det[i]]
        tabs.append(t[np.argsort(-t[:, K.DET_Y], kind="stable")])
    T = np.concatenate(tabs) if nf else np.zeros((0, K.DET_COLS))
    y = T[:, K.DET_Y] + geometry.rows[0]
    x = T[:, K.DET_X] + geometry.cols[0]
    s = geometry.s_px(x, y)
    mass, length = T[:, K.DET_MASS], T[:, K.DET_LEN]
    kind = T[:, K.DET_KIND].astype(np.int64)
    res = []
    a = 0
    for i in range(nf):
        b = a + int(n_det[i])
        res.append(FrameDetections(x_px=x[a:b], y_px=y[a:b], s_px=s[a:b], mass=mass[a:b],
                                   kind=kind[a:b], length_px=length[a:b], runs=int(n_runs[i]),
                                   _table=T[a:b], _profile=P[i]))
        a = b
    return res
