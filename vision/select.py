"""Choosing the beads (and the fiducial) among the bright spots found along the column.

The detector (:mod:`vision.detect`) reports every run of light along the column's axis: the
beads, and whatever else the scene puts there -- glare stripes, the plate's edge, the cell's
base, reflections of the dots in the glass, a fiducial of another size.  Real recordings hold
more than any forward model, so the beads are not taken to be "the frame's spots when their
count is right".  :func:`select_beads` chooses them over the whole video by what tells them
apart, each test measured on the video itself:

* **motion** -- a spot at the same height along the axis in more than ``STATIC_FRACTION`` of
  the frames is static in the camera frame (glare, reflections of fixed lights, texture);
  beads move, riding the plate or flying, once the plate's stroke exceeds
  ``MOVING_STROKE_PX``.  Below that (a column at rest) the test would reject them: it then
  applies only when the moving spots alone make up the column in most frames;
* **shape** -- a spot's light (its mass) against the median mass of the moving point-like
  spots (the calibrated dot), and its place across the axis: a bead is a round dot of one
  dot's light on the axis (a streak or a split streak carries the same light);
* **place along the column** -- no bead lies below the plate's surface plus half a diameter:
  the plate's edge, the cell's base and reflections in the glass do.  The surface is the
  fiducial plus ``fiducial_offset_mm`` in every frame where the fiducial is found, else the
  lower edge of the bottom bead's heights;
* **spacing** -- two beads are never closer than a diameter: of two spots closer than
  ``GAP_FRACTION`` diameters at most one is a bead;
* **identity** -- beads keep their order along the axis.  In a frame with fewer than N beads
  each one found is given the place (1..N) that best continues the beads' last positions
  while leaving room below it for the beads under it (an order-keeping assignment).

Every spot not chosen gets a reason (:data:`REASONS`); the counts go into the outputs and the
overlay image marks each rejected spot with its reason's letter.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from beadcol.vision import _kernels as K

# candidate-table columns (one row per spot; frame order, then bottom first)
C_FRAME, C_S, C_X, C_Y, C_MASS, C_KIND, C_LEN, C_START, C_END, C_DX = range(10)
C_COLS = 10

REASONS = ("bead", "static", "shape", "off axis", "below the plate", "too close",
           "surplus", "fiducial")
"""Why a spot was or was not taken for a bead (index = the code in :attr:`Selection.reason`)."""
REASON_MEANINGS = {
    "static": "at the same height in most frames while the beads move (glare, reflections of "
              "fixed lights, texture)",
    "shape": "not one dot's light (far brighter or fainter than the calibrated dot)",
    "off axis": "beside the column's axis",
    "below the plate": "below the plate's surface plus half a diameter (plate edge, cell base, "
                       "reflections in the glass)",
    "too close": "closer than a diameter to a bead (of two such spots one at most is a bead)",
    "surplus": "bead-like but more than N in the frame",
    "fiducial": "the fiducial mark",
}
"""What each rejection reason of :data:`REASONS` means (for the outputs)."""
R_BEAD, R_STATIC, R_SHAPE, R_OFF_AXIS, R_BELOW, R_CLOSE, R_SURPLUS, R_FIDUCIAL = range(8)
REASON_LETTERS = "BSMAPCXF"

STATIC_FRACTION = 0.8
"""A spot is static when some spot lies within 1.5 px of its height in more than this fraction
of the frames (a moving bead dwells there far less, unless it hardly moves)."""
MASS_TOLERANCE = 2.0
"""A bead's light may differ from the calibrated dot's by this factor before it is penalised
(vignetting, defocus, streaks); a spot off by the square of it is rejected."""
GAP_FRACTION = 0.7
"""Two beads are never closer than this many (estimated) diameters."""
MOVING_STROKE_PX = 1.5
"""A plate amplitude (px) from which every bead moves (riding the plate or flying): then a
static spot is never a bead."""


@dataclass
class Selection:
    """Which spots are beads, which the fiducial, and why the others are not.

    Attributes
    ----------
    bead : ndarray of int, shape (n_spots,)
        The bead number (0 = bottom bead .. N - 1) of each spot, -1 when not a bead.
    fiducial : ndarray of bool, shape (n_spots,)
    reason : ndarray of int, shape (n_spots,)
        Index into :data:`REASONS` (0: a bead).
    heights_px : ndarray, shape (n_frames, N)
        Each bead's height along the axis (px), NaN where not found.
    fiducial_px : ndarray, shape (n_frames,)
        The fiducial's height (px), NaN where not found (or without one).
    found : ndarray of int, shape (n_frames,)
        Beads found per frame (-1 for frames not looked at).
    plate_px : ndarray, shape (n_frames,)
        The plate surface's height per frame (px) where known (from the fiducial), else NaN.
    floor_px : ndarray, shape (n_frames,)
        The lowest height a bead centre may have in each frame (px).
    blind_px : list of (float, float)
        Height intervals (px) where static light may hide a bead (static structures widened
        by half a diameter): a bead not found is placed there when it can be.
    diameter_px : float
        The bead diameter used for the spacing and floor tests (px): from ``mm_per_px`` when
        given, else the low edge of the neighbour distances of the provisional beads.
    dot_mass : float
        The calibrated dot's light (the median mass of the moving point-like spots).
    moving : bool
        Whether the static test applied (the beads move).
    counts : dict
        Spots per reason (name -> count), over the frames looked at.
    candidates_per_frame : float
        Median number of spots per frame looked at.
    beadlike_per_frame : float
        Median number of spots per frame that pass the shape and motion tests.
    fiducial_on_axis : bool
        False when a fiducial is declared but none lies on the column's axis (the spot below
        the beads is a bead: it is less than ``fiducial_offset_mm`` + d/2 below the next one,
        or ranges over more than the plate's stroke); the beads are then chosen as without a
        fiducial.
    """

    bead: np.ndarray
    fiducial: np.ndarray
    reason: np.ndarray
    heights_px: np.ndarray
    fiducial_px: np.ndarray
    found: np.ndarray
    plate_px: np.ndarray
    floor_px: np.ndarray
    blind_px: list
    diameter_px: float
    dot_mass: float
    moving: bool
    counts: dict = field(default_factory=dict)
    candidates_per_frame: float = 0.0
    beadlike_per_frame: float = 0.0
    fiducial_on_axis: bool = True

    def __repr__(self) -> str:
        f = self.found[self.found >= 0]
        n = self.heights_px.shape[1]
        return (f"Selection(frames={f.size}, beads={n}, all_found={np.mean(f == n) if f.size else 0:.3f}, "
                f"rejected={ {k: v for k, v in self.counts.items() if k != 'bead' and v} })")

    def to_dict(self) -> dict:
        """The figures of the selection (for ``summary.json``)."""
        f = self.found[self.found >= 0]
        n = self.heights_px.shape[1]
        return {"spots_per_frame_median": float(self.candidates_per_frame),
                "beadlike_per_frame_median": float(self.beadlike_per_frame),
                "frames_all_beads_fraction": float(np.mean(f == n)) if f.size else 0.0,
                "beads_found_mean": float(np.mean(f)) if f.size else 0.0,
                "fiducial_found_fraction": float(np.mean(np.isfinite(self.fiducial_px[self.found >= 0])))
                if f.size else 0.0,
                "rejected": {k: int(v) for k, v in self.counts.items() if k != "bead"},
                "diameter_px": float(self.diameter_px), "dot_mass": float(self.dot_mass),
                "static_test": bool(self.moving),
                "fiducial_on_axis": bool(self.fiducial_on_axis)}


def _robust_quantile_edge(x: np.ndarray, q: float = 0.02) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.quantile(x, q)) if x.size else float("nan")


def select_beads(cand: np.ndarray, n_frames: int, looked: np.ndarray, *, n_beads: int,
                 has_fiducial: bool, bead_diameter_mm: float, mm_per_px: float | None,
                 amplitude_mm: float, fiducial_offset_mm: float | None, psf_sigma_px: float,
                 noise_px: float, top_px: float | None = None, fps: float | None = None,
                 gravity_m_s2: float | None = None, surface_px=None,
                 surface_low_px: float | None = None, engine: str = "numba") -> Selection:
    """Choose the beads and the fiducial among the spots of every frame.

    Parameters
    ----------
    cand : ndarray, shape (n_spots, C_COLS)
        The spots (columns ``C_*``), grouped by frame in frame order, bottom first.
    n_frames : int
        Frames of the video (spots refer to them by index).
    looked : ndarray of bool, shape (n_frames,)
        Frames the detector looked at (the fast path skips some).
    n_beads : int
        N, from ``experiment.toml`` (``column.beads``).
    has_fiducial : bool
        Whether ``experiment.toml`` declares a fiducial.
    bead_diameter_mm, amplitude_mm : float
        From ``experiment.toml``.
    mm_per_px : float or None
        The given scale, or None (the diameter in px is then estimated from the spots).
    fiducial_offset_mm : float or None
    psf_sigma_px, noise_px : float
        The PSF width and the localisation noise of one dot (px).
    top_px : float, optional
        Height of the picture's top edge along the axis (px): a bead whose room lies beyond
        it may be missing unseen.  Default: half a diameter above the highest spot.
    fps : float, optional
        Frame rate (frames/s).  Without ``mm_per_px`` it gives the diameter in px from free
        fall (:func:`provisional_diameter_px`), which holds where beads seldom touch.
    gravity_m_s2 : float, optional
        The lab's acceleration of free fall (default :data:`vision.calibrate.GRAVITY_M_S2`).
    surface_px : ndarray, shape (n_frames,), optional
        The plate surface's height per frame (px; NaN where unknown), measured apart from the
        spots along the axis (a fiducial beside the column that rides with the plate).
    surface_low_px : float, optional
        The plate surface's lowest height (px; a fiducial on the cell's face gives its mean,
        less the amplitude): the floor of the frames ``surface_px`` leaves unknown.
    engine : {'numba', 'python'}

    Returns
    -------
    Selection
    """
    C = np.asarray(cand, float).reshape(-1, C_COLS)
    n = C.shape[0]
    N = int(n_beads)
    fr = C[:, C_FRAME].astype(np.int64)
    s = C[:, C_S]
    looked = np.asarray(looked, bool)
    n_looked = max(int(looked.sum()), 1)
    offsets = np.searchsorted(fr, np.arange(n_frames + 1)).astype(np.int64)
    per_frame = np.diff(offsets)
    reason = np.full(n, R_SURPLUS, np.int64)
    empty = Selection(np.full(n, -1, np.int64), np.zeros(n, bool), reason,
                      np.full((n_frames, N), np.nan), np.full(n_frames, np.nan),
                      np.where(looked, 0, -1), np.full(n_frames, np.nan),
                      np.full(n_frames, np.nan), [], float("nan"), float("nan"), False,
                      {r: 0 for r in REASONS}, 0.0, 0.0)
    if n == 0:
        return empty
    # -- motion: the fraction of frames with a spot within 1.5 px of each height
    b = np.floor(s).astype(np.int64)
    b0 = int(b.min()) - 2
    bb = b - b0
    nb = int(bb.max()) + 3
    keys = np.unique(np.concatenate([fr * nb + bb + o for o in (-1, 0, 1)]))
    occ = np.bincount(keys % nb, minlength=nb)
    static = occ[bb] / n_looked > STATIC_FRACTION
    # a piece of a long run (a streak, or a slice of one) is static when its height is lit in
    # most frames: a bright structure on the axis is one long run, cut into dots' worth of
    # light whose number and places change as beads pass through it, so its slices wander
    # by pixels between frames while the light they cut stays put
    static |= _lit_static(C, fr, b0, nb, n_looked) & ~point_kind(C)
    # -- shape: light against the moving point-like spots', place across the axis
    kind = C[:, C_KIND].astype(np.int64)
    mass = C[:, C_MASS]
    point = (kind == K.KIND_FIT) | (kind == K.KIND_CENTROID)
    # the calibrated dot: the brightest N moving point-like spots of each frame (a bead's
    # highlight outshines what moves with it: the rims of its lit body, its reflections in the
    # glass, compression ripples; static glare is out already)
    ri = np.flatnonzero(point & ~static & (mass > 0))
    if ri.size:
        o = ri[np.lexsort((-mass[ri], fr[ri]))]
        first = np.r_[0, np.flatnonzero(np.diff(fr[o])) + 1]
        rank = np.arange(o.size) - np.repeat(first, np.diff(np.r_[first, o.size]))
        ri = o[rank < N]
    ref = mass[ri]
    if ref.size < 10:
        ref = mass[mass > 0]
    m0 = float(np.median(ref)) if ref.size else 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        lr = np.abs(np.log(np.where(mass > 0, mass, np.nan) / m0))
    pen_mass = np.where(np.isfinite(lr), np.maximum(lr - math.log(MASS_TOLERANCE), 0.0)
                        / math.log(MASS_TOLERANCE), np.inf)
    tol_x = max(1.5, float(psf_sigma_px))
    pen_axis = np.maximum(np.abs(C[:, C_DX]) - 2.0 * tol_x, 0.0) / tol_x
    score = 1.0 - pen_mass - pen_axis
    shape_ok = score > 0
    # -- the diameter in px: given, or the low edge of the provisional beads' distances
    noise = max(float(noise_px), 0.05)
    n_pick = N + (1 if has_fiducial else 0)
    greedy = K.kernel("greedy_select", engine)
    prov = np.zeros(n, np.int64)
    if mm_per_px is not None:
        d_px = float(bead_diameter_mm) / float(mm_per_px)
    else:
        gap = 2.5 * float(psf_sigma_px)  # two dots closer than this are one spot
        pool = shape_ok & ~static
        if np.median(np.bincount(fr[pool], minlength=n_frames)[looked]) < N:
            pool = shape_ok
        greedy(offsets, s, s, pool.astype(np.int64), n_pick, gap, prov)
        d_px, _ = provisional_diameter_px(s, fr, prov, n_frames, N, bead_diameter_mm, fps,
                                          gravity_m_s2, noise, engine)
        if not np.isfinite(d_px):
            d_px = 4.0 * float(psf_sigma_px)
    gap = max(GAP_FRACTION * d_px, 2.5 * float(psf_sigma_px))
    amp_px = float(amplitude_mm) * d_px / float(bead_diameter_mm)
    # -- the static test applies when the beads must move: riding the plate they follow its
    #    stroke, flying they move more (or, whatever the drive, when the moving bead-like spots
    #    alone make up the column in most frames)
    moving_cnt = np.bincount(fr[shape_ok & ~static], minlength=n_frames)[looked]
    moving = bool(amp_px >= MOVING_STROKE_PX or (moving_cnt.size and np.median(moving_cnt) >= N))
    beadlike = shape_ok & ~static if moving else shape_ok
    # of spots that pass the shape test alike, the brighter wins a clash: a bead's highlight
    # over the fainter light around it (the rim of its lit body half a diameter above and below,
    # a reflection, a compression ripple)
    with np.errstate(divide="ignore", invalid="ignore"):
        bright = np.clip(np.log(np.where(mass > 0, mass, np.nan) / m0), -5.0, 5.0)
    key = score - (0.5 * static if not moving else 0.0) + 0.01 * np.nan_to_num(bright, nan=-5.0)
    # -- provisional beads: the highest bead-like spots (everything else of the scene that
    #    moves -- the fiducial, the plate's edge, reflections in the glass -- lies below them)
    greedy(offsets, s, s, beadlike.astype(np.int64), n_pick, gap, prov)
    npv = np.bincount(fr[prov == 1], minlength=n_frames)
    # the frames where the choice is complete: N (+ the fiducial) spots, or, when no frame
    # holds that many (column.beads too large), the most common count
    full = (npv == n_pick) & looked
    if full.sum() < max(5, 0.05 * n_looked) and looked.any():
        vals, cnts = np.unique(npv[looked], return_counts=True)
        full = (npv == int(vals[np.argmax(cnts)])) & looked
    b1 = np.full(n_frames, np.nan)
    fid0 = np.full(n_frames, np.nan)
    fid0_m = np.full(n_frames, np.nan)
    idx = np.flatnonzero(prov == 1)
    if idx.size:
        # the chosen spots of each frame are bottom first (the table is): rank from the bottom
        rank = np.arange(idx.size) - offsets_of(fr[idx], n_frames)[fr[idx]]
        sel = full[fr[idx]]
        k1 = 1 if has_fiducial else 0
        m = sel & (rank == k1)
        b1[fr[idx[m]]] = s[idx[m]]
        if has_fiducial:
            m = sel & (rank == 0)
            fid0[fr[idx[m]]] = s[idx[m]]
            fid0_m[fr[idx[m]]] = mass[idx[m]]
    if has_fiducial and fiducial_offset_mm is not None and idx.size and full.any():
        # the fiducial rides with the plate fiducial_offset_mm below its surface and a bead's
        # centre never comes closer to the surface than d/2: the fiducial lies at least
        # offset + d/2 below the bottom bead in every frame.  When the lowest two spots of
        # most complete frames are closer than that, the lowest is a bead: no fiducial on
        # the axis (beside the column, or absent)
        fk = fr[idx]
        fsel = full[fk]
        rank = np.arange(idx.size) - offsets_of(fk, n_frames)[fk]
        low0 = np.full(n_frames, np.nan)
        low1 = np.full(n_frames, np.nan)
        low0[fk[fsel & (rank == 0)]] = s[idx[fsel & (rank == 0)]]
        low1[fk[fsel & (rank == 1)]] = s[idx[fsel & (rank == 1)]]
        gapf = (low1 - low0)[full]
        gapf = gapf[np.isfinite(gapf)]
        need = (float(fiducial_offset_mm) + 0.5 * float(bead_diameter_mm)) * d_px / float(
            bead_diameter_mm)
        # (nor when the lowest spot ranges over more than the plate's stroke: the fiducial
        # rides with the plate, or does not move; a bottom bead flies)
        l0 = low0[full]
        l0 = l0[np.isfinite(l0)]
        spread = float(np.quantile(l0, 0.95) - np.quantile(l0, 0.05)) if l0.size >= 10 else 0.0
        if (gapf.size and np.mean(gapf >= need - max(0.2 * d_px, 3.0 * noise, 1.5)) < 0.5) or (
                spread > 2.0 * amp_px + max(0.5 * d_px, 3.0)):
            out = select_beads(cand, n_frames, looked, n_beads=n_beads, has_fiducial=False,
                               bead_diameter_mm=bead_diameter_mm, mm_per_px=mm_per_px,
                               amplitude_mm=amplitude_mm, fiducial_offset_mm=None,
                               psf_sigma_px=psf_sigma_px, noise_px=noise_px, top_px=top_px,
                               fps=fps, gravity_m_s2=gravity_m_s2, engine=engine)
            out.fiducial_on_axis = False
            return out
    e1 = _robust_quantile_edge(b1, 0.02)
    if not np.isfinite(e1):  # no complete frame: the lowest bead-like spot of each frame
        low = np.full(n_frames, np.nan)
        ib = np.flatnonzero(beadlike)
        if ib.size:
            first = offsets_of(fr[ib], n_frames)
            low[fr[ib[first[fr[ib]] == np.arange(ib.size)]]] = s[ib[first[fr[ib]] == np.arange(ib.size)]]
        e1 = _robust_quantile_edge(low, 0.02)
    tol = max(0.2 * d_px, 3.0 * noise, 1.5)
    # -- the fiducial: the spot nearest where it must be, offset below the plate's surface
    fid_idx = np.full(n_frames, -1, np.int64)
    plate = np.full(n_frames, np.nan)
    if has_fiducial and fiducial_offset_mm is not None and np.isfinite(e1):
        off_px = float(fiducial_offset_mm) * d_px / float(bead_diameter_mm)
        centre = e1 + amp_px - 0.5 * d_px - off_px  # the fiducial's mean height
        half = amp_px + max(0.3 * d_px, 0.2 * off_px, 3.0)
        # the lowest spot of the complete frames, where it lies near there, is the fiducial:
        # its median is the better centre (a bottom bead that seldom rests at the bottom of
        # the stroke puts e1 high, and the window would miss the fiducial's lowest positions)
        f0 = fid0[np.isfinite(fid0) & (np.abs(fid0 - centre) <= half + amp_px)]
        if f0.size >= 5:
            centre = float(np.median(f0))
        inwin = (np.abs(s - centre) <= half) & (mass > 0)
        fm = fid0_m[np.isfinite(fid0) & (np.abs(fid0 - centre) <= half)]
        mf = float(np.median(fm)) if fm.size >= 5 else float(np.median(mass[inwin])) \
            if inwin.any() else m0
        with np.errstate(divide="ignore"):
            cost = np.abs(np.log(np.maximum(mass, 1e-300) / mf))
        cost = np.where(inwin, cost, np.inf)
        # per frame, the spot of the fiducial's light in its window
        order = np.lexsort((cost, fr))
        ok = np.isfinite(cost[order])
        o = order[ok]
        firsts = np.r_[True, fr[o][1:] != fr[o][:-1]] if o.size else np.zeros(0, bool)
        pick = o[firsts]
        pick = pick[cost[pick] < math.log(MASS_TOLERANCE ** 2)]
        fid_idx[fr[pick]] = pick
        plate[fr[pick]] = s[pick] + off_px
    # without the plate's position, the floor is the bottom bead's low edge (its 2 % quantile)
    # less a margin: a bead on the plate moving fast at the bottom of a long stroke lies below
    # that quantile in a few frames by up to a fraction of the stroke (half of it, at most half
    # a diameter: a reflection in the plate lies a diameter below the bead it mirrors)
    tol_e1 = max(tol, min(0.5 * amp_px, 0.5 * d_px))
    if surface_px is not None:  # the plate's surface measured beside the column
        sp = np.asarray(surface_px, float)
        plate = np.where(np.isfinite(plate), plate, sp)
    low_floor = e1 - tol_e1 if surface_low_px is None or not np.isfinite(surface_low_px) else \
        float(surface_low_px) + 0.5 * d_px - tol
    floor = np.where(np.isfinite(plate), plate + 0.5 * d_px - tol, low_floor)
    # -- the beads: bead-like, not the fiducial, above the floor, a diameter apart, N at most
    isfid = np.zeros(n, bool)
    isfid[fid_idx[fid_idx >= 0]] = True
    above = s >= floor[fr]
    ok = beadlike & ~isfid & above
    chosen = np.zeros(n, np.int64)
    greedy(offsets, key, s, ok.astype(np.int64), N, gap, chosen)
    reason[:] = R_SURPLUS
    reason[~above] = R_BELOW
    reason[~shape_ok] = np.where(pen_axis[~shape_ok] > 0, R_OFF_AXIS, R_SHAPE)
    if moving:
        reason[static & shape_ok] = R_STATIC
    # a bead-like spot left out although fewer than N were taken: it clashed with a bead
    n_ch = np.bincount(fr[chosen == 1], minlength=n_frames)
    clash = ok & (chosen == 0) & (n_ch[fr] < N)
    reason[clash] = R_CLOSE
    reason[isfid] = R_FIDUCIAL
    reason[chosen == 1] = R_BEAD
    # -- where static light may hide a bead: each static structure widened by half a diameter
    blind = _blind_intervals(s[static & looked[fr]], fr[static & looked[fr]],
                             C[static & looked[fr], C_LEN], n_looked, d_px) if moving else []
    top = float(top_px) if top_px is not None and np.isfinite(top_px) else \
        float(s.max()) + 0.5 * d_px
    # -- identities: order along the axis, with room below for the beads not found
    bead = np.full(n, -1, np.int64)
    H = np.full((n_frames, N), np.nan)
    ci = np.flatnonzero(chosen == 1)
    starts = offsets_of(fr[ci], n_frames) if ci.size else np.zeros(n_frames + 1, np.int64)
    base = np.where(np.isfinite(plate), plate + 0.5 * d_px, e1)
    # each bead's height above the lowest place a bottom bead may have (the plate's surface
    # plus d/2 where the fiducial shows it: the column rides the plate) in the frames where
    # all N were chosen: how well a height found in a frame with beads missing suits each
    # number
    Hc = np.full((n_frames, N), np.nan)
    cnt = starts[1:] - starts[:-1]
    comp = np.flatnonzero((cnt == N) & np.isfinite(base))
    if comp.size:
        Hc[comp] = s[ci[starts[comp][:, None] + np.arange(N)[None, :]]] - base[comp][:, None]
    dist = _bead_distributions(Hc, np.isin(np.arange(n_frames), comp), 0.0, d_px)
    part = np.flatnonzero((cnt > 0) & (cnt < N))

    def number(dist):
        last = np.full(N, np.nan)
        for f in range(n_frames):
            a, z = starts[f], starts[f + 1]
            if z == a:
                continue
            j = ci[a:z]
            if z - a == N:
                lab = np.arange(N)
            else:
                b_f = base[f] if np.isfinite(base[f]) else 0.0
                lab = _assign(s[j], _fit_costs(s[j] - b_f, last - b_f, dist, d_px), base[f],
                              top, d_px, tol, blind,
                              None if dist is None else (dist[0] + b_f, dist[2]))
            bead[j] = lab
            H[f] = np.nan
            H[f, lab] = s[j]
            last[lab] = s[j]

    number(dist)
    if part.size:
        # again, each bead's distribution now from every frame it was numbered in: the
        # complete frames alone are a biased sample when beads go missing often (where light
        # hides a bead, the frames that show all N have it elsewhere)
        Ha = H - base[:, None]
        use = np.isfinite(base) & (cnt > 0)
        dist2 = _bead_distributions(Ha, use, 0.0, d_px)
        if dist2 is not None:
            number(dist2)
    found = np.where(looked, n_ch, -1)
    F = np.full(n_frames, np.nan)
    F[fid_idx >= 0] = s[fid_idx[fid_idx >= 0]]
    lk = looked[fr]
    counts = {r: int(np.sum(reason[lk] == i)) for i, r in enumerate(REASONS)}
    bl = np.bincount(fr[beadlike], minlength=n_frames)[looked]
    return Selection(bead=bead, fiducial=isfid, reason=reason, heights_px=H, fiducial_px=F,
                     found=found, plate_px=plate, floor_px=floor, blind_px=blind,
                     diameter_px=float(d_px),
                     dot_mass=m0, moving=moving, counts=counts,
                     candidates_per_frame=float(np.median(per_frame[looked])) if looked.any() else 0.0,
                     beadlike_per_frame=float(np.median(bl)) if bl.size else 0.0)


def point_kind(C: np.ndarray) -> np.ndarray:
    """Whether each spot of a candidate table is point-like (a fitted dot or a centroid)."""
    kind = C[:, C_KIND].astype(np.int64)
    return (kind == K.KIND_FIT) | (kind == K.KIND_CENTROID)


def _lit_static(C: np.ndarray, fr: np.ndarray, b0: int, nb: int, n_looked: int) -> np.ndarray:
    """Whether each spot's height (px) lies inside some spot's run of light in more than
    :data:`STATIC_FRACTION` of the frames looked at.

    A spot's run spans ``[s - (end - y), s + (y - start)]`` along the axis (rows grow
    downwards, heights upwards); the 1-px height bins ``b0 .. b0 + nb - 1`` it covers count
    once per frame.
    """
    s = C[:, C_S]
    lo = np.floor(s - (C[:, C_END] - C[:, C_Y])).astype(np.int64) - b0
    hi = np.floor(s + (C[:, C_Y] - C[:, C_START])).astype(np.int64) - b0
    lo = np.clip(lo, 0, nb - 1)
    hi = np.clip(np.maximum(hi, lo), 0, nb - 1)
    n_f = int(fr.max()) + 1 if fr.size else 0
    lit = np.zeros((n_f, nb + 1), np.int64)
    np.add.at(lit, (fr, lo), 1)
    np.add.at(lit, (fr, hi + 1), -1)
    frac = (np.cumsum(lit, axis=1)[:, :nb] > 0).sum(axis=0) / max(n_looked, 1)
    bc = np.clip(np.floor(s).astype(np.int64) - b0, 0, nb - 1)
    return frac[bc] > STATIC_FRACTION


def offsets_of(fr: np.ndarray, n_frames: int) -> np.ndarray:
    """Start index of each frame's rows in a frame-sorted index array (length n_frames + 1)."""
    return np.searchsorted(fr, np.arange(n_frames + 1)).astype(np.int64)


