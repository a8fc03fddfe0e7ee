"""Microphone traces to block flight times ``T_fl`` (paper Sec. V.B, Fig. 11).

Public API (everything else is private):

* reading -- :func:`open_trace` (WAV of any bit depth and channel count, oscilloscope
  CSV exports; chunked), :class:`TraceReader`, :func:`write_wav`;
* onsets -- :func:`detect_onsets`, :class:`Onsets`, :class:`OnsetParams`;
* impacts and flight times -- :func:`analyse_run`, :func:`analyse_trace`,
  :func:`analyse_runs` / :func:`iter_analyse_runs` (many runs, one per core),
  :class:`FlightTimeResult`, :func:`classify_clicks`, :func:`refine_impact_times`,
  :func:`template_impact_time`, :func:`detect_weak_impacts`,
  :func:`fit_reference_phase`, :func:`fit_inelastic_phase`,
  :func:`bifurcation_diagram`, :func:`plot_bifurcation`, :func:`plot_trace`;
* forward model -- :func:`synthesize_trace`, :class:`SyntheticTrace`,
  :func:`block_collisions`, :func:`inelastic_block_landings`, :class:`CollisionLog`;
* :func:`quiet` silences the package's INFO logging.

The analyser never imports ``sim``; the forward model takes a run's collisions as
plain arrays.
"""
from __future__ import annotations

from beadcol.common.log import quiet as _quiet

from beadcol.acoustics.traces import TraceReader, open_trace, write_wav
from beadcol.acoustics.onsets import OnsetParams, Onsets, detect_onsets
from beadcol.acoustics.flight_times import (FlightTimeResult, analyse_run, analyse_trace,
                                    bifurcation_diagram, classify_clicks, detect_weak_impacts,
                                    fit_inelastic_phase, fit_reference_phase, plot_bifurcation,
                                    plot_trace, refine_impact_times, template_impact_time)
from beadcol.acoustics.batch import analyse_runs, iter_analyse_runs
from beadcol.acoustics.synthetic import (CollisionLog, SyntheticTrace, block_collisions,
                                 inelastic_block_landings, synthesize_trace)

__all__ = [
    "TraceReader", "open_trace", "write_wav",
    "OnsetParams", "Onsets", "detect_onsets",
    "FlightTimeResult", "analyse_run", "analyse_runs", "analyse_trace", "bifurcation_diagram",
    "iter_analyse_runs",
    "classify_clicks", "fit_inelastic_phase", "fit_reference_phase", "plot_bifurcation",
    "plot_trace", "refine_impact_times", "template_impact_time", "detect_weak_impacts",
    "CollisionLog", "SyntheticTrace", "block_collisions", "inelastic_block_landings",
    "synthesize_trace", "quiet",
]


def quiet(on: bool = True) -> None:
    """Silence (``on=True``) or restore the INFO logging of :mod:`beadcol.acoustics`."""
    _quiet(on, logger=__name__)
