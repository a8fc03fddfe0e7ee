"""The lab forward model's truth is right by construction.

Rendered frames are measured directly (intensity centroids and second moments of the
dots, noise statistics of flat regions) and compared with the truth and with quantities
computed here from the input trajectory; the truth's summaries are compared with
brute-force loops over the truth table.
"""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from beadcol.common.errors import ParameterError
from beadcol.common.runfolder import read_experiment
from beadcol.sim import Observables, SimParams, simulate
from beadcol.vision import synthetic_lab as sl
from beadcol.vision.synthetic_lab import (LAB_CASES, LabNuisances, lab_case, read_lab_truth,
                                          render_lab_run)

F_HZ, A_MM, D_MM = 21.0, 1.97, 2.99
N_BEADS = 10


@pytest.fixture(scope="module")
def traj():
    """A fluidised 10-bead column (Gamma 3.5), 9 drive periods sampled at 5 kHz."""
    res = simulate(SimParams(beads=N_BEADS, eps=0.92, eps_plate=1.0, frequency_hz=F_HZ,
                             amplitude_m=A_MM * 1e-3, diameter_m=D_MM * 1e-3),
                   periods=19, transient_periods=10, seed=1,
                   observables=Observables(frame_rate_hz=5000, trajectory_start_s=10 / F_HZ))
    tr = res.trajectory
    return (tr["t_s"].to_numpy(), tr[[f"z{k}_m" for k in range(1, N_BEADS + 1)]].to_numpy(),
            tr["plate_z_m"].to_numpy())


def _render(folder, traj, nuisances, *, seconds=None, seed=7, **kw):
    t, z, p = traj
    if seconds is not None:
        keep = t <= t[0] + seconds
        t, z, p = t[keep], z[keep], p[keep]
    kw.setdefault("container", "png")
    return render_lab_run(folder, t, z, p, bead_diameter_mm=D_MM, frequency_hz=F_HZ,
                          amplitude_mm=A_MM, nuisances=nuisances, rng=np.random.default_rng(seed),
                          progress=False, **kw)


def _png_frames(truth) -> list[np.ndarray]:
    files = sorted(Path(truth.video_path).glob("*.png"))
    return [cv2.imread(str(f), cv2.IMREAD_UNCHANGED).astype(float) for f in files]


def _moments(img: np.ndarray, x_lo, x_hi, y_lo, y_hi):
    """Centroid (x, y) and the second central moments of a window [lo, hi] (px, inclusive)."""
    x_lo, y_lo = max(int(math.floor(x_lo)), 0), max(int(math.floor(y_lo)), 0)
    x_hi = min(int(math.ceil(x_hi)), img.shape[1] - 1)
    y_hi = min(int(math.ceil(y_hi)), img.shape[0] - 1)
    win = img[y_lo:y_hi + 1, x_lo:x_hi + 1]
    yy, xx = np.mgrid[y_lo:y_hi + 1, x_lo:x_hi + 1]
    m = win.sum()
    cx, cy = (win * xx).sum() / m, (win * yy).sum() / m
    return cx, cy, (win * (xx - cx) ** 2).sum() / m, (win * (yy - cy) ** 2).sum() / m, m


def _brute_exposure_path(traj, start_s, exposure_s, n=2001):
    """Bead heights (mm) over the exposure window at n evenly spaced instants."""
    t, z, _ = traj
    tau = start_s + (np.arange(n) + 0.5) * exposure_s / n
    return np.stack([np.interp(tau, t, z[:, b]) for b in range(z.shape[1])], axis=1) * 1e3


def _to_px(truth, h_mm, u_mm=0.0):
    o, ax, ac = truth.origin_px, truth.axis_px_per_mm, truth.across_px_per_mm
    return o[0] + ax[0] * h_mm + ac[0] * u_mm, o[1] + ax[1] * h_mm + ac[1] * u_mm


# ------------------------------------------------------------------ positions of the dots

