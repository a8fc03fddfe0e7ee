"""A forward model of the lab's CCD recordings, built from a list of physical nuisances.

The cell of Luding et al. (PRE 49, 1634, 1994; Sec. II): steel beads in a vertical
groove 3 mm wide and 3 mm deep cut in a brass block, a glass window in front, a glass
plate at the groove's bottom driven as ``z_p(t) = A sin(2 pi f t)``.  A remote light
source makes a small specular highlight ("light dot") at the centre of each bead; a
CCD camera records the column through the window.  This module renders such a
recording from a densely sampled trajectory (bead-centre heights and the plate's
surface), writes it as a run folder (``experiment.toml`` + ``video.avi`` / ``video.mp4``
/ ``frames/*.png``, the format of :mod:`beadcol.common.runfolder`) together with the
ground truth (``truth.json`` + ``truth.parquet``), and returns that truth.

Every nuisance of a real recording is a switch of :class:`LabNuisances` with
physically motivated defaults; ``docs/vision-forward-model-lab.md`` lists them, what
each imitates, and why its default.  :func:`lab_case` and :data:`LAB_CASES` give the
robustness matrix: ``'clean'``, each nuisance alone, and ``'all'``.

The model works in the cell's own coordinates (mm): ``u`` across the groove from its
centre line (positive to the right in an upright image), ``v`` up the groove's axis from
the plate's mean surface.  A cell point maps to the image (pixel ``(x, y)``, x to the
right, y down, pixel ``j`` covering ``[j - 1/2, j + 1/2)``) by a scale ``mm_per_px``, the
axis tilt (the cell leaning in the camera's view) and the camera's roll about its
optical axis (about the image centre); both are in-plane rotations and compose into one
angle of the column's axis from the image vertical.  Lens distortion and perspective
are not modelled (a long-focus lens at ~1 m).

Limits: beads are drawn on the groove's centre line (the 10 um of play in the 3 mm
groove is below a pixel); the trajectory is interpolated linearly between its samples
(at 5 kHz, a free-flight parabola departs from its chord by < 0.1 um); the sensor has
no Bayer mosaic (a colour frame's channels are exposed independently); the H.264 /
MPEG-4 encoders' quality is the codec's default (OpenCV cannot set it).
"""
from __future__ import annotations

import math
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np
import pandas as pd
from scipy import ndimage, special

from beadcol.common.errors import InputError, ParameterError, check_finite
from beadcol.common.runfolder import write_experiment
from beadcol.common.tables import read_table, write_json, write_table

__all__ = ["LabNuisances", "LabTruth", "LAB_CASES", "lab_case", "render_lab_run",
           "read_lab_truth", "GROOVE_WIDTH_MM"]

GROOVE_WIDTH_MM = 3.0
"""Width of the groove (mm, paper Sec. II)."""
FULL_SCALE_DN = 255.0
"""The 8-bit video's full scale (DN); levels ``*_fs`` are fractions of it."""
_HALF_GROOVE_MM = GROOVE_WIDTH_MM / 2.0
_FIDUCIAL_U_MM = -(_HALF_GROOVE_MM + 1.5)   # the mark sits on the brass face left of the groove
_TOP_MARGIN_MM = 3.0                         # image rows above the highest bead's top
_BOTTOM_MARGIN_MM = 2.0                      # below the lowest static structure drawn
_MAX_SUBSTEP_PX = 0.2                        # motion between exposure sub-samples
_MAX_SUBSAMPLES = 400
_EDGE_PX = 0.5                               # width of a soft (pixel-integrated) edge
_CONTAINERS = ("avi", "mp4", "png")
_TRUTH_FORMAT = "beadcol-lab-truth"
_TRUTH_VERSION = 1

# --------------------------------------------------------------------------- nuisances

_SWITCHES = ("glare_stripe", "plate_edge", "reflections", "brass_texture", "groove",
             "vignetting", "axis_tilt", "camera_roll", "colour", "compression",
             "dropped_frames", "duplicated_frames", "motion_blur", "hot_pixels", "defocus",
             "shot_noise", "read_noise", "fiducial_size", "bead_bodies", "occluding_glare")


