"""The band's window follows the refined axis.

The column's rows and columns are first cut about a coarse axis; refining the axis's tilt
moves its ends by pixels.  A window kept at the coarse axis then no longer holds the band
and its background ring, and a readable video was refused ("the column's band leaves the
image") -- a steel column of 10 beads filmed by the second forward model with every
nuisance on (tilt 1.5 deg, camera roll 0.7 deg, a 44 px window).
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.vision import analyse_run
from beadcol.vision.detect import _window


@settings(max_examples=200, deadline=None)
@given(a=st.floats(20, 140), b=st.floats(-0.08, 0.08), hb=st.integers(2, 8))
def test_the_window_holds_the_band_and_its_ring_on_every_row(a, b, hb):
    h, w, yc = 720, 160, 360.0
    r0, r1, c0, c1 = _window(a, b, yc, h, w, hb)
    if r1 <= r0:
        return
    x = a + b * (np.arange(r0, r1) - yc)
    ic = np.floor(x - c0 + 0.5)
    assert (ic - hb - 3 >= 0).all() and (ic + hb + 3 < c1 - c0).all()
    assert 0 <= c0 < c1 <= w


def test_a_tilted_lab_video_with_every_nuisance_is_read(tmp_path):
    """The draw that was refused: h_cm within 1 % of d of the truth of the same frames."""
    pytest.importorskip("cv2")
    from beadcol.fitting.sim_vision import REFERENCE, sim_trajectory
    from beadcol.vision.synthetic_lab import lab_case, render_lab_run
    n, fps, seed = 300, 50.0, 2
    eps = 0.91 + 0.05 * np.random.default_rng(seed).random()
    tr, _, _ = sim_trajectory(n, fps=fps, seed=1000 + seed, eps=eps, eps_plate=0.95)
    n_t = int(np.searchsorted(tr.t_s, tr.t_s[0] + (n + 1) / fps))
    truth = render_lab_run(tmp_path / "run", tr.t_s[:n_t], tr.z_m[:n_t], tr.plate_z_m[:n_t],
                           bead_diameter_mm=REFERENCE["diameter_mm"],
                           frequency_hz=REFERENCE["frequency_hz"],
                           amplitude_mm=REFERENCE["amplitude_mm"], nuisances=lab_case("all"),
                           rng=np.random.default_rng(seed), progress=False)
    res = analyse_run(tmp_path / "run", out_dir=None, progress=False, overlay=False)
    assert abs(res.h_cm_mm - truth.h_cm_mm()) < 0.01 * REFERENCE["diameter_mm"]
