"""A fast slice of the robustness matrix of ``beadcol bench vision`` (both forward models).

Short videos of the reference column (N = 6, Gamma = 2.7, ``mm_per_px`` given) rendered by
the first forward model (:mod:`vision.synthetic`) and by the second
(:mod:`vision.synthetic_lab`, written apart from it and from the analysis), analysed by
the full path: on every case h_cm within 1 % of d of the truth of the same frames, the
density profile within 0.1 N of the truth's (L1 on bins of d/2), nothing refused; and the
sparse, flying column (N = 6, Gamma = 4.4) without ``mm_per_px``, both models.  The whole
matrix (every nuisance alone and all together, two N, two Gamma, with and without
``mm_per_px``) is ``beadcol bench vision --matrix only``; its table is in docs/vision.md.
"""
from __future__ import annotations

import argparse

import pytest

from beadcol.benchmarks._vision_matrix import register_args, report, run_matrix

FIRST = ("clean", "glare", "mjpg")
LAB = ("clean", "glare_stripe", "plate_edge", "compression")
KEYS = [("first", c) for c in FIRST] + [("lab", c) for c in LAB]


@pytest.fixture(scope="module")
def matrix(tmp_path_factory):
    p = argparse.ArgumentParser()
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--repeat", type=int, default=1)
    register_args(p)
    cases = ",".join(sorted(set(FIRST) | set(LAB)))
    args = p.parse_args(["--matrix-frames", "120", "--matrix-cases", cases, "--beads", "6",
                         "--gammas", "2.7", "--scales", "given", "--baseline-ref", "none"])
    return run_matrix(args, tmp_path_factory.mktemp("matrix"))


SPARSE = (("first", "clean"), ("lab", "clean"))


@pytest.fixture(scope="module")
def sparse(tmp_path_factory):
    """The sparse, flying column (N = 6, Gamma = 4.4) without ``mm_per_px``: the scale and
    the selection's diameter must come from free fall (beads seldom touch)."""
    p = argparse.ArgumentParser()
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--repeat", type=int, default=1)
    register_args(p)
    args = p.parse_args(["--matrix-frames", "150", "--matrix-cases", "clean", "--beads", "6",
                         "--gammas", "4.4", "--scales", "measured", "--baseline-ref", "none"])
    return run_matrix(args, tmp_path_factory.mktemp("sparse"))


@pytest.mark.parametrize("renderer, case", SPARSE)
def test_sparse_column_without_mm_per_px_meets_the_targets(sparse, renderer, case):
    (r,) = [r for r in sparse["rows"] if (r["renderer"], r["case"]) == (renderer, case)]
    assert not r["refused"], r
    assert r["all_found"] > 0.9, r
    assert abs(r["h_err_pct_d"]) < 1.0, r
    assert r["l1_over_n"] < 0.1, r


@pytest.mark.parametrize("renderer, case", SPARSE)
def test_rows_score_the_scales_against_the_true_one(sparse, matrix, renderer, case):
    """Without ``mm_per_px`` the gravity scale is found on the flying column and lies within
    3 of its quoted errors of the renderer's true scale; with it, the scale used is the
    written one."""
    (r,) = [r for r in sparse["rows"] if (r["renderer"], r["case"]) == (renderer, case)]
    assert r["scale_gravity_pull"] is not None, r
    assert abs(r["scale_gravity_pull"]) < 3, r
    assert abs(r["scale_used_pull"]) < 3, r
    (g,) = [g for g in matrix["rows"] if (g["renderer"], g["case"]) == (renderer, case)]
    assert g["scale_source"] == "experiment.toml", g
    assert abs(g["scale_used_err_pct"]) < 1e-9, g


def test_l1_bins_do_not_score_the_truths_own_sampling():
    """The matrix's L1 compares densities, not the sampling of 150 frames: the truth's own
    heights moved by 1 % of d (within the h_cm target) stay far inside the L1 target on the
    matrix's bins (d/2), while on bins of d/10 the same move alone reaches the target."""
    from types import SimpleNamespace

    import numpy as np

    from beadcol.benchmarks._vision_matrix import D_MM, FREQ_HZ, L1_BIN_D, _l1
    from beadcol.fitting.sim_vision import sim_trajectory
    amp = 4.4 * 9.81 / (2 * np.pi * FREQ_HZ) ** 2 * 1e3
    tr, _, _ = sim_trajectory(150, fps=50.0, seed=3, beads=6, frequency_hz=FREQ_HZ,
                              amplitude_mm=amp, diameter_mm=D_MM)
    z = tr.z_m[::100][:150] * 1e3  # one height a frame (the trajectory at 5 kHz)
    w = D_MM / 10
    zc = np.arange(z.min() - D_MM, z.max() + D_MM, w) + w / 2

    def hist(h, e):
        return np.histogram(h.ravel(), e)[0] / (h.shape[0] * np.diff(e))

    e10 = np.r_[zc - w / 2, zc[-1] + w / 2]
    res = SimpleNamespace(z_mm=zc, density_per_mm=hist(z + 0.01 * D_MM, e10))
    assert L1_BIN_D == 0.5
    assert _l1(res, lambda e: hist(z, e), 6) < 0.05
    fine = float(np.sum(np.abs(res.density_per_mm - hist(z, e10))) * w / 6)
    assert fine > 0.08


def test_slice_covers_both_forward_models(matrix):
    rows = matrix["rows"]
    have = {(r["renderer"], r["case"]) for r in rows}
    assert set(KEYS) <= have and len(rows) == len(have)
    text = "\n".join(report(matrix))
    assert "first model" in text and "second model" in text


@pytest.mark.parametrize("renderer, case", KEYS)
def test_slice_meets_the_targets(matrix, renderer, case):
    (r,) = [r for r in matrix["rows"] if (r["renderer"], r["case"]) == (renderer, case)]
    assert not r["refused"], r
    assert abs(r["h_err_pct_d"]) < 1.0, r
    assert r["l1_over_n"] < 0.1, r
