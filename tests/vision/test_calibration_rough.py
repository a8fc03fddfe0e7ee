"""A calibration that cannot be measured well says so: flag, warning, and an error that covers it.

Two settings of the robustness matrix (first forward model) where the calibration misses the
matrix's 1 %-of-d target for h_cm: the dense column (N = 10, Gamma = 2.7) without
``mm_per_px`` (few free-flight triples for the gravity scale in 150 frames), and the sparse,
flying column (N = 6, Gamma = 4.4) without a fiducial (the bottom bead seldom caught on the
plate, so z = 0 is placed roughly).  Each must be flagged ``calibration_rough`` with h_cm's
error inside three quoted calibration errors; the same dense column with ``mm_per_px`` and a
fiducial is not flagged.
"""
from __future__ import annotations

import argparse

import pytest

from beadcol.benchmarks._vision_matrix import register_args, run_matrix


def _slice(tmp, *argv):
    p = argparse.ArgumentParser()
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--repeat", type=int, default=1)
    register_args(p)
    args = p.parse_args(["--matrix-frames", "150", "--renderers", "first", "--baseline-ref",
                         "none", *argv])
    return run_matrix(args, tmp)["rows"]


@pytest.fixture(scope="module")
def dense(tmp_path_factory):
    return _slice(tmp_path_factory.mktemp("dense"), "--matrix-cases", "clean", "--beads", "10",
                  "--gammas", "2.7", "--scales", "given,measured")


@pytest.fixture(scope="module")
def no_fiducial(tmp_path_factory):
    return _slice(tmp_path_factory.mktemp("nofid"), "--matrix-cases", "no_fiducial", "--beads",
                  "6", "--gammas", "4.4", "--scales", "given")


def test_scale_from_a_short_dense_video_is_flagged_and_covered(dense):
    (r,) = [r for r in dense if r["scale"] == "measured"]
    assert not r["refused"], r
    assert r["calibration_rough"], r
    assert abs(r["h_err_pct_d"]) < 3 * r["cal_err_pct_d"], r


def test_given_scale_and_fiducial_are_not_flagged(dense):
    (r,) = [r for r in dense if r["scale"] == "given"]
    assert not r["calibration_rough"], r
    assert abs(r["h_err_pct_d"]) < 1.0, r


def test_zero_without_fiducial_on_a_flying_column_is_flagged_and_covered(no_fiducial):
    (r,) = no_fiducial
    assert not r["refused"], r
    assert r["calibration_rough"], r
    assert abs(r["h_err_pct_d"]) < 3 * r["cal_err_pct_d"], r
