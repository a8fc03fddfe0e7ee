"""A fiducial mark beside the column: found in the setup frames, measured in every frame.

The fiducial declared by ``camera.fiducial_offset_mm`` marks the plate's mean surface (it
rides with the plate, or sits on the cell's face).  When it is not on the column's axis (a
mark on the cell's face beside the groove), the detector of :mod:`vision.detect`, which
looks only along the axis, does not see it.  It is then looked for over the whole picture of
the setup frames: local maxima of the white top-hat (bright compact spots) away from the
axis, compact (not part of a line: a glare stripe, an edge), grouped by image column; every
group found in most frames that stays in its column
(spread < 1.5 px) is a candidate (:func:`find_side_fiducials`, at most
:data:`MAX_CANDIDATES`), measured in every frame (:func:`measure_side_fiducial`).  Once the
beads are known, the fiducial is the candidate whose mean height lies where the mark must
be, ``fiducial_offset_mm`` below the plate's mean surface (from the bottom bead's lowest
heights), within the plate's amplitude and half a diameter
(:func:`choose_side_fiducial`); glare spots and texture lie elsewhere.

Each frame gives a mark's position as the centroid of its light above half its peak,
inside a window around the group's range, after the camera's hot pixels in the window are
replaced by their neighbours' median (one can outshine the mark) and each row's and then
each column's lower quartile is taken out (the background, and lines crossing the window).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from beadcol.vision.detect import ColumnGeometry, _image_stats, _maxima, _tophat_map

MIN_PRESENT = 0.8
"""Fraction of the setup frames in which a group of spots must be found to be a candidate."""
SEARCH_FRAMES = 12
"""Setup frames searched (spread evenly over them)."""
MAX_CANDIDATES = 8
"""Candidates kept (those found in most of the setup frames searched)."""
ISOLATION_PX = 6
"""A candidate spot is compact: twice as bright (top-hat) as the picture this far beside it,
along and across."""


@dataclass(frozen=True)
class SideFiducial:
    """Where the fiducial beside the column lies in the picture (px).

    Attributes
    ----------
    x_px : float
        Its image column (median over the setup frames).
    y_lo_px, y_hi_px : float
        The window's rows (the mark's range in the setup frames, widened by its size and
        half the range again: the stroke of later frames).
    half_width_px : int
        The window's half width across (px).
    peak_threshold : float
        A frame shows the mark when its peak above the window's median exceeds this (grey
        levels): half the median peak of the setup frames, at least 5 noise levels.
    hot_px : tuple of (int, int)
        The camera's hot pixels (row, column) inside the window: each replaced by the median
        of its neighbours before the mark is measured (one can outshine the mark).
    """

    x_px: float
    y_lo_px: float
    y_hi_px: float
    half_width_px: int
    peak_threshold: float
    hot_px: tuple = ()

    def to_dict(self) -> dict:
        return {"x_px": self.x_px, "y_lo_px": self.y_lo_px, "y_hi_px": self.y_hi_px,
                "half_width_px": self.half_width_px}


def find_side_fiducials(frames, geom: ColumnGeometry, *, size_px: int = 15) -> list:
    """Candidates for a fiducial beside the column in the setup ``frames`` (uint8 grey).

    Parameters
    ----------
    frames : list of ndarray
    geom : ColumnGeometry
        The column (spots within its band are left out: beads, their reflections).
    size_px : int
        The top-hat's structuring element (px); larger than the mark.

    Returns
    -------
    list of SideFiducial
        At most :data:`MAX_CANDIDATES`, found in most frames first.
    """
    if len(frames) < 10:
        return []
    # SEARCH_FRAMES frames spread over the setup (a top-hat of the whole picture each)
    use = np.unique(np.linspace(0, len(frames) - 1, min(SEARCH_FRAMES, len(frames))).round()
                    .astype(int))
    frames = [frames[i] for i in use]
    hot = np.asarray(geom.hot_pixels, float).reshape(-1, 2)  # (row, col)
    pts = []
    for k, f in enumerate(frames):
        sm = _tophat_map(f, size_px)
        c = _maxima(sm, size_px)
        if c.size:
            off = np.abs(c[:, 0] - geom.axis_x(c[:, 1]))
            c = c[off > geom.half_band_px + 4]
        if len(c):
            c = c[_isolated(sm, c)]
        if len(c):
            pts.append(np.column_stack([np.full(len(c), k), c]))
    P = np.concatenate(pts) if pts else np.zeros((0, 4))
    if not len(P):
        return []
    n = len(frames)
    xb = np.round(P[:, 1] / 2.0).astype(np.int64)
    found = []
    taken = np.zeros(len(P), bool)
    _, noise = _image_stats(frames[0])
    for b in np.unique(xb):
        m = (xb >= b - 1) & (xb <= b + 1) & ~taken
        fr = P[m, 0].astype(np.int64)
        nf = np.unique(fr).size
        if nf < MIN_PRESENT * n:
            continue
        # one spot a frame: the brightest of the group
        Q = P[m][np.lexsort((-P[m, 3], fr))]
        Q = Q[np.r_[True, Q[1:, 0] != Q[:-1, 0]]]
        if np.std(Q[:, 1]) > 1.5:
            continue
        taken |= m
        y_lo, y_hi = float(Q[:, 2].min()), float(Q[:, 2].max())
        pad = 0.5 * (y_hi - y_lo) + size_px
        x0 = float(np.median(Q[:, 1]))
        inside = (np.abs(hot[:, 1] - x0) <= size_px + 1) & (hot[:, 0] >= y_lo - pad - 1) & (
            hot[:, 0] <= y_hi + pad + 1)
        found.append((nf, SideFiducial(
            x_px=x0, y_lo_px=y_lo - pad, y_hi_px=y_hi + pad,
            half_width_px=int(size_px),
            peak_threshold=max(0.5 * float(np.median(Q[:, 3])), 5.0 * max(noise, 0.3)),
            hot_px=tuple((int(r), int(c)) for r, c in hot[inside]))))
    found.sort(key=lambda t: -t[0])
    return [f for _, f in found[:MAX_CANDIDATES]]


def _isolated(sm: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Which spots ``c`` (x, y, value) are compact: their top-hat value (map ``sm``) at least
    twice the map's at ISOLATION_PX along and across (a glare stripe, an edge or a line is
    not)."""
    h, w = sm.shape
    x = c[:, 0].astype(np.int64)
    y = c[:, 1].astype(np.int64)
    r = ISOLATION_PX
    around = np.zeros(len(c))
    for dx, dy in ((r, 0), (-r, 0), (0, r), (0, -r)):
        around = np.maximum(around, sm[np.clip(y + dy, 0, h - 1), np.clip(x + dx, 0, w - 1)])
    return sm[y, x] >= 2.0 * around