MISS_COST_SEEN = 4.0
"""Cost of a bead not found where nothing hides it (its room clear of static light and inside
the picture), in the order-keeping assignment; 0.1 where something may hide it.  A bead in
clear view is found in all but a few per cent of the frames (every clean case of the
robustness matrix finds all beads in at least 98 % of them): -ln 0.02 ~ 4.  With a cost of 1,
the summed height likelihoods of the beads above a bead hidden under glare often outweighed it,
and the frame was numbered as missing a bead in clear view (second model, occluding glare:
h_cm +2.7 to +6.3 % of d)."""
GRAVITY_DIAMETER_RANGE = (0.5, 1.1)
"""The diameter from free fall is used for the selection when it lies within this range of
the low edge of the provisional beads' distances (which is at most a little below the diameter,
beads never being closer, and reads long where they seldom touch)."""


def provisional_diameter_px(s, fr, prov, n_frames, n_beads, bead_diameter_mm, fps,
                            gravity_m_s2, noise_px, engine="numba") -> tuple[float, str]:
    """The bead diameter in px for the selection when ``mm_per_px`` is not given.

    The low edge of the distances between neighbouring provisional beads (their 2 % quantile)
    is the diameter only when beads touch in a few per cent of the frames; in a sparse or
    flying column it reads long, by a third at N = 6, Gamma = 4.4, and the spacing test then
    rejects touching beads.  Free fall does not need contacts: the provisional beads of the
    frames holding N or more (the highest N of them, numbered from the bottom) give the
    acceleration of free fall in px (:func:`vision.calibrate.gravity_from_heights`), and
    ``d_px = bead_diameter_mm g_px / g``.  It is used when the fit succeeds and lies within
    :data:`GRAVITY_DIAMETER_RANGE` of the edge.

    Returns
    -------
    (float, str)
        The diameter (px; NaN when neither can be had) and where it came from (``gravity`` or
        ``edge``).
    """
    edge = _provisional_diameter(s, fr, prov, n_frames, n_beads)
    if not fps or not np.isfinite(edge):
        return edge, "edge"
    from beadcol.vision.calibrate import GRAVITY_M_S2, gravity_from_heights
    idx = np.flatnonzero(prov == 1)
    cnt = np.bincount(fr[idx], minlength=n_frames)
    # the highest n_beads provisional spots of each frame holding at least that many
    rank_top = cnt[fr[idx]] - (np.arange(idx.size) - offsets_of(fr[idx], n_frames)[fr[idx]]) - 1
    keep = (cnt[fr[idx]] >= n_beads) & (rank_top < n_beads)
    H = np.full((n_frames, n_beads), np.nan)
    H[fr[idx[keep]], n_beads - 1 - rank_top[keep]] = s[idx[keep]]
    gf = gravity_from_heights(H, float(fps), noise_px=max(float(noise_px), 1e-3),
                              contact_px=edge, engine=engine)
    if not (gf.success and gf.g_px_s2 > 0):
        return edge, "edge"
    g = float(gravity_m_s2) if gravity_m_s2 is not None else GRAVITY_M_S2
    d_g = float(bead_diameter_mm) * gf.g_px_s2 / (g * 1e3)
    lo, hi = GRAVITY_DIAMETER_RANGE
    if lo * edge <= d_g <= hi * edge:
        return d_g, "gravity"
    return edge, "edge"


