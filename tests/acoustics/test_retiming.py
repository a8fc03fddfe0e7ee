"""The re-timing's onset search keeps correct onsets at low SNR (no noise-made cycle slips).

Truth is the forward model's: the bench's 10 s of the simulated period-2 column rendered
at 13 dB (`beadcol bench audio --snr-db 40 30 25 20 17 15 13 ...`, seed 20261214: the same
collision log and noise draws).  There the first-pass onsets of the loud branch were
right (about -10 us), but the +-0.4 ms onset search moved eight of them by a period of the
ringing (+0.32 ms) on a gain in normalised correlation of 0-1.4 noise standard
deviations: 57 us RMS.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from beadcol import acoustics
import beadcol.acoustics.flight_times as ft

from .conftest import BENCH_SEED as SEED, match


@pytest.fixture(scope="module")
def bench_13db(bench_base, tmp_path_factory):
    base = bench_base
    # the bench's 13 dB case is the 7th of the extended grid: noise seed SEED + 1 + 6
    tr = base.with_snr(13.0, rng=np.random.default_rng(SEED + 7))
    d = tr.write_run(Path(tmp_path_factory.mktemp("r13")) / "run")
    return d, tr.impact_onsets_s


def _errors(d, truth):
    acoustics.quiet()
    res = acoustics.analyse_run(d)
    return match(res.impacts["t_s"].to_numpy(), truth)


def test_no_cycle_slips_at_13_db(bench_13db):
    d, truth = bench_13db
    err, missed, false = _errors(d, truth)
    assert (missed, false) == (0, 0)
    assert np.max(np.abs(err - np.median(err))) < 60e-6  # a slip is 320 us
    assert np.sqrt(np.mean(err ** 2)) < 10e-6


def test_significant_slips_keeps_only_real_moves(rng):
    """The significance test of the onset search, on windows with known onsets: a click
    ringing with period P, at lag 0 in half of the rows and at lag +P in the others;
    the search proposes +P everywhere (where the ringing repeats itself).  The move is
    kept where the click is at +P and dropped where it is at 0.  (The near ties that
    made the threshold necessary -- gains of 0-1.4 noise standard deviations for wrong
    moves at 13 dB -- came from the drive-locked pass's template onsets, placed up to
    0.14 ms early by the flat power jump; since those are exact, the bench's renders
    show no slip even with every move kept (60 renders at 11-15 dB checked), so the
    threshold's benefit has no demonstrating case in the pipeline any more; it stays as
    a safeguard, and this test checks what it keeps and drops.)"""
    from beadcol.acoustics.flight_times import _significant_slips
    P, pre, L, r, keep = 16, 25, 60, 20, 5
    j = np.arange(L) - pre
    tmpl = np.where(j >= 0, np.exp(-np.clip(j, 0, None) / 60.0) * np.sin(2 * np.pi * j / P), 0.0)
    rows = 40
    sub = 0.05 * rng.standard_normal((rows, L + 2 * r + P))
    for i in range(rows):
        lag = 0 if i < rows // 2 else P
        sub[i, r + lag:r + lag + L] += tmpl
    d = np.full(rows, P, np.int64)
    out = _significant_slips(sub, tmpl, d, r, keep, pre, np.ones(rows, bool), z_min=3.0)
    assert np.all(out[: rows // 2] == 0)
    assert np.all(out[rows // 2:] == P)
    # a move within ``keep`` (what the full-template correlation corrects) is never tested
    small = np.full(rows, keep, np.int64)
    assert np.array_equal(_significant_slips(sub, tmpl, small, r, keep, pre,
                                             np.ones(rows, bool), z_min=3.0), small)


def test_template_onset_not_past_the_first_peak(sim_gamma46, tmp_path):
    """Gamma = 4.6 (6 s of the simulated column, demo's parameters otherwise, 20 dB, noise
    draws 1005 / 2005): the averaged template's first peak is one sample after its rise,
    and the AIC split over the short stretch after the onset fell past that peak --
    2.4 samples late, outside the strike-time search (1.5 samples before the guess), so
    every impact came out +42 us late (RMS 41 us against the 10 us target; the offset
    cancels in T_fl).  The onset guess is now held before the first sample reaching a
    quarter of the peak."""
    from beadcol.acoustics.synthetic import synthesize_trace
    log, run = sim_gamma46
    base = synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=log.frequency_hz,
                            amplitude_mm=log.amplitude_mm, sample_rate_hz=50_000.0,
                            snr_db=20.0, t_start_s=run.t_start_s, duration_s=6.0,
                            drive_phase_rad=0.0, rng=np.random.default_rng(1005))
    tr = base.with_snr(20.0, rng=np.random.default_rng(2005))
    err, missed, false = _errors(tr.write_run(tmp_path / "r"), tr.impact_onsets_s)
    assert (missed, false) == (0, 0)
    assert np.sqrt(np.mean(err ** 2)) < 10e-6
    assert abs(np.median(err)) < 8e-6


def test_drive_locked_onsets_not_slipped_by_the_fine_alignment(sim_gamma46, tmp_path):
    """The bench's `--gamma 4.6 --duration-s 6 --seed 3` render at 10 dB: the weak branch's
    landings (oracle z ~3.8) come from the drive-locked pass's matched filter, kept out of
    the re-timing's onset search -- but its fine alignment (+-0.1 ms against the common
    template) moved many of them by a ringing period (~75 us: the correlation's side peak
    wins on noise), RMS 16.7 us.  Such impacts are now aligned within +-1 sample only."""
    from .conftest import bench_render
    log, run = sim_gamma46
    tr = bench_render(log, run, 3, 10.0)
    err, missed, false = match(acoustics.analyse_run(tr.write_run(tmp_path / "r"))
                               .impacts["t_s"], tr.impact_onsets_s)
    assert false == 0 and missed <= 10
    assert np.sqrt(np.mean(err ** 2)) < 8e-6
    assert np.mean(np.abs(err) > 50e-6) < 0.01


def test_faint_branch_offset_as_a_whole(sim_gamma46, tmp_path):
    """`beadcol bench audio --gamma 4.6 --duration-s 6 --snr-db 20 15 12 10 --draws 30`,
    10 dB, draw 21 (noise ``default_rng([20261214, 3, 21])``): the weak branch's template
    in the drive-locked pass is noisy (14 windows confident) and its onset sat 8 samples
    early, so every weak landing came out ~220 us early -- and, being the pass's own
    onsets, none was moved by the re-timing's onset search.  Such a row's impacts are now
    moved as one: the mean of their windows against the template's onset."""
    from .conftest import base_render
    log, run = sim_gamma46
    tr = base_render(log, run, SEED).with_snr(10.0, rng=np.random.default_rng([SEED, 3, 21]))
    err, missed, false = match(acoustics.analyse_run(tr.write_run(tmp_path / "r"))
                               .impacts["t_s"], tr.impact_onsets_s)
    assert false == 0 and missed <= 20
    assert np.mean(np.abs(err) > 50e-6) < 0.03
    assert np.sqrt(np.mean(err ** 2)) < 10e-6


def test_template_noise_bump_before_the_rise_is_not_its_onset(sim_gamma56, tmp_path):
    """`beadcol bench audio --gamma 5.6 --duration-s 6 --snr-db 20 12 10 --draws 60`, 12 dB,
    draw 16: the common template (75 windows, consistently aligned) carries a bump of its
    own averaged noise, 12 % of its peak 3-4 samples before its rise; the hinge onset and
    the strike fit took it for the start -- every impact 116 us early (T_fl unaffected).
    The template's onset is now held within 20 us before its first sample at 15 % of the
    early peak."""
    from .conftest import base_render
    log, run = sim_gamma56
    tr = base_render(log, run, SEED).with_snr(12.0, rng=np.random.default_rng([SEED, 1, 16]))
    err, missed, false = match(acoustics.analyse_run(tr.write_run(tmp_path / "r"))
                               .impacts["t_s"], tr.impact_onsets_s)
    assert (missed, false) == (0, 0)
    assert np.max(np.abs(err)) < 20e-6
