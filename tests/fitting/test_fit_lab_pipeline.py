"""The whole pipeline on a video of the second forward model (:mod:`vision.synthetic_lab`).

A simulation at a known eps (eps_plate = 1, as the fit assumes) is rendered by the lab's
forward model, written apart from the first one and from the analysis; the video is
analysed by the vision pipeline and fitted.  The vision pipeline's h_cm must match the
truth of the same frames, and the fit must hold the true eps in its 95 % interval, within
0.01.  More runs and the nuisance cases are ``beadcol bench fit --lab-cases``.
"""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.fitting.fit import FitSettings, fit_restitution
from beadcol.fitting.sim_vision import REFERENCE, sim_trajectory

TRUTH = 0.94
FAST = FitSettings(points=8, stages=1, periods=500, eps_range=(0.85, 0.99),
                   eps_plate_prior=None)  # eps_plate is known here: 1


@pytest.fixture(scope="module")
def lab_fit(tmp_path_factory):
    from beadcol.fitting.executor import make_executor
    from beadcol.vision.synthetic_lab import lab_case, render_lab_run
    tr, _, _ = sim_trajectory(300, seed=4242, eps=TRUTH)
    n_t = int(np.searchsorted(tr.t_s, tr.t_s[0] + 301 / 50.0))
    folder = tmp_path_factory.mktemp("lab") / "run"
    truth = render_lab_run(folder, tr.t_s[:n_t], tr.z_m[:n_t], tr.plate_z_m[:n_t],
                           bead_diameter_mm=REFERENCE["diameter_mm"],
                           frequency_hz=REFERENCE["frequency_hz"],
                           amplitude_mm=REFERENCE["amplitude_mm"], nuisances=lab_case("clean"),
                           rng=np.random.default_rng(9), progress=False)
    with make_executor(None, 2) as ex:
        res = fit_restitution([folder], settings=FAST, executor=ex, kinds=("video",))
    return res, truth


def test_vision_reads_the_lab_video(lab_fit):
    res, truth = lab_fit
    o = res.runs[0]["observables"]["video"]
    # the lab video's h_cm against the truth of the same frames: within 1 % of d
    assert abs(o["measured"][0] - truth.h_cm_mm()) < 0.01 * REFERENCE["diameter_mm"], o


def test_fit_recovers_eps_from_the_lab_video(lab_fit):
    res, _ = lab_fit
    lo, hi = res.eps_interval_95
    assert lo <= TRUTH <= hi, res.summary()
    assert abs(res.eps - TRUTH) < 0.01, res.summary()
    assert not any(w.startswith("poor fit") for w in res.warnings), res.summary()