def _provisional_diameter(s, fr, prov, n_frames, n_beads) -> float:
    """The low edge of the distances between neighbouring provisional beads (px): their 2 %
    quantile, over the frames where the provisional choice holds N or more, leaving out the
    distances under half their median."""
    idx = np.flatnonzero(prov == 1)
    if idx.size < 2:
        return float("nan")
    same = fr[idx][1:] == fr[idx][:-1]
    cnt = np.bincount(fr[idx], minlength=n_frames)
    use = same & (cnt[fr[idx][1:]] >= n_beads)
    if use.sum() < 20:
        use = same
    d = np.diff(s[idx])[use]
    # spots far closer than most neighbours are pieces of one structure (the flanks of a
    # glare spot on the column), not touching beads
    d = d[d > 0.5 * np.median(d)] if d.size >= 5 else d
    return float(np.quantile(d, 0.02)) if d.size >= 5 else float("nan")


def _blind_intervals(s, fr, length, n_looked, d_px) -> list:
    """Height intervals (px) of the static structures seen in at least half the frames, each
    widened by half a diameter; two less than a diameter apart are one (the flanks of one
    bright structure whose middle shows no spot)."""
    if not s.size:
        return []
    order = np.argsort(s)
    ss, ff, ll = s[order], fr[order], length[order]
    cut = np.flatnonzero(np.diff(ss) > 0.5 * d_px) + 1
    iv = []
    for a, b in zip(np.r_[0, cut], np.r_[cut, ss.size]):
        if np.unique(ff[a:b]).size < 0.5 * n_looked:
            continue
        half = 0.5 * float(np.median(ll[a:b])) + 0.5 * d_px
        iv.append([float(np.median(ss[a:b])) - half, float(np.median(ss[a:b])) + half])
    merged = []
    for lo, hi in iv:
        if merged and lo - merged[-1][1] < d_px:
            merged[-1][1] = max(merged[-1][1], hi)
        else:
            merged.append([lo, hi])
    return [(lo, hi) for lo, hi in merged]


