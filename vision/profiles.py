"""From a run folder's video to bead heights, the density profile and h_cm.

:func:`analyse_run` streams the video once: the first ``setup_frames`` frames
are held back to find the column (:func:`vision.detect.find_column`), then
every frame is processed and dropped.  The full path detects the dots of each
frame, identifies the beads by order (bottom bead 1) in frames with exactly the
expected number of dots and flags the others; the density profile accumulates
each detection as unit mass (a streak spread along its intensity).  The fast
path (``fast=True``) only sums the background-subtracted profile along the
column over all frames, as the lab's accumulated images did, minus the static
baseline measured on the dot-free rows of every frame; its scale, zero and flat
field come from detections in the setup frames and in every
``FAST_CALIB_EVERY``-th frame after them (the profile itself is never localised).
The full path computes the fast profile too and reports how far apart the two are.

Normalisation (as in the paper): ``rho(z)`` is a number density in beads per
mm with ``integral rho dz = N``, z measured up from the plate's mean surface
(diameter-dependent coordinates); ``h_cm = integral z rho dz / N``, the time
average of the mean bead height.  Statistical errors come from the scatter of
blocks of consecutive frames (each block much longer than the motion's
correlation time for the default block of >= 10 frames at >= 1 s, or 20 blocks).
"""
from __future__ import annotations

import itertools
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from beadcol.common.constants import G_M_S2
from beadcol.common.errors import InputError, ParameterError, check_finite
from beadcol.common.runfolder import G_M_S2, Experiment, read_experiment
from beadcol.vision import _kernels as K
from beadcol.vision.calibrate import Calibration, calibrate
from beadcol.vision.select import (C_COLS, C_DX, C_END, C_FRAME, C_KIND, C_LEN, C_MASS, C_S,
                                   C_START, C_X, C_Y, R_SURPLUS, REASON_MEANINGS,
                                   select_beads)
from beadcol.vision.detect import (METHODS, ColumnGeometry, _detect_kernels, _detections_of, _profile,
                           detect_frame, find_column)
from beadcol.vision.video import decode_ahead, open_video

logger = logging.getLogger(__name__)

SUB = 4  # density sub-bins per crop row
FAST_CALIB_EVERY = 2  # the fast path detects every 2nd frame after setup, for the calibration
DETECT_CHUNK = 16  # frames per call of the detection kernels (full path)
CAL_ROUGH_REL_D = 0.01
"""h_cm's calibration error (scale and zero, shared by every frame) above this fraction of the
bead diameter flags the calibration rough (``calibration_rough``, with a warning naming the
part that dominates): the matrix's target for h_cm is 1 % of d."""


@dataclass
class VideoResult:
    """Everything :func:`analyse_run` measured.  Every field is always present (None if n/a).

    Attributes
    ----------
    run : str
        The run folder.
    frames : int
        Frames read.
    fps : float or None
        Frame rate used (``experiment.toml`` first, else the container's).
    mm_per_px : float
        Scale (mm/px).
    beads : int
    expected_dots : int
        Dots expected per frame (beads, plus one with a fiducial).
    bead_diameter_mm : float
    beads_detected_fraction : float
        Fraction of the frames looked at in which all N beads (and the fiducial, when the run
        has one) were found.
    frames_missing, frames_extra : int
        Frames with fewer than N beads found; frames where bead-like spots were left over
        (more than N passed every test).  Both are kept and used.
    frames_partial, frames_empty : int
        Frames with some but not all beads found (used: the missing beads are filled in, see
        :func:`_bead_density_blocks`), and with none (not used).
    frames_duplicated : int
        Frames that repeat the frame before them spot for spot (every spot's height and light
        equal, while the beads move): a recorder's repeated frames, left out of the profile,
        h_cm and the calibration (:func:`_repeated_frames`).
    beads_found_mean : float
        Beads found per frame looked at, on average.
    imputed_fraction : float
        Fraction of the bead positions of the used frames that were filled in.
    selection : dict
        The figures of the bead choice (:meth:`vision.select.Selection.to_dict`): spots per
        frame, bead-like spots per frame, what was rejected and why.
    bead_count : dict
        Whether the expected count was off (``count_off``: all N beads, and the fiducial, in
        fewer than 90 % of the frames, or a median count of bead-like spots other than N)
        and the figures of its warning: ``beads_expected``, ``fiducial_expected``,
        ``frames_all_beads_fraction``, ``beads_found_mean``, ``spots_per_frame_median``,
        ``beadlike_per_frame_median``, ``rejected`` (reason -> spots), ``reasons`` (reason
        -> what it means), ``imputed_fraction`` and ``message`` (the warning's text, or
        None).
    h_cm_mm, h_cm_err_mm : float
        Height of the centre of mass above the plate's mean surface (mm) and its
        error: the statistical (``h_cm_stat_err_mm``) and the calibration
        (``h_cm_cal_err_mm``) parts in quadrature.  The statistical part is the error
        of this video's time average as an estimate of the long-time mean (the per-frame
        heights' spectral density at zero frequency, from a low-frequency spectral model
        fitted to their periodogram, see :func:`_sem`: the column's motion is correlated
        over tens of frames); the
        calibration part (scale and zero, see :meth:`Calibration.z_err_mm`) is the
        error of the heights themselves, shared by all frames.
    h_cm_cal_err_mm, fast_h_cm_err_mm : float
        The calibration part of ``h_cm_err_mm``; the whole error of ``fast_h_cm_mm``.
    calibration_rough : bool
        Whether ``h_cm_cal_err_mm`` exceeds :data:`CAL_ROUGH_REL_D` of the bead diameter (the
        scale or the zero could not be measured well enough: a warning says which, and what
        would do better).
    dilatation_err_mm : float or None
        Statistical and scale error of ``dilatation_mm`` (the zero cancels).
    z_cal_err_mm : ndarray
        Calibration error of the bin positions ``z_mm`` (the profile's z-axis moves as a
        whole with the zero and stretches about ``calibration.scale_pivot_mm`` with the scale).
    dilatation_mm : float or None
        Mean dilatation in diameter-independent coordinates,
        ``<z_N - z_1> - (N - 1) d`` (mm); ``dilatation_lambda`` is it divided by
        ``(A omega)^2 / g`` (the paper's Lambda).
    z_mm, density_per_mm, density_err_per_mm : ndarray
        Bin centres (mm), ``rho`` (beads/mm, integrating to N) and its
        statistical error.
    fast : bool
        Whether this is the fast (projection only) path.
    fast_density_per_mm, fast_h_cm_mm : ndarray, float
        The fast path's profile on the same bins and its h_cm (computed on both paths).
    fast_vs_full_l1 : float or None
        ``0.5 integral |rho_fast - rho_full| dz / N`` (0 = identical, 1 = disjoint).
    calibration : Calibration
    geometry : ColumnGeometry
    heights : pandas.DataFrame or None
        Per-frame table (see :meth:`to_frame`); None on the fast path.
    filled_heights_mm : ndarray or None
        Shape ``(frames, N)``: each used frame's bead heights (mm, ascending), a missing bead
        given one draw from the distribution it is filled in with for the profile and h_cm
        (:func:`_bead_density_blocks`); NaN rows for frames not used.  For whoever needs
        complete frames (the fit's summaries): their average over frames is the profile's
        and h_cm's, and the draws' scatter is part of the frames' own.  None on the fast
        path.
    warnings : list of str
    interrupted : bool
        True when the run was interrupted: the results cover the frames read.
    elapsed_s : float
        Wall time of the analysis (s).
    timings_s : dict
        Wall time per stage (s): ``open`` (run folder, video container), ``setup``
        (holding the setup frames and :func:`vision.detect.find_column`), ``frames``
        (decoding and per-frame work after setup, including the setup frames'
        detection), ``finish`` (calibration, profiles, tables), ``write`` (outputs).
    outputs : dict
        Files written (name -> path).
    """

    run: str
    frames: int
    fps: float | None
    mm_per_px: float
    beads: int
    expected_dots: int
    bead_diameter_mm: float
    beads_detected_fraction: float
    frames_missing: int
    frames_extra: int
    h_cm_mm: float
    h_cm_err_mm: float
    h_cm_stat_err_mm: float
    h_cm_cal_err_mm: float
    fast_h_cm_err_mm: float
    dilatation_err_mm: float | None
    z_cal_err_mm: np.ndarray
    dilatation_mm: float | None
    dilatation_lambda: float | None
    z_mm: np.ndarray
    density_per_mm: np.ndarray
    density_err_per_mm: np.ndarray
    fast: bool
    fast_density_per_mm: np.ndarray
    fast_h_cm_mm: float
    fast_vs_full_l1: float | None
    calibration: Calibration
    geometry: ColumnGeometry
    heights: pd.DataFrame | None = field(repr=False)
    warnings: list = field(default_factory=list)
    interrupted: bool = False
    elapsed_s: float = 0.0
    timings_s: dict = field(default_factory=dict)
    outputs: dict = field(default_factory=dict)
    frames_partial: int = 0
    frames_empty: int = 0
    frames_duplicated: int = 0
    beads_found_mean: float = 0.0
    imputed_fraction: float = 0.0
    selection: dict = field(default_factory=dict)
    bead_count: dict = field(default_factory=dict)
    calibration_rough: bool = False
    filled_heights_mm: np.ndarray | None = field(default=None, repr=False)

    def __repr__(self) -> str:
        return (f"VideoResult(run={self.run!r}, frames={self.frames}, fast={self.fast}, "
                f"h_cm_mm={self.h_cm_mm:.4g}+-{self.h_cm_err_mm:.2g}, "
                f"mm_per_px={self.mm_per_px:.5g}, detected={self.beads_detected_fraction:.3f})")

    def to_frame(self) -> pd.DataFrame:
        """Per-frame table: ``frame``, ``t_s``, ``dots`` (spots along the axis),
        ``status`` ('ok': all beads and the fiducial; 'partial'; 'empty': no bead),
        ``beads_found``, ``fiducial_found``, ``z1_mm`` .. ``zN_mm`` (NaN where that bead was not
        found), ``h_mm`` (the mean bead height, missing beads filled in; NaN for empty frames),
        ``beads_imputed``, ``fiducial_mm``, ``plate_mm`` (NaN without a fiducial).  Empty on
        the fast path."""
        return self.heights if self.heights is not None else pd.DataFrame()

    def density_frame(self) -> pd.DataFrame:
        """The density profile: ``z_mm``, ``z_cal_err_mm``, ``density_per_mm``,
        ``density_err_per_mm``, ``fast_density_per_mm``."""
        return pd.DataFrame({"z_mm": self.z_mm, "z_cal_err_mm": self.z_cal_err_mm,
                             "density_per_mm": self.density_per_mm,
                             "density_err_per_mm": self.density_err_per_mm,
                             "fast_density_per_mm": self.fast_density_per_mm})

    def to_dict(self) -> dict:
        """The JSON summary (units in the keys)."""
        c = self.calibration
        return {
            "run": self.run, "frames": self.frames, "fps": self.fps, "mm_per_px": self.mm_per_px,
            "mm_per_px_err": c.mm_per_px_err, "scale_source": c.scale_source,
            "mm_per_px_diameter": c.mm_per_px_diameter,
            "mm_per_px_diameter_err": c.mm_per_px_diameter_err,
            "mm_per_px_gravity": c.mm_per_px_gravity,
            "mm_per_px_gravity_err": c.mm_per_px_gravity_err,
            "gravity_m_s2": c.gravity_m_s2,
            "zero_source": c.zero_source, "beads": self.beads,
            "bead_diameter_mm": self.bead_diameter_mm,
            "beads_detected_fraction": self.beads_detected_fraction,
            "frames_missing": self.frames_missing, "frames_extra": self.frames_extra,
            "frames_partial": self.frames_partial, "frames_empty": self.frames_empty,
            "frames_duplicated": self.frames_duplicated,
            "beads_found_mean": self.beads_found_mean, "imputed_fraction": self.imputed_fraction,
            "selection": dict(self.selection), "bead_count": dict(self.bead_count),
            "h_cm_mm": self.h_cm_mm, "h_cm_err_mm": self.h_cm_err_mm,
            "h_cm_stat_err_mm": self.h_cm_stat_err_mm, "h_cm_cal_err_mm": self.h_cm_cal_err_mm,
            "calibration_rough": self.calibration_rough,
            "dilatation_mm": self.dilatation_mm, "dilatation_err_mm": self.dilatation_err_mm,
            "dilatation_lambda": self.dilatation_lambda,
            "plate_amplitude_mm": c.plate_amplitude_mm, "plate_frequency_hz": c.plate_frequency_hz,
            "tilt_deg": self.geometry.tilt_deg, "psf_sigma_px": self.geometry.psf_sigma_px,
            "fast": self.fast, "fast_h_cm_mm": self.fast_h_cm_mm,
            "fast_h_cm_err_mm": self.fast_h_cm_err_mm,
            "fast_vs_full_l1": self.fast_vs_full_l1,
            "z_mm": self.z_mm, "density": self.density_per_mm,
            "density_err": self.density_err_per_mm, "z_cal_err_mm": self.z_cal_err_mm,
            "warnings": list(self.warnings), "interrupted": self.interrupted,
            "elapsed_s": self.elapsed_s, "timings_s": dict(self.timings_s),
            "outputs": {k: str(v) for k, v in self.outputs.items()},
        }

    def summary(self) -> str:
        """A fixed-section text report."""
        c = self.calibration
        g = self.geometry
        lines = [
            f"[run]        {self.run}",
            f"             {self.frames} frames at {self.fps or float('nan'):.4g} fps, "
            f"{self.beads} beads of {self.bead_diameter_mm:g} mm, "
            f"{'fast path (projection)' if self.fast else 'full path (per-frame detection)'}"
            + ("  [INTERRUPTED: partial]" if self.interrupted else ""),
            f"[geometry]   tilt {g.tilt_deg:+.2f} deg, PSF sigma {g.psf_sigma_px:.2f} px, "
            f"band +-{g.half_band_px} px, {len(g.hot_pixels)} hot pixels masked",
            f"[calibration] {self.mm_per_px:.5g} mm/px ({c.scale_source}); z = 0 from "
            f"{c.zero_source}",
        ]
        parts = []
        if c.mm_per_px_diameter is not None:
            parts.append(f"bead diameter {c.mm_per_px_diameter:.5g} +- "
                         f"{c.mm_per_px_diameter_err:.2g}")
        if c.mm_per_px_gravity is not None:
            parts.append(f"gravity {c.mm_per_px_gravity:.5g} +- {c.mm_per_px_gravity_err:.2g} "
                         f"(g = {c.gravity_m_s2:g} m/s^2)")
        if parts:
            lines.append("             scales (mm/px): " + "; ".join(parts))
        if c.plate_amplitude_mm is not None:
            lines.append(f"             plate: A = {c.plate_amplitude_mm:.3f} mm, f = "
                         f"{c.plate_frequency_hz:.3f} Hz (fiducial)")
        lines += [
            f"[detection]  all {self.beads} beads found in {100 * self.beads_detected_fraction:.1f} "
            f"% of frames ({self.frames_partial} partial, {self.frames_empty} empty; "
            f"{100 * self.imputed_fraction:.1f} % of positions filled in); spots not taken: "
            + (", ".join(f"{k} {v}" for k, v in self.selection.get("rejected", {}).items() if v)
               or "none"),
            f"[results]    h_cm = {self.h_cm_mm:.3f} +- {self.h_cm_err_mm:.3f} mm "
            f"(stat {self.h_cm_stat_err_mm:.3f}, calibration {self.h_cm_cal_err_mm:.3f}); fast path "
            f"h_cm = {self.fast_h_cm_mm:.3f} +- {self.fast_h_cm_err_mm:.3f} mm",
        ]
        if self.dilatation_mm is not None:
            lines.append(f"             dilatation <z_N - z_1> - (N-1)d = {self.dilatation_mm:.3f} mm"
                         + (f", Lambda = {self.dilatation_lambda:.3f}"
                            if self.dilatation_lambda is not None else ""))
        if self.fast_vs_full_l1 is not None:
            lines.append(f"             fast vs full density: L1 distance {self.fast_vs_full_l1:.4f}")
        for w in self.warnings:
            lines.append(f"[warning]    {w}")
        for k, v in self.outputs.items():
            lines.append(f"[output]     {k}: {v}")
        return "\n".join(lines)


