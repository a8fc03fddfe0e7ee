"""The whole run: heights, density profile, h_cm, flags, errors, outputs."""
from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from beadcol.common.errors import InputError
from beadcol.common.runfolder import write_experiment
from tests.vision._helpers import D_MM, SMALL, make_run, replace, resting
from beadcol.vision import analyse_run


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    rng = np.random.default_rng(21)
    folder = tmp_path_factory.mktemp("run")
    info = make_run(folder, rng, n_frames=80, write_mm_per_px=False)
    return folder, info


def test_h_cm_and_heights_match_truth(run, tmp_path):
    folder, info = run
    res = analyse_run(folder, out_dir=tmp_path / "out", setup_frames=40)
    truth = pd.read_parquet(folder / "truth.parquet")
    assert res.beads_detected_fraction > 0.95
    assert res.calibration.scale_source == "bead diameter"
    assert res.mm_per_px == pytest.approx(SMALL.mm_per_px, rel=0.005)
    assert res.calibration.zero_source == "fiducial"
    assert res.calibration.plate_amplitude_mm == pytest.approx(1.0, abs=0.03)
    assert abs(res.h_cm_mm - info["h_cm_mm"]) < 0.01 * D_MM
    ok = res.heights.status == "ok"
    err = res.heights.loc[ok, "z3_mm"] - truth.loc[ok, "z3_mm"]
    assert np.sqrt(np.mean(err ** 2)) < 0.05  # mm; 0.25 px at 0.2 mm/px
    assert res.dilatation_mm == pytest.approx(info["dilatation_mm"], abs=0.05)
    # rho integrates to N
    assert np.sum(res.density_per_mm) * np.diff(res.z_mm)[0] == pytest.approx(4.0, rel=1e-9)
    assert np.all(res.density_err_per_mm >= 0)
    for name in ("heights.parquet", "density.csv", "summary.json", "overlay.png"):
        assert (tmp_path / "out" / name).is_file()
    summ = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summ["calibration"]["scale_source"] == "bead diameter"
    assert "h_cm" in res.summary() and "VideoResult(" in repr(res)
    assert list(res.to_frame().columns[:4]) == ["frame", "t_s", "dots", "status"]


def test_resting_column_density_peaks_at_half_integer_diameters(tmp_path, rng):
    cam = replace(SMALL, fiducial_offset_mm=None)
    make_run(tmp_path, rng, camera=cam, n_frames=30, trajectory=resting(), amplitude_mm=0.0)
    res = analyse_run(tmp_path, setup_frames=20, bin_mm=0.2)
    # amplitude 0: the fallback zero is exact, beads at (i - 1/2) d
    z = res.heights[[f"z{i}_mm" for i in range(1, 5)]].to_numpy()
    np.testing.assert_allclose(z.mean(axis=0), (np.arange(4) + 0.5) * D_MM, atol=0.02)
    peaks = res.z_mm[np.argsort(res.density_per_mm)[-4:]]
    np.testing.assert_allclose(np.sort(peaks), (np.arange(4) + 0.5) * D_MM, atol=0.2)
    assert res.dilatation_mm == pytest.approx(0.0, abs=0.02)


def test_resting_column_h_cm_without_fiducial(tmp_path, rng):
    """The fallback zero is the fitted lower edge of the bottom bead's positions (at rest: their
    centre), not their noisy minimum (which sat ~0.1 px low)."""
    cam = replace(SMALL, fiducial_offset_mm=None)
    make_run(tmp_path, rng, camera=cam, n_frames=30, trajectory=resting(), amplitude_mm=0.0)
    res = analyse_run(tmp_path, setup_frames=20)
    assert res.h_cm_mm == pytest.approx(2.0 * D_MM, abs=0.01)


def test_fast_path_agrees_with_full_path(run):
    folder, info = run
    full = analyse_run(folder, setup_frames=40)
    fast = analyse_run(folder, setup_frames=40, fast=True)
    assert fast.heights is None and fast.fast
    # the fast path calibrates on the setup frames only: close to, not equal to, the full one
    assert fast.mm_per_px == pytest.approx(full.mm_per_px, rel=0.002)
    assert abs(fast.h_cm_mm - info["h_cm_mm"]) < 0.1 * D_MM
    assert abs(full.fast_h_cm_mm - info["h_cm_mm"]) < 0.1 * D_MM
    # the fast profile is blurred by the PSF (sigma ~ 1 bin here): measured, not required
    assert 0.0 < full.fast_vs_full_l1 < 0.5


def test_dropped_frames_and_beads_hidden_by_glare_are_flagged_not_refused(tmp_path):
    """A glare spot on the column hides beads in most frames: the run is analysed, the frames
    with beads missing are kept and flagged 'partial' with the missing heights NaN, the glare
    is rejected as static, and one warning gives the figures."""
    rng = np.random.default_rng(3)
    cam = replace(SMALL, glare_xy_px=(31.0, 100.0), glare_sigma_px=8.0, glare_electrons=20000.0)
    make_run(tmp_path, rng, camera=cam, n_frames=60, dropped_frames=[20, 21, 22, 40])
    res = analyse_run(tmp_path, setup_frames=30)
    h = res.heights
    assert res.frames == 56
    zc = [f"z{i}_mm" for i in range(1, 5)]
    partial = h.status == "partial"
    assert partial.sum() == res.frames_partial > 0
    assert (h.status != "ok").sum() == res.frames_missing
    assert np.all(h.loc[partial, zc].isna().sum(axis=1) == 4 - h.loc[partial, "beads_found"])
    assert np.all(np.isfinite(h.loc[h.status != "empty", "h_mm"]))
    assert res.selection["rejected"]["static"] > 0
    assert any("dropped frames" in w for w in res.warnings)
    msg = [w for w in res.warnings if "expected (experiment.toml column.beads)" in w]
    assert len(msg) == 1 and "static" in msg[0] and "filled in" in msg[0]