@dataclass(frozen=True)
class LabNuisances:
    """The nuisances of a lab recording: one boolean switch each, with its parameters.

    ``LabNuisances()`` has every nuisance on with its default parameters (the same as
    :meth:`all`); :meth:`clean` has every switch off: sharp dots over black, no noise,
    MJPG at quality 100.  A switch that is off ignores its parameters.  Levels ``*_fs``
    are fractions of the sensor's full scale (255 DN at the 8-bit output); ``*_e`` are
    photo-electrons, ``*_dn`` digital numbers of the 8-bit output.  Positions ``u`` are
    across the groove (mm from its centre line), ``v`` up its axis (mm from the plate's
    mean surface).  See ``docs/vision-forward-model-lab.md`` for the physics of each.

    Attributes
    ----------
    dot_sigma_mm : float
        Standard deviation of a bead's light dot, in focus and at rest (mm); always on.
    dot_peak_fs : float
        Peak of an in-focus dot at rest (fraction of full scale); sets the dot's flux.
    glare_stripe : bool
        A bright stripe on the brass face beside the groove, parallel to it (static).
    glare_stripe_offset_mm, glare_stripe_sigma_mm, glare_stripe_level_fs : float
        Its centre's distance outside the groove's right edge, its Gaussian width, its
        peak; the peak varies by +-25 % along the axis with a 23 mm period.
    plate_edge : bool
        The glass plate's bright top edge and dim glass body, riding with the plate
        inside the groove, and the static cell base below (bright top edge, lit face).
    plate_edge_level_fs, plate_edge_sigma_mm, plate_body_level_fs, plate_thickness_mm
        The top edge's peak and Gaussian half-thickness, the glass body's level, the
        plate's thickness (mm).
    cell_base_gap_mm, cell_base_edge_level_fs, cell_base_level_fs
        The base's top edge lies this far below the plate's lowest bottom
        (``-A - plate_thickness_mm - cell_base_gap_mm``); its edge's peak; its face level.
    reflections : bool
        Ghosts of the dots: a double reflection in the window (every dot, at a fixed
        offset) and the mirror image in the plate's top surface (beads near the plate).
    window_ghost_ratio, window_ghost_offset_mm
        The window ghost's flux relative to its dot; its offset ``(du, dv)`` (mm).
    plate_mirror_ratio, plate_mirror_range_mm
        The plate's reflectance at the viewing angle; the mirror image is seen only
        while the dot is less than this height above the plate surface (mm).
    brass_texture : bool
        Brushed-metal texture of the brass block: streaks along ``u``.
    brass_texture_contrast, brass_texture_streak_mm
        The texture's relative standard deviation; the streaks' Gaussian length (mm).
    groove : bool
        The brass face around the groove, and the groove itself darker (its back wall
        in shadow).
    brass_level_fs, groove_level_fs
        The brass face's and the groove's back wall's mean levels (also the face level
        under ``brass_texture`` alone).
    vignetting : bool
        Light fall-off toward the image corners (natural cos^4 and the lens mount).
    vignetting_corner_loss : float
        Relative loss at the farthest image corner (0-1).
    axis_tilt : bool
        The column's axis leans in the image (cell not plumb in the camera's view).
    axis_tilt_deg : float
        Lean of the axis, clockwise in the image (deg).
    camera_roll : bool
        The camera is rotated about its optical axis (about the image centre).
    camera_roll_deg : float
        Roll, clockwise in the image (deg).
    colour : bool
        A colour camera: BGR frames, warm light source (``light_tint_bgr``) and yellow
        brass (``brass_tint_bgr``, times the light's); off: a monochrome camera.
    light_tint_bgr, brass_tint_bgr : (float, float, float)
        Relative channel gains (B, G, R).
    compression : bool
        Lossy compression at a realistic quality: MJPG at ``mjpg_quality`` (avi); off:
        MJPG at quality 100.  The mp4 codecs' quality is their own either way; png is
        lossless either way.
    mjpg_quality : int
        The MJPG encoder's quality (1-100).
    dropped_frames, dropped_frame_rate
        The capture loses camera frames (probability per frame; at least one is lost
        when the switch is on and the camera took three frames or more).
    duplicated_frames, duplicated_frame_rate
        The capture writes a frame twice (the copy right after its original; same rule).
    motion_blur : bool
        Each frame integrates its exposure window (streaks of fast beads, a moving
        plate's edge smeared); off: an instantaneous snapshot at mid-exposure.
    hot_pixels, hot_pixel_fraction, hot_pixel_mean_level_fs
        Sensor pixels with a large dark signal, fixed for the run: their fraction of
        all pixels and the mean of their (exponentially distributed) level.
    defocus, defocus_radius_px
        The column slightly out of focus: the optical image convolved with a disc of
        this radius (px).
    shot_noise, full_well_e
        Photon noise (Poisson in photo-electrons); electrons at full scale.
    read_noise, read_noise_dn, black_level_dn
        Gaussian read-out noise (DN rms) above a black level (pedestal, DN).
    fiducial_size, fiducial_sigma_mm
        The fiducial mark is larger than the dots (its Gaussian width, mm); off: the
        mark is the dots' size.  Whether a mark exists is ``render_lab_run(fiducial=)``.
    bead_bodies : bool
        The beads' steel bodies are visible: dim centres, brighter rims (the groove's
        brass walls mirrored at the limb); touching beads' bodies merge.
    bead_body_centre_level_fs, bead_body_rim_level_fs : float
        The body's level at its centre and at its limb.
    occluding_glare : bool
        A reflection on the window crossing the groove: a bright band, saturated at its
        core, over the column (dots passing it are partly or wholly lost).
    occluding_glare_level_fs, occluding_glare_sigma_mm, occluding_glare_angle_deg
        Its peak (above 1 = saturated), Gaussian half-width, angle from the ``u`` axis.
    occluding_glare_height_mm : float or None
        Where it crosses the groove's centre line (``v``, mm); ``None``: half the
        resting column's height, ``N d / 2``.
    """

    dot_sigma_mm: float = 0.12
    dot_peak_fs: float = 0.85
    glare_stripe: bool = True
    glare_stripe_offset_mm: float = 0.6
    glare_stripe_sigma_mm: float = 0.25
    glare_stripe_level_fs: float = 0.7
    plate_edge: bool = True
    plate_edge_level_fs: float = 0.75
    plate_edge_sigma_mm: float = 0.06
    plate_body_level_fs: float = 0.10
    plate_thickness_mm: float = 4.0
    cell_base_gap_mm: float = 1.0
    cell_base_edge_level_fs: float = 0.6
    cell_base_level_fs: float = 0.3
    reflections: bool = True
    window_ghost_ratio: float = 0.02
    window_ghost_offset_mm: tuple[float, float] = (0.15, -0.6)
    plate_mirror_ratio: float = 0.09
    plate_mirror_range_mm: float = 1.8
    brass_texture: bool = True
    brass_texture_contrast: float = 0.15
    brass_texture_streak_mm: float = 2.0
    groove: bool = True
    brass_level_fs: float = 0.22
    groove_level_fs: float = 0.04
    vignetting: bool = True
    vignetting_corner_loss: float = 0.35
    axis_tilt: bool = True
    axis_tilt_deg: float = 1.5
    camera_roll: bool = True
    camera_roll_deg: float = 0.7
    colour: bool = True
    light_tint_bgr: tuple[float, float, float] = (0.80, 0.92, 1.0)
    brass_tint_bgr: tuple[float, float, float] = (0.45, 0.78, 1.0)
    compression: bool = True
    mjpg_quality: int = 80
    dropped_frames: bool = True
    dropped_frame_rate: float = 0.01
    duplicated_frames: bool = True
    duplicated_frame_rate: float = 0.01
    motion_blur: bool = True
    hot_pixels: bool = True
    hot_pixel_fraction: float = 3e-4
    hot_pixel_mean_level_fs: float = 0.25
    defocus: bool = True
    defocus_radius_px: float = 1.5
    shot_noise: bool = True
    full_well_e: float = 6000.0
    read_noise: bool = True
    read_noise_dn: float = 1.5
    black_level_dn: float = 8.0
    fiducial_size: bool = True
    fiducial_sigma_mm: float = 0.35
    bead_bodies: bool = True
    bead_body_centre_level_fs: float = 0.05
    bead_body_rim_level_fs: float = 0.30
    occluding_glare: bool = True
    occluding_glare_level_fs: float = 1.3
    occluding_glare_sigma_mm: float = 0.5
    occluding_glare_angle_deg: float = 35.0
    occluding_glare_height_mm: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in _SWITCHES:
                if not isinstance(v, (bool, np.bool_)):
                    raise ParameterError(f"LabNuisances.{f.name}: expected True or False, got {v!r}")
                continue
            if f.name.endswith("_bgr"):
                if len(v) != 3:
                    raise ParameterError(f"LabNuisances.{f.name}: expected 3 gains (B, G, R), got {v!r}")
                for c in v:
                    check_finite(f"LabNuisances.{f.name}", c, lo=0.0, hi=1.0)
                continue
            if f.name == "window_ghost_offset_mm":
                if len(v) != 2:
                    raise ParameterError(f"LabNuisances.{f.name}: expected (du_mm, dv_mm), got {v!r}")
                for c in v:
                    check_finite(f"LabNuisances.{f.name}", c, lo=-5.0, hi=5.0, unit="mm")
                continue
            if v is None and f.name == "occluding_glare_height_mm":
                continue
            lo, hi, lo_open = _RANGES.get(f.name, (0.0, None, False))
            check_finite(f"LabNuisances.{f.name}", v, lo=lo, hi=hi, lo_open=lo_open)
        if not isinstance(self.mjpg_quality, (int, np.integer)) or isinstance(self.mjpg_quality, bool):
            raise ParameterError(f"LabNuisances.mjpg_quality: expected an integer in [1, 100], "
                                 f"got {self.mjpg_quality!r}")

    # presets -------------------------------------------------------------------------
    @classmethod
    def all(cls) -> "LabNuisances":
        """Every nuisance on, default parameters (the same as ``LabNuisances()``)."""
        return cls()

    @classmethod
    def clean(cls) -> "LabNuisances":
        """Every nuisance off: sharp, still dots over black, noise-free, MJPG quality 100."""
        return cls(**{s: False for s in _SWITCHES})

    @property
    def enabled(self) -> tuple[str, ...]:
        """The names of the switches that are on."""
        return tuple(s for s in _SWITCHES if getattr(self, s))

    def to_dict(self) -> dict[str, Any]:
        """All fields as a JSON-friendly dict."""
        d = asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    def __repr__(self) -> str:
        on = self.enabled
        if len(on) == len(_SWITCHES):
            what = "all"
        elif not on:
            what = "clean"
        else:
            what = ", ".join(on)
        return f"LabNuisances({what})"


_RANGES: dict[str, tuple[float, float | None, bool]] = {
    "dot_sigma_mm": (0.0, 2.0, True), "dot_peak_fs": (0.0, 4.0, True),
    "glare_stripe_sigma_mm": (0.0, None, True), "plate_edge_sigma_mm": (0.0, None, True),
    "plate_thickness_mm": (0.0, None, True), "brass_texture_streak_mm": (0.0, None, True),
    "occluding_glare_sigma_mm": (0.0, None, True), "fiducial_sigma_mm": (0.0, 5.0, True),
    "window_ghost_ratio": (0.0, 1.0, False), "plate_mirror_ratio": (0.0, 1.0, False),
    "vignetting_corner_loss": (0.0, 0.95, False),
    "axis_tilt_deg": (-20.0, 20.0, False), "camera_roll_deg": (-20.0, 20.0, False),
    "mjpg_quality": (1.0, 100.0, False),
    "dropped_frame_rate": (0.0, 0.5, False), "duplicated_frame_rate": (0.0, 0.5, False),
    "hot_pixel_fraction": (0.0, 0.1, False), "defocus_radius_px": (0.0, 20.0, False),
    "full_well_e": (1.0, None, False),
    "occluding_glare_angle_deg": (-90.0, 90.0, False),
    "occluding_glare_height_mm": (-1e3, 1e3, False),
}

LAB_CASES: tuple[str, ...] = ("clean",) + _SWITCHES + ("all",)
"""The robustness matrix: ``'clean'``, each nuisance alone (named as its switch), ``'all'``."""


def lab_case(name: str) -> LabNuisances:
    """The nuisances of one case of the robustness matrix.

    Parameters
    ----------
    name : str
        ``'clean'``, ``'all'``, or the name of one switch of :class:`LabNuisances`
        (that nuisance alone, with its default parameters); see :data:`LAB_CASES`.

    Returns
    -------
    LabNuisances
    """
    if name == "clean":
        return LabNuisances.clean()
    if name == "all":
        return LabNuisances.all()
    if name not in _SWITCHES:
        raise ParameterError(f"lab_case: unknown case {name!r}; expected one of {', '.join(LAB_CASES)}")
    return replace(LabNuisances.clean(), **{name: True})


# ------------------------------------------------------------------------------ truth

