"""CCD videos of the bead light-dots -> bead heights -> density profile rho(z*), h_cm.

Pipeline (each step a public function; :func:`analyse_run` chains them):

* :func:`open_video` -- frame-by-frame reading (AVI/MP4/... through OpenCV, or ``frames/*.png``);
* :func:`find_column` -- axis, band, PSF width, hot pixels and noise from the first frames;
* :func:`detect_frame` -- sub-pixel dots (Gaussian fit or centroid; streaks by their profile);
* :func:`calibrate`, :func:`scale_from_distances`, :func:`gravity_from_heights`,
  :func:`fit_plate` -- px -> mm, z = 0;
* :func:`analyse_run` -- the whole run folder, full or fast path, outputs in a folder.

The forward model (:mod:`vision.synthetic`) renders test videos with a known answer:
:class:`Camera`, :class:`Trajectory`, :func:`render_run`, :func:`render_frame`,
:func:`bouncing_column`, :func:`resting_column`.  The second forward model
(:mod:`vision.synthetic_lab`, written apart from the first and from the analysis):
:class:`LabNuisances`, :func:`lab_case`, :data:`LAB_CASES`, :func:`render_lab_run`,
:class:`LabTruth`, :func:`read_lab_truth`.

Nothing here imports :mod:`sim`: trajectories enter the forward model as arrays.
"""
from __future__ import annotations

from beadcol.common.log import quiet as _quiet

from beadcol.vision.calibrate import (Calibration, GravityFit, PlateFit, ScaleFit, calibrate, fit_plate,
                              gravity_from_heights, scale_from_distances)
from beadcol.vision.detect import ColumnGeometry, FrameDetections, detect_frame, find_column
from beadcol.vision.profiles import VideoResult, analyse_run, write_outputs
from beadcol.vision.video import VideoSource, decode_rate, open_video

_SYNTHETIC = ("Camera", "Trajectory", "bouncing_column", "render_frame", "render_run",
              "resting_column")
_SYNTHETIC_LAB = ("LabNuisances", "LabTruth", "LAB_CASES", "lab_case", "render_lab_run",
                  "read_lab_truth")


def __getattr__(name):
    """The forward models' names load on first use (an analysis never needs them)."""
    if name in _SYNTHETIC:
        from beadcol.vision import synthetic
        return getattr(synthetic, name)
    if name in _SYNTHETIC_LAB:
        from beadcol.vision import synthetic_lab
        return getattr(synthetic_lab, name)
    raise AttributeError(f"module 'vision' has no attribute {name!r}")

__all__ = [
    "open_video", "VideoSource", "decode_rate",
    "find_column", "detect_frame", "ColumnGeometry", "FrameDetections",
    "calibrate", "scale_from_distances", "gravity_from_heights", "fit_plate", "Calibration",
    "ScaleFit", "GravityFit", "PlateFit",
    "analyse_run", "write_outputs", "VideoResult",
    "Camera", "Trajectory", "render_run", "render_frame", "bouncing_column", "resting_column",
    "LabNuisances", "LabTruth", "LAB_CASES", "lab_case", "render_lab_run", "read_lab_truth",
    "quiet",
]


def quiet(on: bool = True) -> None:
    """Silence (``on=True``) or restore the INFO logging of :mod:`beadcol.vision`."""
    _quiet(on, logger=__name__)