class _Blocks:
    """Per-block sums (density histogram and h) for block-averaged errors."""

    def __init__(self, n_hist: int, block: int):
        self.block = block
        self.n_hist = n_hist
        self.hists: list[np.ndarray] = []
        self.frames: list[int] = []
        self.cur = np.zeros(n_hist)
        self.cur_frames = 0
        self.seen = 0

    def step(self):
        self.seen += 1
        if self.seen % self.block == 0:
            self.flush()

    def flush(self):
        if self.seen and (self.cur_frames or (self.seen % self.block == 0)):
            self.hists.append(self.cur)
            self.frames.append(self.cur_frames)
            self.cur = np.zeros(self.n_hist)
            self.cur_frames = 0


def _block_length(n_expected: int | None, fps: float | None) -> int:
    n = n_expected or 1000
    b = max(10, n // 20)
    if fps:
        b = max(10, min(b, int(math.ceil(fps))))
    return b


def analyse_run(run, *, out_dir=None, fast: bool = False, method: str = "gauss",
                setup_frames: int = 100, threshold_sigma: float = 6.0,
                bin_mm: float | None = None, max_frames: int | None = None,
                progress: bool | None = None, overlay: bool = True, engine: str = "auto"
                ) -> VideoResult:
    """Analyse the video of a run folder: heights, density profile, h_cm.

    Parameters
    ----------
    run : path or Experiment
        The run folder (``experiment.toml`` + ``video.avi``/``video.mp4``/``frames/``).
    out_dir : path, optional
        Where to write ``heights.parquet``, ``density.csv``, ``summary.json`` and
        ``overlay.png`` (atomically; nothing is written on error).  None: write nothing.
    fast : bool
        Density only, by projection (no per-frame detection).
    method : {'gauss', 'centroid'}
        Localiser of round dots.
    setup_frames : int
        Frames used to find the column (held in memory, at most this many).
    threshold_sigma : float
        Detection threshold in noise standard deviations.
    bin_mm : float, optional
        Density bin width (mm); default d/10.
    max_frames : int, optional
        Stop after this many frames.
    progress : bool, optional
        Show a progress bar (default: when stderr is a terminal and the video is long).
    overlay : bool
        Write ``overlay.png`` (when ``out_dir`` is given).
    engine : {'auto', 'python', 'numba'}

    Returns
    -------
    VideoResult

    Raises
    ------
    InputError
        Missing or unreadable run folder or video (names the file and frame),
        no dots, no frame with the expected number of dots.
    ParameterError
        A bad option.
    KeyboardInterrupt
        Re-raised after writing the results of the frames read so far
        (``interrupted=True`` in ``summary.json``).
    """
    t_start = time.perf_counter()
    eng = K.check_engine(engine)
    if method not in METHODS:
        raise ParameterError(f"method: expected one of {', '.join(map(repr, METHODS))}, got "
                             f"{method!r}")
    if isinstance(setup_frames, bool) or not isinstance(setup_frames, (int, np.integer)) \
            or not 3 <= setup_frames <= 10000:
        raise ParameterError(f"setup_frames: expected an integer in [3, 10000], got {setup_frames!r}")
    check_finite("threshold_sigma", threshold_sigma, lo=2, hi=100)
    if bin_mm is not None:
        check_finite("bin_mm", bin_mm, lo=0, lo_open=True)
    if max_frames is not None and (not isinstance(max_frames, (int, np.integer)) or max_frames < 1):
        raise ParameterError(f"max_frames: expected a positive integer, got {max_frames!r}")
    exp = run if isinstance(run, Experiment) else read_experiment(run)
    path = exp.video_path or exp.frames_dir
    if path is None:
        raise InputError(f"{exp.folder}: no video.avi, video.mp4 or frames/*.png to analyse")
    src = open_video(path)
    fps = exp.fps or src.fps
    n_beads = exp.beads
    has_fid = exp.fiducial_offset_mm is not None
    expected = n_beads + (1 if has_fid else 0)
    n_total = src.frame_count if max_frames is None else min(src.frame_count or max_frames, max_frames)
    block = _block_length(n_total, fps)
    if progress is None:
        import sys
        progress = sys.stderr.isatty() and (n_total or 0) > 500
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n_total, unit="frame", desc=f"video {Path(path).name}", leave=False)
    timings = {"open": time.perf_counter() - t_start, "setup": 0.0, "frames": 0.0}

    setup: list[np.ndarray] = []
    geom: ColumnGeometry | None = None
    state = None
    interrupted = False
    # decoding runs ahead while the column is found: up to ~64 MB of frames (at least 16); the
    # setup frames (MJPG) on two threads while nothing else runs, then one
    it = decode_ahead(src, depth=int(np.clip(64e6 / max(src.shape[0] * src.shape[1], 1), 16, 1024)),
                      boost=setup_frames)
    t_stage = time.perf_counter()
    frames_in = it if max_frames is None else itertools.islice(it, max_frames)
    try:
        for frame in frames_in:
            setup.append(frame)
            if len(setup) == setup_frames:
                break
        if len(setup) == setup_frames:
            geom = find_column(setup, expected_dots=expected, threshold_sigma=threshold_sigma,
                               engine=eng)
            now = time.perf_counter()
            timings["setup"] = now - t_stage
            t_stage = now
            state = _State(geom, n_beads, has_fid, block, fast, method, eng, n_total)
            state.side = _side_fiducial(setup, geom, exp) if has_fid else []
            # the setup frames, then the rest, each frame with its detection
            dets = state.detections(itertools.chain(setup, frames_in))
            try:
                for frame, det in dets:
                    state.add(frame, det)
                    if bar is not None:
                        bar.update(1)
            finally:
                dets.close()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.close()
        it.close()
    if geom is None:  # shorter than setup_frames (or interrupted during setup)
        if not setup:
            raise InputError(f"{path}: no frames")
        geom = find_column(setup, expected_dots=expected, threshold_sigma=threshold_sigma, engine=eng)
        now = time.perf_counter()
        timings["setup"] = now - t_stage
        t_stage = now
        state = _State(geom, n_beads, has_fid, block, fast, method, eng, n_total)
        state.side = _side_fiducial(setup, geom, exp) if has_fid else []
        for f in setup:
            state.add(f)
    now = time.perf_counter()
    timings["frames"] = now - t_stage
    result = state.finish(exp, fps, bin_mm, path, interrupted)
    timings["finish"] = time.perf_counter() - now
    result.timings_s = timings
    result.elapsed_s = time.perf_counter() - t_start
    if out_dir is not None:
        t_w = time.perf_counter()
        write_outputs(result, out_dir, overlay_frames=state.samples if overlay else None)
        timings["write"] = time.perf_counter() - t_w
    result.elapsed_s = time.perf_counter() - t_start
    result.timings_s = timings
    if interrupted:
        raise KeyboardInterrupt
    return result