@dataclass
class LabTruth:
    """The ground truth of one rendered run folder.

    Attributes
    ----------
    folder : Path
        The run folder.
    video_path : Path
        ``video.avi`` / ``video.mp4``, or the ``frames`` folder (png).
    t_s : ndarray, shape (F,)
        Mid-exposure time of each written frame (s, the trajectory's clock).
    exposure_start_s : ndarray, shape (F,)
        Start of each written frame's exposure (s).
    camera_frame : ndarray of int, shape (F,)
        The camera's frame counter of each written frame (0 = the camera's first frame);
        gaps are dropped frames, repeats duplicates.
    is_duplicate : ndarray of bool, shape (F,)
        The frame is a copy of the one before it (same image, same truth).
    h_mm : ndarray, shape (F, N)
        Exposure-mean height of each bead's centre above the plate's mean surface (mm).
    plate_mm : ndarray, shape (F,)
        Exposure-mean height of the plate's surface above its mean (mm).
    x_px, y_px : ndarray, shape (F, N)
        Exposure-mean image position of each bead's dot (px; pixel j spans [j-1/2, j+1/2)).
    dropped_camera_frames : ndarray of int, shape (D,)
        Camera frames taken but absent from the video.
    dropped_t_s : ndarray, shape (D,)
        Their mid-exposure times (s).
    mm_per_px : float
        The true image scale (mm per px, the same along both image axes).
    axis_tilt_deg, camera_roll_deg, column_angle_deg : float
        The cell's lean, the camera's roll, and their sum: the column axis's angle from
        the image vertical, clockwise (deg).
    origin_px : ndarray, shape (2,)
        Image position (x, y) of the plate's mean surface on the column's axis (px).
    axis_px_per_mm, across_px_per_mm : ndarray, shape (2,)
        Image displacement (px) for 1 mm up the axis, and 1 mm across it (to the right).
    fiducial_px : ndarray, shape (2,) or None
        Image position of the fiducial mark's centre; ``None`` when absent.
    fiducial_offset_mm : float or None
        Its depth below the plate's mean surface (mm), as written in experiment.toml.
    fiducial_sigma_px, dot_sigma_px : float
        Gaussian widths of the mark and of an in-focus dot at rest (px, before defocus).
    image_size_px : (int, int)
        (width, height) of the frames.
    container, fourcc : str
        'avi' / 'mp4' / 'png', and the codec written ('MJPG', 'avc1', 'mp4v', 'png').
    mjpg_quality : int or None
        The MJPG quality used (avi), else ``None``.
    fps_hz, exposure_ms, bead_diameter_mm, frequency_hz, amplitude_mm : float
        The camera's nominal rate and exposure and the run's parameters.
    mm_per_px_written, colour : bool
        Whether experiment.toml carries ``mm_per_px``; whether the frames are colour.
    nuisances : dict
        :meth:`LabNuisances.to_dict` of the nuisances rendered.
    """

    folder: Path
    video_path: Path
    t_s: np.ndarray
    exposure_start_s: np.ndarray
    camera_frame: np.ndarray
    is_duplicate: np.ndarray
    h_mm: np.ndarray
    plate_mm: np.ndarray
    x_px: np.ndarray
    y_px: np.ndarray
    dropped_camera_frames: np.ndarray
    dropped_t_s: np.ndarray
    mm_per_px: float
    axis_tilt_deg: float
    camera_roll_deg: float
    column_angle_deg: float
    origin_px: np.ndarray
    axis_px_per_mm: np.ndarray
    across_px_per_mm: np.ndarray
    fiducial_px: np.ndarray | None
    fiducial_offset_mm: float | None
    fiducial_sigma_px: float
    dot_sigma_px: float
    image_size_px: tuple[int, int]
    container: str
    fourcc: str
    mjpg_quality: int | None
    fps_hz: float
    exposure_ms: float
    bead_diameter_mm: float
    frequency_hz: float
    amplitude_mm: float
    mm_per_px_written: bool
    colour: bool
    nuisances: dict = field(default_factory=dict, repr=False)

    @property
    def frames(self) -> int:
        """Number of frames written (F)."""
        return int(self.t_s.shape[0])

    @property
    def beads(self) -> int:
        """Number of beads (N)."""
        return int(self.h_mm.shape[1])

    def _rows(self, include_duplicates: bool) -> np.ndarray:
        return np.ones(self.frames, bool) if include_duplicates else ~self.is_duplicate

    def h_cm_mm(self, *, include_duplicates: bool = False) -> float:
        """Mean over frames of the mean bead height (mm above the plate's mean surface).

        Parameters
        ----------
        include_duplicates : bool
            Count duplicated frames again (as a reader that does not detect them
            would); default: each camera frame once.
        """
        return float(self.h_mm[self._rows(include_duplicates)].mean(axis=1).mean())

    def density_per_mm(self, edges_mm: Sequence[float], *, include_duplicates: bool = False
                       ) -> np.ndarray:
        """Number density of beads per mm, averaged over the frames.

        Parameters
        ----------
        edges_mm : array_like, shape (B + 1,)
            Increasing bin edges (mm above the plate's mean surface); a bin holds
            heights in ``[left, right)``, the last one also its right edge.
        include_duplicates : bool
            As in :meth:`h_cm_mm`.

        Returns
        -------
        ndarray, shape (B,)
            Beads per mm; ``sum(density * diff(edges))`` is the mean number of beads
            within the edges (N when they span every bead).
        """
        edges = np.asarray(edges_mm, dtype=float)
        if edges.ndim != 1 or edges.size < 2 or not np.all(np.isfinite(edges)) \
                or not np.all(np.diff(edges) > 0):
            raise ParameterError(f"edges_mm: expected at least two finite, strictly increasing "
                                 f"edges (mm), got {edges_mm!r}")
        h = self.h_mm[self._rows(include_duplicates)]
        counts, _ = np.histogram(h.ravel(), bins=edges)
        return counts / (h.shape[0] * np.diff(edges))

    def to_frame(self) -> pd.DataFrame:
        """The per-frame truth as written to ``truth.parquet`` (one row per written frame)."""
        n = self.beads
        data: dict[str, Any] = {
            "video_frame": np.arange(self.frames, dtype=np.int64),
            "camera_frame": self.camera_frame.astype(np.int64),
            "t_s": self.t_s, "exposure_start_s": self.exposure_start_s,
            "is_duplicate": self.is_duplicate.astype(bool), "plate_mm": self.plate_mm,
        }
        for k in range(n):
            data[f"h{k + 1}_mm"] = self.h_mm[:, k]
        for k in range(n):
            data[f"x{k + 1}_px"] = self.x_px[:, k]
        for k in range(n):
            data[f"y{k + 1}_px"] = self.y_px[:, k]
        return pd.DataFrame(data)

    def to_json_dict(self) -> dict[str, Any]:
        """The scalar truth as written to ``truth.json``."""
        return {
            "format": _TRUTH_FORMAT, "version": _TRUTH_VERSION,
            "beads": self.beads, "bead_diameter_mm": self.bead_diameter_mm,
            "frequency_hz": self.frequency_hz, "amplitude_mm": self.amplitude_mm,
            "fps_hz": self.fps_hz, "exposure_ms": self.exposure_ms,
            "video_file": self.video_path.name, "container": self.container,
            "fourcc": self.fourcc, "mjpg_quality": self.mjpg_quality, "colour": self.colour,
            "image_width_px": int(self.image_size_px[0]), "image_height_px": int(self.image_size_px[1]),
            "video_frames": self.frames,
            "camera_frames": int(self.frames - self.is_duplicate.sum() + self.dropped_camera_frames.size),
            "dropped_camera_frames": self.dropped_camera_frames.astype(int).tolist(),
            "dropped_t_s": self.dropped_t_s.tolist(),
            "duplicated_camera_frames": self.camera_frame[self.is_duplicate].astype(int).tolist(),
            "mm_per_px": self.mm_per_px, "mm_per_px_written": self.mm_per_px_written,
            "axis_tilt_deg": self.axis_tilt_deg, "camera_roll_deg": self.camera_roll_deg,
            "column_angle_deg": self.column_angle_deg,
            "origin_px": self.origin_px.tolist(), "axis_px_per_mm": self.axis_px_per_mm.tolist(),
            "across_px_per_mm": self.across_px_per_mm.tolist(),
            "fiducial_px": None if self.fiducial_px is None else self.fiducial_px.tolist(),
            "fiducial_offset_mm": self.fiducial_offset_mm,
            "fiducial_sigma_px": self.fiducial_sigma_px, "dot_sigma_px": self.dot_sigma_px,
            "nuisances": self.nuisances,
            "columns": _COLUMN_DOC,
        }

    def summary(self) -> str:
        """A few lines describing the rendered run."""
        on = [k for k in _SWITCHES if self.nuisances.get(k)]
        fid = ("absent" if self.fiducial_px is None else
               f"{self.fiducial_offset_mm:g} mm below the plate at "
               f"({self.fiducial_px[0]:.2f}, {self.fiducial_px[1]:.2f}) px")
        return "\n".join([
            f"beadcol lab rendering: {self.folder}",
            f"  video       {self.video_path.name} ({self.fourcc}"
            + (f", quality {self.mjpg_quality}" if self.mjpg_quality is not None else "")
            + f"), {self.image_size_px[0]}x{self.image_size_px[1]} px, "
            + ("colour" if self.colour else "grey"),
            f"  frames      {self.frames} written at {self.fps_hz:g} fps nominal, exposure "
            f"{self.exposure_ms:g} ms; dropped {self.dropped_camera_frames.size}, "
            f"duplicated {int(self.is_duplicate.sum())}",
            f"  geometry    {self.mm_per_px:.6g} mm/px ("
            + ("in" if self.mm_per_px_written else "not in") + " experiment.toml), column axis "
            f"{self.column_angle_deg:+.3f} deg (tilt {self.axis_tilt_deg:+.3f}, roll "
            f"{self.camera_roll_deg:+.3f})",
            f"  fiducial    {fid}",
            f"  column      N={self.beads}, d={self.bead_diameter_mm:g} mm, f={self.frequency_hz:g} Hz, "
            f"A={self.amplitude_mm:g} mm; h_cm={self.h_cm_mm():.4g} mm over the frames",
            f"  nuisances   {', '.join(on) if on else 'none (clean)'}",
        ])

    def __repr__(self) -> str:
        return (f"<LabTruth {self.folder.name}: {self.frames} frames, N={self.beads}, "
                f"{self.fourcc}, {self.mm_per_px:.4g} mm/px, axis {self.column_angle_deg:+.2f} deg, "
                f"dropped {self.dropped_camera_frames.size}, duplicated {int(self.is_duplicate.sum())}>")


