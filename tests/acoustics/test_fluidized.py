"""A fluidized column: bead-bead clicks as loud as the landings and several times as many.

The fit's ``steel-n5`` regime (5 steel-like beads at Gamma = 3.6, eps = 0.91): the beads
collide all through their flights, so bead-bead clicks open chains about as often as
landings do and the count of chain openers no longer tells the plate's class.  The
classification's rule for this case (:mod:`beadcol.acoustics.classify`) is tested on click
lists built here, and end to end on short simulated columns rendered by both forward
models, checked against the simulation's own impacts.
"""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.acoustics.classify import ClickFeatures, classify_clicks

F_HZ = 25.0


def _two_classes(rng, n_plate, n_bead, plate_locked, opens_plate, opens_bead):
    """Clicks of two pitches (plate ~4 kHz, beads ~12 kHz, all 30 dB above the noise):
    the plate's at a drive phase within +-0.6 rad (``plate_locked``) or anywhere, the
    beads' at any phase; each class opening chains at the given share."""
    cen = np.concatenate([rng.lognormal(np.log(4e3), 0.1, n_plate),
                          rng.lognormal(np.log(12e3), 0.1, n_bead)])
    ph = np.concatenate([rng.uniform(-0.6, 0.6, n_plate) if plate_locked
                         else rng.uniform(0, 2 * np.pi, n_plate),
                         rng.uniform(0, 2 * np.pi, n_bead)])
    opens = np.concatenate([rng.random(n_plate) < opens_plate, rng.random(n_bead) < opens_bead])
    k = cen.size
    feat = ClickFeatures(onset_sample=np.arange(k), amplitude=np.ones(k),
                         snr_db=np.full(k, 30.0), centroid_hz=cen, level=np.ones(k))
    return feat, opens, ph, np.arange(k) < n_plate


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_drive_phase_picks_the_plate_where_bead_clicks_open_as_many_chains(seed):
    """Three bead-bead clicks to a landing, both opening chains at ~0.65: by the count
    of openers the beads' class would be taken for the plate's; the landings' drive
    phase picks the right one, whichever of the classes is the lower-pitched."""
    rng = np.random.default_rng(seed)
    feat, opens, ph, plate = _two_classes(rng, 300, 900, True, 0.65, 0.62)
    by_count = classify_clicks(feat, opens)
    assert np.mean(by_count.is_plate[~plate]) > 0.9  # the count alone is misled
    c = classify_clicks(feat, opens, drive_phase_rad=ph)
    assert np.mean(c.is_plate == plate) > 0.99
    # the same with the pitches swapped: the pitch is not what decides
    swapped = ClickFeatures(**{**feat.__dict__, "centroid_hz": 48e6 / feat.centroid_hz})
    c2 = classify_clicks(swapped, opens, drive_phase_rad=ph)
    assert np.mean(c2.is_plate == plate) > 0.99


def test_the_openers_decide_in_a_block_state_whatever_the_phase():
    """A block's chatter seldom opens a chain (shares 0.95 and 0.05): the count of
    openers decides even where the chatter's clicks keep to the drive's phase more than
    the landings."""
    rng = np.random.default_rng(4)
    feat, opens, ph, plate = _two_classes(rng, 300, 600, False, 0.95, 0.05)
    ph = np.where(plate, ph, 0.01 * ph)  # the chatter the more phase-locked
    c = classify_clicks(feat, opens, drive_phase_rad=ph)
    assert np.mean(c.is_plate == plate) > 0.99


@pytest.mark.parametrize("renderer,case,seed,max_missed,max_false", [
    ("synthetic", "clean", 3, 0.15, 0.10),
    ("synthetic", "clean", 5, 0.15, 0.10),
    ("synthetic", "all", 3, 0.20, 0.15),
    ("synthetic_lab", "all", 11, 0.15, 0.10)])