def _side_fiducial(setup, geom, exp):
    """Candidates for a fiducial beside the column in the setup frames (:mod:`vision._fiducial`)."""
    from beadcol.vision._fiducial import find_side_fiducials
    return find_side_fiducials(setup, geom)


class _State:
    """Streaming accumulator of one analysis (bounded memory except the per-frame heights)."""

    def __init__(self, geom, n_beads, has_fid, block, fast, method, eng, n_total):
        self.g = geom
        self.n_beads = n_beads
        self.has_fid = has_fid
        self.expected = n_beads + (1 if has_fid else 0)
        self.fast = fast
        self.method = method
        self.eng = eng
        n = geom._tables["n"]
        self.block = block
        self.pblocks = _Blocks(n, block)
        self.cand: list[np.ndarray] = []     # every spot of every frame looked at (C_* columns)
        self.seg_off: list[np.ndarray] = []  # per spot: where its profile stretch starts (-1: none)
        self.segs: list[np.ndarray] = []     # the profile over each streak's run
        self.seg_len = 0
        self.looked: list[bool] = []
        self.dots: list[int] = []
        self.n = 0
        # fast path: detect the setup frames and every FAST_CALIB_EVERY-th frame after them,
        # for the calibration (scale, zero) and the flat field only
        self.calib_frames = geom.setup_frames
        self.samples: list[tuple[int, np.ndarray, object]] = []
        want = n_total or 300
        self.sample_at = set(np.linspace(0, max(want - 1, 0), 4).round().astype(int).tolist())
        self.acc = K.kernel("accumulate", eng)
        # the residual static baseline, summed over the rows free of dots in every frame (the
        # setup's baseline comes from a few frames; its error accumulates in the fast profile)
        self.free_tot = np.zeros(n)
        self.free_cnt = np.zeros(n)
        self.pad = int(math.ceil(3 * geom.psf_sigma_px)) + 2
        self.free_rows = K.kernel("free_rows", eng)
        self.find_runs = K.kernel("find_runs", eng)
        self._st = np.empty(64, np.int64)
        self._en = np.empty(64, np.int64)
        self.side: list = []  # candidates for a fiducial beside the column (SideFiducial)
        self.side_xy: list[list[tuple[float, float]]] = []

    def _detect(self, frame):
        return detect_frame(frame, self.g, method=self.method, engine=self.eng, _checked=True)

    def detections(self, frames):
        """``(frame, detections)`` for every frame of ``frames``, in order.

        The full path detects every frame: the detection kernels of ``DETECT_CHUNK`` frames at
        a time run in one call (:func:`vision.detect._detect_kernels`; the detections are those
        of :func:`detect_frame` frame by frame, to the bit), which saves a call from Python
        per kernel and frame.  The fast path detects only some frames: ``detections`` is then
        None and :meth:`add` detects.
        """
        if self.fast:
            for f in frames:
                yield f, None
            return
        g, method, eng = self.g, self.method, self.eng
        src = iter(frames)
        while True:
            chunk = list(itertools.islice(src, DETECT_CHUNK))
            if not chunk:
                return
            yield from zip(chunk, _detections_of(*_detect_kernels(chunk, g, method, eng), g))

    def add(self, frame, det=None):
        g = self.g
        k = self.n
        if self.side:
            from beadcol.vision._fiducial import measure_side_fiducial
            self.side_xy.append([measure_side_fiducial(frame, c) for c in self.side])
        detect = (not self.fast) or k < self.calib_frames or \
            (k - self.calib_frames) % FAST_CALIB_EVERY == 0
        if detect:
            if det is None:
                det = self._detect(frame)
            p = det._profile
            nd = len(det)
            self.dots.append(nd)
            self.looked.append(True)
            if nd:
                t = det._table  # bottom first
                rows = np.empty((nd, C_COLS))
                rows[:, C_FRAME] = k
                rows[:, C_S] = det.s_px
                rows[:, C_X] = det.x_px
                rows[:, C_Y] = t[:, K.DET_Y]
                rows[:, C_MASS] = t[:, K.DET_MASS]
                rows[:, C_KIND] = t[:, K.DET_KIND]
                rows[:, C_LEN] = t[:, K.DET_LEN]
                rows[:, C_START] = t[:, K.DET_START]
                rows[:, C_END] = t[:, K.DET_END]
                rows[:, C_DX] = det.x_px - g.axis_x(det.y_px)
                self.cand.append(rows)
                off = np.full(nd, -1, np.int64)
                if not self.fast:
                    # a streak's density follows its light along the run: keep that stretch
                    for i in np.flatnonzero(t[:, K.DET_KIND] >= K.KIND_STREAK):
                        a, b = int(t[i, K.DET_START]), int(t[i, K.DET_END])
                        off[i] = self.seg_len
                        self.segs.append(p[a:b].copy())
                        self.seg_len += b - a
                self.seg_off.append(off)
            if k in self.sample_at and len(self.samples) < 4:
                self.samples.append((k, frame.copy(), det))
            if nd:
                # the table is sorted top first (descending row): reversed, the runs ascend
                t = det._table[::-1]
                st = t[:, K.DET_START].astype(np.int64)
                en = t[:, K.DET_END].astype(np.int64)
            else:
                st = en = self._st[:0]
            self.free_rows(p, st, en, st.size, self.pad, self.free_tot, self.free_cnt)
        else:
            p, q = _profile(frame, g, self.eng)
            self.dots.append(-1)
            self.looked.append(False)
            nr = self.find_runs(q, g.threshold, self._st, self._en)
            if nr <= self._st.size:
                self.free_rows(p, self._st, self._en, nr, self.pad, self.free_tot, self.free_cnt)
        self.pblocks.cur += p
        self.pblocks.cur_frames += 1
        self.pblocks.step()
        self.n += 1

    # ------------------------------------------------------------------
    def finish(self, exp: Experiment, fps, bin_mm, path, interrupted) -> VideoResult:
        g = self.g
        self.pblocks.flush()
        n_beads = self.n_beads
        d = exp.bead_diameter_mm
        nfr = self.n
        looked = np.asarray(self.looked, bool)
        dots = np.asarray(self.dots)
        C = np.concatenate(self.cand) if self.cand else np.zeros((0, C_COLS))
        seg_off = np.concatenate(self.seg_off) if self.seg_off else np.zeros(0, np.int64)
        sigma_loc = max(0.05, 0.5 * g.psf_sigma_px / math.sqrt(max(g.mass_px / max(g.noise, 1e-9), 1)))
        top_px = (g.y_ref_px - g.rows[0] + 0.5) / math.cos(math.atan(g.axis_slope))
        sel = select_beads(C, nfr, looked, n_beads=n_beads, has_fiducial=self.has_fid,
                           bead_diameter_mm=d, mm_per_px=exp.mm_per_px,
                           amplitude_mm=exp.amplitude_mm, fiducial_offset_mm=exp.fiducial_offset_mm,
                           psf_sigma_px=g.psf_sigma_px, noise_px=sigma_loc, top_px=top_px,
                           fps=fps, gravity_m_s2=exp.gravity_m_s2, engine=self.eng)
        S = sel.heights_px
        has_fid = self.has_fid and sel.fiducial_on_axis
        F = sel.fiducial_px if has_fid else np.full(nfr, np.nan)
        side = None
        if self.has_fid and not has_fid and self.side and len(self.side_xy) == nfr:
            # the fiducial beside the column: the candidate where the mark must be,
            # fiducial_offset_mm below the plate's mean surface (its lowest position, the
            # bottom bead's lowest height less d/2, plus the amplitude)
            from beadcol.vision._fiducial import choose_side_fiducial
            xy = np.asarray(self.side_xy, float)  # (frames, candidates, 2)
            tracks = np.stack([g.s_px(xy[:, i, 0], xy[:, i, 1]) for i in range(xy.shape[1])])
            dpx = sel.diameter_px
            ppm = dpx / d  # px per mm
            low = np.nanquantile(S[:, 0], 0.02) if np.isfinite(S[:, 0]).any() else np.nan
            if np.isfinite(low):
                want = low - 0.5 * dpx + (exp.amplitude_mm - exp.fiducial_offset_mm) * ppm
                i = choose_side_fiducial(tracks, want, exp.amplitude_mm * ppm + 0.5 * dpx + 3.0)
                if i is not None:
                    F, has_fid, side = tracks[i], True, self.side[i]
                    # the plate's surface from the mark: where it rides with the plate, in
                    # every frame it shows; a mark on the cell's face gives the mean surface,
                    # so the lowest (less the amplitude): the beads chosen again above it
                    # (the lower edge of the bottom bead's heights misses the floor of a
                    # column that seldom lands at the bottom of the stroke)
                    off = exp.fiducial_offset_mm * ppm
                    a_px = exp.amplitude_mm * ppm
                    ok = np.isfinite(F)
                    spread = float(np.quantile(F[ok], 0.95) - np.quantile(F[ok], 0.05)) \
                        if ok.sum() >= 10 else 0.0
                    rides = spread > a_px
                    sel = select_beads(
                        C, nfr, looked, n_beads=n_beads, has_fiducial=False,
                        bead_diameter_mm=d, mm_per_px=exp.mm_per_px,
                        amplitude_mm=exp.amplitude_mm, fiducial_offset_mm=None,
                        psf_sigma_px=g.psf_sigma_px, noise_px=sigma_loc, top_px=top_px,
                        fps=fps, gravity_m_s2=exp.gravity_m_s2,
                        surface_px=F + off if rides else None,
                        surface_low_px=None if rides or not ok.any() else
                        float(np.median(F[ok])) + off - a_px, engine=self.eng)
                    sel.fiducial_on_axis = False
                    S = sel.heights_px
        side_used = side is not None
        sdict_side = side.to_dict() if side_used else None
        found = sel.found
        n_look = int(looked.sum())
        if not np.any(found > 0):
            seen = ", ".join(f"{k} {v}" for k, v in sel.counts.items() if k != "bead" and v)
            raise InputError(
                f"{path}: no dots found in frames 0..{nfr - 1}: looked for {n_beads} beads"
                f"{' and a fiducial' if has_fid else ''} (experiment.toml column.beads) as "
                f"spots of about one dot's light on the column's axis (x = {g.axis_x_px:.1f} px "
                f"at row {g.y_ref_px:.0f}, tilt {g.tilt_deg:.1f} deg), above the plate and "
                f"moving; saw a median of {sel.candidates_per_frame:g} spots per frame along the "
                f"axis" + (f", rejected as: {seen}" if seen else ", none bead-like"))
        complete = (found == n_beads) & (np.isfinite(F) if has_fid else True)
        warnings: list[str] = []
        if side_used:
            warnings.append(
                f"the fiducial is not on the column's axis: found beside it, at x = "
                f"{side.x_px:.1f} px, in {100 * np.mean(np.isfinite(F)):.1f} % of the "
                f"frames; the zero comes from it")
        if self.has_fid and not has_fid:
            warnings.append(
                f"no fiducial on the column's axis (experiment.toml camera.fiducial_offset_mm = "
                f"{exp.fiducial_offset_mm:g}): the lowest spot is less than the offset plus half "
                f"a diameter below the next one in most frames, so it is a bead; the zero comes "
                f"from the bottom bead's heights")
        dist = np.diff(S, axis=1)  # (frames, N - 1), in frame order; NaN where a bead is missing
        # a recorder's repeated frames: left out of the calibration, the profile and h_cm
        dup = _repeated_frames(C, nfr, looked) if sel.moving else np.zeros(nfr, bool)
        if dup.any():
            S = np.where(dup[:, None], np.nan, S)
            F = np.where(dup, np.nan, F)
            warnings.append(f"{int(dup.sum())} frames repeat the frame before them spot for spot "
                            f"(a recorder's repeated frames, e.g. frame {int(np.flatnonzero(dup)[0])}"
                            f"): left out of the profile, h_cm and the calibration")
        cal = calibrate(bead_diameter_mm=d, amplitude_mm=exp.amplitude_mm,
                        frequency_hz=exp.frequency_hz, fps=fps, mm_per_px=exp.mm_per_px,
                        distances_px=dist, bottom_s_px=S[:, 0],
                        fiducial_s_px=F if has_fid else None,
                        fiducial_offset_mm=exp.fiducial_offset_mm, localisation_px=sigma_loc,
                        heights_px=S, gravity_m_s2=exp.gravity_m_s2)
        warnings += list(cal.warnings)
        mpp = cal.mm_per_px
        Z = cal.z_mm(S)
        bin_w = bin_mm if bin_mm is not None else d / 10.0
        # row -> z of the density sub-bins and of the profile rows
        r0 = g.rows[0]
        th = math.atan(g.axis_slope)
        n_rows = g._tables["n"]
        rows_sub = (np.arange(n_rows * SUB) + 0.5) / SUB - 0.5 + r0
        z_sub = cal.z_mm(-(rows_sub - g.y_ref_px) / math.cos(th))
        rows = np.arange(n_rows) + r0
        z_row = cal.z_mm(-(rows - g.y_ref_px) / math.cos(th))
        zmin = min(np.nanmin(Z) if np.isfinite(Z).any() else 0.0, 0.0)
        zmax = np.nanmax(Z) if np.isfinite(Z).any() else z_row.max()
        lo = math.floor((zmin - d) / bin_w) * bin_w
        hi = math.ceil((zmax + d) / bin_w) * bin_w
        edges = np.arange(lo, hi + bin_w / 2, bin_w)
        zc = 0.5 * (edges[1:] + edges[:-1])

        # fast profile: sum of the profile over frames, bead region only
        PB = np.asarray(self.pblocks.hists, float)
        PF = np.asarray(self.pblocks.frames, float)
        have = self.free_cnt >= 5
        if have.any() and len(PB):
            rr = np.arange(self.free_cnt.size)
            resid = np.interp(rr, rr[have], self.free_tot[have] / self.free_cnt[have])
            PB = PB - PF[:, None] * resid[None, :]
        fid_cut = None
        if has_fid:
            fid_cut = 0.5 * (-exp.fiducial_offset_mm + exp.amplitude_mm) + 0.5 * (
                -exp.amplitude_mm + d / 2)
            if -exp.fiducial_offset_mm + exp.amplitude_mm > -exp.amplitude_mm + d / 2 - 1e-9:
                warnings.append("the fiducial's range overlaps the bottom bead's: the fast "
                                "profile cannot separate them")
        beadsel = z_row > (fid_cut if fid_cut is not None else -np.inf)
        # flat field: a dot's light depends on where it is (vignetting, illumination); the
        # accumulated profile is divided by the light of the beads found along the column
        bsel = (sel.bead >= 0) & (C[:, C_KIND] <= K.KIND_STREAK)
        my = C[bsel][:20000][:, [C_Y, C_MASS]]
        flat = _flat_field(my, n_rows)
        PB = PB / flat[None, :] if len(PB) else PB
        fast_rho, fast_err, fast_h = _fast_density(PB, PF, z_row, beadsel, edges, n_beads)
        hb = _block_means_profile(PB, PF, z_row, beadsel, n_beads)
        fast_stat = _sem(hb)
        dil_err = None
        imputed_frac = 0.0
        used = looked & (found > 0) & ~dup
        if self.fast:
            rho, err = fast_rho, fast_err
            h_cm = fast_h
            h_stat = fast_stat
            dil = lam = None
            heights = None
            filled = None
            l1 = None
        else:
            H, HF, fill_sum, fill_n, fill_draw = _bead_density_blocks(C, seg_off, self.segs, sel, used,
                                                           self.block, n_rows * SUB, g, z_sub,
                                                           self.eng)
            rho, err = _density_from_blocks(H, HF, z_sub, edges)
            imputed_frac = float(np.sum(fill_n[used])) / max(float(used.sum()) * n_beads, 1.0)
            h_all = (np.nansum(Z, axis=1) + fill_sum) / n_beads
            filled = np.sort(np.concatenate([Z, fill_draw], axis=1), axis=1)[:, :n_beads]
            filled[~used | (np.isfinite(filled).sum(axis=1) < n_beads)] = np.nan
            hk = h_all[used]
            h_cm = float(np.mean(hk))
            h_stat = _sem(hk)
            ends_ok = np.isfinite(Z[:, 0]) & np.isfinite(Z[:, -1])
            spread = Z[ends_ok][:, -1] - Z[ends_ok][:, 0]
            if spread.size:
                dil = float(np.mean(spread) - (n_beads - 1) * d)
                # the spread z_N - z_1 scales with the scale (no pivot); the zero cancels
                rel = cal.mm_per_px_err / mpp if np.isfinite(cal.mm_per_px_err) else 0.0
                dil_err = float(np.hypot(_sem(spread), np.mean(spread) * rel))
                aw2 = (exp.amplitude_mm * 1e-3 * exp.omega_rad_s) ** 2 / G_M_S2 * 1e3  # mm
                lam = dil / aw2 if aw2 > 0 else None
            else:
                dil = lam = None
            l1 = float(0.5 * np.sum(np.abs(fast_rho - rho)) * bin_w / n_beads)
            t_s = np.arange(nfr) / fps if fps else np.full(nfr, np.nan)
            status = np.where(complete, "ok", np.where(found > 0, "partial", "empty"))
            fz = cal.z_mm(F)
            cols = {"frame": np.arange(nfr), "t_s": t_s, "dots": dots, "status": status,
                    "beads_found": found, "fiducial_found": np.isfinite(F)}
            for i in range(n_beads):
                cols[f"z{i + 1}_mm"] = Z[:, i]
            cols["h_mm"] = np.where(used, h_all, np.nan)
            cols["beads_imputed"] = np.where(used, np.sum(~np.isfinite(Z), axis=1), 0)
            cols["fiducial_mm"] = fz
            cols["plate_mm"] = fz + exp.fiducial_offset_mm if has_fid else \
                np.full(nfr, np.nan)
            heights = pd.DataFrame(cols)  # at once: column by column costs ~5 ms a column
        # calibration (scale and zero), shared by every frame: it does not average out
        cal_err = float(cal.z_err_mm(h_cm))
        h_err = math.hypot(h_stat, cal_err) if np.isfinite(h_stat) else cal_err
        fast_err_h = math.hypot(fast_stat, float(cal.z_err_mm(fast_h))) \
            if np.isfinite(fast_stat) else float(cal.z_err_mm(fast_h))
        _check_possible(h_cm, h_err, exp, path)
        rough = bool(np.isfinite(cal_err) and cal_err > CAL_ROUGH_REL_D * d)
        if rough:
            z_part = float(cal.zero_err_mm)
            s_part = math.sqrt(max(cal_err ** 2 - z_part ** 2, 0.0))
            warnings.append(
                f"calibration rough: h_cm's calibration error {cal_err:.3f} mm is "
                f"{100 * cal_err / d:.1f} % of the bead diameter (more than "
                f"{100 * CAL_ROUGH_REL_D:g} %): " + (
                    f"the scale ({cal.scale_source}, +-{100 * cal.mm_per_px_err / mpp:.2f} %) "
                    f"gives {s_part:.3f} mm of it; camera.mm_per_px in experiment.toml (or a "
                    f"longer video, for gravity's) would do better" if s_part >= z_part else
                    f"z = 0 ({cal.zero_source.split(' (')[0]}) gives {z_part:.3f} mm of it; a "
                    f"fiducial on the plate (camera.fiducial_offset_mm) would do better"))
        frac = float(np.mean(complete[looked])) if n_look else 0.0
        sdict = sel.to_dict()
        sdict["fiducial_beside_axis"] = sdict_side
        # the fiducial may pass for bead-like (a mark of one dot's light) or not
        count_off = bool(frac < 0.9 or sel.beadlike_per_frame not in (
            (n_beads, n_beads + 1) if has_fid else (n_beads,)))
        count_msg = None
        if count_off:
            rej = ", ".join(f"{k} {v}" for k, v in sdict["rejected"].items() if v)
            count_msg = (
                f"{n_beads} beads{' and a fiducial' if has_fid else ''} expected "
                f"(experiment.toml column.beads): all found in {100 * frac:.1f} % of frames, "
                f"{sdict['beads_found_mean']:.2f} beads a frame on average; a median of "
                f"{sel.candidates_per_frame:g} spots a frame along the axis, "
                f"{sel.beadlike_per_frame:g} of them bead-like; spots not taken for beads: "
                f"{rej or 'none'}" + ("" if self.fast else
                                      f"; {100 * imputed_frac:.1f} % of the bead positions of "
                                      f"the profile and h_cm filled in (see docs/vision.md)"))
            warnings.append(count_msg)
        bead_count = {"count_off": count_off, "beads_expected": n_beads,
                      "fiducial_expected": bool(self.has_fid),
                      "fiducial_on_axis": bool(sel.fiducial_on_axis) if self.has_fid else None,
                      "fiducial_beside_axis": sdict_side is not None if self.has_fid else None,
                      "frames_all_beads_fraction": frac,
                      "beads_found_mean": float(sdict["beads_found_mean"]),
                      "spots_per_frame_median": float(sel.candidates_per_frame),
                      "beadlike_per_frame_median": float(sel.beadlike_per_frame),
                      "rejected": dict(sdict["rejected"]), "reasons": dict(REASON_MEANINGS),
                      "imputed_fraction": None if self.fast else float(imputed_frac),
                      "message": count_msg}
        surplus = np.bincount(C[sel.reason == R_SURPLUS, C_FRAME].astype(np.int64),
                              minlength=nfr) if len(C) else np.zeros(nfr, np.int64)
        self.samples = [(k, frame, _sample_marks(C, sel, k)) for k, frame, _ in self.samples]
        return VideoResult(
            run=str(exp.folder), frames=nfr, fps=fps, mm_per_px=mpp, beads=n_beads,
            expected_dots=self.expected,
            bead_diameter_mm=d, beads_detected_fraction=frac,
            frames_missing=int(np.sum(looked & (found < n_beads))),
            frames_extra=int(np.sum(looked & (surplus > 0))), h_cm_mm=float(h_cm),
            h_cm_err_mm=float(h_err), h_cm_stat_err_mm=float(h_stat),
            h_cm_cal_err_mm=float(cal_err), fast_h_cm_err_mm=float(fast_err_h),
            dilatation_err_mm=dil_err, z_cal_err_mm=np.asarray(cal.z_err_mm(zc), float),
            dilatation_mm=dil,
            dilatation_lambda=lam, z_mm=zc, density_per_mm=rho, density_err_per_mm=err,
            fast=self.fast, fast_density_per_mm=fast_rho, fast_h_cm_mm=float(fast_h),
            fast_vs_full_l1=l1, calibration=cal, geometry=g, heights=heights,
            filled_heights_mm=filled,
            warnings=warnings, interrupted=interrupted,
            frames_partial=int(np.sum(looked & (found > 0) & (found < n_beads))),
            frames_empty=int(np.sum(looked & (found == 0))),
            frames_duplicated=int(dup.sum()),
            calibration_rough=rough,
            beads_found_mean=float(sdict["beads_found_mean"]), imputed_fraction=imputed_frac,
            selection=sdict, bead_count=bead_count)


