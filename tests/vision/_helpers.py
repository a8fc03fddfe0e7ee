"""Small synthetic runs shared by the vision tests (kept tiny: each test must be fast)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from beadcol.vision.synthetic import Camera, bouncing_column, render_run, resting_column

D_MM = 3.0

# a small camera: 4 beads of 3 mm at 0.2 mm/px (15 px apart when touching)
SMALL = Camera(width_px=64, height_px=200, mm_per_px=0.2, tilt_deg=2.5, axis_x_px=31.2,
               plate_y_px=170.3, psf_sigma_px=1.3, glare_xy_px=(8.0, 60.0), glare_sigma_px=6.0,
               window_half_width_px=24.0, hot_pixels=4, fiducial_offset_mm=4.0, format="ffv1")


def bouncing(rng, n_beads=4, seconds=2.0, mean_hop_mm=1.0, **kw):
    return bouncing_column(n_beads, D_MM, duration_s=seconds, sample_rate_hz=4000.0,
                           frequency_hz=20.0, amplitude_mm=1.0, rng=rng, mean_hop_mm=mean_hop_mm,
                           **kw)


def make_run(folder, rng, *, camera=SMALL, n_frames=60, trajectory=None, amplitude_mm=1.0, **kw):
    tr = trajectory if trajectory is not None else bouncing(rng)
    info = render_run(folder, tr, camera, bead_diameter_mm=D_MM, frequency_hz=20.0,
                      amplitude_mm=amplitude_mm, rng=rng, n_frames=n_frames, **kw)
    return info


def resting(n_beads=4, seconds=2.0):
    return resting_column(n_beads, D_MM, duration_s=seconds, sample_rate_hz=2000.0)


__all__ = ["SMALL", "D_MM", "bouncing", "make_run", "resting", "replace", "np"]
