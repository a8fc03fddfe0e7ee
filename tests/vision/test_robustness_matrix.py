"""A fast slice of the robustness matrix of ``beadcol bench vision`` (both forward models).

Short videos of the reference column (N = 6, Gamma = 2.7, ``mm_per_px`` given) rendered by
the first forward model (:mod:`vision.synthetic`) and by the second
(:mod:`vision.synthetic_lab`, written apart from it and from the analysis), analysed by
the full path: on every case h_cm within 1 % of d of the truth of the same frames, the
density profile within 0.1 N of the truth's (L1), nothing refused.  The whole matrix (every
nuisance alone and all together, two N, two Gamma, with and without ``mm_per_px``) is
``beadcol bench vision --matrix only``; its table is in docs/vision.md.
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