def _repeated_frames(C: np.ndarray, n_frames: int, looked: np.ndarray) -> np.ndarray:
    """Frames (bool, shape (n_frames,)) whose spots repeat the previous frame's exactly: the
    same number, every height and light equal to 1e-9 (relative).  Two frames of moving beads
    never agree so (each has its own noise); a recorder that repeats a frame copies it.  None
    when more than half the frames would be (a still, noiseless picture)."""
    dup = np.zeros(n_frames, bool)
    if not len(C):
        return dup
    fr = C[:, C_FRAME].astype(np.int64)
    off = np.searchsorted(fr, np.arange(n_frames + 1))
    for f in range(1, n_frames):
        a, b, a0 = off[f], off[f + 1], off[f - 1]
        if not (looked[f] and looked[f - 1]) or b == a or b - a != a - a0:
            continue
        x, y = C[a:b][:, [C_S, C_MASS]], C[a0:a][:, [C_S, C_MASS]]
        dup[f] = bool(np.all(np.abs(x - y) <= 1e-9 * np.maximum(np.abs(y), 1.0)))
    if dup.sum() > 0.5 * max(int(looked.sum()), 1):
        dup[:] = False
    return dup


def _check_possible(h_cm, h_err, exp, path) -> None:
    """An impossible h_cm is an error naming the suspect fields: N beads of diameter d cannot
    have their centre of mass below ``N d / 2 - A`` (touching, on the plate at its lowest)."""
    d = exp.bead_diameter_mm
    floor = exp.beads * d / 2 - exp.amplitude_mm
    if np.isfinite(h_cm) and h_cm < floor - max(3 * h_err, 0.1 * d):
        raise InputError(
            f"{path}: impossible result: h_cm = {h_cm:.3f} +- {h_err:.3f} mm, but {exp.beads} "
            f"beads of {d:g} mm cannot have their centre of mass below N d/2 - A = {floor:.3f} "
            f"mm above the plate's mean surface; check experiment.toml column.bead_diameter_mm, "
            f"camera.mm_per_px and camera.fiducial_offset_mm")