def _assign(s: np.ndarray, fit: np.ndarray, base: float, top: float, d_px: float, tol: float,
            blind: list, cdf=None) -> np.ndarray:
    """Bead numbers (0..N-1, increasing) for the ``k < N`` beads found in a frame, heights ``s``
    (px, increasing).

    An order-keeping assignment (dynamic programme over found bead and number, O(k N^2)).
    The numbers left out are the beads not found; between two beads found (and below the
    lowest, down to ``base``, the lowest a bottom bead may be) there must be room for them,
    0.85 diameters each.  A bead not found costs :data:`MISS_COST_SEEN` where nothing can
    hide it, 0.1 where a
    static structure (``blind``, intervals in px) lies in its room or its room runs past the
    top of the picture (``top``, px): beads are lost where light or the frame's edge hides
    them.  Found bead ``j`` given number ``i`` costs ``fit[j, i]`` (how well its height suits
    that bead: see :func:`_fit_costs`).  With ``cdf = (edges, F)`` (each bead's cumulative
    height distribution at the edges, px, ``F`` of shape (N, E)), a bead ``n`` not found also
    costs ``-FIT_WEIGHT log P_n(room)``, the probability that it lies in the room the
    numbering leaves it (between its neighbours found, 0.85 diameters from each per bead
    between them), floored at 1e-6 -- unless a static structure lies in that room: the
    complete frames never hold a bead where light hides it, so they cannot tell how often
    one is there.
    """
    k = s.size
    N = fit.shape[1]
    INF = np.inf
    room = 0.85 * d_px

    def miss_cost(lo, hi, n0, n1):
        """Cost of beads n0 .. n1 - 1 not found between heights lo and hi (found beads at lo,
        hi; -inf/inf: none)."""
        m = n1 - n0
        if m == 0:
            return 0.0
        if np.isfinite(lo) and hi - lo < (m + 1) * room - tol:
            return INF
        in_blind = any(b0 < hi and b1 > lo for b0, b1 in blind)
        hidden = in_blind or (np.isfinite(lo) and lo + m * room > top)
        c = m * (0.1 if hidden else MISS_COST_SEEN)
        # (the complete frames say nothing of how often a bead lies where static light hides
        # it: a bead there is never found, so its distribution there is not charged)
        if cdf is not None and not in_blind:
            edges, F = cdf
            for q in range(m):
                a = lo + (q + 1) * room if np.isfinite(lo) else -INF
                b = hi - (m - q) * room if np.isfinite(hi) else INF
                pa = 0.0 if not np.isfinite(a) else float(np.interp(a, edges, F[n0 + q]))
                pb = 1.0 if not np.isfinite(b) else float(np.interp(b, edges, F[n0 + q]))
                c -= FIT_WEIGHT * math.log(max(pb - pa, 1e-6))
        return c

    lo0 = base - room if np.isfinite(base) else -INF
    # D[j, i]: best cost with found bead j - 1 given number i - 1 (j, i >= 1)
    D = np.full((k + 1, N + 1), INF)
    P = np.zeros((k + 1, N + 1), np.int64)
    for i in range(1, N + 1):
        D[1, i] = miss_cost(lo0, s[0], 0, i - 1) + fit[0, i - 1]
    for j in range(2, k + 1):
        for i in range(j, N + 1):
            best, arg = INF, 0
            for ip in range(j - 1, i):
                c = D[j - 1, ip] + miss_cost(s[j - 2], s[j - 1], ip, i - 1)
                if c < best:
                    best, arg = c, ip
            D[j, i] = best + fit[j - 1, i - 1]
            P[j, i] = arg
    tail = np.array([D[k, i] + miss_cost(s[-1], np.inf, i, N) if np.isfinite(D[k, i]) else INF
                     for i in range(N + 1)])
    tail[0] = INF
    i = int(np.argmin(tail))
    if not np.isfinite(tail[i]):  # no room anywhere (a crowded frame): bottom up
        return np.arange(k)
    lab = np.empty(k, np.int64)
    for j in range(k, 0, -1):
        lab[j - 1] = i - 1
        i = P[j, i]
    return lab