def choose_side_fiducial(s_tracks: np.ndarray, expected_s_px: float, tolerance_px: float):
    """The candidate whose median height (px along the axis) lies nearest ``expected_s_px``,
    within ``tolerance_px``, shown in at least half the frames: its index, or None.

    Parameters
    ----------
    s_tracks : ndarray, shape (n_candidates, n_frames)
        Each candidate's height along the axis per frame (NaN where it does not show).
    """
    best, best_d = None, np.inf
    for i, tr in enumerate(np.atleast_2d(s_tracks)):
        ok = np.isfinite(tr)
        if ok.mean() < 0.5:
            continue
        dd = abs(float(np.median(tr[ok])) - expected_s_px)
        if dd <= tolerance_px and dd < best_d:
            best, best_d = i, dd
    return best


def measure_side_fiducial(frame: np.ndarray, fid: SideFiducial) -> tuple[float, float]:
    """The mark's (x, y) in ``frame`` (px), NaN when it does not show."""
    h, w = frame.shape[:2]
    r0, r1 = max(int(math.floor(fid.y_lo_px)), 0), min(int(math.ceil(fid.y_hi_px)) + 1, h)
    c0 = max(int(round(fid.x_px)) - fid.half_width_px, 0)
    c1 = min(int(round(fid.x_px)) + fid.half_width_px + 1, w)
    if r1 - r0 < 3 or c1 - c0 < 3:
        return math.nan, math.nan
    win = frame[r0:r1, c0:c1].astype(np.float64)
    for r, c in fid.hot_px:  # each hot pixel by the median of its neighbours
        i, j = r - r0, c - c0
        if 0 <= i < win.shape[0] and 0 <= j < win.shape[1]:
            nb = win[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2].ravel()
            win[i, j] = float(np.median(np.delete(nb, np.argmax(nb))))
    # static lines through the window (the plate's or the base's edge, a stripe) taken out:
    # each row's lower quartile, then each column's
    v = win - np.quantile(win, 0.25, axis=1, keepdims=True)
    v = v - np.quantile(v, 0.25, axis=0, keepdims=True)
    peak = float(v.max())
    if peak < fid.peak_threshold:
        return math.nan, math.nan
    iy, ix = np.unravel_index(int(np.argmax(v)), v.shape)
    # the connected light above half the peak around the maximum: rows and columns within
    # the mark's size of it (another bright spot in the window is left out)
    hw = fid.half_width_px
    a0, a1 = max(iy - 2 * hw, 0), min(iy + 2 * hw + 1, v.shape[0])
    sub = v[a0:a1]
    wgt = np.where(sub > 0.5 * peak, sub, 0.0)
    tot = wgt.sum()
    if tot <= 0:
        return math.nan, math.nan
    yy, xx = np.mgrid[a0:a1, 0:v.shape[1]]
    return float((wgt * xx).sum() / tot + c0), float((wgt * yy).sum() / tot + r0)