def test_clean_sharp_dot_centroids_lie_at_the_truth(tmp_path, traj):
    truth = _render(tmp_path / "run", traj, LabNuisances.clean())
    frames = _png_frames(truth)
    assert len(frames) == truth.frames > 10
    r = 5.0 * truth.dot_sigma_px
    err = []
    for i, img in enumerate(frames):
        assert img.ndim == 2                                    # a monochrome camera
        for b in range(truth.beads):
            x, y = truth.x_px[i, b], truth.y_px[i, b]
            cx, cy, *_ = _moments(img, x - r, x + r, y - r, y + r)
            err.append((cx - x, cy - y))
    err = np.abs(np.array(err))
    assert err.max() < 0.1, err.max()
    # the fiducial mark too (the dots' size when fiducial_size is off)
    fx, fy = truth.fiducial_px
    cx, cy, vx, vy, _ = _moments(frames[0], fx - r, fx + r, fy - r, fy + r)
    assert abs(cx - fx) < 0.1 and abs(cy - fy) < 0.1
    assert truth.fiducial_sigma_px == pytest.approx(truth.dot_sigma_px)


def test_clean_truth_is_the_trajectory_at_mid_exposure(tmp_path, traj):
    truth = _render(tmp_path / "run", traj, LabNuisances.clean(), seconds=0.2)
    t, z, p = traj
    for i in range(truth.frames):
        assert truth.t_s[i] == pytest.approx(truth.exposure_start_s[i] + truth.exposure_ms / 2e3)
        want = np.array([np.interp(truth.t_s[i], t, z[:, b]) for b in range(N_BEADS)]) * 1e3
        np.testing.assert_allclose(truth.h_mm[i], want, atol=1e-9)
        assert truth.plate_mm[i] == pytest.approx(np.interp(truth.t_s[i], t, p) * 1e3, abs=1e-9)
    period = 1.0 / truth.fps_hz
    np.testing.assert_allclose(np.diff(truth.exposure_start_s), period, rtol=1e-9)
    assert t[0] <= truth.exposure_start_s[0] < t[0] + period


def test_streaks_centroid_is_the_exposure_mean_and_length_the_path(tmp_path, traj):
    exposure_ms = 3.0
    truth = _render(tmp_path / "run", traj, lab_case("motion_blur"), exposure_ms=exposure_ms)
    frames = _png_frames(truth)
    s2 = truth.dot_sigma_px ** 2 + 1.0 / 12.0      # a pixel-integrated Gaussian's variance
    long_streaks = 0
    for i, img in enumerate(frames):
        path = _brute_exposure_path(traj, truth.exposure_start_s[i], exposure_ms * 1e-3)
        np.testing.assert_allclose(truth.h_mm[i], path.mean(axis=0), atol=0.002)  # 0.02 px
        py = np.stack([_to_px(truth, path[:, b])[1] for b in range(N_BEADS)], axis=1)
        for b in range(N_BEADS):
            lo, hi = py[:, b].min() - 6.0, py[:, b].max() + 6.0
            others = np.delete(py, b, axis=1)
            if np.any((others > lo - 6.0) & (others < hi + 6.0)):
                continue                         # another streak in the window
            x = truth.x_px[i, b]
            cx, cy, vx, vy, _ = _moments(img, x - 6.0, x + 6.0, lo, hi)
            assert abs(cx - truth.x_px[i, b]) < 0.1 and abs(cy - truth.y_px[i, b]) < 0.1
            var_path = py[:, b].var()
            assert vy == pytest.approx(s2 + var_path, rel=0.05, abs=0.05)
            long_streaks += var_path > 4.0
    assert long_streaks >= 5                     # the check saw streaks > 7 px long


# ------------------------------------------------------------- dropped and duplicated frames

