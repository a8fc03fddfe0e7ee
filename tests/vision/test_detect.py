"""Column finding and dot detection against the forward model's ground truth."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from beadcol.common.errors import InputError, ParameterError
from tests.vision._helpers import D_MM, SMALL, bouncing, make_run, replace, resting
from beadcol.vision import detect_frame, find_column, open_video
from beadcol.vision.synthetic import crb_px


def _frames(folder):
    return list(open_video(folder / "video.avi"))


def _match_errors(frames, geom, truth, n_beads, fid=True):
    """Along-axis errors (px) of frames with the expected dots; fraction of such frames."""
    errs, good = [], 0
    for k, f in enumerate(frames):
        det = detect_frame(f, geom)
        if len(det) != n_beads + fid:
            continue
        good += 1
        ty = np.array([truth.loc[k, f"y{i + 1}_px"] for i in range(n_beads)])
        errs.append(det.y_px[int(fid):] - ty)
    return np.concatenate(errs), good / len(frames)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    rng = np.random.default_rng(11)
    folder = tmp_path_factory.mktemp("run")
    make_run(folder, rng, n_frames=60)
    return folder, pd.read_parquet(folder / "truth.parquet")


def test_find_column_recovers_tilt_and_psf(small_run):
    folder, _ = small_run
    g = find_column(_frames(folder)[:40], expected_dots=5)
    assert g.tilt_deg == pytest.approx(SMALL.tilt_deg, abs=0.1)
    assert g.axis_x(SMALL.plate_y_px) == pytest.approx(SMALL.axis_x_px, abs=0.2)
    # the fitted width of a pixel-integrated Gaussian: sqrt(sigma^2 + 1/12)
    assert g.psf_sigma_px == pytest.approx(math.hypot(SMALL.psf_sigma_px, 12 ** -0.5), rel=0.08)
    assert len(g.hot_pixels) == SMALL.hot_pixels


def test_positions_near_the_cramer_rao_bound(small_run):
    folder, truth = small_run
    frames = _frames(folder)
    g = find_column(frames[:40], expected_dots=5)
    err, good = _match_errors(frames, g, truth, 4)
    assert good > 0.95
    crb = crb_px(SMALL, 10.0)
    assert abs(err.mean()) < 3 * crb / math.sqrt(err.size) + 0.01
    assert np.sqrt(np.mean(err ** 2)) < 1.5 * crb * 1.3  # blur of 1 ms exposures costs a little


def test_touching_beads_at_rest_are_separated(tmp_path, rng):
    cam = replace(SMALL, fiducial_offset_mm=None, format="png")
    make_run(tmp_path, rng, camera=cam, n_frames=20, trajectory=resting())
    frames = list(open_video(tmp_path / "frames"))
    g = find_column(frames, expected_dots=4)
    for f in frames:
        det = detect_frame(f, g)
        assert len(det) == 4
        ds = np.diff(det.s_px[::-1])  # s grows upwards; det is bottom first
        np.testing.assert_allclose(-ds, D_MM / cam.mm_per_px, atol=0.2)


def test_hot_pixels_on_the_axis_are_not_dots(tmp_path, rng):
    cam = replace(SMALL, hot_pixels=6, hot_pixel_electrons=2000.0, fiducial_offset_mm=None)
    make_run(tmp_path, rng, camera=cam, n_frames=30, trajectory=resting())
    frames = _frames(tmp_path)
    g = find_column(frames, expected_dots=4)
    assert all(len(detect_frame(f, g)) == 4 for f in frames)


def test_long_exposure_streaks_give_the_exposure_mean(tmp_path):
    rng = np.random.default_rng(5)
    cam = replace(SMALL, exposure_ms=12.0, fiducial_offset_mm=None, dot_electrons=6000.0)
    make_run(tmp_path, rng, camera=cam, n_frames=40, trajectory=bouncing(rng, mean_hop_mm=3.0))
    truth = pd.read_parquet(tmp_path / "truth.parquet")
    frames = _frames(tmp_path)
    g = find_column(frames, expected_dots=4)
    kinds = np.concatenate([detect_frame(f, g).kind for f in frames])
    assert (kinds >= 2).mean() > 0.2  # many streaks
    err, good = _match_errors(frames, g, truth, 4, fid=False)
    assert good > 0.8
    assert np.median(np.abs(err)) < 0.3


def test_faint_dots_column_from_the_accumulated_motion(tmp_path):
    """At 800 electrons per dot single frames show no candidates (the per-frame axis search
    fails); the axis comes from where light moves over the setup frames, then the fits."""
    from beadcol.vision import detect as D
    rng = np.random.default_rng(6)
    cam = replace(SMALL, dot_electrons=800.0, fiducial_offset_mm=None)
    make_run(tmp_path, rng, camera=cam, n_frames=40)
    truth = pd.read_parquet(tmp_path / "truth.parquet")
    frames = _frames(tmp_path)
    with pytest.raises(InputError, match="no dots found"):
        D._find_column(frames, 4, 10.0, 6.0, 11, "numba", motion=False)
    g = find_column(frames, expected_dots=4)
    assert g.tilt_deg == pytest.approx(cam.tilt_deg, abs=0.1)
    assert g.axis_x(cam.plate_y_px) == pytest.approx(cam.axis_x_px, abs=0.2)
    err, good = _match_errors(frames, g, truth, 4, fid=False)
    assert good > 0.9
    assert np.sqrt(np.mean(err ** 2)) < 1.5 * crb_px(cam, 10.0)


@pytest.mark.xfail(strict=True, reason="known miss: at ~500 electrons per dot (1 ms blur) the dots' "
                   "matched-profile SNR (~4) is below the 6 sigma detection threshold, so no dots "
                   "are detected even on the axis found from the accumulated motion")
def test_low_snr_still_finds_dots(tmp_path):
    rng = np.random.default_rng(6)
    cam = replace(SMALL, dot_electrons=500.0, fiducial_offset_mm=None)
    make_run(tmp_path, rng, camera=cam, n_frames=40)
    truth = pd.read_parquet(tmp_path / "truth.parquet")
    frames = _frames(tmp_path)
    g = find_column(frames, expected_dots=4)
    err, good = _match_errors(frames, g, truth, 4, fid=False)
    assert good > 0.8
    assert np.sqrt(np.mean(err ** 2)) < 2.0 * crb_px(cam, 10.0)


def test_find_column_errors():
    with pytest.raises(InputError, match="no frames"):
        find_column([], expected_dots=3)
    flat = [np.full((100, 40), 20, np.uint8)] * 5
    with pytest.raises(InputError, match="no dots found in frames 0..4"):
        find_column(flat, expected_dots=3)
    with pytest.raises(ParameterError, match="expected_dots"):
        find_column(flat, expected_dots=0)


def test_detect_frame_checks_its_input(small_run):
    folder, _ = small_run
    frames = _frames(folder)
    g = find_column(frames[:10], expected_dots=5)
    with pytest.raises(InputError, match="frame: expected uint8 of shape"):
        detect_frame(frames[0][:50], g)
    with pytest.raises(ParameterError, match="method: expected one of"):
        detect_frame(frames[0], g, method="psf")


@pytest.mark.parametrize("engine", ["python", "numba"])
@pytest.mark.parametrize("hot", [True, False])
def test_detect_frames_is_detect_frame_to_the_bit(small_run, engine, hot):
    """The detection kernels of many frames in one call give each frame's detect_frame
    detections exactly (every field), with hot pixels to repair and without."""
    from beadcol.vision.detect import detect_frames
    folder, _ = small_run
    frames = _frames(folder)
    g = find_column(frames[:40], expected_dots=5)
    if not hot:
        from beadcol.vision.detect import _replace
        g = _replace(g, hot_pixels=np.zeros((0, 2), np.int64))
    fr = frames[:12] if engine == "python" else frames
    for method in ("gauss", "centroid"):
        one = [detect_frame(f, g, method=method, engine=engine) for f in fr]
        many = detect_frames(fr, g, method=method, engine=engine)
        assert len(many) == len(one)
        for a, b in zip(one, many):
            assert a.runs == b.runs
            for k in ("x_px", "y_px", "s_px", "mass", "kind", "length_px", "_table", "_profile"):
                assert np.array_equal(getattr(a, k), getattr(b, k)), k
