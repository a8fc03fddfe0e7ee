"""Pieces shared by every stage of beadcol, and nothing else.

``sim``, ``vision`` and ``acoustics`` know nothing of each other; what they must
agree on lives here:

* :mod:`common.errors`    -- the project's exception classes (subclass built-ins);
* :mod:`common.runfolder` -- the recorded-run folder format (``experiment.toml``);
* :mod:`common.impacts`   -- the rule that groups the chatter of one block-plate
  impact, flight times and their branches (used by the simulation *and* by the
  microphone analyser, so that the two ``T_fl`` are comparable);
* :mod:`common.tables`    -- atomic writing of tables (Parquet / CSV) and JSON.
"""
from beadcol.common.errors import BeadcolError, InputError, ParameterError
from beadcol.common.impacts import ImpactGrouping, group_impacts, flight_times, find_branches
from beadcol.common.runfolder import Experiment, read_experiment

__all__ = [
    "BeadcolError", "InputError", "ParameterError",
    "ImpactGrouping", "group_impacts", "flight_times", "find_branches",
    "Experiment", "read_experiment",
]