_COLUMN_DOC = {
    "video_frame": "index of the frame in the video (0-based)",
    "camera_frame": "the camera's frame counter (gaps: dropped frames; repeats: duplicates)",
    "t_s": "mid-exposure time (s, the trajectory's clock)",
    "exposure_start_s": "start of the exposure (s)",
    "is_duplicate": "the frame repeats the one before it",
    "plate_mm": "exposure-mean plate surface height above its mean (mm)",
    "hK_mm": "exposure-mean height of bead K's centre above the plate's mean surface (mm)",
    "xK_px, yK_px": "exposure-mean image position of bead K's dot (px, pixel j spans [j-1/2, j+1/2))",
}


def read_lab_truth(folder: str | os.PathLike) -> LabTruth:
    """Read the truth of a run folder written by :func:`render_lab_run`.

    Raises
    ------
    InputError
        ``truth.json`` or ``truth.parquet`` missing, of another format, or inconsistent.
    """
    folder = Path(folder)
    jpath, tpath = folder / "truth.json", folder / "truth.parquet"
    if not jpath.is_file():
        raise InputError(f"{jpath}: missing; not a folder written by render_lab_run")
    import json
    try:
        meta = json.loads(jpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{jpath}: not valid JSON ({exc})") from None
    if meta.get("format") != _TRUTH_FORMAT:
        raise InputError(f"{jpath}: 'format' must be {_TRUTH_FORMAT!r}, got {meta.get('format')!r}")
    df, _ = read_table(tpath)
    n = int(meta["beads"])
    need = ["camera_frame", "t_s", "exposure_start_s", "is_duplicate", "plate_mm"] + \
        [f"{c}{k + 1}_{u}" for c, u in (("h", "mm"), ("x", "px"), ("y", "px")) for k in range(n)]
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise InputError(f"{tpath}: missing columns {missing}")
    if len(df) != int(meta["video_frames"]):
        raise InputError(f"{tpath}: {len(df)} rows, but truth.json says video_frames = "
                         f"{meta['video_frames']}")
    fid = meta.get("fiducial_px")

    def cols(c, u):
        return df[[f"{c}{k + 1}_{u}" for k in range(n)]].to_numpy(float)

    name = meta["video_file"]
    return LabTruth(
        folder=folder, video_path=folder / name, t_s=df["t_s"].to_numpy(float),
        exposure_start_s=df["exposure_start_s"].to_numpy(float),
        camera_frame=df["camera_frame"].to_numpy(np.int64),
        is_duplicate=df["is_duplicate"].to_numpy(bool), h_mm=cols("h", "mm"),
        plate_mm=df["plate_mm"].to_numpy(float), x_px=cols("x", "px"), y_px=cols("y", "px"),
        dropped_camera_frames=np.asarray(meta["dropped_camera_frames"], np.int64),
        dropped_t_s=np.asarray(meta["dropped_t_s"], float),
        mm_per_px=float(meta["mm_per_px"]), axis_tilt_deg=float(meta["axis_tilt_deg"]),
        camera_roll_deg=float(meta["camera_roll_deg"]),
        column_angle_deg=float(meta["column_angle_deg"]),
        origin_px=np.asarray(meta["origin_px"], float),
        axis_px_per_mm=np.asarray(meta["axis_px_per_mm"], float),
        across_px_per_mm=np.asarray(meta["across_px_per_mm"], float),
        fiducial_px=None if fid is None else np.asarray(fid, float),
        fiducial_offset_mm=meta["fiducial_offset_mm"],
        fiducial_sigma_px=float(meta["fiducial_sigma_px"]), dot_sigma_px=float(meta["dot_sigma_px"]),
        image_size_px=(int(meta["image_width_px"]), int(meta["image_height_px"])),
        container=meta["container"], fourcc=meta["fourcc"], mjpg_quality=meta["mjpg_quality"],
        fps_hz=float(meta["fps_hz"]), exposure_ms=float(meta["exposure_ms"]),
        bead_diameter_mm=float(meta["bead_diameter_mm"]), frequency_hz=float(meta["frequency_hz"]),
        amplitude_mm=float(meta["amplitude_mm"]), mm_per_px_written=bool(meta["mm_per_px_written"]),
        colour=bool(meta["colour"]), nuisances=meta.get("nuisances", {}))


# --------------------------------------------------------------------------- geometry

@dataclass(frozen=True)
class _Geometry:
    """Affine map from cell coordinates (u, v) in mm to image pixels (x, y)."""

    matrix: np.ndarray      # (2, 2): pixel displacement per mm of (u, v)
    offset: np.ndarray      # (2,): image position of (u, v) = (0, 0)
    width_px: int
    height_px: int

    def to_px(self, u_mm, v_mm) -> tuple[np.ndarray, np.ndarray]:
        u = np.asarray(u_mm, float)
        v = np.asarray(v_mm, float)
        m, b = self.matrix, self.offset
        return m[0, 0] * u + m[0, 1] * v + b[0], m[1, 0] * u + m[1, 1] * v + b[1]

    def pixel_cell_coords(self) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) in mm of every pixel centre, each shape (H, W)."""
        inv = np.linalg.inv(self.matrix)
        y, x = np.mgrid[0:self.height_px, 0:self.width_px].astype(float)
        dx, dy = x - self.offset[0], y - self.offset[1]
        return inv[0, 0] * dx + inv[0, 1] * dy, inv[1, 0] * dx + inv[1, 1] * dy


def _make_geometry(mm_per_px: float, width_px: int, v_top_mm: float, v_bottom_mm: float,
                   tilt_deg: float, roll_deg: float) -> _Geometry:
    height = int(math.ceil((v_top_mm - v_bottom_mm) / mm_per_px / 16.0) * 16)
    th, ph = math.radians(tilt_deg), math.radians(roll_deg)
    m_tilt = np.array([[math.cos(th), math.sin(th)], [math.sin(th), -math.cos(th)]]) / mm_per_px
    rot = np.array([[math.cos(ph), -math.sin(ph)], [math.sin(ph), math.cos(ph)]])
    centre = np.array([(width_px - 1) / 2.0, (height - 1) / 2.0])
    origin = np.array([(width_px - 1) / 2.0, v_top_mm / mm_per_px - 0.5])
    return _Geometry(matrix=rot @ m_tilt, offset=centre + rot @ (origin - centre),
                     width_px=int(width_px), height_px=height)


# -------------------------------------------------------------------------- rendering

def _soft_step(d_px: np.ndarray) -> np.ndarray:
    """0 -> 1 as the signed distance ``d_px`` (px) crosses 0 (a pixel-wide edge)."""
    return 0.5 * special.erfc(-np.asarray(d_px) / (math.sqrt(2.0) * _EDGE_PX))


def _bin_profile(lo_px: int, hi_px: int, centres_px: np.ndarray, sigma_px: float) -> np.ndarray:
    """Pixel-integrated unit Gaussians: shape (K, hi - lo) for K centres, pixels lo..hi-1."""
    edges = np.arange(lo_px, hi_px + 1, dtype=float) - 0.5
    c = special.erf((edges[None, :] - centres_px[:, None]) / (math.sqrt(2.0) * sigma_px))
    return 0.5 * np.diff(c, axis=1)


def _add_gaussians(layer: np.ndarray, x_px: np.ndarray, y_px: np.ndarray, sigma_px: float,
                   flux: np.ndarray) -> None:
    """Add the mean over K sub-samples of Gaussian spots (``flux[k]`` each) into ``layer``."""
    flux = np.broadcast_to(np.asarray(flux, float), x_px.shape)
    if not np.any(flux > 0):
        return
    reach = 5.0 * sigma_px + 2.0
    h, w = layer.shape
    x0, x1 = max(int(math.floor(x_px.min() - reach)), 0), min(int(math.ceil(x_px.max() + reach)) + 1, w)
    y0, y1 = max(int(math.floor(y_px.min() - reach)), 0), min(int(math.ceil(y_px.max() + reach)) + 1, h)
    if x0 >= x1 or y0 >= y1:
        return
    gx = _bin_profile(x0, x1, x_px, sigma_px)
    gy = _bin_profile(y0, y1, y_px, sigma_px)
    layer[y0:y1, x0:x1] += (gy * (flux / x_px.size)[:, None]).T @ gx


def _body_patch(h: int, w: int, x_px: np.ndarray, y_px: np.ndarray, radius_px: float,
                centre_fs: float, rim_fs: float):
    """Exposure-mean coverage and radiance of one bead body (a disc) along its path.

    ``x_px, y_px`` (K,) are the sub-sampled centres; the body's soft edge needs steps of
    half a pixel only, so the path is resampled to that.  Returns
    ``(y0, y1, x0, x1, coverage, radiance)`` or ``None`` when off the image.
    """
    reach = radius_px + 2.0
    x0, x1 = max(int(math.floor(x_px.min() - reach)), 0), min(int(math.ceil(x_px.max() + reach)) + 1, w)
    y0, y1 = max(int(math.floor(y_px.min() - reach)), 0), min(int(math.ceil(y_px.max() + reach)) + 1, h)
    if x0 >= x1 or y0 >= y1:
        return None
    k = x_px.size
    span = float(np.hypot(np.ptp(x_px), np.ptp(y_px)))
    m = min(k, max(1, int(math.ceil(span / 0.5))))
    if m < k:
        q = (np.arange(m) + 0.5) * k / m - 0.5
        x_px, y_px = np.interp(q, np.arange(k), x_px), np.interp(q, np.arange(k), y_px)
    yy = np.arange(y0, y1, dtype=np.float32)[None, :, None]
    xx = np.arange(x0, x1, dtype=np.float32)[None, None, :]
    r = np.sqrt((xx - x_px.astype(np.float32)[:, None, None]) ** 2
                + (yy - y_px.astype(np.float32)[:, None, None]) ** 2)
    a = np.clip(radius_px + 0.5 - r, 0.0, 1.0)
    rho6 = np.minimum(r / radius_px, 1.0) ** 6
    cov = a.mean(axis=0)
    rad = (a * (centre_fs + (rim_fs - centre_fs) * rho6)).mean(axis=0)
    return y0, y1, x0, x1, cov, rad


_POISSON_EXACT_E = 30.0


def _shot_noise(electrons: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Poisson draws of the photo-electron counts ``electrons`` (any shape).

    Means above 30 e- are drawn from the normal distribution of the same mean and
    variance (the Poisson's skewness there is below 0.2, and the 8-bit quantisation
    step is already larger than its effect); smaller means are drawn exactly.
    """
    e = np.asarray(electrons, dtype=np.float32)
    out = e + np.sqrt(e) * rng.standard_normal(e.shape, dtype=np.float32)
    low = e < _POISSON_EXACT_E
    if low.any():
        out[low] = rng.poisson(e[low])
    return out


