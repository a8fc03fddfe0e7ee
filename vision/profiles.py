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
from beadcol.common.runfolder import Experiment, read_experiment
from beadcol.vision import _kernels as K
from beadcol.vision.calibrate import Calibration, calibrate
from beadcol.vision.detect import (METHODS, ColumnGeometry, _detect_kernels, _detections_of, _profile,
                           detect_frame, find_column)
from beadcol.vision.video import decode_ahead, open_video

logger = logging.getLogger(__name__)

SUB = 4  # density sub-bins per crop row
FAST_CALIB_EVERY = 2  # the fast path detects every 2nd frame after setup, for the calibration
DETECT_CHUNK = 16  # frames per call of the detection kernels (full path)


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
        Fraction of frames with exactly the expected dots (beads + fiducial).
    frames_missing, frames_extra : int
        Frames with too few / too many dots (flagged, not used).
    h_cm_mm, h_cm_err_mm : float
        Height of the centre of mass above the plate's mean surface (mm) and its
        error: the statistical (``h_cm_stat_err_mm``) and the calibration
        (``h_cm_cal_err_mm``) parts in quadrature.  The statistical part is the error
        of this video's time average as an estimate of the long-time mean (the
        integrated autocorrelation of the per-frame heights, Geyer's initial positive
        sequence: the column's motion is correlated over tens of frames); the
        calibration part (scale and zero, see :meth:`Calibration.z_err_mm`) is the
        error of the heights themselves, shared by all frames.
    h_cm_cal_err_mm, fast_h_cm_err_mm : float
        The calibration part of ``h_cm_err_mm``; the whole error of ``fast_h_cm_mm``.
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

    def __repr__(self) -> str:
        return (f"VideoResult(run={self.run!r}, frames={self.frames}, fast={self.fast}, "
                f"h_cm_mm={self.h_cm_mm:.4g}+-{self.h_cm_err_mm:.2g}, "
                f"mm_per_px={self.mm_per_px:.5g}, detected={self.beads_detected_fraction:.3f})")

    def to_frame(self) -> pd.DataFrame:
        """Per-frame table: ``frame``, ``t_s``, ``dots``, ``status`` ('ok', 'missing',
        'extra'), ``z1_mm`` .. ``zN_mm`` (NaN unless ok), ``h_mm``, ``fiducial_mm``,
        ``plate_mm`` (NaN without a fiducial).  Empty on the fast path."""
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
            "h_cm_mm": self.h_cm_mm, "h_cm_err_mm": self.h_cm_err_mm,
            "h_cm_stat_err_mm": self.h_cm_stat_err_mm, "h_cm_cal_err_mm": self.h_cm_cal_err_mm,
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
            f"[detection]  exactly N dots in {100 * self.beads_detected_fraction:.1f} % of frames "
            f"({self.frames_missing} missing, {self.frames_extra} extra)",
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
        self.blocks = _Blocks(n * SUB, block)
        self.pblocks = _Blocks(n, block)
        self.s_rows: list[np.ndarray] = []   # per frame: bead s (px), NaN if not ok
        self.fid: list[float] = []
        self.dots: list[int] = []
        self.n = 0
        # fast path: detect the setup frames and every FAST_CALIB_EVERY-th frame after them,
        # for the calibration (scale, zero) and the flat field only
        self.calib_frames = geom.setup_frames
        self.samples: list[tuple[int, np.ndarray, object]] = []
        want = n_total or 300
        self.sample_at = set(np.linspace(0, max(want - 1, 0), 4).round().astype(int).tolist())
        self.acc = K.kernel("accumulate", eng)
        self.mass_y: list = []  # (crop row, mass) of detections: the flat field of the fast path
        self.n_mass = 0
        self._nan_row = np.full(n_beads, np.nan)
        # the residual static baseline, summed over the rows free of dots in every frame (the
        # setup's baseline comes from a few frames; its error accumulates in the fast profile)
        self.free_tot = np.zeros(n)
        self.free_cnt = np.zeros(n)
        self.pad = int(math.ceil(3 * geom.psf_sigma_px)) + 2
        self.free_rows = K.kernel("free_rows", eng)
        self.find_runs = K.kernel("find_runs", eng)
        self._st = np.empty(64, np.int64)
        self._en = np.empty(64, np.int64)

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
        detect = (not self.fast) or k < self.calib_frames or \
            (k - self.calib_frames) % FAST_CALIB_EVERY == 0
        if detect:
            if det is None:
                det = self._detect(frame)
            p = det._profile
            nd = len(det)
            self.dots.append(nd)
            row = self._nan_row.copy()
            fid = np.nan
            if nd == self.expected:
                s = det.s_px
                if self.has_fid:
                    fid = s[0]
                    s = s[1:]
                row[:] = s
                if not self.fast:
                    # table rows are bottom first; the fiducial (lowest) adds no density
                    t = det._table  # sorted bottom first: the fiducial is row 0
                    t_beads = np.ascontiguousarray(t[1:] if self.has_fid else t)
                    self.acc(t_beads, t_beads.shape[0], p, SUB, self.blocks.cur)
                    self.blocks.cur_frames += 1
            self.s_rows.append(row)
            self.fid.append(fid)
            if self.n_mass < 20000 and nd:
                t = det._table
                sel = t[:, K.DET_KIND] <= K.KIND_STREAK  # whole dots and whole streaks
                self.mass_y.append(t[sel][:, [K.DET_Y, K.DET_MASS]])  # crop row, mass
                self.n_mass += int(sel.sum())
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
            self.s_rows.append(self._nan_row)  # keeps frames aligned in time (never written)
            self.fid.append(np.nan)
            nr = self.find_runs(q, g.threshold, self._st, self._en)
            if nr <= self._st.size:
                self.free_rows(p, self._st, self._en, nr, self.pad, self.free_tot, self.free_cnt)
        self.pblocks.cur += p
        self.pblocks.cur_frames += 1
        self.pblocks.step()
        if not self.fast:
            self.blocks.step()
        self.n += 1

    # ------------------------------------------------------------------
    def finish(self, exp: Experiment, fps, bin_mm, path, interrupted) -> VideoResult:
        g = self.g
        self.blocks.flush()
        self.pblocks.flush()
        n_beads = self.n_beads
        d = exp.bead_diameter_mm
        S = np.asarray(self.s_rows).reshape(-1, n_beads)
        F = np.asarray(self.fid, float)
        dots = np.asarray(self.dots)
        detected = dots[dots >= 0]
        ok = np.all(np.isfinite(S), axis=1)
        n_ok = int(ok.sum())
        warnings: list[str] = []
        if detected.size and n_ok == 0:
            vals, cnts = np.unique(detected, return_counts=True)
            common = int(vals[np.argmax(cnts)])
            if common == 0:
                raise InputError(f"{path}: no dots found in frames 0..{detected.size - 1}")
            raise InputError(f"{path}: no frame shows the expected {self.expected} dots "
                             f"({n_beads} beads{' + fiducial' if self.has_fid else ''} per "
                             f"experiment.toml column.beads); most frames show {common} (e.g. "
                             f"frame {int(np.argmax(detected == common))})")
        Sok = S[ok]
        dist = np.diff(Sok, axis=1)  # (frames, N - 1), in frame order
        sigma_loc = max(0.05, 0.5 * g.psf_sigma_px / math.sqrt(max(g.mass_px / max(g.noise, 1e-9), 1)))
        cal = calibrate(bead_diameter_mm=d, amplitude_mm=exp.amplitude_mm,
                        frequency_hz=exp.frequency_hz, fps=fps, mm_per_px=exp.mm_per_px,
                        distances_px=dist, bottom_s_px=np.where(ok, S[:, 0], np.nan),
                        fiducial_s_px=F if self.has_fid else None,
                        fiducial_offset_mm=exp.fiducial_offset_mm, localisation_px=sigma_loc,
                        heights_px=S, gravity_m_s2=exp.gravity_m_s2)
        warnings += list(cal.warnings)
        mpp = cal.mm_per_px
        Z = cal.z_mm(S)
        bin_w = bin_mm if bin_mm is not None else d / 10.0
        # row -> z of the density sub-bins and of the profile rows
        r0 = g.rows[0]
        th = math.atan(g.axis_slope)
        rows_sub = (np.arange(g._tables["n"] * SUB) + 0.5) / SUB - 0.5 + r0
        z_sub = cal.z_mm(-(rows_sub - g.y_ref_px) / math.cos(th))
        rows = np.arange(g._tables["n"]) + r0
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
        if self.has_fid:
            fid_cut = 0.5 * (-exp.fiducial_offset_mm + exp.amplitude_mm) + 0.5 * (
                -exp.amplitude_mm + d / 2)
            if -exp.fiducial_offset_mm + exp.amplitude_mm > -exp.amplitude_mm + d / 2 - 1e-9:
                warnings.append("the fiducial's range overlaps the bottom bead's: the fast "
                                "profile cannot separate them")
        beadsel = z_row > (fid_cut if fid_cut is not None else -np.inf)
        # flat field: a dot's light depends on where it is (vignetting, illumination); the
        # accumulated profile is divided by the dot mass measured along the column
        my = np.concatenate(self.mass_y) if self.mass_y else np.zeros((0, 2))
        flat = _flat_field(my, g._tables["n"])
        PB = PB / flat[None, :] if len(PB) else PB
        fast_rho, fast_err, fast_h = _fast_density(PB, PF, z_row, beadsel, edges, n_beads)
        hb = _block_means_profile(PB, PF, z_row, beadsel, n_beads)
        fast_stat = _sem_ips(hb)
        dil_err = None
        if self.fast:
            rho, err = fast_rho, fast_err
            h_cm = fast_h
            h_stat = fast_stat
            dil = lam = None
            heights = None
            l1 = None
        else:
            H = np.asarray(self.blocks.hists, float)
            HF = np.asarray(self.blocks.frames, float)
            rho, err = _density_from_blocks(H, HF, z_sub, edges)
            hk = Z[ok].mean(axis=1)
            h_cm = float(hk.mean())
            h_stat = _sem_ips(hk)
            spread = Z[ok][:, -1] - Z[ok][:, 0]
            dil = float(np.mean(spread) - (n_beads - 1) * d)
            # the spread z_N - z_1 scales with the scale (no pivot); the zero cancels
            rel = cal.mm_per_px_err / mpp if np.isfinite(cal.mm_per_px_err) else 0.0
            dil_err = float(np.hypot(_sem_ips(spread), np.mean(spread) * rel))
            aw2 = (exp.amplitude_mm * 1e-3 * exp.omega_rad_s) ** 2 / G_M_S2 * 1e3  # mm
            lam = dil / aw2 if aw2 > 0 else None
            l1 = float(0.5 * np.sum(np.abs(fast_rho - rho)) * bin_w / n_beads)
            t_s = np.arange(S.shape[0]) / fps if fps else np.full(S.shape[0], np.nan)
            status = np.where(dots == self.expected, "ok",
                              np.where(dots < self.expected, "missing", "extra"))
            fz = cal.z_mm(F)
            cols = {"frame": np.arange(S.shape[0]), "t_s": t_s, "dots": dots, "status": status}
            for i in range(n_beads):
                cols[f"z{i + 1}_mm"] = Z[:, i]
            cols["h_mm"] = Z.mean(axis=1)
            cols["fiducial_mm"] = fz
            cols["plate_mm"] = fz + exp.fiducial_offset_mm if self.has_fid else \
                np.full(S.shape[0], np.nan)
            heights = pd.DataFrame(cols)  # at once: column by column costs ~5 ms a column
        # calibration (scale and zero), shared by every frame: it does not average out
        cal_err = float(cal.z_err_mm(h_cm))
        h_err = math.hypot(h_stat, cal_err) if np.isfinite(h_stat) else cal_err
        fast_err_h = math.hypot(fast_stat, float(cal.z_err_mm(fast_h))) \
            if np.isfinite(fast_stat) else float(cal.z_err_mm(fast_h))
        det_frames = int(detected.size)
        frac = n_ok / det_frames if det_frames else 0.0
        if frac < 0.5:
            warnings.append(f"only {100 * frac:.0f} % of frames show exactly {self.expected} dots")
        return VideoResult(
            run=str(exp.folder), frames=self.n, fps=fps, mm_per_px=mpp, beads=n_beads,
            expected_dots=self.expected,
            bead_diameter_mm=d, beads_detected_fraction=float(frac),
            frames_missing=int(np.sum((detected < self.expected))),
            frames_extra=int(np.sum(detected > self.expected)), h_cm_mm=float(h_cm),
            h_cm_err_mm=float(h_err), h_cm_stat_err_mm=float(h_stat),
            h_cm_cal_err_mm=float(cal_err), fast_h_cm_err_mm=float(fast_err_h),
            dilatation_err_mm=dil_err, z_cal_err_mm=np.asarray(cal.z_err_mm(zc), float),
            dilatation_mm=dil,
            dilatation_lambda=lam, z_mm=zc, density_per_mm=rho, density_err_per_mm=err,
            fast=self.fast, fast_density_per_mm=fast_rho, fast_h_cm_mm=float(fast_h),
            fast_vs_full_l1=l1, calibration=cal, geometry=g, heights=heights,
            warnings=warnings, interrupted=interrupted)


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


