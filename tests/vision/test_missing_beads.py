"""Beads missing at the top or the bottom of the column: rho(z) and h_cm account for them.

The same column is filmed twice with the same noise: complete, and with the top (or the
bottom) bead gone from 30 % of the frames (15 % for a column that flies), chosen at random
(its dot moved out of the picture during those exposures).  The frames with a bead missing
are kept; the bead's place is filled in from the complete frames that look like its frame,
over the ways of numbering the beads found (docs/vision.md, "Beads not found").  Against the truth of the same frames, the complete video's h_cm and profile are
the reference: the video with beads missing must stay close to them, while the average of
the beads found alone (what ignoring the missing beads gives) is far off.
"""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.vision import analyse_run
from beadcol.vision.synthetic import Trajectory, render_run
from tests.vision._helpers import D_MM, SMALL, bouncing, replace

N_FRAMES = 150
LOSS = 0.3


def _render(folder, tr, cam, seed, t0_s=None, frequency_hz=20.0, amplitude_mm=1.0):
    render_run(folder, tr, cam, bead_diameter_mm=D_MM, frequency_hz=frequency_hz,
               amplitude_mm=amplitude_mm, rng=np.random.default_rng(seed), n_frames=N_FRAMES,
               t0_s=t0_s)
    return pd.read_parquet(folder / "truth.parquet")


def _column(column, seed):
    """A trajectory and its drive: ``dense``, the kinematic column of beads in contact hopping
    about 1 mm; ``flying``, a simulated column (eps = 0.8, Gamma = 2.1) whose beads part."""
    if column == "dense":
        return bouncing(np.random.default_rng(seed), seconds=N_FRAMES / 50 + 0.5), 20.0, 1.0
    from beadcol.fitting.sim_vision import sim_trajectory
    tr, _, _ = sim_trajectory(N_FRAMES + 20, beads=4, eps=0.8, diameter_mm=D_MM,
                              frequency_hz=21.0, amplitude_mm=1.2, transient_periods=40, seed=seed)
    return tr, 21.0, 1.2


def _l1(res, z_true):
    w = float(res.z_mm[1] - res.z_mm[0])
    edges = np.r_[res.z_mm - w / 2, res.z_mm[-1] + w / 2]
    rho = np.histogram(z_true.ravel(), edges)[0] / (z_true.shape[0] * w)
    return float(np.sum(np.abs(res.density_per_mm - rho)) * w / z_true.shape[1])


@pytest.mark.parametrize("column, loss", [("dense", LOSS), ("flying", LOSS / 2)])
@pytest.mark.parametrize("where", ["top", "bottom"])
def test_beads_missing_at_an_end_do_not_bias_h_cm_or_the_profile(tmp_path, where, column, loss):
    """h_cm within 1.5 % of d of the complete video's (measured: dense -1.4 % top, +0.1 %
    bottom; flying -0.8 % and -0.1 %); the remainder is frames that could be missing either
    end (a column high in flight seen without its top bead looks like one low without its
    bottom bead)."""
    seed = 700
    tr, f_hz, a_mm = _column(column, seed)
    cam = replace(SMALL, glare_electrons=0.0)
    truth = _render(tmp_path / "complete", tr, cam, seed, frequency_hz=f_hz, amplitude_mm=a_mm)
    tk = truth.t_s.to_numpy()
    lost = np.flatnonzero(np.random.default_rng(seed + 1).random(N_FRAMES) < loss)
    z = np.array(tr.z_m, float)
    bead = 3 if where == "top" else 0
    for k in lost:  # out of the picture during the exposure of frame k
        z[np.abs(tr.t_s - tk[k]) < cam.exposure_ms * 1e-3, bead] = 10.0
    _render(tmp_path / "missing", Trajectory(tr.t_s, z, tr.plate_z_m), cam, seed,
            t0_s=float(tk[0]), frequency_hz=f_hz, amplitude_mm=a_mm)
    full = analyse_run(tmp_path / "complete")
    miss = analyse_run(tmp_path / "missing")
    zc = [f"z{i}_mm" for i in range(1, 5)]
    z_true = truth[zc].to_numpy()
    # the frames are kept, flagged, and the missing beads counted
    h = miss.heights
    assert miss.frames == N_FRAMES and miss.frames_partial == pytest.approx(lost.size, abs=3)
    assert miss.imputed_fraction == pytest.approx(lost.size / (4 * N_FRAMES), abs=0.01)
    assert np.all(h.loc[h.status == "partial", "beads_imputed"] == 1)
    # ignoring the missing beads is far off: the test can tell
    naive = float(np.nanmean(h[zc].to_numpy(), axis=1).mean())
    d_naive = naive - full.h_cm_mm
    assert abs(d_naive) > 0.1 * D_MM
    # filled in: h_cm within 1.5 % of d of the complete video's and 10 % of the naive shift
    d_h = miss.h_cm_mm - full.h_cm_mm
    assert abs(d_h) < 0.015 * D_MM and abs(d_h) < 0.1 * abs(d_naive), (d_h, d_naive)
    assert abs(full.h_cm_mm - z_true.mean()) < 0.01 * D_MM
    # the profile: within 0.05 N of the complete video's distance to the truth
    assert _l1(miss, z_true) < _l1(full, z_true) + 0.05