FIT_WEIGHT = 0.25
"""Weight of a found bead's log-likelihood under each bead's height distribution in the
numbering of a frame with beads missing (:func:`_fit_costs`): a factor e^4 in likelihood
weighs as much as one bead not found where nothing hides it."""


def _bead_distributions(H: np.ndarray, complete: np.ndarray, lo: float, d_px: float):
    """Each bead's height distribution over the frames ``complete`` (where it was found in
    them: NaN heights are left out): (edges, log-density, CDF at the edges), bins of a quarter
    diameter, smoothed over a diameter, floored at 1e-3 of one frame's weight per bin (a bead
    may be where it has not been seen); None when a bead was found in fewer than 10 of them."""
    Hc = H[complete]
    if Hc.shape[0] < 10 or np.any(np.sum(np.isfinite(Hc), axis=0) < 10):
        return None
    w = 0.25 * d_px
    top = float(np.nanmax(Hc)) + 4 * d_px
    edges = np.arange(lo - 4 * d_px, top + w, w)
    kern = np.exp(-0.5 * (np.arange(-4, 5) / 2.0) ** 2)
    kern /= kern.sum()
    L = np.empty((H.shape[1], edges.size - 1))
    F = np.zeros((H.shape[1], edges.size))
    for i in range(H.shape[1]):
        hi_ = Hc[:, i]
        c = np.histogram(hi_[np.isfinite(hi_)], edges)[0].astype(float)
        c = np.convolve(c, kern, mode="same") + 1e-3
        L[i] = np.log(c / (c.sum() * w))
        F[i, 1:] = np.cumsum(c) / c.sum()
    return edges, L, F


def _fit_costs(s: np.ndarray, last: np.ndarray, dist, d_px: float) -> np.ndarray:
    """Cost (k, N) of giving found heights ``s`` each bead's number: minus
    :data:`FIT_WEIGHT` times the log-likelihood under that bead's height distribution in the
    complete frames (``dist`` from :func:`_bead_distributions`; nothing when None), plus a
    small continuity term, 0.01 per diameter from the bead's last position."""
    near = np.abs(s[:, None] - last[None, :])
    cost = 0.01 * np.where(np.isfinite(near), near, 2 * d_px) / d_px
    if dist is not None:
        edges, L = dist[0], dist[1]
        b = np.clip(np.searchsorted(edges, s) - 1, 0, L.shape[1] - 1)
        ll = L[:, b].T  # (k, N)
        cost = cost - FIT_WEIGHT * (ll - ll.max(axis=1, keepdims=True))
    return cost
