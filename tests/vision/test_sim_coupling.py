"""The pipeline on videos rendered from the event-driven simulation (sim -> forward model -> vision)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from beadcol.fitting.sim_vision import sim_trajectory
from beadcol.fitting.cli import main
from tests.vision._helpers import SMALL, make_run
from beadcol.vision import analyse_run

DEMO = Path(__file__).resolve().parents[2] / "data" / "demo" / "steel-n10-f21"


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """``beadcol video data/demo/steel-n10-f21 --json`` and the demo's ground truth."""
    import contextlib
    import io
    out = tmp_path_factory.mktemp("demo_out")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["video", str(DEMO), "--out", str(out), "--json"])
    assert rc == 0
    return json.loads(buf.getvalue().strip().splitlines()[-1]), json.loads(
        (DEMO / "truth.json").read_text())


def test_demo_json_against_the_sim_truth(demo):
    d, truth = demo
    assert truth["sim"]["seed"] >= 0 and truth["frames_written"] == d["frames"]
    assert d["beads_detected_fraction"] > 0.95
    assert d["scale_source"] == "bead diameter + gravity" and d["zero_source"] == "fiducial"
    assert d["mm_per_px"] == pytest.approx(truth["mm_per_px"], rel=0.01)
    # both scales and their errors, and the combination by inverse variance
    sd, ed = d["mm_per_px_diameter"], d["mm_per_px_diameter_err"]
    sg, eg = d["mm_per_px_gravity"], d["mm_per_px_gravity_err"]
    assert d["gravity_m_s2"] == 9.81 and 0 < eg < ed
    assert d["mm_per_px"] == pytest.approx((sd / ed ** 2 + sg / eg ** 2) / (ed ** -2 + eg ** -2))
    assert d["mm_per_px_err"] == pytest.approx((ed ** -2 + eg ** -2) ** -0.5)
    for s, e in ((sd, ed), (sg, eg)):
        assert abs(s - truth["mm_per_px"]) < 2 * e
    # detection and zero: h_cm in px above the true zero, at the true scale, within 1 % of d
    h_true_scale = d["h_cm_mm"] * truth["mm_per_px"] / d["mm_per_px"]
    assert abs(h_true_scale - truth["h_cm_mm"]) < 0.01 * truth["bead_diameter_mm"]
    dz = d["z_mm"][1] - d["z_mm"][0]
    assert abs(sum(d["density"]) * dz - truth["beads"]) < 1e-6
    # the quoted calibration error holds the miss of the scale from the diameter
    assert abs(d["h_cm_mm"] - truth["h_cm_mm"]) < 2 * d["h_cm_cal_err_mm"]
    assert d["h_cm_err_mm"] == pytest.approx(np.hypot(d["h_cm_stat_err_mm"], d["h_cm_cal_err_mm"]))
    assert len(d["z_cal_err_mm"]) == len(d["z_mm"])


def test_demo_h_cm_within_one_percent_of_d(demo):
    """Issue 3's target on the demo, without camera.mm_per_px: met with the scale from gravity
    combined with the diameter's (the diameter's alone read +1.45 % of d here; its Cramer--Rao
    bound at 300 frames is 1.0 % of d RMS).  The demo's g is the default, 9.81 m/s^2, which is
    the simulation's."""
    d, truth = demo
    assert abs(d["h_cm_mm"] - truth["h_cm_mm"]) < 0.01 * truth["bead_diameter_mm"]


def test_density_profile_matches_the_sims_own(tmp_path):
    """rho(z) from the video of a simulated run against the simulation's profile, bin by bin.

    21 Hz at 50 fps samples all drive phases (20 Hz would see 5).  Errors: the
    pipeline's block scatter and the simulation's counting error."""
    tr, res, dz = sim_trajectory(300, beads=4, eps=0.7, diameter_mm=3.0, frequency_hz=21.0,
                                 amplitude_mm=1.2, transient_periods=100, profile_bins_per_d=5,
                                 seed=3)
    make_run(tmp_path, np.random.default_rng(4), camera=SMALL, n_frames=300, trajectory=tr,
             amplitude_mm=1.2)
    out = analyse_run(tmp_path, bin_mm=dz)
    assert out.beads_detected_fraction > 0.95
    assert out.h_cm_mm == pytest.approx(res.h_cm_m * 1e3, abs=0.01 * 3.0 + 3 * out.h_cm_stat_err_mm)
    p = res.profile
    zs, rs, es = p.z_m.to_numpy() * 1e3, p.rho_per_m.to_numpy() * 1e-3, p.rho_err_per_m.to_numpy() * 1e-3
    i = np.searchsorted(out.z_mm, zs - 1e-6 * dz)
    ok = (i < out.z_mm.size)
    i, zs, rs, es = i[ok], zs[ok], rs[ok], es[ok]
    np.testing.assert_allclose(out.z_mm[i], zs, atol=1e-6)  # the bins are aligned
    used = (rs > 0) | (out.density_per_mm[i] > 0)
    assert used.sum() > 15
    pull = (out.density_per_mm[i] - rs)[used] / np.hypot(es, out.density_err_per_mm[i])[used]
    assert np.mean(pull ** 2) < 3.0  # block errors are themselves noisy (20 blocks)
    assert np.max(np.abs(pull)) < 4.5
    # everything the simulation puts in the bins the video sees too
    assert np.sum(out.density_per_mm[i]) * dz == pytest.approx(4.0, abs=0.05)