def _fill_mean(S, d, how):
    """Mean height over the frames of heights ``S`` (NaN where a bead is missing), each missing
    bead filled in from the complete frames: ``how='frame'`` conditioned on the frame
    (:class:`_ReferenceFrames`), ``'own'`` from its own distribution in its room."""
    from beadcol.vision.profiles import _ReferenceFrames
    ref = _ReferenceFrames(S[np.isfinite(S).all(axis=1)], d)
    out = S.copy()
    for f in np.flatnonzero(~np.isfinite(S).all(axis=1)):
        have = np.flatnonzero(np.isfinite(S[f]))
        for i in np.flatnonzero(~np.isfinite(S[f])):
            b, a = have[have < i], have[have > i]
            lo = S[f, b[-1]] + (i - b[-1]) * 0.9 * d if b.size else -np.inf
            hi = S[f, a[0]] - (a[0] - i) * 0.9 * d if a.size else np.inf
            if how == "frame":
                u, w = ref.fill(S[f], have, i, lo, hi)
                out[f, i] = w @ u
            else:
                x = ref.R[:, i]
                out[f, i] = x[(x > lo) & (x < hi)].mean()
    return out.mean()


@pytest.mark.parametrize("column", ["dense", "flying"])
@pytest.mark.parametrize("where", ["top", "bottom"])
def test_a_missing_bead_is_filled_in_from_frames_like_its_own(where, column):
    """The fill-in alone, on the forward models' true heights (numbering known): an end bead
    gone from 30 % of 600 frames at random.  Conditioned on the frame it lands within 0.5 % of
    d of the true mean height; from its own distribution in its room it does not (a top bead
    missing while the column rides low is put too high, a bottom bead too low)."""
    from beadcol.fitting.sim_vision import sim_trajectory
    rng = np.random.default_rng(11)
    n = 600
    if column == "dense":
        tr = bouncing(rng, seconds=n / 50 + 0.5)
    else:
        tr, _, _ = sim_trajectory(n + 20, beads=4, eps=0.8, diameter_mm=D_MM, frequency_hz=21.0,
                                  amplitude_mm=1.2, transient_periods=40, seed=5)
    t = tr.t_s[0] + np.arange(n) / 50.0
    z = np.stack([np.interp(t, tr.t_s, tr.z_m[:, i]) for i in range(4)], axis=1) * 1e3
    true = z.mean()
    S = z.copy()
    S[rng.random(n) < LOSS, 3 if where == "top" else 0] = np.nan
    frame = _fill_mean(S, D_MM, "frame") - true
    own = _fill_mean(S, D_MM, "own") - true
    assert abs(frame) < 0.005 * D_MM, (frame / D_MM, own / D_MM)
    assert abs(own) > 2 * abs(frame) and abs(own) > 0.005 * D_MM, (frame / D_MM, own / D_MM)