def _disc_kernel(radius_px: float) -> np.ndarray:
    """Normalised pillbox (defocus) kernel, anti-aliased by 8x8 super-sampling."""
    n = int(math.ceil(radius_px)) + 1
    s = (np.arange(8) + 0.5) / 8.0 - 0.5
    yy, xx = np.mgrid[-n:n + 1, -n:n + 1].astype(float)
    k = np.zeros(yy.shape)
    for dy in s:
        for dx in s:
            k += np.hypot(xx + dx, yy + dy) <= radius_px
    return k / k.sum()


@dataclass
class _Scene:
    """Everything fixed for the run: geometry, static layers, sensor defects."""

    geo: _Geometry
    u_mm: np.ndarray
    v_mm: np.ndarray
    groove_mask: np.ndarray
    brass: np.ndarray          # static radiance behind the window, brass-tinted (H, W)
    light: np.ndarray          # static radiance behind the window, light-tinted (H, W)
    front: np.ndarray          # static radiance on the window (never occluded) (H, W)
    vignette: np.ndarray       # (H, W) relative transmission
    hot_fs: np.ndarray         # (H, W) dark signal of hot pixels (fraction of full scale)
    dot_sigma_px: float
    dot_flux: float
    plate_rows: tuple[int, int]


def _brushed_texture(u: np.ndarray, v: np.ndarray, mm_per_px: float, streak_mm: float,
                     rng: np.random.Generator) -> np.ndarray:
    """Zero-mean, unit-variance brushed texture sampled at cell coordinates (u, v)."""
    pitch = mm_per_px
    u0, v0 = u.min() - 1.0, v.min() - 1.0
    nu = int(math.ceil((u.max() + 1.0 - u0) / pitch)) + 1
    nv = int(math.ceil((v.max() + 1.0 - v0) / pitch)) + 1
    grid = rng.standard_normal((nv, nu))
    grid = ndimage.gaussian_filter(grid, sigma=(0.6, streak_mm / pitch), mode="wrap")
    grid = (grid - grid.mean()) / grid.std()
    tex = ndimage.map_coordinates(grid, [(v - v0) / pitch, (u - u0) / pitch], order=1, mode="nearest")
    # slow unevenness of the polish, 1/3 of the streaks' amplitude over ~1 cm (1-mm grid)
    cu, cv = int(math.ceil((u.max() + 1.0 - u0))) + 1, int(math.ceil((v.max() + 1.0 - v0))) + 1
    slow = ndimage.gaussian_filter(rng.standard_normal((cv, cu)), sigma=10.0, mode="wrap")
    slow = ndimage.map_coordinates(slow / max(slow.std(), 1e-12), [v - v0, u - u0], order=1,
                                   mode="nearest")
    tex = tex + 0.33 * slow
    tex = (tex - tex.mean()) / tex.std()
    return tex


def _build_scene(geo: _Geometry, nz: LabNuisances, *, beads: int, bead_diameter_mm: float,
                 amplitude_mm: float, fiducial_uv_mm: tuple[float, float] | None,
                 fiducial_sigma_mm: float, mm_per_px: float, plate_min_mm: float,
                 plate_max_mm: float, rng: np.random.Generator) -> _Scene:
    h, w = geo.height_px, geo.width_px
    u, v = geo.pixel_cell_coords()
    groove = _soft_step((_HALF_GROOVE_MM - np.abs(u)) / mm_per_px)
    brass = np.zeros((h, w))
    light = np.zeros((h, w))
    front = np.zeros((h, w))
    if nz.groove or nz.brass_texture:
        brass[:] = nz.brass_level_fs
        if nz.groove:
            brass = brass * (1.0 - groove) + nz.groove_level_fs * groove
        if nz.brass_texture:
            tex = _brushed_texture(u, v, mm_per_px, nz.brass_texture_streak_mm, rng)
            brass *= np.clip(1.0 + nz.brass_texture_contrast * tex, 0.0, None)
    if nz.glare_stripe:
        uc = _HALF_GROOVE_MM + nz.glare_stripe_offset_mm
        light += (nz.glare_stripe_level_fs * np.exp(-0.5 * ((u - uc) / nz.glare_stripe_sigma_mm) ** 2)
                  * (1.0 + 0.25 * np.cos(2.0 * math.pi * v / 23.0)))
    if nz.plate_edge:
        v_base = -amplitude_mm - nz.plate_thickness_mm - nz.cell_base_gap_mm
        below = _soft_step((v_base - v) / mm_per_px)
        brass *= 1.0 - below
        light = light * (1.0 - below) + nz.cell_base_level_fs * below
        sig = math.hypot(0.1, mm_per_px / math.sqrt(12.0))
        light += nz.cell_base_edge_level_fs * np.exp(-0.5 * ((v - v_base) / sig) ** 2)
    if nz.occluding_glare:
        vc = (nz.occluding_glare_height_mm if nz.occluding_glare_height_mm is not None
              else beads * bead_diameter_mm / 2.0)
        a = math.radians(nz.occluding_glare_angle_deg)
        d = -u * math.sin(a) + (v - vc) * math.cos(a)
        front += nz.occluding_glare_level_fs * np.exp(-0.5 * (d / nz.occluding_glare_sigma_mm) ** 2)
    dot_sigma_px = nz.dot_sigma_mm / mm_per_px
    if fiducial_uv_mm is not None:
        fx, fy = geo.to_px(*fiducial_uv_mm)
        fs_px = fiducial_sigma_mm / mm_per_px
        _add_gaussians(light, np.array([float(fx)]), np.array([float(fy)]), fs_px,
                       np.array([nz.dot_peak_fs * 2.0 * math.pi * fs_px ** 2]))
    if nz.vignetting:
        yy, xx = np.mgrid[0:h, 0:w].astype(float)
        r2 = (xx - (w - 1) / 2.0) ** 2 + (yy - (h - 1) / 2.0) ** 2
        r2 /= ((w - 1) / 2.0) ** 2 + ((h - 1) / 2.0) ** 2
        a = (1.0 - nz.vignetting_corner_loss) ** -0.5 - 1.0
        vignette = (1.0 + a * r2) ** -2
    else:
        vignette = np.ones((h, w))
    hot = np.zeros((h, w))
    if nz.hot_pixels and nz.hot_pixel_fraction > 0:
        n_hot = max(1, int(round(nz.hot_pixel_fraction * h * w)))
        idx = rng.choice(h * w, size=n_hot, replace=False)
        hot.flat[idx] = np.minimum(rng.exponential(nz.hot_pixel_mean_level_fs, n_hot), 1.0)
    # rows the plate can reach (its edge and body), with the groove's width and the rotation
    vs = np.array([plate_max_mm + 1.0, plate_min_mm - nz.plate_thickness_mm - 1.0])
    corners_y = [geo.to_px(uu, vv)[1] for uu in (-_HALF_GROOVE_MM - 1, _HALF_GROOVE_MM + 1) for vv in vs]
    r0 = max(int(math.floor(min(corners_y))) - 2, 0)
    r1 = min(int(math.ceil(max(corners_y))) + 3, h)
    f32 = np.float32
    return _Scene(geo=geo, u_mm=u.astype(f32), v_mm=v.astype(f32), groove_mask=groove.astype(f32),
                  brass=brass.astype(f32), light=light.astype(f32), front=front.astype(f32),
                  vignette=vignette.astype(f32), hot_fs=hot.astype(f32), dot_sigma_px=dot_sigma_px,
                  dot_flux=nz.dot_peak_fs * 2.0 * math.pi * dot_sigma_px ** 2,
                  plate_rows=(r0, r1))


