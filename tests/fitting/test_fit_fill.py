"""Frames with beads missing enter the fit's video summaries filled in, not dropped.

A video of the second forward model with every nuisance on (glare hiding stretches of the
column, bead bodies, reflections) has every bead found in under half of its frames, and
which frames lose a bead depends on where the beads are: the complete frames alone read
the mean height 0.4-0.5 mm high.  With the missing heights drawn from vision's fill-in the
summaries match the truth of the same frames.
"""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.benchmarks.fit_fill import one_video
from beadcol.fitting.observed import MAX_FILLED_FRACTION


def test_filled_frames_match_the_truth_where_complete_frames_do_not():
    pytest.importorskip("cv2")
    r = one_video(0)
    assert "error" not in r, r.get("error")
    assert r["complete_fraction"] < 0.6 and r["imputed_fraction"] < MAX_FILLED_FRACTION
    assert abs(r["complete"][0]) > 0.2  # the bias the fill-in removes (mm)
    assert abs(r["filled"][0]) < 0.05  # mm; such a video's h_cm error is about 0.2 mm
    assert np.max(np.abs(r["filled"][1:])) < 0.15  # beads per bin
