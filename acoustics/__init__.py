"""Microphone traces to block flight times ``T_fl`` (paper Sec. V.B, Fig. 11).

Public API (every other name is private):

* reading -- :func:`open_trace` (WAV of any bit depth and channel count, oscilloscope
  CSV exports), :class:`TraceReader`, :func:`write_wav`;
* the analysis -- :func:`analyse_run`, :func:`analyse_trace`, :class:`FlightTimeResult`,
  :func:`bifurcation_diagram`; its stages, each with a typed result:
  :func:`learn_band` (:class:`Band`), :func:`detect_events` (:class:`Events`),
  :func:`click_features` / :func:`classify_clicks` (:class:`ClickFeatures`,
  :class:`Classification`), :func:`time_impacts` (:class:`ImpactTiming`),
  :func:`fit_drive_channel` (:class:`DriveFit`), :func:`check_drive`,
  :func:`fit_inelastic_phase`;
* many runs -- :func:`iter_analyse_runs` (:class:`RunOutcome`),
  :func:`write_outputs`, :func:`output_names`;
* figures -- :func:`plot_trace`, :func:`plot_bifurcation`;
* forward model -- :func:`synthesize_trace`, :class:`SyntheticTrace`,
  :func:`block_collisions`, :func:`inelastic_block_landings`,
  :class:`CollisionLog`;
* :func:`quiet` silences the package's INFO logging.

The analyser never imports ``sim``; the forward model takes a run's collisions as
plain arrays.  docs/acoustics.md describes the method, its limits and its measured
accuracy and speed.
"""
from __future__ import annotations

from beadcol.common.log import quiet as _quiet

from beadcol.acoustics.traces import TraceReader, open_trace, write_wav
from beadcol.acoustics.condition import Band, learn_band
from beadcol.acoustics.detect import Events, detect_events
from beadcol.acoustics.classify import Classification, ClickFeatures, classify_clicks, click_features
from beadcol.acoustics.timing import ImpactTiming, time_impacts
from beadcol.acoustics.drive import DriveFit, check_drive, fit_drive_channel, fit_inelastic_phase
from beadcol.acoustics.analysis import (FlightTimeResult, analyse_run, analyse_trace,
                                        bifurcation_diagram)
from beadcol.acoustics.batch import RunOutcome, iter_analyse_runs, output_names, write_outputs
from beadcol.acoustics.plots import plot_bifurcation, plot_trace
from beadcol.acoustics.synthetic import (CollisionLog, SyntheticTrace, block_collisions,
                                         inelastic_block_landings, synthesize_trace)

__all__ = [
    "TraceReader", "open_trace", "write_wav",
    "Band", "learn_band", "Events", "detect_events", "ClickFeatures", "Classification",
    "click_features", "classify_clicks", "ImpactTiming", "time_impacts", "DriveFit",
    "fit_drive_channel", "check_drive", "fit_inelastic_phase",
    "FlightTimeResult", "analyse_run", "analyse_trace", "bifurcation_diagram",
    "RunOutcome", "iter_analyse_runs", "output_names", "write_outputs",
    "plot_trace", "plot_bifurcation",
    "CollisionLog", "SyntheticTrace", "block_collisions", "inelastic_block_landings",
    "synthesize_trace", "quiet",
]


def quiet(on: bool = True) -> None:
    """Silence (``on=True``) or restore the INFO logging of :mod:`beadcol.acoustics`."""
    _quiet(on, logger=__name__)
