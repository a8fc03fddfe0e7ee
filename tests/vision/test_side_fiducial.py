"""The fiducial beside the column is measured where the mark is, not at a hot pixel beside it."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.vision._fiducial import SideFiducial, measure_side_fiducial


def _frame(xc, yc, hot, sigma=1.5, peak=120.0, hot_value=255):
    h, w = 120, 60
    yy, xx = np.mgrid[0:h, 0:w]
    img = 10.0 + peak * np.exp(-0.5 * ((xx - xc) ** 2 + (yy - yc) ** 2) / sigma ** 2)
    img = np.clip(np.round(img), 0, 255).astype(np.uint8)
    for r, c in hot:
        img[r, c] = hot_value
    return img


@settings(max_examples=30, deadline=None)
@given(dx=st.floats(-0.5, 0.5), dy=st.floats(-0.5, 0.5),
       hr=st.integers(-12, 12), hc=st.integers(-8, 8))
def test_hot_pixel_in_the_window_does_not_move_the_mark(dx, dy, hr, hc):
    xc, yc = 30.0 + dx, 60.0 + dy
    if abs(hr) <= 3 and abs(hc) <= 3:  # a hot pixel on the mark itself is another test
        hr += 8
    hot = ((60 + hr, 30 + hc),)
    img = _frame(xc, yc, hot)
    fid = SideFiducial(x_px=30.0, y_lo_px=40.0, y_hi_px=80.0, half_width_px=10,
                       peak_threshold=30.0, hot_px=hot)
    x, y = measure_side_fiducial(img, fid)
    assert abs(x - xc) < 0.25 and abs(y - yc) < 0.25, (x, y, xc, yc)


def test_without_the_hot_pixel_list_the_hot_pixel_wins():
    """The case the list exists for: a hot pixel brighter than the mark's peak."""
    hot = ((70, 30),)
    img = _frame(30.0, 60.0, hot)
    fid = SideFiducial(x_px=30.0, y_lo_px=40.0, y_hi_px=80.0, half_width_px=10,
                       peak_threshold=30.0)
    x, y = measure_side_fiducial(img, fid)
    assert y == pytest.approx(70.0, abs=0.5)