def _sem_ips(x) -> float:
    """Standard error of the mean of a correlated series (Geyer's initial positive sequence).

    ``var(mean) = var(x) tau / n`` with the integrated autocorrelation time
    ``tau = -1 + 2 sum_k (r_2k + r_2k+1)`` summed while the pair sums stay positive.  The
    column's heights are correlated over tens of frames, so blocks of ~15 frames (the
    previous estimate) gave errors ~1.7x too small against the spread of 39 simulated runs.
    """
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    n = x.size
    if n < 4:
        return float("nan")
    y = x - x.mean()
    v0 = float(y @ y) / n
    if v0 <= 0:
        return 0.0
    f = np.fft.rfft(y, 2 * n)
    r = np.fft.irfft(f * np.conj(f), 2 * n)[:n] / (n * v0)
    s = 0.0
    m = 0
    for k in range(n // 2):
        g = r[2 * k] + r[2 * k + 1]
        if g <= 0:
            break
        s += g
        m = 2 * k + 1
    # the autocorrelation about the series' own mean is low by ~ tau / n at every lag, so the
    # sum to lag m is low by ~ (2 m + 1) tau / n: undone (at most 2x)
    tau = max(1.0, 2.0 * s - 1.0) / max(1.0 - (2 * m + 2) / n, 0.5)
    return float(math.sqrt(v0 * n / (n - 1) * tau / n))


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
    """A side-by-side picture of a few frames with the axis, band and detections drawn.

    Green circles: frames with the expected dots (labelled by bead number);
    red: flagged frames; the yellow lines bound the band searched.
    """
    import cv2
    from beadcol.common.tables import atomic_path
    g = result.geometry
    tiles = []
    scale = 2
    for k, frame, det in samples:
        img = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        h = frame.shape[0]
        for side in (-1, 1):
            x_top = g.axis_x(0) + side * g.half_band_px
            x_bot = g.axis_x(h - 1) + side * g.half_band_px
            cv2.line(img, (int(x_top * scale), 0), (int(x_bot * scale), (h - 1) * scale),
                     (0, 200, 255), 1)
        ok = det is not None and len(det) == result.expected_dots
        colour = (0, 220, 0) if ok else (0, 0, 255)
        if det is not None:
            for i, (x, y) in enumerate(zip(det.x_px, det.y_px)):
                c = (int(round(x * scale)), int(round(y * scale)))
                cv2.circle(img, c, 6, colour, 1)
                cv2.putText(img, str(i), (c[0] + 8, c[1] + 4), cv2.FONT_HERSHEY_PLAIN, 0.8,
                            colour, 1)
        cv2.putText(img, f"#{k}", (4, 14), cv2.FONT_HERSHEY_PLAIN, 1.0, (255, 255, 255), 1)
        tiles.append(img)
    mont = np.concatenate(tiles, axis=1)
    with atomic_path(path) as tmp:
        ok = cv2.imwrite(str(tmp), mont)
        if not ok:
            raise InputError(f"{path}: cannot write the overlay image")
    return Path(path)