@pytest.mark.slow
def test_calibration_errors_cover_the_truth(tmp_path):
    """Coverage of the calibration error of h_cm against the forward model's truth (the mean
    height of the same exposures) over independent simulated runs: scale from the bead diameter
    with a fiducial, and no fiducial with the scale given (the fallback zero).  Before this
    test, the quoted errors covered 5 % / 15 % and 10 % / 20 % of such runs within 1 / 2 sigma
    (20 runs of 300 frames); now, over this test's 24 runs, 75 % / 100 % and 62 % / 88 %
    (median |pull| 0.73 and 0.38).

    24 runs: with 6, the outcome was the draw's (after a change of the simulation's contact
    search, the fallback zero's first 6 pulls were all but one within 0.21 sigma, median 0.19,
    failing the median criterion that the 24 pass).

    This dense column (eps = 0.7) has almost no free flight, so the scale from gravity must be
    rejected and the scale is the diameter's (before the gravity fit's width and count checks,
    it accepted blends of spoilt triples in 6 of 48 such videos, 0.3-1.0 % off); a gravity scale
    accepted here must hold within 3 of its sigmas.  The gravity
    and combined scales' coverage is tested on a free-flying column in ``test_gravity.py``."""
    from dataclasses import replace

    from beadcol.common.runfolder import read_experiment
    from beadcol.vision.synthetic import render_run
    pulls = {"scale": [], "zero": []}
    n_runs = 24
    n_gravity = 0
    for j in range(n_runs):
        tr, _, _ = sim_trajectory(160, beads=4, eps=0.7, diameter_mm=3.0, frequency_hz=21.0,
                                  amplitude_mm=1.2, transient_periods=40, seed=300 + j)
        for case, cam in (("scale", SMALL), ("zero", replace(SMALL, fiducial_offset_mm=None))):
            folder = tmp_path / f"{case}{j}"
            info = render_run(folder, tr, cam, bead_diameter_mm=3.0, frequency_hz=21.0,
                              amplitude_mm=1.2, rng=np.random.default_rng(400 + j),
                              n_frames=160, write_mm_per_px=False)
            exp = read_experiment(folder)
            if case == "zero":
                exp = replace(exp, mm_per_px=SMALL.mm_per_px)
            r = analyse_run(replace(exp, gravity_m_s2=9.81))
            assert r.beads_detected_fraction > 0.95
            c = r.calibration
            if case == "scale" and c.mm_per_px_gravity is not None:  # rare here: held to its error
                n_gravity += 1
                assert abs(c.mm_per_px_gravity - SMALL.mm_per_px) < 3 * c.mm_per_px_gravity_err
            assert r.h_cm_err_mm == pytest.approx(np.hypot(r.h_cm_stat_err_mm, r.h_cm_cal_err_mm))
            pulls[case].append((r.h_cm_mm - info["h_cm_mm"]) / r.h_cm_cal_err_mm)
    for case, p in pulls.items():
        a = np.abs(p)
        assert np.sum(a < 2) >= 5 * n_runs // 6, (case, np.round(p, 2))
        assert np.sum(a < 1) >= 2 * n_runs // 6, (case, np.round(p, 2))
        assert np.median(a) > 0.25, (case, np.round(p, 2))  # not inflated out of use
    assert n_gravity <= n_runs // 6  # almost no free flight: the diameter's scale (0 of 24 now)


def test_edge_fisher_bound_of_a_smeared_uniform():
    """The bench's Cramer--Rao bound of the distance distribution's edge on a case with a
    closed form: gaps uniform on [0, L] smeared by N(0, s) have the Fisher information of a
    shift 2 K / (L s) per distance, K = int phi^2 / Phi (two edges, L >> s)."""
    from scipy.special import ndtr

    from beadcol.benchmarks.vision import MIN_POOLED_GAPS, _edge_fisher_bound
    z = np.linspace(-12, 12, 200001)
    phi = np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)
    k = np.sum(phi ** 2 / np.maximum(ndtr(z), 1e-300)) * (z[1] - z[0])  # 0.903
    length, s, n = 2.0, 0.08, 2700
    gaps = np.random.default_rng(5).uniform(0, length, 400000)
    expected = 1 / np.sqrt(n * 2 * k / (length * s))
    assert _edge_fisher_bound(gaps, s, n) == pytest.approx(expected, rel=0.05)
    # a step twice as sharp carries twice the information
    assert _edge_fisher_bound(gaps, s / 2, n) == pytest.approx(expected / np.sqrt(2), rel=0.05)
    assert np.isnan(_edge_fisher_bound(gaps[:MIN_POOLED_GAPS - 1], s, n))