def _sample_marks(C, sel, k):
    """The spots of frame ``k`` for the overlay: (x_px, y_px, reason, bead number) rows."""
    if not len(C):
        return np.zeros((0, 4))
    m = C[:, C_FRAME] == k
    return np.stack([C[m, C_X], C[m, C_Y], sel.reason[m], sel.bead[m]], axis=1)


def _runs(mask: np.ndarray) -> list:
    """``[start, end)`` of the runs of True in a boolean array."""
    m = np.r_[False, np.asarray(mask, bool), False]
    e = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(e[::2], e[1::2]))


def _bead_density_blocks(C, seg_off, segs, sel, used, block, n_sub, g, z_sub, eng):
    """Per-block density histograms (sub-bins of crop rows) of the beads, missing beads filled in.

    Each bead found adds unit mass (a dot at its place, a streak along its light).  A bead not
    found in a frame where others are adds unit mass too, spread where the complete frames
    that look like this one had it (:class:`_ReferenceFrames`, heights above each frame's
    floor), summed over the ways of numbering the beads found (:meth:`_ReferenceFrames.mixture`)
    by their posterior probabilities.  Their prior -- how often each bead (or set of beads)
    goes missing -- is estimated from the video itself, by expectation-maximisation over the
    frames with beads missing (:data:`EM_ITERATIONS`), starting from equal odds: a video that
    loses its top bead lends a frame that could be missing either end the odds of the others.
    Where static light may hide a missing bead (its room, by the numbering of
    :func:`vision.select.select_beads`, overlaps a blind stretch), with fewer than
    ``_ReferenceFrames.MIN_FRAMES`` complete frames, or where no numbering is allowed, the
    bead is spread as its own distribution (over the frames where it was found) restricted
    to where it can be: above the bead found below it (or the floor) and below the one found
    above it, by the diameters between them, and into the blind stretch when its room
    reaches one.  Frames where no bead was found add nothing.

    Returns ``(H, HF, fill_sum, fill_n, fill_draw)``: histograms (blocks, n_sub), frames per
    block, per frame the sum of the filled-in mean heights (mm) and the number of beads
    filled in, and one draw of each missing bead's height from its filled-in distribution
    (``(frames, N)`` mm, NaN where nothing was filled in; the numbering drawn by its
    posterior probability, then each bead's height by its weights; a generator of fixed
    seed, so that an analysis repeats to the bit).
    """
    nfr, N = sel.heights_px.shape
    nblk = max(1, int(math.ceil(nfr / block)))
    H = np.zeros((nblk, n_sub))
    Mb = np.zeros((N, n_sub))
    ci = np.flatnonzero(sel.bead >= 0)
    acc = K.kernel("accumulate_selected", eng)
    seg = np.concatenate(segs) if segs else np.zeros(0)
    if ci.size:
        y = np.ascontiguousarray(C[ci, C_Y])
        kind = np.ascontiguousarray(C[ci, C_KIND].astype(np.int64))
        st = np.ascontiguousarray(C[ci, C_START].astype(np.int64))
        en = np.ascontiguousarray(C[ci, C_END].astype(np.int64))
        so = np.ascontiguousarray(seg_off[ci])
        acc(y, kind, st, en, so, seg, C[ci, C_FRAME].astype(np.int64) // block, SUB, H)
        acc(y, kind, st, en, so, seg, sel.bead[ci], SUB, Mb)
    HF = np.bincount(np.flatnonzero(used) // block, minlength=nblk).astype(float)
    fill_sum = np.zeros(nfr)
    fill_n = np.zeros(nfr, np.int64)
    fill_draw = np.full((nfr, N), np.nan)
    rng = np.random.default_rng(FILL_DRAW_SEED)
    S = sel.heights_px
    dpx = sel.diameter_px
    th = math.atan(g.axis_slope)
    c = math.cos(th)

    def sub_of(s):  # the sub-bin of a height on the axis
        return (g.y_ref_px - s * c - g.rows[0] + 0.5) * SUB - 0.5

    blind = np.zeros(n_sub, bool)
    for lo_b, hi_b in sel.blind_px:
        j0b, j1b = sorted((sub_of(lo_b), sub_of(hi_b)))
        blind[max(int(math.ceil(j0b)), 0):max(min(int(math.floor(j1b)) + 1, n_sub), 0)] = True
    # each bead's distribution across the blind stretches: linear between their edges (the
    # mean over a diameter's sub-bins beside each edge), a little above zero everywhere
    Mf = Mb.copy()
    w_edge = max(int(dpx * SUB), 1)
    idx = np.arange(n_sub)
    for a, b in _runs(blind):
        for i in range(N):
            left = Mb[i, max(a - w_edge, 0):a]
            right = Mb[i, b:b + w_edge]
            va = left.mean() if left.size else (right.mean() if right.size else 0.0)
            vb = right.mean() if right.size else va
            Mf[i, a:b] = va + (vb - va) * (idx[a:b] - a + 0.5) / max(b - a, 1)
    Mf += 1e-6 * Mf.max(axis=1, keepdims=True) + 1e-300
    # heights above each frame's floor (the plate's surface plus d/2 where the fiducial shows
    # it): a bottom bead sits there whenever the column rides the plate
    fl = np.where(np.isfinite(sel.floor_px), sel.floor_px, 0.0)
    comp = used & (sel.found == N) & np.isfinite(S).all(axis=1)
    ref = _ReferenceFrames(S[comp] - fl[comp, None], dpx)
    tol = max(0.2 * dpx, 1.5)
    s_top = (g.y_ref_px - g.rows[0] + 0.5) / c

    def deposit(f, u, w):
        u = sub_of(u)
        jl = np.floor(u).astype(np.int64)
        fr_ = u - jl
        for jj, ww in ((jl, w * (1.0 - fr_)), (jl + 1, w * fr_)):
            ok = (jj >= 0) & (jj < n_sub)
            np.add.at(H[f // block], jj[ok], ww[ok])
        return float(w @ np.interp(u, idx, z_sub))

    mixed = []
    for f in np.flatnonzero(used & (sel.found < N)):
        have = np.flatnonzero(np.isfinite(S[f]))
        miss = np.flatnonzero(~np.isfinite(S[f]))
        fill_n[f] = miss.size
        hidden = False
        for i in miss:
            lo, hi_s = _room(S[f], have, i, sel.floor_px[f], dpx)
            j0 = 0 if not np.isfinite(hi_s) else int(min(max(math.ceil(sub_of(hi_s)), 0), n_sub))
            j1 = int(min(max(math.floor(sub_of(lo)), -1), n_sub - 1)) if np.isfinite(lo) \
                else n_sub - 1
            hidden |= bool(blind[j0:max(j1 + 1, j0)].any())
        if not hidden and ref.usable:
            # where the complete frames that look like this one had them, over the ways of
            # numbering the beads found
            mix = ref.mixture(S[f, have] - fl[f], sel.floor_px[f] - fl[f], s_top - fl[f], tol,
                              [(a0 - fl[f], a1 - fl[f]) for a0, a1 in sel.blind_px])
            if mix is not None:
                mixed.append((f, mix))
                continue
        for i in miss:
            lo, hi_s = _room(S[f], have, i, sel.floor_px[f], dpx)
            j0 = 0 if not np.isfinite(hi_s) else int(min(max(math.ceil(sub_of(hi_s)), 0), n_sub))
            j1 = int(min(max(math.floor(sub_of(lo)), -1), n_sub - 1)) if np.isfinite(lo) \
                else n_sub - 1
            m = Mb[i, j0:j1 + 1] if j1 >= j0 else Mb[i, :0]
            bl = blind[j0:j0 + m.size]
            if bl.any():  # it can be where static light hides the beads: it is there
                m = Mf[i, j0:j0 + m.size] * bl
            if m.sum() <= 0:  # nowhere it was seen: its whole distribution
                j0, m = 0, Mb[i]
            tot = m.sum()
            if tot <= 0:
                continue
            w = m / tot
            H[f // block, j0:j0 + w.size] += w
            fill_sum[f] += float(w @ z_sub[j0:j0 + w.size])
            fill_draw[f, i] = z_sub[j0 + rng.choice(w.size, p=w)]
    # which beads go missing, and how often, from the video itself: the prior of each way of
    # numbering by expectation-maximisation over the frames it is open in
    keys = sorted({k for _, mix in mixed for k, _, _ in mix})
    prior = {k: 1.0 / len(keys) for k in keys}
    for _ in range(EM_ITERATIONS if keys else 0):
        tot = dict.fromkeys(keys, 0.0)
        for _, mix in mixed:
            for k, p in zip((m[0] for m in mix), _posterior(mix, prior)):
                tot[k] += p
        prior = {k: max(v / len(mixed), 1e-6) for k, v in tot.items()}
    for f, mix in mixed:
        post = _posterior(mix, prior)
        for p, (_, _, fills) in zip(post, mix):
            if p > 1e-9:
                fill_sum[f] += sum(deposit(f, u + fl[f], w * p) for u, w in fills)
        _, _, fills = mix[rng.choice(len(mix), p=post / post.sum())]
        for k, (u, w) in enumerate(fills):
            j = rng.choice(w.size, p=w / w.sum())
            fill_draw[f, k] = float(np.interp(sub_of(u[j] + fl[f]), idx, z_sub))
    return H, HF, fill_sum, fill_n, fill_draw


FILL_DRAW_SEED = 20240601
"""Seed of the filled-in draws (:func:`_bead_density_blocks`): a fixed one, so that the same
video gives the same draws."""


EM_ITERATIONS = 30
"""Iterations of the estimate of how often each bead goes missing (:func:`_bead_density_blocks`)."""


def _posterior(mix: list, prior: dict) -> np.ndarray:
    """The probabilities of a frame's ways of numbering (``(key, log-likelihood, fills)``)."""
    lp = np.array([ll + math.log(prior[k]) for k, ll, _ in mix])
    p = np.exp(lp - lp.max())
    return p / p.sum()


def _room(s: np.ndarray, have: np.ndarray, i: int, floor: float, d_px: float):
    """Where bead ``i``, not found, can be (px): above the bead found below it (or the floor)
    and below the one found above it, by 0.9 diameters per bead between them."""
    below, above = have[have < i], have[have > i]
    lo = s[below[-1]] + (i - below[-1]) * 0.9 * d_px if below.size else floor + i * 0.85 * d_px
    hi = s[above[0]] - (above[0] - i) * 0.9 * d_px if above.size else np.inf
    return lo, hi


class _ReferenceFrames:
    """The frames where all N beads were found, as the reference for filling in a bead not found.

    A bead not found in frame ``f`` is placed where it was, relative to its nearest neighbour
    found, in the complete frames whose found beads lie as in frame ``f``: each complete frame
    ``r`` weighs by a Gaussian kernel in the lowest height and the gaps between consecutive
    beads among those found in ``f`` (:func:`gaps_of`; bandwidths by Scott's
    rule, at least a tenth of a diameter), and puts the bead at ``S[f, nb] + R[r, i] - R[r, nb]``
    (``nb`` its nearest neighbour found, the one below on a tie), inside the room the beads
    found leave it.  Conditioned on the whole frame, not on the bead's own distribution: a top
    bead missing in a frame where the column rides low is low too.
    """

    MIN_FRAMES = 20
    MAX_FRAMES = 2000

    def __init__(self, R: np.ndarray, d_px: float):
        if R.shape[0] > self.MAX_FRAMES:  # evenly spread over the video
            R = R[np.linspace(0, R.shape[0] - 1, self.MAX_FRAMES).astype(np.int64)]
        self.R = R
        self.usable = R.shape[0] >= self.MIN_FRAMES
        self.d_px = float(d_px)
        self._bw = {}

    def _bandwidth(self, have: np.ndarray) -> np.ndarray:
        key = tuple(have.tolist())
        if key not in self._bw:
            X = gaps_of(self.R[:, have])
            n, k = X.shape
            sd = np.std(X, axis=0)
            self._bw[key] = np.maximum(sd * n ** (-1.0 / (k + 4)), 0.1 * self.d_px)
        return self._bw[key]

    MAX_CHOICES = 64

    def mixture(self, s: np.ndarray, floor: float, top: float, tol: float, blind: list):
        """The beads not found in a frame whose ``k < N`` beads found lie at heights ``s`` (px
        above the frame's floor, increasing), over the ways of numbering them: a list of
        ``(missing, log_likelihood, fills)``, one per numbering allowed (``missing`` the tuple
        of the numbers left out, ``fills`` one ``(heights, weights)`` per bead left out, from
        :meth:`fill`); None when there are too many numberings or none is allowed.

        A numbering (a choice of ``k`` numbers among N) weighs as the kernel density of the
        heights found under the complete frames' heights of those numbers (the kernel of
        :meth:`fill`), times ``exp(-MISS_COST_SEEN)`` per bead it leaves out where nothing
        can hide it and ``exp(-0.1)`` where a static structure (``blind``) lies in its room or
        its room runs past the picture's top (``top``), as in the numbering of
        :func:`vision.select.select_beads`.  A numbering that leaves a bead less room than
        0.85 diameters (less ``tol``) between its neighbours found, or above ``floor``, is
        not allowed.  The profile and h_cm do not depend on the numbers of the beads found,
        only on where the missing ones are: summed over the numberings (with how often each
        bead goes missing in the video, :func:`_bead_density_blocks`), a frame that may be
        missing its top or its bottom bead counts as both by their probabilities.
        """
        from itertools import combinations
        from beadcol.vision.select import MISS_COST_SEEN
        k, N = s.size, self.R.shape[1]
        if k == 0 or k >= N or math.comb(N, k) > self.MAX_CHOICES:
            return None
        room = 0.85 * self.d_px
        hyps = []
        for lab in combinations(range(N), k):
            lab = np.asarray(lab)
            cost, prev_h, prev_i = 0.0, floor - room, -1
            for h, i in zip(np.r_[s, np.inf], np.r_[lab, N]):
                m = i - prev_i - 1
                if m:
                    if np.isfinite(h) and h - prev_h < (m + 1) * room - tol:
                        cost = np.inf
                        break
                    hid = any(b0 < h and b1 > prev_h for b0, b1 in blind) or \
                        prev_h + m * room > top
                    cost += m * (0.1 if hid else MISS_COST_SEEN)
                prev_h, prev_i = h, i
            if not np.isfinite(cost):
                continue
            sf = np.full(N, np.nan)
            sf[lab] = s
            lw = self.kernel(s, lab)
            fills = []
            for i in np.setdiff1d(np.arange(N), lab):
                lo, hi = _room(sf, lab, i, floor, self.d_px)
                u, w = self.fill(sf, lab, i, lo, hi, lw)
                if w is None:
                    break
                fills.append((u, w))
            else:
                key = tuple(np.setdiff1d(np.arange(N), lab).tolist())
                hyps.append((key, self.log_density(s, lab, lw) - cost, fills))
        return hyps or None

    def log_density(self, s: np.ndarray, have: np.ndarray, lw: np.ndarray | None = None
                    ) -> float:
        """Log kernel density of heights ``s`` (px) as beads ``have`` (per px^k); ``lw`` the
        frames' :meth:`kernel` weights, when already computed."""
        b = self._bandwidth(have)
        if lw is None:
            lw = self.kernel(s, have)
        mx = float(lw.max())
        return mx + math.log(float(np.exp(lw - mx).sum())) - math.log(lw.size) \
            - float(np.log(b).sum()) - 0.5 * have.size * math.log(2 * math.pi)

    def kernel(self, s: np.ndarray, have: np.ndarray) -> np.ndarray:
        """Log kernel weight of each complete frame for found heights ``s`` as beads ``have``
        (up to a constant: see :meth:`log_density`)."""
        b = self._bandwidth(have)
        q = ((gaps_of(s[None, :]) - gaps_of(self.R[:, have])) / b[None, :]) ** 2
        return -0.5 * q.sum(axis=1)

    def fill(self, s: np.ndarray, have: np.ndarray, i: int, lo: float, hi: float,
             lw: np.ndarray | None = None):
        """Heights (px) and weights (summing to 1) of bead ``i`` missing from a frame with
        heights ``s`` (NaN where not found; ``have`` the beads found), restricted to
        ``(lo, hi)``; ``(None, None)`` when no reference frame puts it there.  ``lw``: the
        frames' :meth:`kernel` weights, when already computed."""
        if not have.size:
            return None, None
        if lw is None:
            lw = self.kernel(s[have], have)
        dn = np.abs(have - i)
        nb = have[np.flatnonzero(dn == dn.min())[0]]
        u = s[nb] + self.R[:, i] - self.R[:, nb]
        inside = (u > lo if np.isfinite(lo) else True) & (u < hi if np.isfinite(hi) else True)
        if not np.any(inside):
            return None, None
        lw = np.where(inside, lw, -np.inf)
        w = np.exp(lw - lw.max())
        tot = w.sum()
        if not np.isfinite(tot) or tot <= 0:
            return None, None
        return u, w / tot


def gaps_of(X: np.ndarray) -> np.ndarray:
    """Heights (frames, k) -> the lowest and the gaps between consecutive ones (frames, k): the
    coordinates of the kernel of :class:`_ReferenceFrames` (a linear map of unit Jacobian)."""
    return np.concatenate([X[:, :1], np.diff(X, axis=1)], axis=1)


def _flat_field(my: np.ndarray, n_rows: int) -> np.ndarray:
    """Relative dot mass per crop row: a robust quadratic fit of mass against row."""
    if my.shape[0] < 10:
        return np.ones(n_rows)
    y, m = my[:, 0], my[:, 1]
    keep = np.isfinite(m) & (m > 0)
    y, m = y[keep], m[keep]
    u = (y - n_rows / 2) / n_rows
    for _ in range(3):
        c = np.polyfit(u, m, 2)
        r = m - np.polyval(c, u)
        s = 1.4826 * np.median(np.abs(r)) + 1e-12
        ok = np.abs(r) < 3 * s
        if ok.sum() < 10:
            break
        u, m = u[ok], m[ok]
    rows = (np.arange(n_rows) - n_rows / 2) / n_rows
    f = np.polyval(c, rows)
    f = np.clip(f, 0.2 * np.median(m), None)
    return f / np.median(m)


SEM_BAND = 0.1
"""The statistical error's spectral fit uses the periodogram below this many cycles per sample
(a fifth of the Nyquist frequency), and at least :data:`SEM_MIN_ORDINATES` ordinates."""
SEM_MIN_ORDINATES = 6
SEM_FC_GRID = 64  # corner frequencies tried, log-spaced from 1/n to 1/2 cycles per sample
SEM_IRLS_STEPS = 30  # fixed-point steps of the amplitudes at each corner (converged to ~1e-4)


def _sem(x) -> float:
    """Standard error of the mean of a correlated series (a spectral model at low frequency).

    ``var(mean) = S(0) / n``, ``S`` the series' spectral density (per sample).  ``S`` is fitted
    to the periodogram ``I_k = |sum_t y_t exp(-2 pi i k t / n)|^2 / n`` of the mean-free series
    at its lowest frequencies ``f_k = k / n``, ``k = 1 .. max(6, SEM_BAND n)``, by the Whittle
    likelihood ``-sum_k [log S(f_k) + I_k / S(f_k)]``, with the spectrum of a first-order
    autoregressive process in white noise::

        S(f) = a / (1 + (f / f_c)^2) + b,        S(0) = a + b,

    ``a, b >= 0`` and the corner ``f_c`` in ``[1 / n, 1 / 2]``: for each of
    :data:`SEM_FC_GRID` corners the amplitudes are the likelihood's fixed point (iteratively
    reweighted least squares, weights ``1 / S^2``), and the best corner is kept.  The column's
    height is correlated over ~20 frames at 50 fps, so a 300-frame video holds ~15 independent
    stretches: estimates that sum the autocorrelation up to a data-chosen lag (Geyer's initial
    sequences, Sokal's window) or average batches read the correlation time short and hold the
    long-time mean within 1 sigma in ~0.6 of such videos; the model fills in the part of
    ``S(0)`` below the lowest frequency the video resolves from the shape above it.  The
    periodogram leaves out ``k = 0``, so subtracting the series' mean costs nothing.  A
    spectral peak at low frequency (a slow oscillation of the column, not locked to the
    drive) is not modelled: the error then errs high.  NaNs are dropped (the series is taken
    as contiguous).  A series of 4 to 7 values is too short to show its correlation and is
    taken as independent (``std / sqrt(n)``); one of fewer gives NaN.
    """
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    n = x.size
    if n < 4:
        return float("nan")
    if n < 8:
        return float(np.std(x, ddof=1) / math.sqrt(n))
    y = x - x.mean()
    P = np.abs(np.fft.rfft(y)[1:]) ** 2 / n
    P = P[:min(max(SEM_MIN_ORDINATES, int(SEM_BAND * n)), P.size)]
    if not np.any(P > 0):
        return 0.0
    f = np.arange(1, P.size + 1) / n
    fc = np.geomspace(1.0 / n, 0.5, SEM_FC_GRID)[:, None]
    lor = 1.0 / (1.0 + (f[None, :] / fc) ** 2)  # (corners, ordinates)
    floor = 1e-12 * float(P.mean())
    a = np.full(SEM_FC_GRID, float(P[:3].mean()))
    b = np.full(SEM_FC_GRID, 0.1 * float(P.mean()))
    with np.errstate(all="ignore"):
        for _ in range(SEM_IRLS_STEPS):
            w = 1.0 / (a[:, None] * lor + b[:, None]) ** 2
            a11, a12, a22 = np.sum(w * lor * lor, 1), np.sum(w * lor, 1), np.sum(w, 1)
            r1, r2 = np.sum(w * lor * P, 1), np.sum(w * P, 1)
            det = a11 * a22 - a12 ** 2
            a = np.maximum((a22 * r1 - a12 * r2) / det, floor)
            b = np.maximum((a11 * r2 - a12 * r1) / det, floor)
            # a corner whose two shapes cannot be told apart (det ~ 0): the white part alone
            bad = ~(np.isfinite(a) & np.isfinite(b))
            a[bad], b[bad] = floor, float(P.mean())
        S = a[:, None] * lor + b[:, None]
        nll = np.sum(np.log(S) + P / S, 1)
    i = int(np.argmin(np.where(np.isfinite(nll), nll, np.inf)))
    return float(math.sqrt((a[i] + b[i]) / n))


def _histograms(x, edges, W) -> np.ndarray:
    """``np.histogram(x, edges, weights=w)[0]`` for every row ``w`` of ``W``, to the bit.

    numpy bins weighted values against explicit edges by sorting ``x``, summing the sorted
    weights cumulatively and differencing the sums at the edges; here the sort and the edges'
    places are found once for all rows and the rows' cumulative sums taken together (each
    row's in its own order, as numpy's).  Beyond numpy's block of 65536 values: numpy itself.
    """
    W = np.asarray(W, float)
    x = np.asarray(x, float).ravel()
    if W.ndim != 2 or x.size > 65536 or W.shape[1] != x.size:
        return np.stack([np.histogram(x, edges, weights=w)[0] for w in W]) if len(W) else \
            np.zeros((0, edges.size - 1))
    order = np.argsort(x)
    sx = x[order]
    at = np.concatenate((sx.searchsorted(edges[:-1], "left"), sx.searchsorted(edges[-1:], "right")))
    cw = np.zeros((W.shape[0], x.size + 1))
    np.cumsum(W[:, order], axis=1, out=cw[:, 1:])
    # C order, as np.stack gives: later sums over either axis then add in the same order
    return np.ascontiguousarray(np.diff(np.zeros(edges.shape) + cw[:, at], axis=1))


def _density_from_blocks(H, HF, z_sub, edges):
    """rho (beads/mm) and its error from per-block sub-bin histograms."""
    w = np.diff(edges)
    per = _histograms(z_sub, edges, H) if len(H) else np.zeros((0, edges.size - 1))
    tot = per.sum(axis=0)
    nf = HF.sum()
    rho = tot / (nf * w) if nf else np.zeros_like(w)
    sel = HF > 0
    if sel.sum() >= 2:
        rb = per[sel] / (HF[sel, None] * w[None, :])
        wt = HF[sel] / HF[sel].sum()
        var = np.sum(wt[:, None] * (rb - rho[None, :]) ** 2, axis=0) / (sel.sum() - 1)
        err = np.sqrt(var)
    else:
        err = np.full_like(rho, np.nan)
    return rho, err


def _fast_density(PB, PF, z_row, beadsel, edges, n_beads):
    """Density from the accumulated profile, normalised to N beads, with block errors."""
    w = np.diff(edges)
    if not len(PB):
        z = np.zeros(edges.size - 1)
        return z, z, float("nan")
    per = _histograms(z_row[beadsel], edges, PB[:, beadsel])
    tot = per.sum(axis=0)
    norm = tot.sum()
    rho = tot / norm * n_beads / w if norm > 0 else np.zeros_like(w)
    # h from the rows themselves (bin centres would move each row by up to half a bin)
    m = tot_rows = PB[:, beadsel].sum(axis=0)
    h = float(np.sum(z_row[beadsel] * m) / tot_rows.sum()) if tot_rows.sum() > 0 else float("nan")
    if len(PB) >= 2:
        s = per.sum(axis=1, keepdims=True)
        rb = np.where(s > 0, per / np.where(s > 0, s, 1) * n_beads / w[None, :], 0)
        wt = PF / PF.sum()
        var = np.sum(wt[:, None] * (rb - rho[None, :]) ** 2, axis=0) / (len(PB) - 1)
        err = np.sqrt(var)
    else:
        err = np.full_like(rho, np.nan)
    return rho, err, h


def _block_means_profile(PB, PF, z_row, beadsel, n_beads):
    out = []
    for p in PB:
        m = p[beadsel]
        tot = m.sum()
        out.append(np.sum(z_row[beadsel] * m) / tot if tot > 0 else np.nan)
    return np.asarray(out)


# ---------------------------------------------------------------------------------------
def write_outputs(result: VideoResult, out_dir, *, overlay_frames=None) -> dict:
    """Write the result's files into ``out_dir`` atomically; returns name -> path."""
    from beadcol.common.tables import write_json, write_table
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    meta = {"calibration": result.calibration.to_dict(), "geometry": result.geometry.to_dict(),
            "units": "z in mm above the plate's mean surface; density in beads/mm",
            "interrupted": result.interrupted}
    if result.heights is not None:
        files["heights"] = write_table(result.heights, out / "heights.parquet", metadata=meta)
    files["density"] = write_table(result.density_frame(), out / "density.csv",
                                   metadata={"units": "z_mm: mm above the plate's mean surface; "
                                                      "density: beads per mm, integral = N",
                                             "fast": result.fast})
    if overlay_frames:
        files["overlay"] = write_overlay(result, overlay_frames, out / "overlay.png")
    result.outputs = {k: Path(v).name for k, v in files.items()}
    summary = result.to_dict()
    summary["calibration"] = result.calibration.to_dict()
    summary["geometry"] = result.geometry.to_dict()
    files["summary"] = write_json(summary, out / "summary.json")
    result.outputs["summary"] = Path(files["summary"]).name
    return files


def write_overlay(result: VideoResult, samples, path) -> Path:
    """A side-by-side picture of a few frames with the axis, band and every spot drawn.

    Green circles: the beads, labelled by number (1 = bottom); blue: the fiducial; red: spots
    not taken, labelled with their reason's letter (:data:`vision.select.REASON_LETTERS`:
    S static, M shape (light), A off the axis, P below the plate, C too close to a bead,
    X surplus); the yellow lines bound the band searched.  ``samples`` holds
    ``(frame index, frame, marks)`` with marks rows ``(x_px, crop row, reason, bead)``.
    """
    import cv2
    from beadcol.common.tables import atomic_path
    from beadcol.vision.select import R_BEAD, R_FIDUCIAL, REASON_LETTERS
    g = result.geometry
    tiles = []
    scale = 2
    for k, frame, marks in samples:
        img = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        h = frame.shape[0]
        for side in (-1, 1):
            x_top = g.axis_x(0) + side * g.half_band_px
            x_bot = g.axis_x(h - 1) + side * g.half_band_px
            cv2.line(img, (int(x_top * scale), 0), (int(x_bot * scale), (h - 1) * scale),
                     (0, 200, 255), 1)
        for x, y, why, bead in np.asarray(marks, float).reshape(-1, 4):
            c = (int(round(x * scale)), int(round((y + g.rows[0]) * scale)))
            why = int(why)
            if why == R_BEAD:
                colour, label = (0, 220, 0), str(int(bead) + 1)
            elif why == R_FIDUCIAL:
                colour, label = (255, 128, 0), "F"
            else:
                colour, label = (0, 0, 255), REASON_LETTERS[why]
            cv2.circle(img, c, 6, colour, 1)
            cv2.putText(img, label, (c[0] + 8, c[1] + 4), cv2.FONT_HERSHEY_PLAIN, 0.8, colour, 1)
        cv2.putText(img, f"#{k}", (4, 14), cv2.FONT_HERSHEY_PLAIN, 1.0, (255, 255, 255), 1)
        tiles.append(img)
    mont = np.concatenate(tiles, axis=1)
    with atomic_path(path) as tmp:
        ok = cv2.imwrite(str(tmp), mont)
        if not ok:
            raise InputError(f"{path}: cannot write the overlay image")
    return Path(path)