def test_bead_count_off_proceeds_and_warns_with_the_figures(tmp_path, rng, capsys):
    """experiment.toml says 6 beads, the video shows 4: the analysis proceeds, warns once
    with the fraction of frames holding all 6 (none) and the beads found a frame, and
    writes its outputs."""
    make_run(tmp_path, rng, n_frames=20)
    write_experiment(tmp_path, beads=6, bead_diameter_mm=D_MM, frequency_hz=20.0, amplitude_mm=1.0,
                     camera={"fiducial_offset_mm": 4.0, "mm_per_px": 0.2, "fps": 50.0})
    res = analyse_run(tmp_path, setup_frames=10, out_dir=tmp_path / "out")
    msg = [w for w in res.warnings if "6 beads and a fiducial expected" in w]
    assert len(msg) == 1 and "all found in 0.0 % of frames" in msg[0]
    assert res.beads_detected_fraction == 0.0
    assert res.beads_found_mean == pytest.approx(4.0, abs=0.3)
    summ = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summ["selection"]["frames_all_beads_fraction"] == 0.0
    assert summ["warnings"] == res.warnings
    # the warning's figures also as JSON keys, in summary.json and on `beadcol video --json`
    from beadcol.fitting.cli import main
    assert main(["video", str(tmp_path), "--out", str(tmp_path / "o2"), "--json",
                 "--setup-frames", "10"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for bc in (summ["bead_count"], out["bead_count"]):
        assert bc["count_off"] is True and bc["message"] == msg[0]
        assert bc["beads_expected"] == 6 and bc["fiducial_expected"] is True
        assert bc["frames_all_beads_fraction"] == 0.0
        assert bc["beads_found_mean"] == pytest.approx(res.beads_found_mean)
        assert bc["rejected"] == summ["selection"]["rejected"]
        assert set(bc["rejected"]) <= set(bc["reasons"])
        assert all(f"{k} {v}" in msg[0] for k, v in bc["rejected"].items() if v)


def test_bead_count_right_is_not_flagged(run):
    """On a clean video with the right count the JSON says so, without a message."""
    bc = analyse_run(run[0], setup_frames=30).to_dict()["bead_count"]
    assert bc["count_off"] is False and bc["message"] is None
    assert bc["frames_all_beads_fraction"] > 0.9


def test_no_dots_at_all(tmp_path):
    import cv2
    (tmp_path / "frames").mkdir()
    for k in range(5):
        cv2.imwrite(str(tmp_path / "frames" / f"{k:03d}.png"), np.full((80, 40), 30, np.uint8))
    write_experiment(tmp_path, beads=3, bead_diameter_mm=3.0, frequency_hz=20.0, amplitude_mm=1.0)
    with pytest.raises(InputError, match="no dots found in frames 0..4"):
        analyse_run(tmp_path)


def test_missing_video_and_folder(tmp_path):
    with pytest.raises(InputError, match="not a run folder"):
        analyse_run(tmp_path / "nope")
    write_experiment(tmp_path, beads=3, bead_diameter_mm=3.0, frequency_hz=20.0, amplitude_mm=1.0)
    with pytest.raises(InputError, match="no video.avi, video.mp4 or frames"):
        analyse_run(tmp_path)


def test_truncated_video_names_file_and_frame(run, tmp_path):
    import shutil
    folder, _ = run
    dst = tmp_path / "trunc"
    shutil.copytree(folder, dst)
    v = dst / "video.avi"
    v.write_bytes(v.read_bytes()[: v.stat().st_size // 2])
    with pytest.raises(InputError, match=r"video.avi: frame \d+ cannot be decoded"):
        analyse_run(dst, setup_frames=10, out_dir=tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_histograms_are_numpys_to_the_bit():
    """The block histograms of the density (one sort for every block) equal np.histogram's
    block by block, ties and values outside the edges included, in C order."""
    from beadcol.vision.profiles import _histograms
    rng = np.random.default_rng(3)
    for trial in range(60):
        n = int(rng.integers(1, 3000))
        x = rng.normal(0, 5, n)
        if trial % 3 == 0:
            x = np.round(x, 1)  # ties
        edges = np.arange(-12, 12.01, rng.uniform(0.1, 1.0))
        W = rng.random((int(rng.integers(1, 25)), n)) * (rng.random((1, n)) > 0.2)
        ref = np.stack([np.histogram(x, edges, weights=w)[0] for w in W])
        got = _histograms(x, edges, W)
        assert np.array_equal(got, ref) and got.flags["C_CONTIGUOUS"]
        assert np.array_equal(got.sum(axis=0), ref.sum(axis=0))
        assert np.array_equal(got.sum(axis=1), ref.sum(axis=1))