@pytest.mark.parametrize("where", ["top", "bottom"])
def test_beads_missing_do_not_bias_h_cm_on_the_second_forward_model(tmp_path, where):
    """The same on the second forward model (:mod:`vision.synthetic_lab`), a simulated column
    that flies (eps = 0.8, Gamma = 2.1): its frames decoded, and in 15 % of them, at random,
    the top (or the bottom) bead painted over with the video's median frame (a bead lost in
    the background), written as ``frames/*.png``.  h_cm within 1.5 % of d of the unpainted
    frames' (measured: +0.03 % top, +0.83 % bottom) and 10 % of the naive shift."""
    cv2 = pytest.importorskip("cv2")
    from beadcol.fitting.sim_vision import sim_trajectory
    from beadcol.vision.synthetic_lab import lab_case, render_lab_run
    seed = 700
    tr, _, _ = sim_trajectory(N_FRAMES + 10, beads=4, eps=0.8, diameter_mm=D_MM,
                              frequency_hz=21.0, amplitude_mm=1.2, transient_periods=40, seed=seed)
    n_t = int(np.searchsorted(tr.t_s, tr.t_s[0] + (N_FRAMES + 1) / 50.0))
    truth = render_lab_run(tmp_path / "lab", tr.t_s[:n_t], tr.z_m[:n_t], tr.plate_z_m[:n_t],
                           bead_diameter_mm=D_MM, frequency_hz=21.0, amplitude_mm=1.2,
                           nuisances=lab_case("clean"), progress=False,
                           rng=np.random.default_rng(seed))
    cap = cv2.VideoCapture(str(truth.video_path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    frames = np.array(frames)
    background = np.median(frames, axis=0).astype(frames.dtype)
    bead = 3 if where == "top" else 0
    lost = np.flatnonzero(np.random.default_rng(seed + 1).random(len(frames)) < LOSS / 2)
    painted = frames.copy()
    yy, xx = np.mgrid[:frames.shape[1], :frames.shape[2]]
    r = 4 * truth.dot_sigma_px + 2
    for k in lost:
        m = (xx - truth.x_px[k, bead]) ** 2 + (yy - truth.y_px[k, bead]) ** 2 < r * r
        painted[k][m] = background[m]
    for name, video in (("complete", frames), ("missing", painted)):
        (tmp_path / name / "frames").mkdir(parents=True)
        (tmp_path / name / "experiment.toml").write_bytes(
            (tmp_path / "lab" / "experiment.toml").read_bytes())
        for i, f in enumerate(video):
            cv2.imwrite(str(tmp_path / name / "frames" / f"{i:05d}.png"), f)
    full = analyse_run(tmp_path / "complete")
    miss = analyse_run(tmp_path / "missing")
    assert miss.frames_partial == pytest.approx(lost.size, abs=3)
    zc = [f"z{i}_mm" for i in range(1, 5)]
    d_naive = float(np.nanmean(miss.heights[zc].to_numpy(), axis=1).mean()) - full.h_cm_mm
    assert abs(d_naive) > 0.1 * D_MM
    d_h = miss.h_cm_mm - full.h_cm_mm
    assert abs(d_h) < 0.015 * D_MM and abs(d_h) < 0.1 * abs(d_naive), (d_h, d_naive)
    assert abs(full.h_cm_mm - truth.h_cm_mm()) < 0.01 * D_MM


@settings(max_examples=40, deadline=None)
@given(n_beads=st.integers(3, 7), seed=st.integers(0, 2 ** 31 - 1), n_missing=st.integers(1, 2))
def test_every_numbering_fills_its_missing_beads_inside_their_room(n_beads, seed, n_missing):
    """Invariants of the fill-in over numberings: each numbering allowed fills exactly the
    beads it leaves out, each with weights summing to 1, inside the room the beads found
    leave it; the numbering that leaves out the beads really missing is among them."""
    from beadcol.vision.profiles import _ReferenceFrames, _room
    rng = np.random.default_rng(seed)
    d = 15.0
    R = np.cumsum(d + rng.exponential(4.0, (300, n_beads)), axis=1) - d / 2
    ref = _ReferenceFrames(R, d)
    true = R[rng.integers(300)]
    lost = np.sort(rng.choice(n_beads, size=min(n_missing, n_beads - 1), replace=False))
    keep = np.setdiff1d(np.arange(n_beads), lost)
    mix = ref.mixture(true[keep], 0.0, np.inf, 3.0, [])
    assert mix is not None
    assert tuple(lost.tolist()) in [m[0] for m in mix]
    for missing, ll, fills in mix:
        assert np.isfinite(ll) and len(fills) == len(missing)
        lab = np.setdiff1d(np.arange(n_beads), missing)
        sf = np.full(n_beads, np.nan)
        sf[lab] = true[keep]
        for i, (u, w) in zip(missing, fills):
            lo, hi = _room(sf, lab, i, 0.0, d)
            assert w.sum() == pytest.approx(1.0)
            assert np.all(w[(u <= lo) | (u >= hi)] == 0)