def test_dropped_frames_are_absent_and_listed_duplicates_repeat(tmp_path, traj):
    nz = replace(LabNuisances.clean(), dropped_frames=True, duplicated_frames=True,
                 dropped_frame_rate=0.15, duplicated_frame_rate=0.15)
    truth = _render(tmp_path / "run", traj, nz)
    frames = _png_frames(truth)
    assert len(frames) == truth.frames
    assert truth.dropped_camera_frames.size >= 1 and truth.is_duplicate.sum() >= 1
    n_cam = truth.frames - truth.is_duplicate.sum() + truth.dropped_camera_frames.size
    assert sorted(set(truth.camera_frame) | set(truth.dropped_camera_frames)) == list(range(n_cam))
    assert not set(truth.camera_frame) & set(truth.dropped_camera_frames)
    # every written frame shows its own truth row ...
    r = 5.0 * truth.dot_sigma_px
    for i, img in enumerate(frames):
        for b in range(truth.beads):
            x, y = truth.x_px[i, b], truth.y_px[i, b]
            cx, cy, *_ = _moments(img, x - r, x + r, y - r, y + r)
            assert abs(cx - x) < 0.1 and abs(cy - y) < 0.1
    # ... and none shows a dropped instant (brute force from the trajectory)
    t, z, _ = traj
    for td in truth.dropped_t_s:
        hd = np.array([np.interp(td, t, z[:, b]) for b in range(N_BEADS)]) * 1e3
        apart = np.abs(truth.h_mm - hd[None, :]).max(axis=1) / truth.mm_per_px
        assert apart.min() > 1.0
    # a duplicate is its original again: same truth, same image
    df = truth.to_frame()
    for i in np.flatnonzero(truth.is_duplicate):
        a, b = df.iloc[i].drop(["video_frame", "is_duplicate"]), df.iloc[i - 1].drop(
            ["video_frame", "is_duplicate"])
        pd.testing.assert_series_equal(a, b, check_names=False)
        assert not df["is_duplicate"].iloc[i - 1]
        np.testing.assert_array_equal(frames[i], frames[i - 1])