def _interp_rows(t_s: np.ndarray, values: np.ndarray, tau_s: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``values`` (T, ...) at times ``tau_s`` (K,) -> (K, ...)."""
    i = np.clip(np.searchsorted(t_s, tau_s, side="right"), 1, t_s.size - 1)
    w = (tau_s - t_s[i - 1]) / (t_s[i] - t_s[i - 1])
    w = w.reshape((-1,) + (1,) * (values.ndim - 1))
    return values[i - 1] * (1.0 - w) + values[i] * w


def _subsample_times(start_s: float, exposure_s: float, t_s: np.ndarray, z_mm: np.ndarray,
                     plate_mm: np.ndarray, px_per_mm: float, blur: bool) -> np.ndarray:
    """Mid-point times of the exposure's sub-samples: no object moves more than 0.2 px
    between two of them (path length along the trajectory, bounces included)."""
    if not blur:
        return np.array([start_s + exposure_s / 2.0])
    inside = (t_s > start_s) & (t_s < start_s + exposure_s)
    tt = np.concatenate([[start_s], t_s[inside], [start_s + exposure_s]])
    path = np.column_stack([_interp_rows(t_s, z_mm, tt), _interp_rows(t_s, plate_mm, tt)])
    length_px = float(np.abs(np.diff(path, axis=0)).sum(axis=0).max()) * px_per_mm
    k = int(min(max(math.ceil(length_px / _MAX_SUBSTEP_PX), 1), _MAX_SUBSAMPLES))
    return start_s + (np.arange(k) + 0.5) * exposure_s / k


def _render_frame(scene: _Scene, nz: LabNuisances, z_k_mm: np.ndarray, plate_k_mm: np.ndarray,
                  *, bead_diameter_mm: float, mm_per_px: float, defocus_kernel: np.ndarray | None,
                  rng: np.random.Generator) -> np.ndarray:
    """One frame from the sub-sampled bead heights (K, N) and plate heights (K,).

    Returns a uint8 image, shape (H, W, 3) BGR in colour, (H, W) in grey.
    """
    geo = scene.geo
    h, w = geo.height_px, geo.width_px
    brass = scene.brass.copy()
    light = scene.light.copy()
    front = scene.front.copy()
    n_sub, n_beads = z_k_mm.shape

    if nz.plate_edge:
        r0, r1 = scene.plate_rows
        if r1 > r0:
            # the plate's look depends on v - z_p only: its exposure mean on a fine 1-D grid
            v = scene.v_mm[r0:r1]
            g = scene.groove_mask[r0:r1]
            grid = np.arange(v.min() - mm_per_px, v.max() + mm_per_px, mm_per_px / 20.0)
            d = grid[None, :] - plate_k_mm[:, None]
            sig = math.hypot(nz.plate_edge_sigma_mm, mm_per_px / math.sqrt(12.0))
            cov = (_soft_step(-d / mm_per_px) * _soft_step((d + nz.plate_thickness_mm) / mm_per_px)
                   ).mean(axis=0)
            edge = np.exp(-0.5 * (d / sig) ** 2).mean(axis=0)
            cov = np.interp(v, grid, cov) * g
            edge = np.interp(v, grid, edge) * g
            brass[r0:r1] *= 1.0 - cov
            light[r0:r1] = light[r0:r1] * (1.0 - cov) + nz.plate_body_level_fs * cov \
                + nz.plate_edge_level_fs * edge

    xk, yk = geo.to_px(np.zeros_like(z_k_mm), z_k_mm)         # (K, N) dot positions
    if nz.bead_bodies:
        radius_px = bead_diameter_mm / 2.0 / mm_per_px
        cov_all = np.zeros((h, w), np.float32)
        rad_all = np.zeros((h, w), np.float32)
        for b in range(n_beads):
            p = _body_patch(h, w, xk[:, b], yk[:, b], radius_px, nz.bead_body_centre_level_fs,
                            nz.bead_body_rim_level_fs)
            if p is None:
                continue
            y0, y1, x0, x1, cov, rad = p
            cov_all[y0:y1, x0:x1] += cov
            rad_all[y0:y1, x0:x1] += rad
        over = np.maximum(cov_all, 1.0)              # overlapping soft edges of touching bodies
        cov_all = cov_all / over
        brass = brass * (1.0 - cov_all) + rad_all / over
        light *= 1.0 - cov_all

    for b in range(n_beads):
        _add_gaussians(light, xk[:, b], yk[:, b], scene.dot_sigma_px, np.array([scene.dot_flux]))
    if nz.reflections:
        du, dv = nz.window_ghost_offset_mm
        gx, gy = geo.to_px(np.full_like(z_k_mm, du), z_k_mm + dv)
        for b in range(n_beads):
            _add_gaussians(front, gx[:, b], gy[:, b], scene.dot_sigma_px,
                           np.array([scene.dot_flux * nz.window_ghost_ratio]))
        height = z_k_mm - plate_k_mm[:, None]               # dot above the plate surface
        weight = nz.plate_mirror_ratio * _soft_step((nz.plate_mirror_range_mm - height) / mm_per_px)
        mx, my = geo.to_px(np.zeros_like(z_k_mm), 2.0 * plate_k_mm[:, None] - z_k_mm)
        for b in range(n_beads):
            if np.any(weight[:, b] > 1e-6):
                _add_gaussians(light, mx[:, b], my[:, b], scene.dot_sigma_px,
                               scene.dot_flux * weight[:, b])

    light += front
    if defocus_kernel is not None:
        brass = cv2.filter2D(brass, -1, defocus_kernel, borderType=cv2.BORDER_REFLECT)
        light = cv2.filter2D(light, -1, defocus_kernel, borderType=cv2.BORDER_REFLECT)
    brass *= scene.vignette
    light *= scene.vignette
    if nz.colour:
        lt = np.asarray(nz.light_tint_bgr, np.float32)
        bt = np.asarray(nz.brass_tint_bgr, np.float32) * lt
        fs = brass[:, :, None] * bt[None, None, :] + light[:, :, None] * lt[None, None, :]
        hot = scene.hot_fs[:, :, None]
    else:
        fs = brass + light
        hot = scene.hot_fs
    fs = np.clip(fs, 0.0, None)
    if nz.shot_noise:
        fs = _shot_noise(fs * nz.full_well_e, rng) / nz.full_well_e
    dn = (fs + hot) * FULL_SCALE_DN
    if nz.read_noise:
        dn += nz.black_level_dn
        dn += nz.read_noise_dn * rng.standard_normal(dn.shape, dtype=np.float32)
    return np.clip(np.rint(dn), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------- writing

class _Writer:
    """Writes frames into a temporary run folder as avi (MJPG), mp4 or png files."""

    def __init__(self, folder: Path, container: str, size: tuple[int, int], fps_hz: float,
                 colour: bool, quality: int):
        self.container, self.count, self.colour = container, 0, colour
        self.quality = None
        if container == "png":
            self.path = folder / "frames"
            self.path.mkdir()
            self.fourcc = "png"
            self._w = None
            return
        if container == "avi":
            self.path = folder / "video.avi"
            # grey frames go in as three equal channels: OpenCV's single-channel MJPEG
            # encoder fails on sharp bright edges ("put_bits" assertion, OpenCV 5.1)
            w = cv2.VideoWriter(str(self.path), cv2.CAP_OPENCV_MJPEG, cv2.VideoWriter_fourcc(*"MJPG"),
                                float(fps_hz), size, True)
            if not w.isOpened():
                raise ParameterError("container='avi': OpenCV cannot open its MJPG writer here")
            w.set(cv2.VIDEOWRITER_PROP_QUALITY, float(quality))
            self.fourcc, self.quality = "MJPG", int(quality)
        else:
            self.path = folder / "video.mp4"
            w = None
            for code in _mp4_codecs():
                w = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*code), float(fps_hz),
                                    size, True)
                if w.isOpened():
                    self.fourcc = code
                    break
                w.release()
                w = None
            if w is None:
                raise ParameterError("container='mp4': OpenCV can write neither 'avc1' nor 'mp4v' here")
        self._w = w

    def write(self, img: np.ndarray) -> None:
        if self._w is None:
            cv2.imwrite(str(self.path / f"{self.count:06d}.png"), img)
        else:
            if img.ndim == 2:
                img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
            self._w.write(img)
        self.count += 1

    def close(self) -> None:
        if self._w is not None:
            self._w.release()
            self._w = None


_MP4_CACHE: list[str] = []


def _mp4_codecs() -> list[str]:
    """'avc1' (H.264) first if this OpenCV can encode it, then 'mp4v' (MPEG-4 Part 2)."""
    if not _MP4_CACHE:
        probe = Path(tempfile.mkdtemp(prefix="beadcol-mp4probe-"))
        try:
            w = cv2.VideoWriter(str(probe / "p.mp4"), cv2.VideoWriter_fourcc(*"avc1"), 25.0,
                                (64, 64), True)
            ok = w.isOpened()
            w.release()
        finally:
            shutil.rmtree(probe, ignore_errors=True)
        _MP4_CACHE.extend(["avc1", "mp4v"] if ok else ["mp4v"])
    return list(_MP4_CACHE)


def _count_video_frames(path: Path) -> int:
    """Frames OpenCV decodes from ``path`` (a video) or PNG files in it (a folder)."""
    if path.is_dir():
        return len(list(path.glob("*.png")))
    cap = cv2.VideoCapture(str(path))
    n = 0
    try:
        while cap.grab():
            n += 1
    finally:
        cap.release()
    return n


def _frame_events(n_camera: int, p_drop: float, p_dup: float, drop: bool, dup: bool,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Which camera frames are dropped, and which written ones duplicated (bool, (n_camera,))."""
    dropped = np.zeros(n_camera, bool)
    duplicated = np.zeros(n_camera, bool)
    if drop and p_drop > 0:
        dropped = rng.random(n_camera) < p_drop
        if not dropped.any() and n_camera >= 3:
            dropped[rng.integers(1, n_camera - 1)] = True
    if dup and p_dup > 0:
        duplicated = (rng.random(n_camera) < p_dup) & ~dropped
        if not duplicated.any() and n_camera >= 3:
            cand = np.flatnonzero(~dropped)
            duplicated[rng.choice(cand)] = True
    return dropped, duplicated


# ------------------------------------------------------------------------- public API

def render_lab_run(folder: str | os.PathLike, t_s, z_m, plate_z_m, *, bead_diameter_mm: float,
                   frequency_hz: float, amplitude_mm: float, fps_hz: float = 50.0,
                   exposure_ms: float = 1.0, nuisances: LabNuisances | None = None,
                   write_mm_per_px: bool = True, fiducial: bool = True, container: str = "avi",
                   rng: np.random.Generator, mm_per_px: float = 0.1, width_px: int = 160,
                   fiducial_offset_mm: float = 5.0, overwrite: bool = False,
                   progress: bool = True) -> LabTruth:
    """Render a lab recording of a bead column into a new run folder, with its truth.

    Parameters
    ----------
    folder : path
        The run folder to create.  It must not exist, be empty, or (with ``overwrite``)
        hold an earlier rendering (a ``truth.json``); a folder holding anything else is
        never touched.  Everything is written into a temporary sibling folder and
        renamed at the end: an error or Ctrl-C leaves no partial folder.
    t_s : array_like, shape (T,)
        Strictly increasing sample times of the trajectory (s); dense (e.g. 5 kHz) so
        that the exposure windows are resolved.
    z_m : array_like, shape (T, N)
        Bead-centre heights above the plate's mean surface (m), bead 1 lowest.
    plate_z_m : array_like, shape (T,)
        The plate surface's height above its mean (m).
    bead_diameter_mm, frequency_hz, amplitude_mm : float
        The column's bead diameter and the drive (written to experiment.toml).
    fps_hz : float
        The camera's frame rate (its frames start at a random phase of the trajectory).
    exposure_ms : float
        Exposure time of each frame (ms), shorter than the frame interval.
    nuisances : LabNuisances or None
        ``None``: :meth:`LabNuisances.all`.
    write_mm_per_px : bool
        Write the true scale as ``camera.mm_per_px`` into experiment.toml.
    fiducial : bool
        Draw the fiducial mark (on the brass face 3 mm left of the groove's centre line,
        ``fiducial_offset_mm`` below the plate's mean surface) and write
        ``camera.fiducial_offset_mm``.
    container : {'avi', 'mp4', 'png'}
        ``video.avi`` (MJPG), ``video.mp4`` (H.264 'avc1' where this OpenCV can encode
        it, else MPEG-4 'mp4v'), or lossless ``frames/000000.png`` ...
    rng : numpy.random.Generator
        All random draws (camera phase, texture, hot pixels, drops, noise).
    mm_per_px : float
        The image scale (mm per px).
    width_px : int
        Frame width (px); the height follows from the trajectory's range.
    fiducial_offset_mm : float
        Depth of the fiducial mark below the plate's mean surface (mm).
    overwrite : bool
        Replace an earlier rendering in ``folder``.
    progress : bool
        Show a tqdm progress bar over the frames.

    Returns
    -------
    LabTruth
        The truth, also written as ``folder/truth.json`` and ``folder/truth.parquet``.

    Raises
    ------
    ParameterError
        An argument out of range or of the wrong shape (named), or ``folder`` not empty.
    """
    folder = Path(folder)
    nz = LabNuisances.all() if nuisances is None else nuisances
    if not isinstance(nz, LabNuisances):
        raise ParameterError(f"nuisances: expected a LabNuisances or None, got {type(nz).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise ParameterError(f"rng: expected a numpy.random.Generator "
                             f"(numpy.random.default_rng(seed)), got {type(rng).__name__}")
    if container not in _CONTAINERS:
        raise ParameterError(f"container: expected one of {', '.join(map(repr, _CONTAINERS))}, "
                             f"got {container!r}")
    d_mm = check_finite("bead_diameter_mm", bead_diameter_mm, lo=0.0, lo_open=True, unit="mm")
    f_hz = check_finite("frequency_hz", frequency_hz, lo=0.0, lo_open=True, unit="Hz")
    a_mm = check_finite("amplitude_mm", amplitude_mm, lo=0.0, unit="mm")
    fps = check_finite("fps_hz", fps_hz, lo=0.0, lo_open=True, unit="Hz")
    exp_ms = check_finite("exposure_ms", exposure_ms, lo=0.0, hi=1e3 / fps, lo_open=True,
                          hi_open=True, unit="ms")
    s = check_finite("mm_per_px", mm_per_px, lo=0.0, lo_open=True, unit="mm/px")
    fid_off = check_finite("fiducial_offset_mm", fiducial_offset_mm, lo=0.0, unit="mm")
    if isinstance(width_px, bool) or not isinstance(width_px, (int, np.integer)) or width_px < 16:
        raise ParameterError(f"width_px: expected an integer >= 16, got {width_px!r}")
    t = np.asarray(t_s, dtype=float)
    z = np.asarray(z_m, dtype=float)
    zp = np.asarray(plate_z_m, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ParameterError(f"t_s: expected shape (T,) with T >= 2, got shape {t.shape}")
    if z.ndim == 1:
        z = z[:, None]
    if z.ndim != 2 or z.shape[0] != t.size or z.shape[1] < 1:
        raise ParameterError(f"z_m: expected shape (T, N) = ({t.size}, N), got shape {z.shape}")
    if zp.shape != t.shape:
        raise ParameterError(f"plate_z_m: expected shape ({t.size},), got shape {zp.shape}")
    for name, arr in (("t_s", t), ("z_m", z), ("plate_z_m", zp)):
        bad = np.flatnonzero(~np.isfinite(arr).reshape(arr.shape[0], -1).all(axis=1))
        if bad.size:
            raise ParameterError(f"{name}: expected finite values, sample {bad[0]} is not")
    if not np.all(np.diff(t) > 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise ParameterError(f"t_s: expected strictly increasing times, t_s[{i + 1}] = {t[i + 1]!r} "
                             f"<= t_s[{i}] = {t[i]!r}")
    _check_target(folder, overwrite)

    z_mm, plate_mm = z * 1e3, zp * 1e3
    n_beads = z.shape[1]
    period_s, exp_s = 1.0 / fps, exp_ms * 1e-3
    first_s = t[0] + rng.uniform(0.0, period_s)
    n_cam = int(math.floor((t[-1] - exp_s - first_s) / period_s + 1e-9)) + 1
    if n_cam < 1:
        raise ParameterError(f"t_s: the trajectory spans {t[-1] - t[0]:.4g} s, too short for one "
                             f"frame at {fps:g} fps (needs about {period_s + exp_s:.4g} s)")
    starts = first_s + np.arange(n_cam) * period_s
    dropped, duplicated = _frame_events(n_cam, nz.dropped_frame_rate, nz.duplicated_frame_rate,
                                        nz.dropped_frames, nz.duplicated_frames, rng)

    tilt = nz.axis_tilt_deg if nz.axis_tilt else 0.0
    roll = nz.camera_roll_deg if nz.camera_roll else 0.0
    fid_sigma_mm = nz.fiducial_sigma_mm if nz.fiducial_size else nz.dot_sigma_mm
    v_top = float(z_mm.max()) + d_mm / 2.0 + _TOP_MARGIN_MM
    v_base = -a_mm - nz.plate_thickness_mm - nz.cell_base_gap_mm
    v_bottom = min(v_base, -fid_off - 3.0 * fid_sigma_mm, float(plate_mm.min()) - nz.plate_thickness_mm,
                   float(z_mm.min()) - d_mm / 2.0) - _BOTTOM_MARGIN_MM
    geo = _make_geometry(s, int(width_px), v_top, v_bottom, tilt, roll)
    xs, _ = geo.to_px(np.array([0.0, 0.0, _FIDUCIAL_U_MM]), np.array([v_top, v_bottom, -fid_off]))
    margin = d_mm / 2.0 / s + 2.0
    if xs.min() < margin or xs.max() > width_px - 1 - margin:
        raise ParameterError(f"width_px: {width_px} px is too narrow for the column and the fiducial "
                             f"at {s:g} mm/px with the axis at {tilt + roll:+.2f} deg; needs about "
                             f"{int(2 * np.abs(xs - (width_px - 1) / 2).max() + 2 * margin) + 1} px")
    fid_uv = (_FIDUCIAL_U_MM, -fid_off) if fiducial else None
    scene = _build_scene(geo, nz, beads=n_beads, bead_diameter_mm=d_mm, amplitude_mm=a_mm,
                         fiducial_uv_mm=fid_uv, fiducial_sigma_mm=fid_sigma_mm, mm_per_px=s,
                         plate_min_mm=float(plate_mm.min()), plate_max_mm=float(plate_mm.max()), rng=rng)
    kernel = _disc_kernel(nz.defocus_radius_px) if nz.defocus and nz.defocus_radius_px > 0 else None
    quality = nz.mjpg_quality if nz.compression else 100

    from tqdm.auto import tqdm

    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    try:
        writer = _Writer(tmp, container, (geo.width_px, geo.height_px), fps, nz.colour, quality)
        rows: list[tuple[int, bool, float, float, np.ndarray, float]] = []
        drop_t: list[float] = []
        try:
            for k in tqdm(range(n_cam), desc="lab frames", unit="frame", disable=not progress,
                          leave=False):
                tau = _subsample_times(starts[k], exp_s, t, z_mm, plate_mm, 1.0 / s, nz.motion_blur)
                zk, pk = _interp_rows(t, z_mm, tau), _interp_rows(t, plate_mm, tau)
                mid = starts[k] + exp_s / 2.0
                if dropped[k]:
                    drop_t.append(mid)
                    continue
                img = _render_frame(scene, nz, zk, pk, bead_diameter_mm=d_mm, mm_per_px=s,
                                    defocus_kernel=kernel, rng=rng)
                truth_row = (k, False, mid, float(starts[k]), zk.mean(axis=0), float(pk.mean()))
                writer.write(img)
                rows.append(truth_row)
                if duplicated[k]:
                    writer.write(img)
                    rows.append((k, True) + truth_row[2:])
        finally:
            writer.close()
        n_written = _count_video_frames(writer.path)
        if n_written != len(rows):
            raise ParameterError(f"{container}: OpenCV read back {n_written} frames of the "
                                 f"{len(rows)} written ({writer.fourcc}); this OpenCV build "
                                 f"cannot round-trip the container")
        h_mm = np.array([r[4] for r in rows]).reshape(len(rows), n_beads)
        x_px, y_px = geo.to_px(np.zeros_like(h_mm), h_mm)
        fid_px = None
        if fid_uv is not None:
            fid_px = np.array([float(c) for c in geo.to_px(*fid_uv)])
        truth = LabTruth(
            folder=folder, video_path=folder / writer.path.name,
            t_s=np.array([r[2] for r in rows]), exposure_start_s=np.array([r[3] for r in rows]),
            camera_frame=np.array([r[0] for r in rows], np.int64),
            is_duplicate=np.array([r[1] for r in rows], bool), h_mm=h_mm,
            plate_mm=np.array([r[5] for r in rows]), x_px=x_px, y_px=y_px,
            dropped_camera_frames=np.flatnonzero(dropped).astype(np.int64),
            dropped_t_s=np.array(drop_t, float), mm_per_px=s, axis_tilt_deg=tilt,
            camera_roll_deg=roll, column_angle_deg=tilt + roll,
            origin_px=np.asarray(geo.offset, float).copy(),
            axis_px_per_mm=geo.matrix[:, 1].copy(), across_px_per_mm=geo.matrix[:, 0].copy(),
            fiducial_px=fid_px, fiducial_offset_mm=fid_off if fiducial else None,
            fiducial_sigma_px=fid_sigma_mm / s, dot_sigma_px=scene.dot_sigma_px,
            image_size_px=(geo.width_px, geo.height_px), container=container,
            fourcc=writer.fourcc, mjpg_quality=writer.quality, fps_hz=fps, exposure_ms=exp_ms,
            bead_diameter_mm=d_mm, frequency_hz=f_hz, amplitude_mm=a_mm,
            mm_per_px_written=bool(write_mm_per_px), colour=bool(nz.colour), nuisances=nz.to_dict())
        meta = truth.to_json_dict()
        write_table(truth.to_frame(), tmp / "truth.parquet", metadata={"truth": "truth.json"})
        write_json(meta, tmp / "truth.json")
        camera: dict[str, float] = {"fps": fps, "exposure_ms": exp_ms}
        if write_mm_per_px:
            camera["mm_per_px"] = s
        if fiducial:
            camera["fiducial_offset_mm"] = fid_off
        write_experiment(tmp, beads=n_beads, bead_diameter_mm=d_mm, frequency_hz=f_hz,
                         amplitude_mm=a_mm, material="steel", camera=camera)
        _install(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    # the truth as written (truth.json keeps 12 significant digits): what a reader gets
    return read_lab_truth(folder)


def _check_target(folder: Path, overwrite: bool) -> None:
    if folder.exists():
        if not folder.is_dir():
            raise ParameterError(f"folder: {folder} exists and is not a directory")
        content = list(folder.iterdir())
        if content and not (overwrite and (folder / "truth.json").is_file()):
            why = ("holds no truth.json, so it is not a rendering and is never replaced"
                   if overwrite else "pass overwrite=True to replace an earlier rendering")
            raise ParameterError(f"folder: {folder} is not empty; {why}")
    else:
        folder.parent.mkdir(parents=True, exist_ok=True)


def _install(tmp: Path, folder: Path) -> None:
    """Move the finished temporary folder onto ``folder`` (replacing an earlier rendering)."""
    if folder.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".old", dir=folder.parent))
        os.rmdir(old)
        os.replace(folder, old)
        try:
            os.replace(tmp, folder)
        except BaseException:
            os.replace(old, folder)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, folder)