def test_a_fluidized_column_s_landings_are_found(tmp_path, renderer, case, seed, max_missed,
                                                 max_false):
    """8 s of the simulated steel-n5 column rendered at 30 dB: the impacts found match
    the simulation's (within 1 ms) but for at most ``max_missed`` of them, with false ones
    at most ``max_false`` of the true count.  A landing a millisecond after a bead-bead
    click rises above that click's ringing, and a bead-bead click in a landing's
    ringing does not: the class is read from the power a click adds to what it starts
    in; a click that adds none is no landing; a landing at the room's echo lag behind a
    bead-bead click is not its echo.  (Read from the whole short spectrum, the classes
    mix: 22-25 % missed and 14-31 % false on the first model's clean traces, 18 % missed
    on the lab model's.)  The bounds are far looser than the acceptance targets of the
    periodic states: landings within a millisecond of a bead-bead click are still
    missed (8-11 % clean, 15-20 % with the first model's nuisances)."""
    from beadcol.acoustics import analyse_run
    from beadcol.fitting.sim_audio import render_trace, simulate_collisions
    run = simulate_collisions(3.6, frequency_hz=F_HZ, duration_s=8.0, beads=5, eps=0.91,
                              diameter_m=2.99e-3, transient_periods=200, seed=seed)
    render_trace(tmp_path, run, renderer, beads=5, diameter_m=2.99e-3, snr_db=30.0, case=case,
                 rng=np.random.default_rng(seed))
    r = analyse_run(tmp_path)
    found = r.impact_times_s
    truth = run.impact_times_s - run.t_start_s
    assert truth.size > 250
    missed = np.min(np.abs(truth[:, None] - found[None, :]), axis=1) > 1e-3
    false = np.min(np.abs(found[:, None] - truth[None, :]), axis=1) > 1e-3
    assert missed.mean() <= max_missed, (missed.sum(), truth.size, r.params["classes"])
    assert false.sum() <= max_false * truth.size, (false.sum(), truth.size, r.params["classes"])


def test_a_burst_s_sounds_are_not_landings(tmp_path):
    """The lab model's background bursts (a door, speech: 50-300 ms, up to three times a
    landing's peak) over 8 s of the steel-n5 column at 30 dB, four draws: their onsets
    pass the detector and some lean to the plate's side of the split.  A faint impact
    that rings far unlike the others amid a burst's raised energy is the burst's.  False
    impacts inside the bursts: 36 of the four draws' 1194 landings (60 without that
    rule), 106 landings missed (105 without it)."""
    import json

    from beadcol.acoustics import analyse_run
    from beadcol.fitting.sim_audio import render_trace, simulate_collisions
    in_bursts = missed = 0
    for seed in (13, 15, 19, 20):
        run = simulate_collisions(3.6, frequency_hz=F_HZ, duration_s=8.0, beads=5, eps=0.91,
                                  diameter_m=2.99e-3, transient_periods=200, seed=seed)
        d = tmp_path / str(seed)
        render_trace(d, run, "synthetic_lab", beads=5, diameter_m=2.99e-3, snr_db=30.0,
                     case="all", rng=np.random.default_rng(seed))
        bursts = json.loads((d / "truth.json").read_text())["bursts"]
        b0 = np.asarray(bursts["start_s"])
        b1 = b0 + np.asarray(bursts["duration_s"])
        found = analyse_run(d).impact_times_s
        truth = run.impact_times_s - run.t_start_s
        false = np.min(np.abs(found[:, None] - truth[None, :]), axis=1) > 1e-3
        inside = np.any((found[:, None] >= b0) & (found[:, None] <= b1), axis=1)
        in_bursts += int(np.sum(false & inside))
        missed += int(np.sum(np.min(np.abs(truth[:, None] - found[None, :]), axis=1) > 1e-3))
    assert in_bursts <= 45, in_bursts
    assert missed <= 106, missed  # (105 without the rule)


def test_the_bench_scores_fresh_fluidized_traces(tmp_path):
    """``beadcol bench audio --fluidized K``: one row per model, case and draw, scored
    against the simulation; the lab model's clean trace is read (landings and the mean
    flight), so the scoring matches detections to the simulated impacts."""
    from beadcol.benchmarks.audio import fluidized
    rows = fluidized(1, 6.0, 3, tmp_path)
    assert [(r["model"], r["case"]) for r in rows] == [
        ("ours", "clean"), ("ours", "all"), ("lab", "clean"), ("lab", "all")]
    for r in rows:
        assert r["impacts"] > 100 and 0 <= r["missed"] <= r["impacts"] and r["false"] >= 0
        assert 0.88 <= r["eps"] <= 0.94 and 20 <= r["snr_db"] <= 40
    lab = rows[2]
    assert lab["missed"] < 0.05 * lab["impacts"] and lab["false"] < 0.05 * lab["impacts"], lab
    assert abs(lab["tfl_mean_rel"]) < 0.03, lab