def test_dropped_and_duplicated_frames_in_an_avi(tmp_path, traj):
    nz = replace(lab_case("dropped_frames"), duplicated_frames=True)
    truth = _render(tmp_path / "run", traj, nz, container="avi")
    cap = cv2.VideoCapture(str(truth.video_path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    n_cam = truth.frames - truth.is_duplicate.sum() + truth.dropped_camera_frames.size
    assert len(frames) == truth.frames == n_cam - truth.dropped_camera_frames.size \
        + truth.is_duplicate.sum()
    for i in np.flatnonzero(truth.is_duplicate):
        np.testing.assert_array_equal(frames[i], frames[i - 1])


# --------------------------------------------------------------- geometry of the image

def test_tilt_and_roll_truth_is_one_rotation_and_the_dots_follow_it(tmp_path, traj):
    nz = replace(LabNuisances.clean(), axis_tilt=True, camera_roll=True)
    truth = _render(tmp_path / "run", traj, nz, seconds=0.25)
    assert truth.column_angle_deg == pytest.approx(nz.axis_tilt_deg + nz.camera_roll_deg)
    ax = truth.axis_px_per_mm
    assert math.degrees(math.atan2(ax[0], -ax[1])) == pytest.approx(truth.column_angle_deg, abs=1e-9)
    assert np.hypot(*ax) == pytest.approx(1.0 / truth.mm_per_px)
    assert ax @ truth.across_px_per_mm == pytest.approx(0.0, abs=1e-9)
    # pixel truth and height truth agree through the stated map
    x, y = _to_px(truth, truth.h_mm)
    np.testing.assert_allclose(truth.x_px, x, atol=1e-9)
    np.testing.assert_allclose(truth.y_px, y, atol=1e-9)
    fx, fy = _to_px(truth, -truth.fiducial_offset_mm, sl._FIDUCIAL_U_MM)
    np.testing.assert_allclose(truth.fiducial_px, [fx, fy], atol=1e-9)
    # and the rendered dots sit there
    frames = _png_frames(truth)
    r = 5.0 * truth.dot_sigma_px
    for i, img in enumerate(frames):
        for b in range(truth.beads):
            x, y = truth.x_px[i, b], truth.y_px[i, b]
            cx, cy, *_ = _moments(img, x - r, x + r, y - r, y + r)
            assert abs(cx - x) < 0.1 and abs(cy - y) < 0.1
    # the image scale of the truth: neighbours at rest are a diameter apart in the image
    gap = np.hypot(np.diff(truth.x_px, axis=1), np.diff(truth.y_px, axis=1)) * truth.mm_per_px
    assert gap.min() > D_MM * (1 - 1e-3)


# ------------------------------------------------------------------- the sensor's noise

def test_read_noise_and_shot_noise_have_their_stated_variance(tmp_path, traj):
    nz = replace(LabNuisances.clean(), read_noise=True)
    truth = _render(tmp_path / "read", traj, nz, seconds=0.1)
    img = _png_frames(truth)[0]
    flat = img[:, :20]                           # far from the column: black level + noise
    assert flat.mean() == pytest.approx(nz.black_level_dn, abs=0.1)
    assert flat.std() == pytest.approx(math.sqrt(nz.read_noise_dn ** 2 + 1 / 12), rel=0.05)

    nz = replace(LabNuisances.clean(), groove=True, shot_noise=True)
    truth = _render(tmp_path / "shot", traj, nz, seconds=0.1)
    img = _png_frames(truth)[0]
    flat = img[:, :20]                           # the brass face, uniform without texture
    level_dn = nz.brass_level_fs * 255.0
    assert flat.mean() == pytest.approx(level_dn, abs=0.1)
    want = math.sqrt(level_dn * 255.0 / nz.full_well_e + 1 / 12)
    assert flat.std() == pytest.approx(want, rel=0.05)


def test_hot_pixels_are_fixed_on_the_sensor(tmp_path, traj):
    nz = lab_case("hot_pixels")
    truth = _render(tmp_path / "run", traj, nz, seconds=0.15)
    frames = _png_frames(truth)
    w, h = truth.image_size_px
    far = np.zeros((h, w), bool)
    far[:, :30] = True                           # away from the dots
    lit = [(f > 0) & far for f in frames]
    assert lit[0].sum() == pytest.approx(nz.hot_pixel_fraction * far.sum(), rel=0.6, abs=3)
    assert lit[0].sum() >= 1
    for m in lit[1:]:
        np.testing.assert_array_equal(m, lit[0])


def test_defocus_widens_the_dots_by_the_disc_variance(tmp_path, traj):
    nz = lab_case("defocus")
    truth = _render(tmp_path / "run", traj, nz, seconds=0.1)
    img = _png_frames(truth)[0]
    k = sl._disc_kernel(nz.defocus_radius_px)
    yy, xx = np.mgrid[:k.shape[0], :k.shape[1]]
    k_var = (k * (xx - (k.shape[1] - 1) / 2) ** 2).sum()
    assert k_var == pytest.approx(nz.defocus_radius_px ** 2 / 4, rel=0.1)   # a disc's variance
    want = truth.dot_sigma_px ** 2 + 1 / 12 + k_var
    r = 6.0 * math.sqrt(want)
    for b in range(truth.beads):
        x, y = truth.x_px[0, b], truth.y_px[0, b]
        cx, cy, vx, vy, _ = _moments(img, x - r, x + r, y - r, y + r)
        assert abs(cx - x) < 0.1 and abs(cy - y) < 0.1
        assert vx == pytest.approx(want, rel=0.1)


# ---------------------------------------------------------------- the run folder written

@pytest.mark.parametrize("write_mm_per_px, fiducial", [(True, True), (False, False)])
def test_experiment_toml_reads_back(tmp_path, traj, write_mm_per_px, fiducial):
    truth = _render(tmp_path / "run", traj, LabNuisances.clean(), seconds=0.1, container="avi",
                    write_mm_per_px=write_mm_per_px, fiducial=fiducial, fiducial_offset_mm=4.5,
                    exposure_ms=1.5)
    exp = read_experiment(tmp_path / "run")
    assert exp.beads == N_BEADS and exp.bead_diameter_mm == D_MM
    assert exp.frequency_hz == F_HZ and exp.amplitude_mm == A_MM
    assert exp.fps == 50.0 and exp.exposure_ms == 1.5
    assert exp.video_path == tmp_path / "run" / "video.avi" == truth.video_path
    assert exp.mm_per_px == (truth.mm_per_px if write_mm_per_px else None)
    assert exp.fiducial_offset_mm == (4.5 if fiducial else None)
    assert (truth.fiducial_px is not None) == fiducial
    assert truth.mm_per_px_written == write_mm_per_px
    back = read_lab_truth(tmp_path / "run")
    pd.testing.assert_frame_equal(back.to_frame(), truth.to_frame())
    assert back.to_json_dict() == truth.to_json_dict()
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == \
        ["experiment.toml", "truth.json", "truth.parquet", "video.avi"]
    assert list(tmp_path.iterdir()) == [tmp_path / "run"]       # no temporary left


@pytest.mark.parametrize("case", LAB_CASES)
def test_every_case_renders_and_reads_back(tmp_path, traj, case):
    truth = _render(tmp_path / case, traj, lab_case(case), seconds=0.12, container="avi")
    cap = cv2.VideoCapture(str(truth.video_path))
    declared = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    assert len(frames) == declared == truth.frames == len(pd.read_parquet(tmp_path / case /
                                                                          "truth.parquet"))
    w, h = truth.image_size_px
    assert frames[0].shape == (h, w, 3)
    spread = np.abs(frames[0][:, :, 0].astype(int) - frames[0][:, :, 2]).max()
    assert (spread > 10) == lab_case(case).colour    # grey frames decode with equal channels
    assert truth.fourcc == "MJPG"
    assert truth.mjpg_quality == (lab_case(case).mjpg_quality if lab_case(case).compression else 100)


def test_mp4_container(tmp_path, traj):
    truth = _render(tmp_path / "run", traj, LabNuisances.all(), seconds=0.12, container="mp4")
    assert truth.fourcc in ("avc1", "mp4v") and truth.video_path.name == "video.mp4"
    cap = cv2.VideoCapture(str(truth.video_path))
    n = 0
    while cap.grab():
        n += 1
    cap.release()
    assert n == truth.frames
    assert read_experiment(tmp_path / "run").video_path == truth.video_path


# ----------------------------------------------------------- the truth's own summaries

def test_h_cm_and_density_against_brute_force(tmp_path, traj):
    nz = replace(LabNuisances.clean(), duplicated_frames=True, duplicated_frame_rate=0.2)
    truth = _render(tmp_path / "run", traj, nz)
    df = pd.read_parquet(tmp_path / "run" / "truth.parquet")
    for include in (False, True):
        total, frames = 0.0, 0
        for _, row in df.iterrows():
            if row["is_duplicate"] and not include:
                continue
            total += sum(row[f"h{k}_mm"] for k in range(1, N_BEADS + 1)) / N_BEADS
            frames += 1
        assert truth.h_cm_mm(include_duplicates=include) == pytest.approx(total / frames, rel=1e-12)
        edges = np.linspace(-5.0, 70.0, 31)
        counts = np.zeros(30)
        for _, row in df.iterrows():
            if row["is_duplicate"] and not include:
                continue
            for k in range(1, N_BEADS + 1):
                h = row[f"h{k}_mm"]
                for j in range(30):
                    if edges[j] <= h < edges[j + 1]:
                        counts[j] += 1
        dens = truth.density_per_mm(edges, include_duplicates=include)
        np.testing.assert_allclose(dens, counts / frames / np.diff(edges), rtol=1e-12)
        assert (dens * np.diff(edges)).sum() == pytest.approx(N_BEADS)
    assert truth.h_cm_mm() != truth.h_cm_mm(include_duplicates=True)


@pytest.fixture(scope="module")
def small_truth(tmp_path_factory, traj):
    return _render(tmp_path_factory.mktemp("small") / "run", traj, LabNuisances.clean(), seconds=0.1)


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_density_integrates_to_the_beads_inside(small_truth, data):
    f = data.draw(st.integers(1, 8))
    n = data.draw(st.integers(1, 6))
    h = np.array(data.draw(st.lists(st.floats(-10, 80, allow_nan=False), min_size=f * n,
                                    max_size=f * n))).reshape(f, n)
    edges = np.sort(np.array(data.draw(st.lists(st.floats(-20, 90), min_size=2, max_size=12,
                                                unique=True))))
    assume(np.all(np.diff(edges) > 1e-6))  # bins of a width (a denormal one holds infinite density)
    truth = replace(small_truth, h_mm=h, is_duplicate=np.zeros(f, bool), t_s=np.zeros(f))
    dens = truth.density_per_mm(edges)
    assert np.all(dens >= 0)
    inside = ((h >= edges[0]) & (h <= edges[-1])).sum()
    assert (dens * np.diff(edges)).sum() == pytest.approx(inside / f, rel=1e-9, abs=1e-12)
    assert truth.h_cm_mm() == pytest.approx(h.mean(), rel=1e-9, abs=1e-9)


# ------------------------------------------------------------------ presets and errors

def test_lab_cases_each_switch_one_nuisance():
    assert LAB_CASES[0] == "clean" and LAB_CASES[-1] == "all"
    assert len(set(LAB_CASES)) == len(LAB_CASES)
    assert LabNuisances.clean().enabled == ()
    assert set(LabNuisances.all().enabled) == set(LAB_CASES[1:-1])
    assert LabNuisances() == LabNuisances.all()
    for name in LAB_CASES[1:-1]:
        assert lab_case(name).enabled == (name,)
    with pytest.raises(ParameterError, match="unknown case 'glare'.*clean"):
        lab_case("glare")
    with pytest.raises(ParameterError, match="dot_sigma_mm"):
        LabNuisances(dot_sigma_mm=-0.1)
    with pytest.raises(ParameterError, match="motion_blur"):
        LabNuisances(motion_blur=1)


def test_bad_arguments_are_named(tmp_path, traj):
    t, z, p = traj
    kw = dict(bead_diameter_mm=D_MM, frequency_hz=F_HZ, amplitude_mm=A_MM, progress=False)
    rng = np.random.default_rng(0)
    with pytest.raises(ParameterError, match="rng"):
        render_lab_run(tmp_path / "a", t, z, p, rng=np.random.RandomState(0), **kw)
    with pytest.raises(ParameterError, match="container"):
        render_lab_run(tmp_path / "a", t, z, p, rng=rng, container="mkv", **kw)
    with pytest.raises(ParameterError, match="exposure_ms"):
        render_lab_run(tmp_path / "a", t, z, p, rng=rng, exposure_ms=20.0, **kw)
    with pytest.raises(ParameterError, match="z_m: expected shape"):
        render_lab_run(tmp_path / "a", t, z[:-1], p, rng=rng, **kw)
    with pytest.raises(ParameterError, match=r"t_s: expected strictly increasing.*t_s\[3\]"):
        render_lab_run(tmp_path / "a", np.r_[t[:3], t[2], t[4:]], z, p, rng=rng, **kw)
    with pytest.raises(ParameterError, match="too short"):
        render_lab_run(tmp_path / "a", t[:10], z[:10], p[:10], rng=rng, **kw)
    with pytest.raises(ParameterError, match="width_px.*too narrow"):
        render_lab_run(tmp_path / "a", t, z, p, rng=rng, width_px=32, **kw)
    assert list(tmp_path.iterdir()) == []


def test_folders_are_never_clobbered_and_interrupts_leave_nothing(tmp_path, traj, monkeypatch):
    user = tmp_path / "recording"
    user.mkdir()
    (user / "video.avi").write_bytes(b"a user's recording")
    for overwrite in (False, True):
        with pytest.raises(ParameterError, match="not empty"):
            _render(user, traj, LabNuisances.clean(), seconds=0.1, overwrite=overwrite)
    assert (user / "video.avi").read_bytes() == b"a user's recording"

    first = _render(tmp_path / "run", traj, LabNuisances.clean(), seconds=0.1, seed=1)
    with pytest.raises(ParameterError, match="overwrite=True"):
        _render(tmp_path / "run", traj, LabNuisances.clean(), seconds=0.1)
    second = _render(tmp_path / "run", traj, LabNuisances.clean(), seconds=0.15, seed=2,
                     overwrite=True)
    back = read_lab_truth(tmp_path / "run")
    pd.testing.assert_frame_equal(back.to_frame(), second.to_frame())
    assert back.frames != first.frames

    calls = {"n": 0}
    real = sl._render_frame

    def interrupted(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(sl, "_render_frame", interrupted)
    before = sorted(tmp_path.iterdir())
    with pytest.raises(KeyboardInterrupt):
        _render(tmp_path / "new", traj, LabNuisances.clean(), seconds=0.2)
    with pytest.raises(KeyboardInterrupt):
        calls["n"] = 0
        _render(tmp_path / "run", traj, LabNuisances.clean(), seconds=0.2, overwrite=True)
    assert sorted(tmp_path.iterdir()) == before                 # nothing new, no temporary
    pd.testing.assert_frame_equal(read_lab_truth(tmp_path / "run").to_frame(), second.to_frame())
