"""The forward model: geometry, ground truth, noise, validation."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from beadcol.common.errors import ParameterError
from beadcol.common.runfolder import read_experiment
from tests.vision._helpers import D_MM, SMALL, make_run, replace, resting
from beadcol.vision.synthetic import Camera, Trajectory, crb_px, render_frame


def test_resting_column_is_analytic():
    tr = resting(n_beads=5)
    np.testing.assert_allclose(tr.z_m[0], (np.arange(5) + 0.5) * D_MM * 1e-3)


def test_bouncing_column_never_overlaps(rng):
    from tests.vision._helpers import bouncing
    tr = bouncing(rng, n_beads=5)
    gaps = np.diff(tr.z_m, axis=1) - D_MM * 1e-3
    assert gaps.min() >= -1e-12
    assert (tr.z_m[:, 0] - tr.plate_z_m).min() >= D_MM * 0.5e-3 - 1e-12
    assert (gaps < 1e-6).mean() > 0.05  # beads touch often


def test_render_run_writes_truth_beside_video(tmp_path, rng):
    info = make_run(tmp_path, rng, n_frames=12, dropped_frames=[3, 7])
    exp = read_experiment(tmp_path)
    assert exp.video_path.name == "video.avi" and exp.fiducial_offset_mm == 4.0
    truth = pd.read_parquet(tmp_path / "truth.parquet")
    assert len(truth) == 10 and info["frames_written"] == 10
    assert 3 not in truth.source_frame.tolist()
    assert json.loads((tmp_path / "truth.json").read_text())["dropped_frames"] == [3, 7]
    # the truth's pixel positions follow the camera's projection
    x, y = SMALL.project(truth.z1_mm.to_numpy())
    np.testing.assert_allclose(truth.y1_px, y, atol=0.05)


def test_noise_free_frame_has_expected_dot_light():
    cam = replace(SMALL, glare_electrons=0.0, hot_pixels=0, vignetting=0.0, fiducial_offset_mm=None)
    z = np.array([[10.0, 20.0]])
    img, mu = render_frame(z, None, cam, None)
    bg = cam.background_electrons_map()
    assert (mu - bg).sum() == pytest.approx(2 * cam.dot_electrons, rel=1e-6)


def test_noise_statistics_follow_the_model(rng):
    cam = replace(SMALL, glare_electrons=0.0, hot_pixels=0, vignetting=0.0, brass_electrons=0.0,
                  window_electrons=0.0, dot_electrons=0.0,
                  fiducial_offset_mm=None)
    img, mu = render_frame(np.zeros((1, 1)) + 1e3, None, cam, rng)  # dot far outside the image
    var_adu = (cam.background_electrons + cam.read_noise_electrons ** 2) / cam.electrons_per_adu ** 2
    assert img.astype(float).var() == pytest.approx(var_adu + 1 / 12, rel=0.1)


def test_crb_scales_with_light():
    lo = crb_px(replace(SMALL, dot_electrons=500.0), 10.0)
    hi = crb_px(replace(SMALL, dot_electrons=5000.0), 10.0)
    assert hi < lo / 3  # at least sqrt(10)-fold better with 10x the light (less with background)


@pytest.mark.parametrize("field,value,msg", [
    ("format", "gif", "camera.format: expected one of"),
    ("tilt_deg", 45.0, "camera.tilt_deg"),
    ("exposure_ms", 30.0, "longer than one frame"),
])
def test_camera_validation_names_the_field(field, value, msg):
    with pytest.raises(ParameterError, match=msg):
        replace(Camera(), **{field: value}).validate()


def test_trajectory_validation():
    with pytest.raises(ParameterError, match="z_m: expected shape"):
        Trajectory(np.arange(5.0), np.zeros((4, 2)), np.zeros(5))
